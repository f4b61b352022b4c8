"""shipatt run as a systemd service: sd_notify over a real AF_UNIX datagram socket, the watchdog
stops when the loop stalls, the bus may appear late, logging and exit codes."""
from __future__ import annotations

import io
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from drivers import logsetup
from drivers.bus import BusConfig, BusConfigError, CanPort
from drivers.busretry import backoff_delays, open_with_retry, parse_wait
from drivers.firmware_host import StopFlag, run_live
from drivers.sdnotify import Notifier, ServiceHeartbeat
from firmware_py.codec import Codec
from firmware_py.config import default_config
from firmware_py.loop import Firmware
from tools import exitcodes
from tools.run import event_line, port_stats_text

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def notify_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(5.0)
    yield path, s
    s.close()


def drain(sock, timeout=0.0) -> list[dict[str, str]]:
    """The datagrams waiting (waiting up to ``timeout`` for the first), as KEY=VALUE dicts."""
    out = []
    sock.settimeout(timeout if timeout else 0.0001)
    while True:
        try:
            data = sock.recv(4096)
        except (BlockingIOError, socket.timeout):
            return out
        out.append(dict(line.split("=", 1) for line in data.decode().splitlines()))
        sock.setblocking(False)   # then only what is already queued (the loop keeps sending)


def test_notifier_sends_datagrams_and_is_a_noop_without_systemd(notify_socket):
    path, sock = notify_socket
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "5000000"})
    assert n.enabled and n.watchdog_usec == 5_000_000
    assert n.notify(READY=1, STATUS="mode=FINE")
    assert sock.recv(4096) == b"READY=1\nSTATUS=mode=FINE"
    off = Notifier({})
    assert not off.enabled and not off.notify(READY=1) and off.watchdog_usec is None
    # a watchdog meant for another process (WATCHDOG_PID) is not ours to pet
    assert Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "1"}).watchdog_usec is None
    n.close()


def test_notifier_abstract_namespace_socket():
    name = f"shipatt-test-{os.getpid()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(b"\0" + name.encode())
    s.settimeout(5.0)
    try:
        assert Notifier({"NOTIFY_SOCKET": "@" + name}).notify(WATCHDOG=1)
        assert s.recv(100) == b"WATCHDOG=1"
    finally:
        s.close()


def test_notifier_survives_a_vanished_supervisor(tmp_path, caplog):
    n = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    with caplog.at_level(logging.WARNING):
        assert not n.notify(READY=1) and not n.notify(WATCHDOG=1)
    assert sum("sd_notify" in r.message for r in caplog.records) == 1


class _Recorder:
    enabled = True

    def __init__(self):
        self.sent = []
        self.watchdog_usec = 1_000_000

    def notify(self, **fields):
        self.sent.append(fields)


def test_heartbeat_policy_ready_once_watchdog_at_half_interval_status_on_change():
    rec = _Recorder()
    hb = ServiceHeartbeat(rec)
    assert hb.pet_interval_s == 0.5
    asked = []

    def status(text):
        def f():
            asked.append(text)
            return text
        return f
    hb.tick(0.0, "WAITING", status("mode=WAITING"))
    assert rec.sent[0] == {"READY": 1, "WATCHDOG": 1, "STATUS": "mode=WAITING"}
    for i in range(1, 100):          # 200 Hz ticks for 0.5 s: nothing new to say, no text made
        hb.tick(i * 0.005, "WAITING", status("mode=WAITING"))
    assert len(rec.sent) == 1 and len(asked) == 1
    hb.tick(0.5, "WAITING", status("mode=WAITING"))
    assert rec.sent[-1] == {"WATCHDOG": 1}
    hb.tick(0.51, "COARSE", status("mode=COARSE"))          # a mode change is told at once
    assert rec.sent[-1] == {"STATUS": "mode=COARSE"}
    hb.tick(0.52, "COARSE", status("mode=COARSE sigma=1"))  # sigma changes: at most once a second
    assert rec.sent[-1] == {"STATUS": "mode=COARSE"}
    hb.tick(1.6, "COARSE", status("mode=COARSE sigma=1"))
    assert rec.sent[-1] == {"WATCHDOG": 1, "STATUS": "mode=COARSE sigma=1"}
    assert sum("READY" in m for m in rec.sent) == 1
    hb.stopping()
    assert rec.sent[-1]["STOPPING"] == 1


