"""One pass over a candump -L log for the commands that analyse one (``shipatt decode``,
``shipatt report``): the frame-loop header they share, in one place.

:class:`LogFrames` opens the log (or takes frames already read), parses it with the lenient or
strict reader of :mod:`drivers.candump` (bad lines skipped and counted in ``skipped``, or a
``CandumpFormatError`` naming the line), calls ``progress(n)`` every ``progress_every`` frames,
keeps the log's time span and counts its controller error frames and remote frames; iterating it
gives the data frames only. The counts are current at every step (also when the pass stops on a
bad line), so a caller's summary is right however the pass ended.
"""
from __future__ import annotations

import os
from typing import Callable, Iterable, Iterator

from drivers.candump import LogFrame, SkippedLines, log_reader_for, read_log

PROGRESS_EVERY = 20000   # frames between progress callbacks


class LogFrames:
    """The data frames of a candump -L log (a path) or of frames already read, counted."""

    def __init__(self, source: str | os.PathLike | Iterable[LogFrame], strict: bool = True,
                 progress: Callable[[int], None] | None = None, progress_every: int = PROGRESS_EVERY):
        if isinstance(source, (str, os.PathLike)):
            self.path = os.fspath(source)
            self.skipped: SkippedLines | None = log_reader_for(strict)
            self._source: Iterable[LogFrame] = read_log(self.path, self.skipped)
        else:
            self.path = ""
            self.skipped = None
            self._source = source
        self.progress = progress
        self.progress_every = progress_every
        self.frames = 0                  # frames read: data, remote and error frames
        self.error_frames = 0            # controller error reports (CAN_ERR_FLAG)
        self.remote_frames = 0
        self.first_us: int | None = None
        self.last_us: int | None = None

    @classmethod
    def of(cls, frames: Iterable[LogFrame], progress: Callable[[int], None] | None = None,
           progress_every: int = PROGRESS_EVERY) -> "LogFrames":
        """``frames`` itself if it is a LogFrames already, else a LogFrames over it."""
        return frames if isinstance(frames, LogFrames) else cls(frames, progress=progress,
                                                                progress_every=progress_every)

    def __iter__(self) -> Iterator[LogFrame]:
        progress, every = self.progress, self.progress_every
        for f in self._source:
            self.frames += 1
            if progress is not None and self.frames % every == 0:
                progress(self.frames)
            if self.first_us is None:
                self.first_us = f.t_us
            self.last_us = f.t_us
            if f.error:
                self.error_frames += 1
            elif f.remote:
                self.remote_frames += 1
            else:
                yield f


def count_lines(path: str | os.PathLike) -> int:
    """Lines of a file (the total of a progress bar)."""
    with open(path, "rb") as fh:
        return sum(1 for _ in fh)
