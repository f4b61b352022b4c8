"""shipatt monitor: the state and its text rendering from frames, a virtual bus, a log; CLI errors."""
from __future__ import annotations

import io
import math

import can
import pytest

from drivers.bus import BusConfig, CanPort
from drivers.candump import LogWriter
from firmware_py.codec import Codec
from firmware_py.frames import (Diagnostics, ImuSample, MasterNav, Mode, Reject, SternAccuracy, SternOutput,
                                SternStatus)
from tools import monitor

DEG = math.pi / 180.0
US = 1_000_000


def _traffic(codec: Codec, seconds: float = 2.0, t0_us: int = 5 * US) -> list[tuple[int, int, bytes]]:
    """IMU at 200 Hz, master at 50 Hz, outputs at 100 Hz, accuracy at 10 Hz, diagnostics at 1 Hz."""
    out = []
    n = int(seconds * 200)
    for k in range(n):
        t = t0_us + k * 5000
        out += [(t + 10 * j, i, d) for j, (i, d) in enumerate(codec.encode_imu(
            ImuSample(t, (0.01, 0.02, 0.03), (0.1, 0.2, 9.81), temp_c=31.5)))]
        if k % 4 == 0:
            out += [(t + 100 + 10 * j, i, d) for j, (i, d) in enumerate(codec.encode_master(
                MasterNav(t, (1.0, 8.0, 0.0), 2.0 * DEG, -1.0 * DEG, 45.0 * DEG, (0.0, 0.0, 0.0))))]
        if k % 2 == 0:
            o = SternOutput(t, 1.25 * DEG, -0.5 * DEG, 44.5 * DEG, (0.0, 0.01, 0.0), Mode.ALIGNED,
                            SternStatus.ALIGNED | SternStatus.IMU_OK | SternStatus.MASTER_OK | SternStatus.OVERRUN, True)
            out += [(t + 200 + 10 * j, i, d) for j, (i, d) in enumerate(codec.encode_output(o))]
        if k % 20 == 0:
            out += [(t + 300 + 10 * j, i, d) for j, (i, d) in enumerate(codec.encode_accuracy(
                SternAccuracy(0.015 * DEG, 0.012 * DEG, 0.02 * DEG)))]
        if k % 200 == 0:
            errors = {r: 0 for r in Reject}
            errors[Reject.CRC] = 7
            out += [(t + 400 + 10 * j, i, d) for j, (i, d) in enumerate(codec.encode_diagnostics(
                Diagnostics(gyro_bias=(10 * DEG / 3600, 0.0, 0.0), overruns=3, rejected_updates=2,
                            frame_errors=errors)))]
    return out


def _bus_table(text: str) -> dict[str, float]:
    """set -> rate Hz from the BUS section of the view."""
    lines = text.split("BUS (this monitor's checks)\n", 1)[1].splitlines()[1:]
    return {ln.split()[0]: float(ln.split()[1].replace("-", "nan")) for ln in lines if ln.startswith("  ")
            and ln.split()[0] in monitor.NOMINAL_HZ}


def _state_from(frames, codec=None) -> monitor.MonitorState:
    st = monitor.MonitorState(codec or Codec.from_file(), source="test")
    for t, i, d in frames:
        st.on_frame(t, i, d)
    return st


def test_render_shows_decoded_data_health_and_rates():
    codec = Codec.from_file()
    frames = _traffic(codec)
    st = _state_from(frames, Codec.from_file())
    text = monitor.render(st)
    assert "mode ALIGNED" in text and "output VALID" in text
    assert "roll   +1.2500" in text and "heading   44.5000" in text
    assert "!OVERRUN" in text                     # problem flags are marked
    assert "sigma     roll 0.0150  pitch 0.0120  heading 0.0200" in text
    assert "+10.00" in text and "overruns 3" in text and "rejected updates 2" in text
    assert "unit's frame errors: CRC 7" in text
    assert "31.5 degC" in text and "NAVIGATION" in text and "heading   45.0000" in text
    rates = _bus_table(text)
    assert rates["IMU"] == pytest.approx(200.0, rel=0.02)
    assert rates["MASTER"] == pytest.approx(50.0, rel=0.05)
    assert rates["STERN_OUTPUT"] == pytest.approx(100.0, rel=0.02)
    assert "SILENT" not in text and "rejected frames: none" in text
    # 1 s later without traffic every set is silent and the rates have dropped
    later = monitor.render(st, st.now_us + US)
    assert later.count("SILENT") == 4              # DIAG at 1 Hz is not yet overdue, MASTER_POS never seen
    assert "never" in later                        # MASTER_POS never seen


