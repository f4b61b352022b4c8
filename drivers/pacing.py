"""Fixed-rate loop pacing on absolute deadlines.

``Ticker(period_us)`` fixes ``t0`` (the clock at construction, or ``start_ns``) and tick ``k`` is due
at ``t0 + k * period``. Deadlines are never re-anchored to the time a wait ended, so sleep jitter
and loop work do not accumulate into drift: after N ticks the loop is at ``t0 + N * period``.

Counters (see :class:`TickerStats`):

* overrun: ``wait()`` was called after its deadline had already passed (the loop body was too slow);
  the tick is returned at once, without sleeping.
* late: ``wait()`` slept but woke more than ``late_us`` after the deadline (scheduler latency).
* skipped: catch-up policy below.

Catch-up policy when behind: a loop at most ``max_catchup`` periods behind runs its missed ticks
back to back (no sleep), so short stalls lose no ticks and the tick count stays equal to elapsed
time / period. When it is further behind, the missed ticks are dropped: ``wait()`` jumps to the
most recent deadline already passed, counts the dropped ticks in ``skipped``, and the grid stays
``t0 + k * period`` (k jumps; nothing is re-anchored). A caller that must see every tick (e.g. a
replay in log time) should not use wall-clock pacing at all.

A loop that waits by blocking on I/O until :meth:`Ticker.next_deadline_ns` (the live firmware
host: ``port.recv`` with a timeout, so frames are handled as they arrive) uses :meth:`arrive`
instead of :meth:`wait`, and :meth:`skip_missed` after the tick's work: deadlines that passed
meanwhile are overruns and are skipped (the housekeeping tick is not worth running twice).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

NS_PER_US = 1_000
NS_PER_S = 1_000_000_000
DEFAULT_MAX_CATCHUP = 2


@dataclass(slots=True)
class TickerStats:
    ticks: int = 0
    overruns: int = 0
    late: int = 0
    skipped: int = 0
    max_lateness_ns: int = 0  # worst wake-up or call lateness seen, ns after the deadline


class Ticker:
    """Wait for successive absolute deadlines ``t0 + k * period`` (k = 1, 2, ...)."""

    def __init__(
        self,
        period_us: int,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
        *,
        late_us: int | None = None,
        max_catchup: int = DEFAULT_MAX_CATCHUP,
        start_ns: int | None = None,
    ) -> None:
        if not isinstance(period_us, int) or period_us <= 0:
            raise ValueError(f"period_us must be a positive integer, not {period_us!r}")
        if max_catchup < 0:
            raise ValueError("max_catchup must be >= 0")
        self.period_ns = period_us * NS_PER_US
        # Default: a quarter period late counts as a late tick (1.25 ms for the 5 ms loop).
        self.late_ns = (period_us // 4 if late_us is None else late_us) * NS_PER_US
        self.max_catchup = max_catchup
        self._clock = clock
        self._sleep = sleep
        self.t0_ns = clock() if start_ns is None else start_ns
        self._k = 0
        self.stats = TickerStats()

    @property
    def tick(self) -> int:
        """Index of the last tick returned by :meth:`wait` (0 before the first)."""
        return self._k

    def deadline_ns(self, k: int) -> int:
        return self.t0_ns + k * self.period_ns

    def wait(self) -> int:
        """Block until the next deadline; return that tick's nominal time (clock ns)."""
        stats = self.stats
        period = self.period_ns
        k = self._k + 1
        deadline = self.t0_ns + k * period
        now = self._clock()
        if now >= deadline:
            stats.overruns += 1
            behind = (now - deadline) // period  # whole periods past this tick's deadline
            if behind > self.max_catchup:
                stats.skipped += behind
                k += behind
                deadline += behind * period
            lateness = now - deadline
        else:
            sleep = self._sleep
            while now < deadline:  # sleep() may return early (signals); never return early
                sleep((deadline - now) / NS_PER_S)
                now = self._clock()
            lateness = now - deadline
            if lateness > self.late_ns:
                stats.late += 1
        self._took(k, lateness)
        return deadline

    def _took(self, k: int, lateness: int) -> None:
        stats = self.stats
        if lateness > stats.max_lateness_ns:
            stats.max_lateness_ns = lateness
        self._k = k
        stats.ticks += 1

    def next_deadline_ns(self) -> int:
        return self.t0_ns + (self._k + 1) * self.period_ns

    def arrive(self, now_ns: int | None = None) -> int:
        """The caller reached the next deadline by its own waiting: take that tick (no sleep).
        Returns the lateness (ns); beyond ``late_us`` it counts as late."""
        now = self._clock() if now_ns is None else now_ns
        k = self._k + 1
        lateness = now - (self.t0_ns + k * self.period_ns)
        if lateness > self.late_ns:
            self.stats.late += 1
        self._took(k, lateness)
        return lateness

    def skip_missed(self, now_ns: int | None = None) -> int:
        """After a tick's work: deadlines already passed are counted as overruns and skipped
        (the grid stays t0 + k * period). Returns how many."""
        now = self._clock() if now_ns is None else now_ns
        behind = (now - self.t0_ns) // self.period_ns
        if behind <= self._k:
            return 0
        n = int(behind - self._k)
        self.stats.overruns += n
        self.stats.skipped += n
        self._k = int(behind)
        return n
