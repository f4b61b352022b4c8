"""Integrity: per-channel validity, a degraded state, and the ALIGNED rule (issue 13).

Commercial attitude units flag roll/pitch and heading separately (a heading that has not
converged must not cost a receiver its tilt). Each channel is in one of three states, from its
*reported* (honest) 1-sigma and the innovation-consistency verdict:

* ``GOOD``: sigma <= ``degraded_sigma_deg`` (default 0.2 deg, a satcom antenna's pointing budget)
  and the filter consistent;
* ``DEGRADED``: usable with care: sigma between the degraded and the invalid limit, or the
  innovations disagree with the model (windowed NIS above its bound) while sigma is still small
  (a model the data contradict does not deserve GOOD, whatever its P says);
* ``INVALID``: sigma above ``invalid_sigma_deg`` or not finite, or no estimate.

ALIGNED (mode and status bit) needs both channels GOOD and the NIS window consistent, held for
``hold_s``; it drops at once when either condition fails. ``att_valid`` (the v1.0 flag old
receivers read) is "neither channel INVALID", so an old receiver never sees a valid flag on an
output the unit itself knows to be invalid; v1.1 receivers read the per-channel states
(STERN_TIME.RP_INTEGRITY / HEADING_INTEGRITY, docs/protocol.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .frames import Integrity

Channel = Integrity     # a channel's state is what goes on the wire (v1.1 RP_/HEADING_INTEGRITY)


@dataclass(frozen=True)
class IntegrityConfig:
    degraded_sigma_deg: float = 0.2     # above: DEGRADED (roll/pitch and heading alike)
    invalid_sigma_deg: float = 2.0      # above: INVALID (the v1.0 max_attitude_sigma_deg)
    aligned_rp_sigma_deg: float = 0.05  # ALIGNED needs roll/pitch 1-sigma below this ...
    aligned_heading_sigma_deg: float = 0.1
    hold_s: float = 2.0                 # ... continuously for this long, and consistent

    def __post_init__(self):
        if not 0.0 < self.degraded_sigma_deg <= self.invalid_sigma_deg:
            raise ValueError("IntegrityConfig: need 0 < degraded_sigma_deg <= invalid_sigma_deg, got "
                             f"{self.degraded_sigma_deg}, {self.invalid_sigma_deg}")
        if self.hold_s < 0.0:
            raise ValueError(f"IntegrityConfig.hold_s must be >= 0, got {self.hold_s}")


@dataclass(frozen=True, slots=True)
class IntegrityState:
    roll_pitch: Channel
    heading: Channel
    consistent: bool
    aligned: bool

    @property
    def att_valid(self) -> bool:
        """The v1.0 ATT_VALID: no channel INVALID."""
        return self.roll_pitch is not Channel.INVALID and self.heading is not Channel.INVALID


def channel_state(sigma_rad: float, limit_deg: float, invalid_deg: float, inconsistent: bool) -> Channel:
    if not math.isfinite(sigma_rad) or math.degrees(sigma_rad) > invalid_deg:
        return Channel.INVALID
    if math.degrees(sigma_rad) > limit_deg or inconsistent:
        return Channel.DEGRADED
    return Channel.GOOD


class IntegrityMonitor:
    """Per-output integrity decision; time comes in as data (microseconds)."""

    def __init__(self, cfg: IntegrityConfig | None = None):
        self.cfg = cfg if cfg is not None else IntegrityConfig()
        self._good_since: int | None = None

    def reset(self) -> None:
        self._good_since = None

    def assess(self, t_us: int, sigma: tuple, consistent: bool, too_large: bool,
               have_estimate: bool = True) -> IntegrityState:
        """``sigma``: reported (roll, pitch, heading) 1-sigma, rad; ``consistent``: NIS window full
        and within bounds; ``too_large``: NIS above its upper bound (over-confident model)."""
        c = self.cfg
        if not have_estimate:
            self._good_since = None
            return IntegrityState(Channel.INVALID, Channel.INVALID, consistent, False)
        rp = channel_state(max(sigma[0], sigma[1]), c.degraded_sigma_deg, c.invalid_sigma_deg, too_large)
        hd = channel_state(sigma[2], c.degraded_sigma_deg, c.invalid_sigma_deg, too_large)
        tight = (math.degrees(max(sigma[0], sigma[1])) < c.aligned_rp_sigma_deg
                 and math.degrees(sigma[2]) < c.aligned_heading_sigma_deg)
        ok = rp is Channel.GOOD and hd is Channel.GOOD and consistent and tight
        if not ok:
            self._good_since = None
            return IntegrityState(rp, hd, consistent, False)
        if self._good_since is None:
            self._good_since = t_us
        aligned = t_us - self._good_since >= int(c.hold_s * 1e6)
        return IntegrityState(rp, hd, consistent, aligned)
