"""Hosts for the pure :class:`firmware_py.loop.Firmware`: live bus, log replay, in-process co-simulation.

The firmware never reads a clock; the host decides what "now" is:
- live: a ship-time clock (wall time captured once, then advanced by the monotonic clock, so it
  never jumps), with fixed-period absolute deadlines for the housekeeping ticks;
- replay: the log's timestamps, with ticks on the same fixed grid interleaved in log time, so two
  replays of one log are bit-for-bit identical.
"""
from __future__ import annotations

import gc
import signal
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

from drivers.pacing import Ticker
from firmware_py.inbound_columns import ColumnInbound
from firmware_py.loop import Firmware

US = 1_000_000
PROGRESS_EVERY = 20000  # frames between progress calls of a replay


class ShipClock:
    """Microseconds of ship time: wall time at start, then monotonic (no jumps, no drift of its own)."""

    def __init__(self) -> None:
        self._mono0 = time.monotonic_ns()
        self._wall0_us = time.time_ns() // 1000

    def now_us(self) -> int:
        return self._wall0_us + (time.monotonic_ns() - self._mono0) // 1000


def tick_grid(t_us: int, period_us: int) -> int:
    """First tick strictly after ``t_us`` on the absolute grid k*period."""
    return t_us - t_us % period_us + period_us


def replay(fw: Firmware, frames: Iterable, period_us: int,
           sink: Callable[[int, int, bytes], None], progress: Callable[[int], None] | None = None,
           outputs: Callable[[int, list], None] | None = None) -> int:
    """Feed log frames (objects with ``t_us``, ``can_id``, ``data``) through the firmware in log time.

    Every frame the firmware sends goes to ``sink(t_us, can_id, data)`` stamped with the log time
    at which it was produced. ``outputs(t_us, frames)`` (e.g. ``drivers.outputs.Outputs``, the
    NMEA ports) gets every batch the firmware returned, empty ones too (they carry the time).
    Returns the number of inbound frames processed. Frames are taken one at a time, each just
    before it is handed to the firmware (a generator may tell which frame is in hand).
    """
    def emit(t: int, outs: list) -> None:
        for cid, data in outs:
            sink(t, cid, data)
        if outputs is not None:
            outputs(t, outs)

    next_tick: int | None = None
    n = 0
    for f in frames:
        t = f.t_us
        if next_tick is None:
            next_tick = tick_grid(t, period_us)
        while t >= next_tick:
            emit(next_tick, fw.on_tick(next_tick))
            next_tick += period_us
        emit(t, fw.on_frame(t, f.can_id, f.data))
        n += 1
        if progress is not None and n % PROGRESS_EVERY == 0:
            progress(n)
    if next_tick is not None:  # one last tick flushes pending low-rate outputs
        emit(next_tick, fw.on_tick(next_tick))
    return n


def replay_columns(fw: Firmware, chunks: Iterable[tuple[list, list, list]], period_us: int,
                   sink: Callable[[int, int, bytes], None], progress: Callable[[int], None] | None = None,
                   outputs: Callable[[int, list], None] | None = None, columnar: bool = True) -> int:
    """:func:`replay` over chunks of columns ``(t_us, can_id, data)`` (``drivers.candump_fast``):
    the same results in the same order, without a frame object per line.

    ``columnar``: feed each chunk through the firmware's column-wise inbound path
    (firmware_py/inbound_columns.py: the same outputs, counters and ``outputs`` calls, set by
    set instead of frame by frame); ``False`` is the frame-by-frame reference the tests compare
    it with."""
    on_frame, on_tick = fw.on_frame, fw.on_tick
    planner = ColumnInbound(fw).plan if columnar else None

    def emit(t: int, outs: list) -> None:
        for c, d in outs:
            sink(t, c, d)
        if outputs is not None:
            outputs(t, outs)

    def ticks_to(t: int, due: int) -> int:
        """The housekeeping ticks due by host time ``t`` (from deadline ``due``); the next one."""
        while t >= due:
            emit(due, on_tick(due))
            due += period_us
        return due

    next_tick = 0
    gridded = False     # the tick grid is laid from the first frame
    n = 0
    for ts, ids, ds in chunks:
        if not gridded and ts:
            next_tick = tick_grid(ts[0], period_us)
            gridded = True
        plan = planner(ts, ids, ds) if planner is not None else None
        if plan is not None:
            i, m = 0, len(ts)
            while i < m:
                next_tick = ticks_to(ts[i], next_tick)
                i = plan.run(i, next_tick, emit, outputs is not None)
        for t, cid, data in zip(ts, ids, ds) if plan is None else ():
            if t >= next_tick:
                next_tick = ticks_to(t, next_tick)
            emit(t, on_frame(t, cid, data))
        if progress is not None:
            for k in range(n - n % PROGRESS_EVERY + PROGRESS_EVERY, n + len(ts) + 1, PROGRESS_EVERY):
                progress(k)
        n += len(ts)
    if gridded:  # one last tick flushes pending low-rate outputs
        emit(next_tick, on_tick(next_tick))
    return n