@pytest.mark.interpreted_only
def test_a_stalled_loop_stops_petting_the_watchdog(notify_socket, virtual_channel):
    """run_live in a thread; its firmware's tick blocks on purpose: WATCHDOG=1 stops, then resumes."""
    path, sock = notify_socket
    hb = ServiceHeartbeat(Notifier({"NOTIFY_SOCKET": path}), pet_interval_s=0.01)
    codec = Codec.from_file()
    fw = Firmware(default_config(), codec)
    stall, stalled, release = threading.Event(), threading.Event(), threading.Event()
    real_tick = fw.on_tick

    def tick(now_us):
        if stall.is_set():
            stalled.set()
            release.wait(30)
        return real_tick(now_us)
    fw.on_tick = tick
    stop = StopFlag(install_signals=False)
    port = CanPort(BusConfig(interface="virtual", channel=virtual_channel), receive_ids=codec.inbound_ids())
    th = threading.Thread(target=run_live, args=(fw, port, 5000, stop),
                          kwargs={"after_tick": lambda: hb.tick(time.monotonic(), fw.mode.name, lambda: "x")})
    th.start()
    try:
        first = drain(sock, timeout=5.0)
        assert first and first[0].get("READY") == "1"
        msgs = []
        while sum("WATCHDOG" in m for m in msgs) < 5:   # the loop pets while it ticks
            msgs += drain(sock, timeout=5.0)
        stall.set()
        assert stalled.wait(10)
        drain(sock)                       # a pet sent just before the stall may still be queued
        time.sleep(0.5)                   # 50 pet intervals with the loop stuck in one tick
        assert [m for m in drain(sock) if "WATCHDOG" in m] == []
        release.set()
        stall.clear()
        assert any("WATCHDOG" in m for m in drain(sock, timeout=5.0))
    finally:
        release.set()
        stop.stop = True
        th.join(30)
        port.close()


def test_bus_appearing_late_is_retried_with_backoff(caplog):
    fails = 3
    attempts = []
    clock = [0.0]

    def factory():
        attempts.append(clock[0])
        if len(attempts) <= fails:
            raise can.CanInitializationError("SocketCAN interface 'can0' does not exist")
        return "port"

    def sleep(s):
        clock[0] += s
    waits = []
    with caplog.at_level(logging.INFO):
        port = open_with_retry(factory, "socketcan:can0", math.inf, on_wait=lambda m, d: waits.append(d),
                               sleep=sleep, clock=lambda: clock[0])
    assert port == "port" and len(attempts) == fails + 1
    assert waits == [0.5, 1.0, 2.0]
    assert attempts[-1] == pytest.approx(3.5)
    text = caplog.text
    assert "bus=socketcan:can0 not available yet" in text and "does not exist" in text
    assert "open after attempt=4" in text
    assert [d for _, d in zip(range(7), backoff_delays())] == [0.5, 1, 2, 4, 8, 10, 10]


def test_bus_retry_gives_up_after_the_wait_stops_on_request_and_never_retries_bad_config():
    clock = [0.0]

    def sleep(s):
        clock[0] += s

    def missing():
        raise can.CanInitializationError("no can0")
    with pytest.raises(can.CanInitializationError):
        open_with_retry(missing, "x", 0.0, sleep=sleep, clock=lambda: clock[0])   # one attempt
    clock[0] = 0.0
    with pytest.raises(can.CanInitializationError):
        open_with_retry(missing, "x", 5.0, sleep=sleep, clock=lambda: clock[0])
    assert clock[0] == pytest.approx(5.0, abs=0.11)
    assert open_with_retry(missing, "x", math.inf, should_stop=lambda: True, sleep=sleep,
                           clock=lambda: clock[0]) is None
    calls = []

    def bad():
        calls.append(1)
        raise BusConfigError("unknown CAN interface 'cann'")
    with pytest.raises(BusConfigError):
        open_with_retry(bad, "x", math.inf, sleep=sleep, clock=lambda: clock[0])
    assert len(calls) == 1
    assert parse_wait("inf") == math.inf and parse_wait("2.5") == 2.5
    with pytest.raises(ValueError):
        parse_wait("-1")