def test_rejections_are_counted_per_reason():
    codec = Codec.from_file()
    frames = _traffic(codec, seconds=0.2)
    t, i, d = frames[0]
    # corrupted, short, not in the DBC, duplicated (repeated alive counter)
    bad = [(t + 1, i, bytes([d[0] ^ 0xFF]) + d[1:]), (t + 2, i, d[:6]), (t + 3, 0x7A5, bytes(8)), (t + 4, i, d)]
    st = _state_from(frames[:1] + bad + frames[1:])
    assert st.rejected == {"UNKNOWN_ID": 0, "DLC": 1, "CRC": 1, "COUNTER": 1, "RANGE": 0}
    assert st.unknown_ids == {0x7A5: 1}
    text = monitor.render(st)
    assert "CRC 1" in text and "DLC 1" in text and "0x7a5 (1)" in text and "last rejection:" in text


def test_live_view_from_a_virtual_bus(virtual_channel):
    codec = Codec.from_file()
    frames = _traffic(codec, seconds=0.3)
    st = monitor.MonitorState(Codec.from_file(), source="virtual")
    out = io.StringIO()
    with CanPort(BusConfig(interface="virtual", channel=virtual_channel)) as port:
        with can.Bus(interface="virtual", channel=virtual_channel) as sender:
            for _t, i, d in frames:
                sender.send(can.Message(arbitration_id=i, data=d, is_extended_id=False))
        monitor.run_live(port, st, monitor.Screen(out, ansi=True), refresh_hz=20.0, duration_s=0.3)
    assert st.frames == len(frames)
    assert st.output is not None and st.output.mode is Mode.ALIGNED
    assert st.sets["IMU"].total == 60 and st.sets["STERN_OUTPUT"].total == 30
    assert out.getvalue().startswith(monitor.CLEAR)        # redrawn in place
    assert "port ACTIVE" in monitor.render(st)


def _write_log(path, frames):
    with LogWriter(path) as w:
        for t, i, d in frames:
            w.write(t, i, d)


def test_log_mode_cli(tmp_path):
    codec = Codec.from_file()
    log = tmp_path / "t.log"
    _write_log(log, _traffic(codec, seconds=1.0))
    out = io.StringIO()
    assert monitor.main(["--log", str(log), "--once"], stdout=out) == 0
    text = out.getvalue()
    assert monitor.CLEAR not in text and "mode ALIGNED" in text and "log " + str(log) in text
    # paced at 4x: redrawn while the log plays
    out = io.StringIO()
    st = monitor.MonitorState(Codec.from_file())
    monitor.run_log(str(log), st, monitor.Screen(out, ansi=True), speed=4.0, refresh_hz=20.0)
    assert out.getvalue().count(monitor.CLEAR) >= 2
    assert st.frames == sum(1 for _ in open(log))


def test_cli_errors(tmp_path, capsys):
    assert monitor.main(["--log", str(tmp_path / "none.log"), "--once"]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.log"
    bad.write_text("(1.000000) can0 0A0#00\n(x) can0 0A0#00\n")
    # a bad line is skipped with a warning naming it (a log cut short is normal), --strict refuses
    assert monitor.main(["--log", str(bad), "--once", "--speed", "0"]) == 0
    err = capsys.readouterr().err
    assert "skipped 1 bad line (line 2" in err and "Traceback" not in err
    assert monitor.main(["--log", str(bad), "--once", "--speed", "0", "--strict"]) == 2
    err = capsys.readouterr().err
    assert "line 2" in err and "Traceback" not in err
    assert monitor.main(["--interface", "carrier-pigeon", "--once", "--duration", "0.1"]) == 2
    assert "unknown CAN interface" in capsys.readouterr().err