@dataclass
class LiveStats:
    ticks: int = 0
    overruns: int = 0
    late_ticks: int = 0
    busy_s: float = 0.0
    latencies_us: list[int] = field(default_factory=list)   # frame receive -> output send, IMU-driven outputs
    tick_jitter_us: list[int] = field(default_factory=list)


class StopFlag:
    """Set by SIGINT/SIGTERM; the live loop checks it every tick and shuts down cleanly."""

    def __init__(self, install_signals: bool = True) -> None:
        self.stop = False
        if install_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002
        self.stop = True


class BusWatch:
    """Turns the port's cumulative bus counters into firmware health and events (once per change).

    The firmware cannot see the bus controller; the host polls ``port.stats`` every tick and
    reports error frames, bus-off / recovery and a full transmit queue. Recovery itself is the
    port's (kernel ``restart-ms``, CAN_ERR_RESTARTED, or any frame after bus-off): the loop just
    keeps running, and sends that fail while the bus is off are counted, not fatal.
    """

    def __init__(self) -> None:
        self._seen = (0, 0, 0, 0, 0)
        self._state: str | None = None

    def poll(self, fw: Firmware, port, t_us: int) -> None:
        st = getattr(port, "stats", None)
        if st is None:
            return
        now = (st.rx_error_frames, st.bus_off_events, st.recoveries, st.tx_full, st.tx_errors)
        state = getattr(st.state, "value", str(st.state))
        if now == self._seen and state == self._state:
            return
        h = fw.health
        h.bus_error_frames, h.bus_off_events, h.bus_recoveries, h.tx_full, h.tx_errors = now
        h.bus_state = state
        old = self._seen
        if now[1] > old[1]:
            fw.report_host_event(t_us, f"CAN bus-off ({now[1]} so far): waiting for the controller's restart")
        if now[2] > old[2]:
            fw.report_host_event(t_us, f"CAN recovered from bus-off ({now[2]} so far)")
        if now[0] > old[0]:
            fw.report_host_event(t_us, f"CAN error frames: {now[0] - old[0]} new ({now[0]} total)")
        if now[3] > old[3]:
            fw.report_host_event(t_us, f"CAN transmit queue full: {now[3] - old[3]} frames dropped ({now[3]} total)")
        if now[4] > old[4]:
            fw.report_host_event(t_us, f"CAN send failed: {now[4] - old[4]} frames ({now[4]} total)")
        if self._state is not None and state != self._state and now[1:3] == old[1:3]:
            fw.report_host_event(t_us, f"CAN controller {self._state} -> {state}")
        self._seen, self._state = now, state


