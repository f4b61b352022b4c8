"""Integrity: the reported sigma, per-channel validity, a degraded state, and the ALIGNED rule
(issue 13; docs/consistency.md, docs/protocol.md "Attitude validity and integrity").

:class:`AttitudeIntegrity` is the part the loop wires between the alignment engine and the
outputs. It sees every filter step's NIS (:meth:`on_update`), turns the filter's covariance into
the sigma the unit *reports* (:meth:`sigma`: filter sigma + consider terms, times the windowed-NIS
inflation, firmware_py/consistency.py) and judges each output (:meth:`assess`).

Commercial attitude units flag roll/pitch and heading separately (a heading that has not
converged must not cost a receiver its tilt). Each channel is in one of three states, from its
*reported* 1-sigma and the innovation-consistency verdict:

* ``GOOD``: sigma <= ``degraded_sigma_deg`` (default 0.2 deg, a satcom antenna's pointing budget)
  and the innovations not larger than the model predicts;
* ``DEGRADED``: usable with care: sigma between the degraded and the invalid limit, or the
  innovations larger than the model predicts (windowed NIS above its bound) while sigma is still
  small (a model the data contradict does not deserve GOOD, whatever its P says);
* ``INVALID``: sigma above ``invalid_sigma_deg`` or not finite, or no estimate.

ALIGNED needs both channels GOOD, sigma under the ALIGNED thresholds and the NIS window
consistent (inside its two-sided bounds); the mode machine holds it for ``aligned_hold_s``.
``att_valid`` (the v1.0 flag old receivers read) is "neither channel INVALID".

With ``enabled = False`` (``[alignment] integrity_monitor = false``) the part applies the v1.0
rules: the filter's sigma as is, no channel reported (0 on the wire), valid below the invalid
limit, ALIGNED on the thresholds alone.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from . import consistency
from .frames import Integrity

Channel = Integrity     # a channel's state is what goes on the wire (v1.1 RP_/HEADING_INTEGRITY)
NOT_REPORTED = (Integrity.NOT_REPORTED, Integrity.NOT_REPORTED)


@dataclass(frozen=True)
class IntegrityConfig:
    degraded_sigma_deg: float = 0.2     # above: DEGRADED (roll/pitch and heading alike)
    invalid_sigma_deg: float = 2.0      # above: INVALID (the v1.0 max_attitude_sigma_deg)
    aligned_rp_sigma_deg: float = 0.066     # ALIGNED needs roll/pitch 1-sigma below this ...
    aligned_heading_sigma_deg: float = 0.066

    def __post_init__(self):
        if not 0.0 < self.degraded_sigma_deg <= self.invalid_sigma_deg:
            raise ValueError("IntegrityConfig: need 0 < degraded_sigma_deg <= invalid_sigma_deg, got "
                             f"{self.degraded_sigma_deg}, {self.invalid_sigma_deg}")

    @classmethod
    def from_thresholds(cls, th) -> "IntegrityConfig":
        """From :class:`firmware_py.config.ThresholdsSection` (same facts, one place each)."""
        return cls(th.degraded_sigma_deg, th.max_attitude_sigma_deg, th.aligned_roll_pitch_sigma_deg,
                   th.aligned_heading_sigma_deg)


@dataclass(frozen=True, slots=True)
class IntegrityState:
    roll_pitch: Channel
    heading: Channel
    att_valid: bool             # the v1.0 ATT_VALID: no channel INVALID
    aligned_ok: bool            # the ALIGNED condition now (the mode machine holds it)
    inconsistent: bool          # STATUS_INCONSISTENT: windowed NIS outside its bounds


def channel_state(sigma_rad: float, limit_deg: float, invalid_deg: float, inconsistent: bool) -> Channel:
    if not math.isfinite(sigma_rad) or math.degrees(sigma_rad) > invalid_deg:
        return Channel.INVALID
    if math.degrees(sigma_rad) > limit_deg or inconsistent:
        return Channel.DEGRADED
    return Channel.GOOD


class AttitudeIntegrity:
    """Reported sigma and per-output integrity decision; see the module docstring."""

    def __init__(self, cfg: IntegrityConfig | None = None, enabled: bool = True,
                 nis: consistency.NisMonitorConfig | None = None):
        self.cfg = cfg if cfg is not None else IntegrityConfig()
        self.enabled = enabled
        self.nis = consistency.NisMonitor(nis)
        c = self.cfg
        self._invalid = math.radians(c.invalid_sigma_deg)
        self._aligned_rp = math.radians(c.aligned_rp_sigma_deg)
        self._aligned_h = math.radians(c.aligned_heading_sigma_deg)
        self._p0_nabla: tuple | None = None
        self._steps = 0             # filter steps seen: the consider terms change only there
        self._terms = None          # (key, tilt consider var, rotation var, inflation)
        # (steps, consistent, too large, inconsistent) of the NIS window: assess runs per output,
        # the window changes only at a filter step (on_update) or a start
        self._verdicts: tuple | None = None

    def start(self, ta) -> None:
        """A new alignment (``ta`` just started): a fresh NIS window, the accelerometer-bias prior
        the consider term measures observability against."""
        self.nis.reset()
        self._terms = None
        self._verdicts = None
        L = ta.layout
        self._p0_nabla = tuple(float(ta.kf.P[i, i]) for i in range(L.nabla.start, L.nabla.start + 2))

    def on_update(self, result) -> None:
        """One filter step (:class:`firmware_py.alignment_types.UpdateResult`)."""
        self.nis.update((result.nis_vel, result.nis_att))
        self._steps += 1

    def sigma(self, ta) -> tuple[float, float, float]:
        """The (roll, pitch, heading) 1-sigma the unit reports, rad."""
        sig = ta.attitude_sigma()
        if not self.enabled or ta.kf is None or self._p0_nabla is None:
            return sig
        key = (self._steps, id(ta.kf))     # P and the NIS window change only at a filter step
        terms = self._terms
        if terms is None or terms[0] != key:
            n0 = ta.layout.nabla.start
            P = ta.kf.P
            # consider magnitudes: the configured (or identified) grade's own misalignment 1-sigmas
            imu = ta.cfg.imu
            cv = consistency.consider_tilt_variance((float(P[n0, n0]), float(P[n0 + 1, n0 + 1])),
                                                    self._p0_nabla, imu.accel_misalign_sigma)
            terms = self._terms = (key, cv, consistency.case_rotation_variance(imu.gyro_misalign_sigma),
                                  self.nis.inflation())
        return consistency.honest_sigma(sig, terms[3], terms[1], terms[2])

    def _nis_verdicts(self) -> tuple:
        """(steps, consistent, too large, inconsistent) of the NIS window, derived once per filter
        step (the same key idea as :meth:`sigma`'s consider terms)."""
        v = self._verdicts
        if v is None or v[0] != self._steps:
            mon = self.nis
            consistent = mon.consistent()
            v = self._verdicts = (self._steps, consistent, mon.too_large(), mon.full() and not consistent)
        return v

    def converged(self, ta) -> bool:
        """Are the learned values (biases, mounting, lever arm) worth storing? The filter's *own*
        sigma under the ALIGNED thresholds and the innovations not larger than predicted: the
        consider terms describe errors no motion reveals, which no stored value would fix, so
        they do not decide (an ADIS16470 never reaches ALIGNED, yet it learns its calibration)."""
        sr, sp, sh = ta.attitude_sigma()
        return (sr < self._aligned_rp and sp < self._aligned_rp and sh < self._aligned_h
                and not (self.enabled and self._nis_verdicts()[2]))

    def assess(self, sigma: tuple | None) -> IntegrityState:
        """Judge one output with the reported ``sigma`` (None: no estimate)."""
        if sigma is None:
            return IntegrityState(*(NOT_REPORTED if not self.enabled else (Channel.INVALID,) * 2),
                                  False, False, False)
        sr, sp, sh = sigma
        tight = sr < self._aligned_rp and sp < self._aligned_rp and sh < self._aligned_h
        if not self.enabled:        # the v1.0 rules
            return IntegrityState(*NOT_REPORTED, max(sigma) < self._invalid, tight, False)
        c = self.cfg
        _, consistent, over, inconsistent = self._nis_verdicts()
        rp = channel_state(max(sr, sp), c.degraded_sigma_deg, c.invalid_sigma_deg, over)
        hd = channel_state(sh, c.degraded_sigma_deg, c.invalid_sigma_deg, over)
        valid = rp is not Channel.INVALID and hd is not Channel.INVALID
        ok = rp is Channel.GOOD and hd is Channel.GOOD and consistent and tight
        return IntegrityState(rp, hd, valid, ok, inconsistent)
