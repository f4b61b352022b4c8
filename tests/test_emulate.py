"""``shipatt emulate`` sends every frame at its time of validity plus the device's configured
latency (issue 14: the epoch was taken before the truth was written and the port opened, so
frames left ~0.5 s after the time they were stamped with)."""
from __future__ import annotations

import os
import statistics
import threading

import can

from drivers.firmware_host import ShipClock
from firmware_py.codec import Codec
from firmware_py.frames import ImuSample, MasterNav
from tools import emulate
from tools.sim.scenarios import get_scenario

SCENARIO = "ship-ss3"
DURATION_S = 2.0


def test_frames_leave_at_time_of_validity_plus_configured_latency(tmp_path):
    channel = f"emulate-{os.getpid()}"
    codec = Codec.from_file()
    clock = ShipClock()
    rx = can.Bus(interface="virtual", channel=channel)
    imu_lag, master_lag = [], []
    done = threading.Event()

    def receive():   # the emulator installs signal handlers: it runs in the main thread
        while not done.is_set():
            msg = rx.recv(0.05)
            if msg is None:
                continue
            now = clock.now_us()
            codec.time_ref_us = now
            r = codec.decode(msg.arbitration_id, bytes(msg.data))
            if isinstance(r, ImuSample):
                imu_lag.append(now - r.tov_us)
            elif isinstance(r, MasterNav):
                master_lag.append(now - r.tov_us)

    th = threading.Thread(target=receive)
    th.start()
    try:
        rc = [emulate.main([SCENARIO, "--interface", "virtual", "--channel", channel, "--duration",
                            str(DURATION_S), "--seed", "3", "-o", str(tmp_path / "truth")])]
    finally:
        done.set()
        th.join()
        rx.shutdown()
    assert rc == [0]
    assert len(imu_lag) > 100 and len(master_lag) > 25
    sc = get_scenario(SCENARIO)
    tp = sc.transport
    # nominal arrival of a set's last frame after its TOV (mean jitter, frames back to back)
    imu_expected = (tp.imu_latency_s + tp.imu_jitter_s / 2 + 2 * tp.frame_time_s) * 1e6
    master_expected = (sc.master.latency_s + tp.master_bus_latency_s + tp.master_jitter_s / 2
                       + 4 * tp.frame_time_s) * 1e6
    # the median over ~400 IMU and ~100 master sets: robust to a few scheduling hiccups
    assert abs(statistics.median(imu_lag) - imu_expected) < 5000, statistics.median(imu_lag)
    assert abs(statistics.median(master_lag) - master_expected) < 5000, statistics.median(master_lag)


def test_a_host_too_slow_for_the_schedule_sends_late_and_says_by_how_much():
    """Every frame still leaves (none skipped); those later than LATE_US are counted, with the worst."""
    class Port:
        def __init__(self):
            self.sent = []

        def send(self, can_id, data, timeout=None):
            self.sent.append(can_id)
            clock.t += 150_000          # each send takes 150 ms: the host cannot keep up
            return True

    class Clock:
        t = 1_000_000

        def now_us(self):
            return self.t

    class Stop:
        stop = False

    clock, port = Clock(), Port()
    frames = [(1_000_000 + 10_000 * k, 0x100 + k, b"") for k in range(5)]   # due every 10 ms
    st = emulate.send_schedule(frames, port, clock, 1_000_000, 1.0, Stop())
    assert st.sent == 5 and port.sent == [0x100 + k for k in range(5)] and st.not_sent == 0
    # frame k leaves at 150 ms * k, due at 10 ms * k: 140 ms * k late
    assert st.late_frames == 4 and st.max_late_us == 4 * 140_000
