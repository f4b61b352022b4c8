"""shipatt selftest against an emulated bus (python-can virtual, the simulator's device traffic
sent in real time by a thread), with and without a master, with a wrong host clock, corrupted
frames and a configured rate the IMU does not have."""
from __future__ import annotations

import re
import signal
import threading
import time

import pytest

from drivers.bus import BusConfig, CanPort
from firmware_py.codec import Codec
from tools import exitcodes
from tools.selftest import Check, clock_limit_us
from tools.selftest import main as selftest_main

from tools.sim.harness import simulate_run

LISTEN_S = "1.5"


@pytest.fixture(scope="module")
def sim():
    return simulate_run("ship-ss5", duration=8.0, seed=5)


class Devices:
    """The bow master and stern IMU: the simulated inbound traffic, shifted to now and paced."""

    def __init__(self, sim, channel, *, master=True, clock_error_s=0.0, corrupt_every=0):
        from tools.sim.transport import inbound_frames
        codec = Codec.from_file()
        self.epoch_us = time.time_ns() // 1000 + 100_000
        master_ids = {codec.ids[n] for n in codec.ids if n.startswith("MASTER")}
        shift = int(clock_error_s * 1e6)
        frames = []
        for i, (t_us, can_id, data) in enumerate(inbound_frames(sim, Codec.from_file(), 5, self.epoch_us + shift)):
            if not master and can_id in master_ids:
                continue
            if corrupt_every and i % corrupt_every == corrupt_every - 1:
                data = bytes([data[0], data[1], data[2] ^ 0x10]) + data[3:]
            frames.append((t_us - shift, can_id, data))
        self.frames = frames
        self.port = CanPort(BusConfig(interface="virtual", channel=channel), receive_ids=[])
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._send, daemon=True)

    def _send(self):
        for t_us, can_id, data in self.frames:
            delay = t_us / 1e6 - time.time()
            if delay > 0 and self.stop.wait(delay):
                return
            self.port.send(can_id, data)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(10)
        self.port.close()


def run_selftest(capsys, channel, *extra):
    rc = selftest_main(["--interface", "virtual", "--channel", channel, "--duration", LISTEN_S, *extra])
    out = capsys.readouterr().out.splitlines()
    return rc, {line.split()[1].rstrip(":"): line for line in out}, out


def test_selftest_passes_on_a_healthy_bus(sim, virtual_channel, capsys):
    with Devices(sim, virtual_channel):
        rc, lines, out = run_selftest(capsys, virtual_channel)
    assert set(lines) == {"imu", "master", "clock", "e2e", "busload", "config"}
    assert all(line.startswith("PASS ") for line in out), out
    assert rc == exitcodes.OK
    assert "configured 200 Hz" in lines["imu"] and "configured 50 Hz" in lines["master"]
    assert "limit +-8.389 s" in lines["clock"] and "none rejected, 0 lost" in lines["e2e"]


def test_selftest_without_a_master(sim, virtual_channel, capsys):
    with Devices(sim, virtual_channel, master=False):
        rc, lines, out = run_selftest(capsys, virtual_channel)
    assert rc == exitcodes.CHECK_FAILED
    assert lines["imu"].startswith("PASS") and lines["e2e"].startswith("PASS")
    assert lines["master"].startswith("FAIL") and "not present" in lines["master"]
    assert lines["clock"].startswith("FAIL") and "no master set" in lines["clock"]


def test_selftest_catches_a_wrong_host_clock_and_corrupted_frames(sim, virtual_channel, capsys):
    with Devices(sim, virtual_channel, clock_error_s=20.0, corrupt_every=97):
        rc, lines, out = run_selftest(capsys, virtual_channel)
    assert rc == exitcodes.CHECK_FAILED
    assert lines["clock"].startswith("FAIL")
    assert float(re.search(r"= ([-+0-9.]+) s", lines["clock"]).group(1)) == pytest.approx(-20.0, abs=0.05)
    assert lines["e2e"].startswith("FAIL") and "CRC" in lines["e2e"]


def test_selftest_catches_an_imu_at_another_rate_and_a_config_problem(sim, virtual_channel, capsys, tmp_path):
    cfg = tmp_path / "fw.toml"
    cfg.write_text(f'[rates]\nimu_hz = 100.0\n[calibration]\nstate_file = "{tmp_path}/missing/cal.json"\n')
    with Devices(sim, virtual_channel):
        rc, lines, out = run_selftest(capsys, virtual_channel, "--config", str(cfg))
    assert rc == exitcodes.CHECK_FAILED
    assert lines["imu"].startswith("FAIL") and "configured 100 Hz" in lines["imu"]
    assert lines["config"].startswith("FAIL") and "does not exist" in lines["config"]
    assert lines["master"].startswith("PASS")


def test_selftest_bad_config_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[rates]\nimu_hz = 5000.0\n")
    assert selftest_main(["--config", str(bad)]) == exitcodes.CONFIG
    err = capsys.readouterr().err
    assert str(bad) in err and len(err.strip().splitlines()) == 1


def test_run_selftest_runs_before_the_loop(sim, virtual_channel, capsys):
    from tools.run import main
    with Devices(sim, virtual_channel):
        try:
            rc = main(["--interface", "virtual", "--channel", virtual_channel, "--selftest", "--duration", "1.0"])
        finally:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            signal.signal(signal.SIGINT, signal.default_int_handler)
    err = capsys.readouterr().err
    assert rc == exitcodes.OK
    assert "selftest PASS imu" in err and "selftest PASS master" in err
    assert err.index("selftest PASS config") < err.index("start bus=virtual")


def test_check_line_and_clock_limit():
    assert Check("imu", True, "200 Hz").line() == "PASS imu: 200 Hz"
    assert Check("imu", False, "x").line() == "FAIL imu: x"
    assert clock_limit_us(Codec.from_file()) == 8_388_608     # half the 24-bit IMU TOV wrap


def test_selftest_through_the_console_command():
    import subprocess
    import sys
    from pathlib import Path
    repo = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-m", "tools.cli", "selftest", "--duration", "0"],
                         capture_output=True, text=True, cwd=repo, timeout=60)
    assert res.returncode == exitcodes.CONFIG and "--duration" in res.stderr and "Traceback" not in res.stderr
    res = subprocess.run([sys.executable, "-m", "tools.cli", "selftest", "--interface", "socketcan",
                          "--channel", "shipattnone0", "--duration", "0.1"],
                         capture_output=True, text=True, cwd=repo, timeout=60)
    assert res.returncode == exitcodes.BUS and "shipattnone0" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
