"""The unit's mode machine: WAITING -> COARSE -> FINE <-> ALIGNED, COASTING, FAULT.

Transitions are requested by the loop with a reason; the machine logs them through ``event``,
remembers what it needs to come back from COASTING, and times the ALIGNED hold.
"""
from __future__ import annotations

from typing import Callable

from .frames import Mode


class ModeMachine:
    def __init__(self, event: Callable[[int, str], None], aligned_hold_us: int):
        self._event = event
        self.aligned_hold_us = aligned_hold_us
        self.mode = Mode.WAITING
        self.before_coast = Mode.FINE        # mode COASTING was entered from
        self.coast_since: int | None = None
        self.aligned_since: int | None = None   # FINE with good sigma since (ALIGNED hold)

    def set(self, t_us: int, mode: Mode, why: str) -> bool:
        """Go to ``mode`` (logged with ``why``); False when already there (the caller counts
        COASTING entries)."""
        if mode is self.mode:
            return False
        self._event(t_us, f"mode {self.mode.name} -> {mode.name}: {why}")
        if mode is Mode.COASTING:
            self.before_coast = self.mode
            self.coast_since = t_us
        if mode is not Mode.ALIGNED and mode is not Mode.COASTING:
            self.aligned_since = None
        self.mode = mode
        return True

    def coasted_longer_than(self, now_us: int, limit_us: int) -> bool:
        return (self.mode is Mode.COASTING and self.coast_since is not None
                and now_us - self.coast_since > limit_us)

    def master_back(self, t_us: int, sigma_good: bool) -> None:
        """Master data after COASTING: a short gap should not cost the ALIGNED state."""
        if self.mode is Mode.COASTING:
            back = Mode.ALIGNED if self.before_coast is Mode.ALIGNED and sigma_good else Mode.FINE
            self.set(t_us, back, "master data back")

    def check_aligned(self, now_us: int, sigma_good: bool) -> None:
        """FINE -> ALIGNED after the sigmas stayed good for the hold time; ALIGNED -> FINE at once."""
        if self.mode is Mode.FINE:
            if not sigma_good:
                self.aligned_since = None
            elif self.aligned_since is None:
                self.aligned_since = now_us
            elif now_us - self.aligned_since >= self.aligned_hold_us:
                self.set(now_us, Mode.ALIGNED, "1-sigma below thresholds")
        elif self.mode is Mode.ALIGNED and not sigma_good:
            self.set(now_us, Mode.FINE, "1-sigma above thresholds")
