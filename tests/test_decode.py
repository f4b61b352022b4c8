"""shipatt decode: per-message CSVs in physical units, failure counts per reason for injected faults,
TOV unwrapping, CLI errors, and the documented ``cantools decode`` pipe on our traffic."""
from __future__ import annotations

import csv
import math
import subprocess
import sys

import pytest

import dbc
from drivers.candump import LogFrame, LogWriter, read_log
from firmware_py.codec import Codec
from firmware_py.frames import ImuSample, Mode, SternOutput, SternStatus
from tools import decode

DEG = math.pi / 180.0
IMU_WRAP_US = 1 << 24
N_OUT = 40
N_IMU = 60


def _outputs(n: int) -> list[SternOutput]:
    return [SternOutput(1_000_000 + 10_000 * k, (k - 20) * 0.3 * DEG, 0.1 * k * DEG, (350.0 + k * 0.5) % 360 * DEG,
                        (0.01, -0.02, 0.03), Mode.ALIGNED, SternStatus.ALIGNED | SternStatus.IMU_OK, True)
            for k in range(n)]


def _imu(n: int) -> list[ImuSample]:
    # starts just before the 24-bit TOV wrap (16.777216 s)
    return [ImuSample(IMU_WRAP_US - 100_000 + 5_000 * k, (0.01, 0.02, -0.03), (0.1, 0.2, 9.8)) for k in range(n)]


@pytest.fixture
def traffic(tmp_path):
    """A log of good IMU and output sets with injected faults; returns (path, expected faults)."""
    codec = Codec.from_file()
    path = tmp_path / "t.log"
    t = IMU_WRAP_US - 100_000
    faults = {"CRC": 0, "COUNTER": 0, "DLC": 0, "RANGE": 0}
    with LogWriter(path) as w:
        for k, (o, s) in enumerate(zip(_outputs(N_OUT), _imu(N_IMU))):
            for can_id, data in codec.encode_imu(s):
                t += 250
                w.write(t, can_id, data)
            frames = codec.encode_output(o)
            for j, (can_id, data) in enumerate(frames):
                t += 250
                if k == 5 and j == 0:           # corrupted attitude frame
                    data = bytes([data[0] ^ 0x01]) + data[1:]
                    faults["CRC"] += 1
                w.write(t, can_id, data)
                if k == 9 and j == 2:           # duplicated frame: repeated alive counter
                    t += 250
                    w.write(t, can_id, data)
                    faults["COUNTER"] += 1
            if k == 12:                         # short frame
                t += 250
                w.write(t, frames[1][0], frames[1][1][:7])
                faults["DLC"] += 1
        t += 250
        w.write(t, 0x555, bytes(8))             # not in the DBC
        t += 250
        w.write(t, 0x004, bytes(8), error=True)  # controller error frame
        # pitch 95 deg: outside the DBC [min|max]
        can_id, data = codec.encode_signals("STERN_ATTITUDE", {"ROLL": 1.0, "PITCH": 95.0, "HEADING": 10.0},
                                            counter=(N_OUT + 3) & 0xF)
        t += 250
        w.write(t, can_id, data)
        faults["RANGE"] += 1
    return path, faults


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_counts_per_reason_and_csv_rows(traffic, tmp_path):
    path, faults = traffic
    out = tmp_path / "dec"
    stats = decode.decode_log(read_log(path), out)
    att = stats.per_message["STERN_ATTITUDE"]
    tim = stats.per_message["STERN_TIME"]
    rate = stats.per_message["STERN_RATE"]
    assert att.rejected == {"CRC": 1, "RANGE": 1}
    assert rate.rejected == {"COUNTER": 1}
    assert tim.rejected == {"DLC": 1}
    assert stats.e2e_failures == faults["CRC"] + faults["COUNTER"]
    assert stats.decode_failures == faults["DLC"] + faults["RANGE"]
    assert stats.unknown_ids == {0x555: 1} and stats.error_frames == 1
    assert stats.incomplete_sets["STERN_OUTPUT"] == 1          # the set whose attitude frame was corrupted
    assert att.frames == N_OUT + 1 and att.written == N_OUT - 1
    for m in (att, tim, rate):
        assert len(_rows(out / f"{m.name}.csv")) == m.written
    assert len(_rows(out / "rejected.csv")) == sum(faults.values())
    assert _rows(out / "IMU_GYRO.csv") and not _rows(out / "MASTER_VEL.csv")   # header only
    assert (out / "MASTER_VEL.csv").read_text().startswith("log_time_s,")
    summary = (out / decode.SUMMARY_FILE).read_text()
    assert "failed E2E" in summary and "0x555" in summary


