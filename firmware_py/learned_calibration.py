"""The calibration lifecycle: what the next alignment starts from, and what the unit has learned
for the host to store (docs/robustness.md, docs/architecture.md).

The firmware does no file I/O: the host hands a stored calibration dict in (a warm start) and
asks for the learned one. :class:`LearnedCalibration` keeps the two values apart:

* ``start_from``: the values the next engine loads (the stored ones, then whatever an engine
  learned before it was restarted, unless it was itself suspect);
* ``learned``: the newest values of a *converged* filter (the loop decides when, see
  :meth:`firmware_py.integrity.AttitudeIntegrity.converged`), else the values it started from;
  None while the unit has learned nothing (never a half-converged estimate).

Every value passes :func:`firmware_py.calibration.validate` (the one validation of calibration
values) before it is kept.
"""
from __future__ import annotations

from dataclasses import replace as dc_replace
from typing import Callable

from . import calibration as calmod
from .alignment import TransferAlignment
from .alignment_config import AlignmentConfig

# warm start: stored values are better known than the configured ones; not too tight, so that a
# unit re-mounted since the save still converges (the innovation gate adapts)
WARM_SIGMA_SCALE = 0.3      # prior sigmas of the stored mounting and lever arm scaled by this


class LearnedCalibration:
    """Start values and learned values of the calibration; see the module docstring.

    ``event(t_us, text)`` reports what happened to a stored or kept calibration."""

    def __init__(self, stored: dict | None, event: Callable[[int, str], None]):
        self._event = event
        self.start_from: dict | None = None
        self.learned: dict | None = None
        self.warm_start = False             # started from a stored calibration
        if stored is not None:
            try:
                self.start_from = self.learned = calmod.validate(stored)
                self.warm_start = True
                event(0, "warm start from stored calibration")
            except calmod.CalibrationError as exc:
                event(0, f"stored calibration ignored ({exc}): cold start")

    def engine(self, now_us: int, cfg: AlignmentConfig) -> TransferAlignment:
        """A new engine (not started) with the start values loaded and their priors narrowed by
        :data:`WARM_SIGMA_SCALE`; a cold one on ``cfg`` when there are none or they do not load."""
        cal = self.start_from
        if cal is None:
            return TransferAlignment(cfg)
        ta = TransferAlignment(dc_replace(cfg, mounting_sigma=cfg.mounting_sigma * WARM_SIGMA_SCALE,
                                          lever_arm_sigma=cfg.lever_arm_sigma * WARM_SIGMA_SCALE))
        try:
            ta.load_calibration(cal)
        except ValueError as exc:
            self._event(now_us, f"calibration not usable ({exc}): cold start")
            return TransferAlignment(cfg)
        return ta

    def keep(self, ta: TransferAlignment) -> None:
        """``ta`` is being dropped while healthy: the next alignment starts from what it learned
        (if that is a valid calibration; else from the values it started from)."""
        try:
            self.start_from = calmod.validate(ta.calibration())
        except calmod.CalibrationError:
            pass

    def converged(self, ta: TransferAlignment) -> None:
        """``ta`` has converged: its values are the ones worth storing."""
        self.learned = ta.calibration()
