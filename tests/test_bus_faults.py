"""Bus faults on the live loop: error frames, bus-off with restart, a full transmit queue.

The firmware runs in ``run_live`` on python-can's virtual bus behind ``FaultyBus``; faults are
injected from a second thread while the loop runs. Nothing may stop the loop; every fault must
reach the firmware's health and events; the port must recover without a restart of anything.
"""
import threading
import time

import can
import pytest

from drivers.bus import CAN_ERR_ACK, CAN_ERR_PROT, BusConfig, CanPort, FaultyBus, PortState
from drivers.firmware_host import StopFlag, run_live
from firmware_py.codec import Codec
from firmware_py.config import default_config
from firmware_py.loop import Firmware
from test_calibration import CAL


def _live(virtual_channel, script, duration=1.6, calibration=None, save=None, save_interval_s=60.0):
    cfg = default_config()
    codec = Codec.from_file()
    fw = Firmware(cfg, codec, calibration=calibration)
    fb = FaultyBus(can.Bus(interface="virtual", channel=virtual_channel))
    port = CanPort(BusConfig(channel=virtual_channel), codec.inbound_ids(), bus=fb)
    listener = can.Bus(interface="virtual", channel=virtual_channel)
    events = []
    stop = StopFlag(install_signals=False)
    th = threading.Thread(target=script, args=(fb, stop), daemon=True)
    th.start()
    with port:
        stats = run_live(fw, port, int(1e6 / cfg.rates.loop_hz), stop, duration_s=duration,
                         on_events=events.extend, save_calibration=save, save_interval_s=save_interval_s)
    th.join(2.0)
    received = 0
    while listener.recv(0.0) is not None:
        received += 1
    listener.shutdown()
    events.extend(fw.drain_events())
    return fw, port, stats, [t for _, t in events], received, fb


def test_error_frames_are_counted_and_reported(virtual_channel):
    def script(fb, stop):
        time.sleep(0.3)
        for _ in range(5):
            fb.inject_error_frame(CAN_ERR_PROT)
        time.sleep(0.3)
        fb.inject_error_frame(CAN_ERR_ACK)

    fw, port, stats, events, received, _ = _live(virtual_channel, script)
    assert port.stats.rx_error_frames == 6 and fw.health.bus_error_frames == 6
    assert any("error frames: 5 new" in e for e in events) and any("(6 total)" in e for e in events)
    assert stats.ticks > 250 and received > 0           # the loop and its outputs went on


def test_bus_off_then_restart_recovers_without_a_restart_of_the_loop(virtual_channel):
    marks = {}

    def script(fb, stop):
        time.sleep(0.4)
        fb.inject_bus_off()              # CAN_ERR_BUSOFF, sends fail (ENETDOWN)
        time.sleep(0.4)                  # the kernel's restart-ms
        fb.inject_restart()              # CAN_ERR_RESTARTED
        marks["sent_at_restart"] = fb.sent_to_inner

    fw, port, stats, events, received, fb = _live(virtual_channel, script)
    h = fw.health
    assert h.bus_off_events == 1 and h.bus_recoveries == 1 and h.bus_state == "active"
    assert port.stats.state is PortState.ACTIVE
    assert h.tx_errors > 10                       # outputs during bus-off failed, counted, not fatal
    assert any("bus-off" in e for e in events) and any("recovered from bus-off" in e for e in events)
    assert fb.sent_to_inner > marks["sent_at_restart"] + 50   # sending resumed after the restart
    assert stats.ticks > 250


def test_full_transmit_queue_drops_frames_counted(virtual_channel):
    def script(fb, stop):
        time.sleep(0.3)
        fb.fill_tx_queue(40)

    fw, port, stats, events, received, fb = _live(virtual_channel, script)
    assert port.stats.tx_full == 40 and fw.health.tx_full == 40
    assert any("transmit queue full" in e for e in events)
    assert fb.sent_to_inner > 100 and stats.ticks > 250


def test_calibration_saved_at_intervals_and_at_stop(virtual_channel):
    saved = []
    fw, *_ = _live(virtual_channel, lambda fb, stop: None, duration=1.3, calibration=CAL,
                   save=lambda cal: saved.append((time.monotonic(), cal)), save_interval_s=0.5)
    assert fw.warm_start
    assert len(saved) == 3                      # at 0.5 s, 1.0 s and at the end
    assert all(c["lever_arm"] == CAL["lever_arm"] for _, c in saved)


def test_stop_flag_from_sigterm_ends_the_loop_and_saves(virtual_channel):
    import os
    import signal
    saved = []
    stop = StopFlag()          # installs SIGINT/SIGTERM handlers
    try:
        cfg = default_config()
        codec = Codec.from_file()
        fw = Firmware(cfg, codec, calibration=CAL)
        with CanPort(BusConfig(channel=virtual_channel), codec.inbound_ids()) as port:
            threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGTERM)).start()
            t0 = time.monotonic()
            run_live(fw, port, 5000, stop, duration_s=5.0, save_calibration=saved.append)
            assert time.monotonic() - t0 < 1.0
        assert stop.stop and len(saved) == 1
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)


def test_max_tick_time_reaches_diag_health(virtual_channel):
    # DIAG_HEALTH.MAX_TICK_TIME carries the longest processing burst of the last second, measured
    # by the live host (the firmware has no clock); replay leaves it 0
    fw, *_ = _live(virtual_channel, lambda fb, stop: None, duration=1.3)
    assert fw.health.max_tick_time > 0.0
    frames = fw.codec.encode_diagnostics(fw._diagnostics())
    cid = fw.codec.ids["DIAG_HEALTH"]
    sig = fw.codec.decode_signals(cid, dict(frames)[cid])
    lsb_ms = 0.1
    assert abs(sig["MAX_TICK_TIME"] - min(fw.health.max_tick_time * 1e3, 25.5)) <= lsb_ms / 2 + 1e-9
