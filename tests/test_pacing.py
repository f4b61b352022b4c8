"""Ticker on a simulated clock: absolute deadlines, no drift, overrun/late/skip accounting."""
from __future__ import annotations

import random

import pytest

from drivers.pacing import Ticker

PERIOD_US = 5_000
P_NS = PERIOD_US * 1_000


class SimClock:
    """Nanosecond clock; ``sleep`` advances it by the request plus seeded oversleep jitter."""

    def __init__(self, start_ns: int = 10**12, jitter_ns: int = 0, seed: int = 1,
                 early_fraction: float = 0.0, oversleep_ns: int = 0) -> None:
        self.now = start_ns
        self.oversleep_ns = oversleep_ns  # fixed extra delay on every sleep
        self.jitter_ns = jitter_ns
        self.rng = random.Random(seed)
        self.early_fraction = early_fraction  # sleeps that return after half the request
        self.sleeps = 0

    def clock(self) -> int:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps += 1
        req = round(seconds * 1e9)
        if self.rng.random() < self.early_fraction:
            self.now += req // 2
        else:
            self.now += req + self.oversleep_ns
            if self.jitter_ns:
                self.now += self.rng.randrange(self.jitter_ns + 1)


def test_nominal_times_are_absolute_grid_without_drift():
    sim = SimClock(jitter_ns=400_000, seed=3)  # up to 0.4 ms oversleep per wait
    t = Ticker(PERIOD_US, clock=sim.clock, sleep=sim.sleep)
    t0 = t.t0_ns
    nominal = [t.wait() for _ in range(2000)]
    assert nominal == [t0 + k * P_NS for k in range(1, 2001)]
    # The clock is within one jitter of the last deadline, not 2000 jitters behind.
    assert 0 <= sim.now - nominal[-1] <= 400_000
    assert t.stats.overruns == 0 and t.stats.skipped == 0 and t.stats.late == 0
    assert t.tick == 2000


def test_never_returns_before_deadline_even_if_sleep_returns_early():
    sim = SimClock(early_fraction=0.5, seed=9)
    t = Ticker(PERIOD_US, clock=sim.clock, sleep=sim.sleep)
    for _ in range(200):
        nominal = t.wait()
        assert sim.now >= nominal
    assert sim.sleeps > 200  # early returns were retried


def test_late_wakeups_counted():
    sim = SimClock(oversleep_ns=900_000)
    t = Ticker(PERIOD_US, clock=sim.clock, sleep=sim.sleep, late_us=1_000)
    t.wait()
    assert t.stats.late == 0  # 0.9 ms is within the 1 ms threshold
    sim.oversleep_ns = 2_000_000
    t.wait()
    assert t.stats.late == 1 and t.stats.max_lateness_ns == 2_000_000
    assert t.stats.overruns == 0
    # Oversleeping does not shift the grid: the next tick is still on t0 + k * period.
    sim.oversleep_ns = 0
    assert t.wait() == t.t0_ns + 3 * P_NS


def test_short_stall_runs_missed_ticks_back_to_back():
    sim = SimClock()
    t = Ticker(PERIOD_US, clock=sim.clock, sleep=sim.sleep, max_catchup=2)
    t.wait()
    sim.now += 2 * P_NS + P_NS // 2  # loop body took 2.5 periods
    sleeps_before = sim.sleeps
    out = [t.wait() for _ in range(3)]
    assert out == [t.t0_ns + k * P_NS for k in (2, 3, 4)]
    assert t.stats.overruns == 2 and t.stats.skipped == 0
    assert sim.sleeps == sleeps_before + 1  # only tick 4 (not yet due) slept


def test_long_stall_skips_to_latest_deadline_on_same_grid():
    sim = SimClock()
    t = Ticker(PERIOD_US, clock=sim.clock, sleep=sim.sleep, max_catchup=2)
    t.wait()  # tick 1
    sim.now += 10 * P_NS + 123  # stalled ~10 periods: ticks 2..11 all passed
    nominal = t.wait()
    assert nominal == t.t0_ns + 11 * P_NS  # latest passed deadline, grid not re-anchored
    assert t.stats.skipped == 9 and t.stats.overruns == 1
    assert t.wait() == t.t0_ns + 12 * P_NS


def test_rejects_bad_period():
    with pytest.raises(ValueError):
        Ticker(0)
    with pytest.raises(ValueError):
        Ticker(2.5)  # type: ignore[arg-type]


def test_arrive_and_skip_missed_for_a_loop_that_waits_on_io():
    # the live host blocks in recv() until next_deadline_ns(), then takes the tick with arrive();
    # deadlines passed during the tick's work are overruns and are skipped, the grid is kept
    sim = SimClock()
    t = Ticker(PERIOD_US, clock=sim.clock, sleep=sim.sleep, late_us=1_000, max_catchup=0)
    t0 = t.t0_ns
    assert t.next_deadline_ns() == t0 + P_NS
    sim.now = t0 + P_NS + 200_000                   # woke 0.2 ms after the deadline: on time
    assert t.arrive() == 200_000 and t.stats.late == 0
    assert t.skip_missed(sim.now) == 0 and t.next_deadline_ns() == t0 + 2 * P_NS
    sim.now = t0 + 2 * P_NS + 1_500_000             # 1.5 ms late: a late tick
    t.arrive()
    assert t.stats.late == 1
    sim.now = t0 + 5 * P_NS + 10                    # the tick's work ran past three deadlines
    assert t.skip_missed(sim.now) == 3 and t.stats.overruns == 3 and t.stats.skipped == 3
    assert t.next_deadline_ns() == t0 + 6 * P_NS and t.stats.ticks == 2 and sim.sleeps == 0