def test_shipatt_run_waits_for_a_late_bus_then_reports_ready(notify_socket, monkeypatch, virtual_channel, capsys):
    """The run command's own retry path: its bus factory fails twice, then the bus is there."""
    import drivers.bus
    import drivers.busretry
    from tools.run import main
    path, sock = notify_socket
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    real = drivers.bus.CanPort
    tries = []

    def late_port(*a, **k):
        tries.append(1)
        if len(tries) <= 2:
            raise can.CanInitializationError("SocketCAN interface 'can0' does not exist")
        return real(*a, **k)
    monkeypatch.setattr(drivers.bus, "CanPort", late_port)
    monkeypatch.setattr(drivers.busretry, "BACKOFF_FIRST_S", 0.05)
    monkeypatch.setattr(drivers.busretry, "backoff_delays", lambda: iter([0.05] * 100))
    try:
        rc = main(["--interface", "virtual", "--channel", virtual_channel, "--duration", "0.3",
                   "--bus-wait", "inf"])
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    assert rc == exitcodes.OK and len(tries) == 3
    msgs = drain(sock, timeout=1.0)
    waits = [m for m in msgs if "EXTEND_TIMEOUT_USEC" in m]
    assert len(waits) == 2 and all("waiting for virtual:" in m["STATUS"] for m in waits)
    ready = [i for i, m in enumerate(msgs) if m.get("READY") == "1"]
    assert len(ready) == 1 and ready[0] > msgs.index(waits[-1])
    assert msgs[-1].get("STOPPING") == "1"
    err = capsys.readouterr().err
    assert "not available yet" in err and "open after attempt=3" in err


def _run_cli(args, env_extra=None, timeout=60):
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=timeout)