def run_live(fw: Firmware, port, period_us: int, stop: StopFlag, clock: ShipClock | None = None,
             duration_s: float | None = None, on_events: Callable[[list], None] | None = None,
             late_threshold_us: int | None = None, keep_latency: int = 200_000,
             save_calibration: Callable[[dict], None] | None = None,
             save_interval_s: float = 60.0,
             outputs: Callable[[int, list], None] | None = None,
             after_tick: Callable[[], None] | None = None) -> LiveStats:
    """Run the firmware on a live bus until ``stop`` is set (or ``duration_s`` elapsed).

    Between deadlines the loop blocks in ``port.recv`` with a timeout up to the next deadline, so a
    frame is processed as soon as it arrives; at each absolute deadline it runs ``on_tick``.
    Deadlines are ``t0 + k*period`` on the monotonic clock and are never re-anchored: when the loop
    falls behind by more than one period the missed deadlines are counted as overruns and skipped.

    Bus health (``port.stats``) is polled every tick into ``fw.health`` and reported as events;
    the loop load and the longest processing burst (one frame or one tick) of each second go to
    ``fw.health.loop_load`` / ``max_tick_time`` (DIAG_HEALTH). The deadlines are a
    :class:`drivers.pacing.Ticker` (arrive / skip_missed: the waiting is the receive).
    ``save_calibration(cal)`` is called with :meth:`Firmware.calibration` every
    ``save_interval_s`` and once at the end (SIGTERM/SIGINT or duration), when there is one.
    ``outputs(t_us, frames)`` gets every batch the firmware returned (see :func:`replay`).
    ``after_tick()`` runs in this thread after every tick (the service watchdog: it must only
    be petted by a loop that really ticks).
    """
    clock = clock or ShipClock()
    stats = LiveStats()
    late_threshold_us = late_threshold_us or period_us // 2
    mono = time.monotonic_ns
    t0 = mono()
    ticker = Ticker(period_us, clock=mono, late_us=late_threshold_us, max_catchup=0, start_ns=t0)
    end_ns = t0 + int(duration_s * 1e9) if duration_s is not None else None
    window_start = t0
    window_busy_ns = 0
    window_max_ns = 0          # longest processing burst in the current one-second window
    watch = BusWatch()
    next_save_ns = t0 + int(save_interval_s * 1e9)
    recv, send, on_frame = port.recv, port.send, fw.on_frame
    latencies = stats.latencies_us
    # everything built so far (codec, filter, configuration) lives as long as the loop: out of
    # the collector's sight, so a full collection does not walk it (a p99 latency spike)
    gc.freeze()
    while not stop.stop:
        deadline = ticker.next_deadline_ns()
        if end_ns is not None and deadline > end_ns:
            break
        while True:
            remaining = deadline - mono()
            if remaining <= 0:
                break
            # frames already queued (the rest of an IMU or master set) come back from recv
            # without blocking; the deadline is checked between frames, so a tick waits for one
            # frame at most. (A poll after each wakeup cost an empty receive every time.)
            frame = recv(remaining / 1e9)
            if frame is None:
                continue
            b0 = mono()
            now = clock.now_us()
            outs = on_frame(now, frame[1], frame[2])
            for cid, d in outs:
                send(cid, d)
            b1 = mono()
            if outs and len(latencies) < keep_latency:
                latencies.append((b1 - b0) // 1000)   # to the CAN send, the main output
            if outputs is not None:
                outputs(now, outs)
                b1 = mono()
            window_busy_ns += b1 - b0
            if b1 - b0 > window_max_ns:
                window_max_ns = b1 - b0
        lateness = ticker.arrive()
        if len(stats.tick_jitter_us) < keep_latency:
            stats.tick_jitter_us.append(lateness // 1000)
        b0 = mono()
        now = clock.now_us()
        outs = fw.on_tick(now)
        for cid, d in outs:
            send(cid, d)
        if outputs is not None:
            outputs(now, outs)
        b1 = mono()
        window_busy_ns += b1 - b0
        if b1 - b0 > window_max_ns:
            window_max_ns = b1 - b0
        ticker.skip_missed(b1)   # deadlines passed while we worked: count, skip, keep the grid
        stats.ticks, stats.overruns, stats.late_ticks = (ticker.stats.ticks, ticker.stats.overruns,
                                                         ticker.stats.late)
        if b1 - window_start >= 1_000_000_000:
            fw.health.loop_load = window_busy_ns / (b1 - window_start)
            fw.health.max_tick_time = window_max_ns / 1e9
            stats.busy_s += window_busy_ns / 1e9
            window_busy_ns = 0
            window_max_ns = 0
            window_start = b1
        fw.health.overruns = stats.overruns
        fw.health.late_ticks = stats.late_ticks
        watch.poll(fw, port, clock.now_us())
        if save_calibration is not None and b1 >= next_save_ns:
            next_save_ns = b1 + int(save_interval_s * 1e9)
            _save(fw, save_calibration)
        if on_events is not None and fw.events:
            on_events(fw.drain_events())
        if after_tick is not None:
            after_tick()
    if save_calibration is not None:
        _save(fw, save_calibration)
    gc.unfreeze()
    return stats


def _save(fw: Firmware, save_calibration: Callable[[dict], None]) -> None:
    cal = fw.calibration()
    if cal is not None:
        save_calibration(cal)
