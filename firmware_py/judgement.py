"""What the unit says about its estimate: the IMU model the engine starts with and the reported
sigma + integrity verdict, wired for the loop (issue 13; docs/architecture.md).

:class:`EstimateJudge` holds the two parts that decide it, fed at the moments the loop sees:

* the grade identification (:class:`firmware_py.grade_id.GradeIdentifier`, ``imu_grade =
  "adaptive"`` only): fed every accepted IMU sample until it has decided; the engine may not
  start before (:attr:`EstimateJudge.may_start`) and starts with the identified preset
  (:meth:`EstimateJudge.alignment_config`);
* the grade check (:class:`firmware_py.grade_check.GradeCheck`, ``adaptive`` only): fed every
  filter step; when the turn-on errors the filter learns are far beyond the identified class, the
  engine's model becomes the ``wide`` prior and the loop aligns again (:meth:`EstimateJudge.check_grade`);
* the integrity monitor (:class:`firmware_py.integrity.AttitudeIntegrity`): started with each
  engine, fed every filter step.

The reported sigma and the :class:`~firmware_py.integrity.IntegrityState` are asked per tick (the
ALIGNED rule), per output and per accuracy frame, but change only when the engine or the monitor is
fed: :meth:`EstimateJudge.sigma` and :meth:`EstimateJudge.verdict` memoize them until
:meth:`changed` (the loop calls it before every call that can change the estimate: an IMU sample, a
master set offered to the filter; not a position, which the sigma does not depend on; :meth:`start`
and :meth:`on_update` drop the memo themselves), so they are computed once per IMU sample, not 2-3
times (issue 17). The engine's sigma grows with every sample between two filter steps
(``TransferAlignment.attitude_sigma``), though P itself changes only at a step, so the numeric
sigma is recomputed per sample, and only when an output needs its value (:meth:`sigma`).

The verdict needs it less often (:meth:`verdict`): between two steps the reported sigma is a
non-decreasing function of the IMU time (every operation from the gap to the reported sigma is
monotone, in floating point too), every comparison the verdict is made of is monotone in it, so
a verdict equal at two IMU times is the verdict at every time in between. After each fresh
verdict the judge computes it once more a little ahead (:data:`LOOKAHEAD_US`) and, if equal,
keeps it until then. It is computed afresh at the first ask after any change of what the
engine's per-step sigma cache is keyed on (a step, a start, a fault, a new filter): that first
ask fixes the attitude the cached Jacobian is taken at, so it stays at the same moment.
"""
from __future__ import annotations

from .alignment_config import AlignmentConfig
from .config import FirmwareConfig
from .grade_check import GradeCheck
from .grade_id import GradeIdentifier
from .imu_model import ADAPTIVE_GRADE, WIDE_GRADE, widest_preset
from .integrity import AttitudeIntegrity, IntegrityConfig, IntegrityState

# how far ahead (IMU time, us) a fresh verdict is checked, longest first: a filter period or more
# (a step comes first and drops it), then shorter for a master gap near a sigma limit
LOOKAHEAD_US = (1_000_000, 125_000)


class EstimateJudge:
    """Grade identification + integrity monitor + the memo of their verdict; see the module
    docstring."""

    def __init__(self, cfg: FirmwareConfig):
        self._cfg = cfg
        a = cfg.alignment
        self.integrity = AttitudeIntegrity(IntegrityConfig.from_thresholds(cfg.thresholds), a.integrity_monitor)
        self.grade_id = GradeIdentifier() if a.imu_grade == ADAPTIVE_GRADE else None
        self.grade_check = GradeCheck() if self.grade_id is not None else None
        self._unchecked = (None, WIDE_GRADE, widest_preset())    # no narrower prior to overrule
        self._memo: tuple | None = None     # (engine, reported sigma)
        # (engine, its filter, its fault count, IMU time from, until, IntegrityState)
        self._verdict: tuple | None = None

    # ------------------------------------------------------------------ IMU model

    def on_imu(self, t_us: int, gyro, accel) -> None:
        """One accepted IMU sample (the identification ignores it once it has decided)."""
        gid = self.grade_id
        if gid is not None and gid.grade is None:
            gid.push(t_us, gyro, accel)

    @property
    def may_start(self) -> bool:
        """May an engine start now? (``adaptive``: not before the grade is identified.)"""
        return self.grade_id is None or self.grade_id.ready

    def alignment_config(self) -> AlignmentConfig:
        """The engine's configuration, with the identified grade's preset (``adaptive``)."""
        gid, c = self.grade_id, self._cfg
        return AlignmentConfig.from_firmware(c.alignment, c.rates, grade=gid.grade if gid is not None else None,
                                             thresholds=c.thresholds)

    # ------------------------------------------------------------------ the verdict

    def changed(self) -> None:
        """The estimate is about to change (the engine is fed): the sigma memo no longer holds
        (the verdict's memo says itself how long it holds)."""
        self._memo = None

    def start(self, ta) -> None:
        """``ta`` just started: a fresh integrity window (and grade-check hold)."""
        self.integrity.start(ta)
        if self.grade_check is not None:
            self.grade_check.restart()
        self._memo = self._verdict = None

    def check_grade(self, t_us: int, ta, agrees: bool = True) -> str | None:
        """After a filter step of ``ta``: why the identified grade no longer holds, once it does not
        (the engine's model is then the ``wide`` prior; the loop aligns again). None otherwise, and
        always where the grade was configured or already has the widest turn-on priors.
        ``agrees``: the step was accepted and the attitude near the master's; whether the hull
        bends beyond the model is the integrity's reading of the same step (:meth:`on_update`
        comes first; :meth:`firmware_py.integrity.AttitudeIntegrity.hull_beyond_model`,
        :meth:`firmware_py.grade_check.GradeCheck.step`)."""
        gc, gid = self.grade_check, self.grade_id
        if gc is None or gid is None or gid.grade in self._unchecked:
            return None
        why = gc.step(t_us, ta, agrees, self.integrity.hull_beyond_model())
        if why is None:
            return None
        old = gid.grade
        gid.overrule(WIDE_GRADE)
        return f"IMU grade {old} overruled: {why}; aligning again with the {WIDE_GRADE} prior"

    def on_update(self, result) -> None:
        """One filter step (:class:`firmware_py.alignment_types.UpdateResult`)."""
        self.integrity.on_update(result)
        self._memo = self._verdict = None

    def sigma(self, ta) -> tuple[float, float, float]:
        """The reported sigma of the running engine ``ta`` now."""
        j = self._memo
        if j is None or j[0] is not ta:
            j = self._memo = (ta, self.integrity.sigma(ta))
        return j[1]

    def verdict(self, ta) -> IntegrityState:
        """The :class:`IntegrityState` of the running engine ``ta`` now (module docstring)."""
        v = self._verdict
        t = ta.t_imu_us
        if v is not None and v[0] is ta and v[1] is ta.kf and v[2] == ta.fault_count and v[3] <= t <= v[4]:
            return v[5]
        m = self.integrity
        st = m.assess(self.sigma(ta))
        until = t
        for ahead in LOOKAHEAD_US:
            if m.assess(m.sigma(ta, t + ahead)) == st:
                until = t + ahead
                break
        self._verdict = (ta, ta.kf, ta.fault_count, t, until, st)
        return st

    def no_estimate(self) -> IntegrityState:
        """The verdict of an output that carries no estimate."""
        return self.integrity.assess(None)

    def converged(self, ta) -> bool:
        """Are the engine's learned values worth storing? (:meth:`AttitudeIntegrity.converged`)"""
        return self.integrity.converged(ta)
