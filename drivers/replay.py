"""Replay a candump log into the firmware, in log time or paced in real time.

``ReplaySource(frames_or_path, paced=False)`` iterates the log's frames in file order, as fast as
the consumer takes them: the consumer uses ``frame.t_us`` as its clock (bit-exact, deterministic).

``paced=True`` releases frame k at ``start + (t_k - t_0) / speed`` on ``time.monotonic_ns``:
every target is computed from the start, never from the previous frame, so sleep jitter does not
accumulate. A consumer slower than the log gets frames immediately (late, counted in
``stats.late``), never dropped. Logs must be in time order: a timestamp going backwards raises
:class:`ReplayOrderError` in paced mode (it cannot be honoured) and is counted in
``stats.backwards`` in log-time mode.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import IO, Callable, Iterable, Iterator

from drivers.candump import LogFrame, SkippedLines, read_log

NS_PER_US = 1_000
NS_PER_S = 1_000_000_000
#: A paced frame released more than this after its target counts as late.
LATE_NS = 1_000_000


class ReplayOrderError(ValueError):
    """A paced replay met a timestamp earlier than the previous one."""


@dataclass(slots=True)
class ReplayStats:
    frames: int = 0
    late: int = 0  # paced: released more than LATE_NS after target
    max_lateness_ns: int = 0
    backwards: int = 0  # timestamps earlier than the previous frame's


class ReplaySource:
    """Iterable of :class:`LogFrame` from a log path, an open log stream or any frame iterable."""

    def __init__(
        self,
        frames: Iterable[LogFrame] | str | os.PathLike[str] | IO[str],
        paced: bool = False,
        speed: float = 1.0,
        *,
        channels: Iterable[str] | None = None,
        include_errors: bool = True,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
        skipped: SkippedLines | None = None,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, not {speed!r}")
        if isinstance(frames, (str, os.PathLike)) or hasattr(frames, "readline"):
            self._frames: Iterable[LogFrame] = _LogFile(frames, skipped)
        else:
            self._frames = frames
        self.paced = paced
        self.speed = float(speed)
        self.channels = None if channels is None else frozenset(channels)
        self.include_errors = include_errors
        self._clock = clock
        self._sleep = sleep
        self.stats = ReplayStats()

    def _selected(self) -> Iterator[LogFrame]:
        channels, include_errors = self.channels, self.include_errors
        for f in self._frames:
            if channels is not None and f.channel not in channels:
                continue
            if not include_errors and f.error:
                continue
            yield f

    def __iter__(self) -> Iterator[LogFrame]:
        return self._paced() if self.paced else self._log_time()

    def _log_time(self) -> Iterator[LogFrame]:
        stats = self.stats
        prev = None
        for f in self._selected():
            if prev is not None and f.t_us < prev:
                stats.backwards += 1
            prev = f.t_us
            stats.frames += 1
            yield f

    def _paced(self) -> Iterator[LogFrame]:
        stats = self.stats
        clock, sleep = self._clock, self._sleep
        # Integer ns at speed 1 (bit-exact schedule); speed != 1 divides once per frame.
        scale = None if self.speed == 1.0 else 1.0 / self.speed
        t0_us = start_ns = prev = None
        for f in self._selected():
            if t0_us is None:
                t0_us, start_ns, prev = f.t_us, clock(), f.t_us
            if f.t_us < prev:
                raise ReplayOrderError(
                    f"frame at {f.t_us} us is earlier than the previous one at {prev} us"
                )
            prev = f.t_us
            offset_ns = (f.t_us - t0_us) * NS_PER_US
            if scale is not None:
                offset_ns = round(offset_ns * scale)
            target = start_ns + offset_ns
            now = clock()
            while now < target:  # sleep() may return early; never release a frame early
                sleep((target - now) / NS_PER_S)
                now = clock()
            lateness = now - target
            if lateness > LATE_NS:
                stats.late += 1
            if lateness > stats.max_lateness_ns:
                stats.max_lateness_ns = lateness
            stats.frames += 1
            yield f

    def rx_tuples(self) -> Iterator[tuple[int, int, bytes]]:
        """Data frames as ``(t_us, can_id, data)``, the shape ``CanPort.poll`` returns."""
        for f in self:
            if not f.error and not f.remote:
                yield (f.t_us, f.can_id, f.data)


class _LogFile:
    """Re-iterable view of a log path (each iteration re-reads the file)."""

    def __init__(self, source: str | os.PathLike[str] | IO[str], skipped: SkippedLines | None = None) -> None:
        self.source = source
        self.skipped = skipped      # None: a bad line raises; else bad lines are counted there

    def __iter__(self) -> Iterator[LogFrame]:
        return read_log(self.source, self.skipped)