def test_shipatt_run_under_a_notify_socket_end_to_end(notify_socket):
    path, sock = notify_socket
    res = _run_cli(["run", "--interface", "virtual", "--channel", "svc", "--duration", "1.0"],
                   {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"})
    assert res.returncode == 0, res.stderr
    msgs = drain(sock, timeout=0.5)
    assert msgs[0]["READY"] == "1" and msgs[0]["STATUS"].startswith("mode=WAITING sigma_deg")
    assert sum("WATCHDOG" in m for m in msgs) >= 3        # 0.1 s pets over a 1 s run
    assert msgs[-1]["STOPPING"] == "1"
    assert "Traceback" not in res.stderr


def test_exit_codes_config_bus_internal(tmp_path, monkeypatch):
    bad = tmp_path / "bad.toml"
    bad.write_text("[rates]\nimu_hz = 'fast'\n")
    res = _run_cli(["run", "--config", str(bad), "--duration", "0.1"])
    assert res.returncode == exitcodes.CONFIG and str(bad) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    res = _run_cli(["run", "--interface", "socketcan", "--channel", "shipattnone0", "--duration", "0.1"])
    assert res.returncode == exitcodes.BUS and "shipattnone0" in res.stderr and "Traceback" not in res.stderr
    from tools import run
    monkeypatch.setattr(run, "_run", lambda args: 1 / 0)
    assert run.main(["--duration", "0.1"]) == exitcodes.INTERNAL
    assert set(exitcodes.DESCRIPTIONS) == {exitcodes.OK, exitcodes.CHECK_FAILED, exitcodes.CONFIG,
                                           exitcodes.BUS, exitcodes.INTERNAL}


def test_logging_journal_format_and_quiet(tmp_path):
    f = open(tmp_path / "err", "w+")
    st = os.fstat(f.fileno())
    env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
    assert logsetup.stderr_is_journal(f, env)
    assert not logsetup.stderr_is_journal(f, {"JOURNAL_STREAM": "1:2"})
    assert not logsetup.stderr_is_journal(f, {})
    root = logging.getLogger()
    saved = root.handlers[:], root.level
    try:
        logsetup.configure("info", f, env)
        logging.getLogger("x").info("mode from=A to=B")
        logging.getLogger("x").error("bus down")
        logsetup.configure("warning", f, {})
        logging.getLogger("x").info("hidden")
        logging.getLogger("x").warning("shown")
    finally:
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
    f.seek(0)
    lines = f.read().splitlines()
    assert lines[0] == "<6>mode from=A to=B" and lines[1] == "<3>bus down"    # journald adds the time
    assert len(lines) == 3 and lines[2].endswith("WARNING shown") and lines[2][2] == ":"


def test_event_lines_are_key_value_and_port_stats_readable():
    level, line = event_line(12_345_678, "mode FINE -> ALIGNED: 1-sigma below thresholds")
    assert level == logging.INFO
    assert line == 'mode from=FINE to=ALIGNED t=12.346 reason="1-sigma below thresholds"'
    assert event_line(0, "mode FINE -> FAULT: no IMU data")[0] == logging.WARNING
    level, line = event_line(1_000_000, "CAN bus-off (1 so far): waiting")
    assert level == logging.WARNING and line == 'event t=1.000 msg="CAN bus-off (1 so far): waiting"'
    from drivers.bus import PortState, PortStats
    s = PortStats(tx_ok=5, rx=7, state=PortState.BUS_OFF, last_error_class=0x40)
    assert port_stats_text(s) == "tx_ok=5 rx=7 last_error_class=0x40 state=bus_off"
    assert "PortStats(" not in port_stats_text(PortStats())


def test_bus_lost_watch():
    from drivers.busretry import BusLostWatch
    w = BusLostWatch(after_s=5.0)
    assert not w.lost(0.0, 10, 0)
    assert not w.lost(1.0, 10, 3)          # failing since 1.0
    assert not w.lost(5.9, 10, 50)
    assert w.lost(6.0, 10, 60)
    assert not w.lost(6.1, 11, 60)         # a frame received: the bus is back
    assert not w.lost(20.0, 11, 60)        # quiet bus without errors is not lost


class _VanishedBus(can.BusABC):
    """A socket whose interface went away: every receive fails, every send fails."""

    def __init__(self):
        super().__init__(channel="gone")

    def _recv_internal(self, timeout):
        raise can.CanOperationError("Failed to receive: No such device", 19)

    def send(self, msg, timeout=None):
        raise can.CanOperationError("Failed to transmit: No such device", 19)


def test_shipatt_run_exits_with_the_bus_code_when_the_interface_vanishes(monkeypatch, capsys):
    import drivers.bus
    import drivers.busretry
    from tools.run import main
    real = drivers.bus.CanPort
    monkeypatch.setattr(drivers.bus, "CanPort", lambda cfg, **k: real(cfg, bus=_VanishedBus(), **k))
    monkeypatch.setattr(drivers.busretry, "BUS_LOST_AFTER_S", 0.3)
    try:
        rc = main(["--interface", "virtual", "--channel", "vanish", "--duration", "20"])
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    err = capsys.readouterr().err
    assert rc == exitcodes.BUS
    assert "bus=virtual:vanish lost: receive failing" in err and "Traceback" not in err


def test_a_bus_fault_is_one_log_line(monkeypatch, capsys, virtual_channel):
    import drivers.bus
    from drivers.bus import FaultyBus
    from tools.run import main
    real = drivers.bus.CanPort

    def faulty_port(cfg, **k):
        fb = FaultyBus(can.Bus(interface="virtual", channel=cfg.channel))
        fb.inject_bus_off()
        return real(cfg, bus=fb, **k)
    monkeypatch.setattr(drivers.bus, "CanPort", faulty_port)
    try:
        rc = main(["--interface", "virtual", "--channel", virtual_channel, "--duration", "0.5"])
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    err = capsys.readouterr().err
    assert rc == exitcodes.OK
    lines = [line for line in err.splitlines() if "bus-off" in line]
    assert len(lines) == 1 and 'event t=' in lines[0], err


def test_repeated_faults_are_throttled_with_a_count_mode_changes_never():
    from tools.run import EventThrottle
    th = EventThrottle(repeat_s=10.0)
    first = th.line(0.0, 0, "CAN send failed: 3 frames (3 total)")
    assert first == (logging.WARNING, 'event t=0.000 msg="CAN send failed: 3 frames (3 total)"')
    assert all(th.line(0.1 * i, 0, f"CAN send failed: 3 frames ({3 * i} total)") is None for i in range(1, 50))
    assert th.line(10.0, 0, "CAN send failed: 1 frames (200 total)")[1].endswith("repeated=49")
    assert th.line(10.1, 0, "CAN bus-off (1 so far): waiting") is not None     # another kind
    for i in range(5):
        assert th.line(10.2, 0, "mode FINE -> COASTING: master data lost") is not None