def test_physical_values_and_unwrapped_tov(traffic, tmp_path):
    path, _ = traffic
    out = tmp_path / "dec"
    decode.decode_log(read_log(path), out)
    rows = _rows(out / "STERN_ATTITUDE.csv")
    expected = [o for k, o in enumerate(_outputs(N_OUT)) if k != 5]
    assert len(rows) == len(expected)
    for r, o in zip(rows, expected):
        assert float(r["ROLL (deg)"]) == pytest.approx(o.roll / DEG, abs=0.0025)     # LSB 0.005 deg
        assert float(r["PITCH (deg)"]) == pytest.approx(o.pitch / DEG, abs=0.0025)
        assert float(r["HEADING (deg)"]) == pytest.approx(o.heading / DEG, abs=0.0025)
    imu = _rows(out / "IMU_TIME.csv")
    wire = [int(r["IMU_TOV (us)"]) for r in imu]
    unwrapped = [int(r["IMU_TOV unwrapped (us)"]) for r in imu]
    assert min(wire) < 100_000 < max(wire)                        # the wire value wrapped ...
    assert unwrapped == [s.tov_us for s in _imu(N_IMU)][:len(imu)]  # ... the unwrapped column did not
    times = [r["log_time_s"] for r in imu]
    assert all(len(t.split(".")[1]) == 6 for t in times)


def test_cli(traffic, tmp_path, capsys):
    path, _ = traffic
    assert decode.main([str(path), "-o", str(tmp_path / "d")]) == 0
    assert "STERN_ATTITUDE" in capsys.readouterr().out
    assert decode.main([str(tmp_path / "nope.log"), "-o", str(tmp_path / "d")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.log"
    bad.write_text(path.read_text().splitlines()[0] + "\n(1.0) can0 0C0#00\nrubbish\n")
    # bad lines are skipped with a warning naming them (a log cut short is normal); --strict refuses
    assert decode.main([str(bad), "-o", str(tmp_path / "d2")]) == 0
    err = capsys.readouterr().err
    assert "skipped 1 bad line (line 3;" in err and "Traceback" not in err
    assert decode.main([str(bad), "-o", str(tmp_path / "d3"), "--strict"]) == 2
    err = capsys.readouterr().err
    assert "line 3" in err and "Traceback" not in err and not (tmp_path / "d3").exists()


def test_cantools_decode_pipe_on_our_traffic(traffic, tmp_path):
    """The documented ``candump -L can0 | python -m cantools decode dbc/shipatt_v1.dbc``."""
    path, _ = traffic
    r = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", dbc.path()],
                       stdin=open(path), capture_output=True, text=True, timeout=60, check=True)
    lines = r.stdout.splitlines()
    assert len(lines) == sum(1 for _ in open(path))
    att = {ln.split(")")[0].lstrip("("): float(ln.split("ROLL: ")[1].split(" deg")[0])
           for ln in lines if ":: STERN_ATTITUDE(" in ln}
    # cantools decodes every attitude frame (it checks no E2E); where ours passed, the values agree
    assert len(att) == N_OUT + 1
    ours = _rows_via_decode(path, tmp_path)
    assert len(ours) == N_OUT - 1
    for r in ours:
        assert att[r["log_time_s"]] == pytest.approx(float(r["ROLL (deg)"]), abs=1e-9)
    assert any("MODE: ALIGNED" in ln for ln in lines)      # value tables are applied
    assert any("IMU_GYRO(" in ln for ln in lines)


def _rows_via_decode(path, tmp_path):
    decode.decode_log(read_log(path), tmp_path / "ours")
    return _rows(tmp_path / "ours" / "STERN_ATTITUDE.csv")


def test_remote_frames_are_counted_not_decoded(tmp_path):
    stats = decode.decode_log([LogFrame(10, "can0", 0x0C0, b"", remote=True)], tmp_path / "d")
    assert stats.remote_frames == 1 and stats.per_message["STERN_ATTITUDE"].frames == 0


def test_busload_takes_the_log_positionally_and_orders_merged_logs(traffic, tmp_path, capsys):
    from tools import busload
    path, _ = traffic
    assert busload.main([str(path), "--limit", "1000"]) == 0
    positional = capsys.readouterr().out
    assert busload.main(["--log", str(path), "--limit", "1000"]) == 0
    assert capsys.readouterr().out == positional
    assert "STERN_ATTITUDE" in positional and "peak 1-s window" in positional
    # two logs concatenated without merging: same frames, same load, as if time-ordered
    lines = path.read_text().splitlines()
    half = len(lines) // 2
    shuffled = tmp_path / "cat.log"
    shuffled.write_text("\n".join(lines[half:] + lines[:half]) + "\n")
    frames = list(busload.frames_from_candump(path))
    ordered = busload.log_load(frames)
    cat = busload.log_load(busload.frames_from_candump(shuffled))
    assert cat.peak_load == pytest.approx(ordered.peak_load) and cat.load == pytest.approx(ordered.load)
    with pytest.raises(SystemExit) as exc:
        busload.main([str(path), "--log", str(shuffled)])
    assert exc.value.code == 2
