"""Status flags about events ("recently": set for a while after the event) for STERN_TIME."""
from __future__ import annotations

from .frames import SternStatus

RECENT_US = 1_000_000    # status flags about events stay set this long after the event
EVENT_FLAGS = (SternStatus.OVERRUN, SternStatus.FRAME_ERRORS, SternStatus.IMU_SATURATED,
               SternStatus.UPDATE_REJECTED, SternStatus.TIME_INVALID, SternStatus.FAULT)


class StatusFlags:
    def __init__(self, hold_us: int = RECENT_US):
        self.hold_us = hold_us
        self.last: dict[SternStatus, int | None] = {f: None for f in EVENT_FLAGS}

    def mark(self, flag: SternStatus, t_us: int) -> None:
        """The event behind ``flag`` happened at ``t_us``."""
        self.last[flag] = t_us

    def recent(self, flag: SternStatus, now_us: int) -> bool:
        t = self.last[flag]
        return t is not None and now_us - t <= self.hold_us

    def word(self, now_us: int, steady: SternStatus | int = 0) -> SternStatus:
        """``steady`` (state flags) plus every event flag raised within the hold time."""
        st = int(steady)        # int bit operations: this runs for every output
        hold = self.hold_us
        for flag, t in self.last.items():
            if t is not None and now_us - t <= hold:
                st |= flag.value
        return SternStatus(st)
