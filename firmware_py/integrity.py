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
from .alignment_types import NO_DRAG, NO_WIDENING
from .flexure_level import RISE_RATIO as FLEX_MISMATCH_BOUND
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


@dataclass(slots=True)
class _StepRecord:
    """What :class:`AttitudeIntegrity` derives once per filter step (``epoch``): the NIS window's
    verdicts and inflation (assess and sigma run per output; the window changes only at a step
    or a start) and the consider terms of the filter last asked (``consider_kf``, its id())."""
    epoch: int
    consistent: bool
    too_large: bool
    inconsistent: bool          # the window full and not consistent
    inflation: float
    verdicts: int               # consistent * 2 + inconsistent: the window's part of assess's state slot
    widen: tuple | None         # per-channel factors of the increment check (None: all 1)
    drag_var: tuple | None      # per-channel variance it adds, rad^2 (None: none)
    consider_kf: int | None = None
    tilt_var: float = 0.0
    rotation_var: float = 0.0
    bias_tail_var: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SigmaBudget:
    """The parts of the reported sigma (:meth:`AttitudeIntegrity.budget`; docs/consistency.md,
    "Phase 9"): reported = inflation * sqrt(filter^2 + consider), the tilt term on roll and pitch
    only, the rotation term on every axis."""
    filter_sigma: tuple         # (roll, pitch, heading) the filter's own 1-sigma, rad
    tilt_var: float             # unmodelled accelerometer errors as tilt, rad^2
    rotation_var: float         # the triads' rotation against the case, rad^2 per axis
    inflation: float            # the windowed-NIS multiplier, >= 1
    bias_tail_var: tuple = (0.0, 0.0, 0.0)  # turn-on biases beyond the prior, rad^2 per axis
    master_var: tuple = (0.0, 0.0)      # the master's own error, roll/pitch and heading, rad^2
    widen: tuple | None = None  # (roll, pitch, heading) increment-check factors, where above inflation
    drag_var: tuple | None = None   # (roll, pitch, heading) the mounting's excess drag, rad^2, added

    def reported(self) -> tuple[float, float, float]:
        return consistency.honest_sigma(self.filter_sigma, self.inflation, self.tilt_var, self.rotation_var,
                                        self.bias_tail_var, self.master_var, self.widen, self.drag_var)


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
        # what the NIS window (and P) say changes only at a filter step or a start: both bump
        # the epoch, the one key of the per-step record (_step_record)
        self._epoch = 0
        self._record: _StepRecord | None = None
        # the newest step's flexure mismatch (UpdateResult.flexure_mismatch): beyond its bound the
        # hull bends more than the running filter models, which its NIS cannot show
        self._flex_mismatch = 1.0
        # the newest step's increment check (UpdateResult.increment_factor, .drag_var): the
        # mounting estimate moved further than its variance allows, on those channels
        self._increment = NO_WIDENING
        self._drag_var = NO_DRAG
        # assess returns one of a few IntegrityStates (3 x 3 channel states, tight, two window
        # verdicts): each built once, at its first use, then shared (frozen; building one costs
        # more than the rest of assess, once per IMU sample)
        self._states: list[IntegrityState | None] = [None] * 72
        self._no_estimate = IntegrityState(*(NOT_REPORTED if not enabled else (Channel.INVALID,) * 2),
                                           False, False, False)

    def start(self, ta) -> None:
        """A new alignment (``ta`` just started): a fresh NIS window, the accelerometer-bias prior
        the consider term measures observability against."""
        self.nis.reset()
        self._epoch += 1
        self._flex_mismatch = 1.0
        self._increment = NO_WIDENING
        self._drag_var = NO_DRAG
        L = ta.layout
        self._p0_nabla = tuple(float(ta.kf.P[i, i]) for i in range(L.nabla.start, L.nabla.start + 3))

    def on_update(self, result) -> None:
        """One filter step (:class:`firmware_py.alignment_types.UpdateResult`)."""
        self.nis.update((result.nis_vel, result.nis_att))
        self._flex_mismatch = result.flexure_mismatch
        self._increment = result.increment_factor
        self._drag_var = result.drag_var
        self._epoch += 1

    def hull_beyond_model(self) -> bool:
        """The newest step's flexure mismatch is beyond its bound: the hull bends more than the
        running filter models (the integrity verdict below; the grade check, firmware_py/grade_check.py)."""
        return self._flex_mismatch > FLEX_MISMATCH_BOUND

    def _step_record(self) -> "_StepRecord":
        """This epoch's :class:`_StepRecord` (built at the first ask after a step or a start)."""
        rec = self._record
        if rec is None or rec.epoch != self._epoch:
            mon = self.nis
            consistent = mon.consistent()
            inconsistent = mon.full() and not consistent
            too_large, inflation = mon.too_large(), mon.inflation()
            fm = self._flex_mismatch
            if self.hull_beyond_model():
                # the hull model is contradicted: the same verdict as innovations too large for
                # it (DEGRADED, not ALIGNED, STATUS_INCONSISTENT), and the sigma widened by the
                # factor the relative motion exceeds the model (docs/consistency.md, phase 20)
                consistent, inconsistent, too_large = False, True, True
                inflation = max(inflation, min(math.sqrt(fm / FLEX_MISMATCH_BOUND), mon.cfg.max_inflation))
            widen = None
            inc = self._increment
            if inc is not NO_WIDENING and max(inc) > 1.0:
                # the mounting estimate is being dragged further than its variance allows: the
                # sigma of the channels it moves is widened by what it moved beyond its variance
                # (docs/consistency.md, phase 21). Only the sigma: the thresholds on it decide
                # ALIGNED and DEGRADED (as a verdict it took ALIGNED from 40 % to 12 % of a
                # ship-flexure run, 2x the configured hull, that was 100 % inside 3 sigma)
                cap = mon.cfg.max_inflation
                widen = (min(inc[0], cap), min(inc[1], cap), min(inc[2], cap))
            dv = self._drag_var
            rec = self._record = _StepRecord(self._epoch, consistent, too_large, inconsistent,
                                             inflation, consistent * 2 + inconsistent, widen,
                                             dv if dv is not NO_DRAG and max(dv) > 0.0 else None)
        return rec

    def sigma(self, ta, t_us: int | None = None) -> tuple[float, float, float]:
        """The (roll, pitch, heading) 1-sigma the unit reports, rad (``t_us``: at a later IMU time
        with no filter step in between, :meth:`TransferAlignment.attitude_sigma`)."""
        sig = ta.attitude_sigma(t_us)
        if not self.enabled or ta.kf is None or self._p0_nabla is None:
            return sig
        rec = self._considered(ta)
        return consistency.honest_sigma(sig, rec.inflation, rec.tilt_var, rec.rotation_var, rec.bias_tail_var,
                                        ta.master_att_var, rec.widen, rec.drag_var)

    def budget(self, ta, t_us: int | None = None) -> SigmaBudget:
        """What :meth:`sigma` is made of now (a diagnostic: bench/sigma_budget.py; not per output)."""
        sig = ta.attitude_sigma(t_us)
        if not self.enabled or ta.kf is None or self._p0_nabla is None:
            return SigmaBudget(sig, 0.0, 0.0, 1.0)
        rec = self._considered(ta)
        return SigmaBudget(sig, rec.tilt_var, rec.rotation_var, rec.inflation, rec.bias_tail_var,
                           ta.master_att_var, rec.widen, rec.drag_var)

    def _considered(self, ta) -> "_StepRecord":
        """This epoch's record with the consider terms of the engine ``ta`` filled in."""
        rec = self._step_record()
        if rec.consider_kf != id(ta.kf):        # first ask this epoch, or another engine
            n0 = ta.layout.nabla.start
            P = ta.kf.P
            # consider magnitudes: the configured (or identified) grade's own misalignment 1-sigmas
            imu = ta.cfg.imu
            p0 = self._p0_nabla
            assert p0 is not None       # the callers check it
            rec.tilt_var = consistency.consider_tilt_variance((float(P[n0, n0]), float(P[n0 + 1, n0 + 1])),
                                                              p0[:2], imu.accel_misalign_sigma)
            excess = imu.accel_bias_excess_var
            if excess > 0.0:
                ph = ta.layout.phi.start
                rec.bias_tail_var = consistency.consider_bias_tail_variance(
                    P[ph:ph + 3, n0:n0 + 3].tolist(), p0, imu.accel_bias_sigma ** 2, excess,
                    ta.attitude_jacobian())
            rec.rotation_var = consistency.case_rotation_variance(imu.gyro_misalign_sigma)
            rec.consider_kf = id(ta.kf)
        return rec

    def converged(self, ta) -> bool:
        """Are the learned values (biases, mounting, lever arm) worth storing? The filter's *own*
        sigma under the ALIGNED thresholds and the innovations not larger than predicted: the
        consider terms describe errors no motion reveals, which no stored value would fix, so
        they do not decide (an ADIS16470 never reaches ALIGNED, yet it learns its calibration)."""
        sr, sp, sh = ta.attitude_sigma()
        return (sr < self._aligned_rp and sp < self._aligned_rp and sh < self._aligned_h
                and not (self.enabled and self._step_record().inconsistent))

    def assess(self, sigma: tuple | None) -> IntegrityState:
        """Judge one output with the reported ``sigma`` (None: no estimate)."""
        if sigma is None:
            return self._no_estimate
        sr, sp, sh = sigma
        tight = sr < self._aligned_rp and sp < self._aligned_rp and sh < self._aligned_h
        if not self.enabled:        # the v1.0 rules
            return IntegrityState(*NOT_REPORTED, max(sigma) < self._invalid, tight, False)
        c = self.cfg
        rec = self._step_record()
        rp = channel_state(max(sr, sp), c.degraded_sigma_deg, c.invalid_sigma_deg, rec.too_large)
        hd = channel_state(sh, c.degraded_sigma_deg, c.invalid_sigma_deg, rec.too_large)
        # the state's slot: everything it is built from (too_large is in rp and hd)
        slot = ((rp - Channel.GOOD) * 3 + hd - Channel.GOOD) * 8 + tight * 4 + rec.verdicts
        st = self._states[slot]
        if st is None:
            valid = rp is not Channel.INVALID and hd is not Channel.INVALID
            ok = rp is Channel.GOOD and hd is Channel.GOOD and rec.consistent and tight
            st = self._states[slot] = IntegrityState(rp, hd, valid, ok, rec.inconsistent)
        return st
