"""What the unit says about its estimate: the IMU model the engine starts with and the reported
sigma + integrity verdict, wired for the loop (issue 13; docs/architecture.md).

:class:`EstimateJudge` holds the two parts that decide it, fed at the moments the loop sees:

* the grade identification (:class:`firmware_py.grade_id.GradeIdentifier`, ``imu_grade =
  "adaptive"`` only): fed every accepted IMU sample until it has decided; the engine may not
  start before (:attr:`EstimateJudge.may_start`) and starts with the identified preset
  (:meth:`EstimateJudge.alignment_config`);
* the integrity monitor (:class:`firmware_py.integrity.AttitudeIntegrity`): started with each
  engine, fed every filter step.

The reported sigma and the :class:`~firmware_py.integrity.IntegrityState` are asked per tick
(the ALIGNED rule), per output and per accuracy frame, but change only when the engine or the
monitor is fed: :meth:`EstimateJudge.judgement` memoizes them until :meth:`changed` (the loop
calls it before every call that can change the estimate: an IMU sample, a master set offered to
the filter; not a position, which the sigma does not depend on; :meth:`start` and
:meth:`on_update` drop the memo themselves), so they are computed once per IMU sample, not 2-3
times (issue 17). Not less often: the engine's sigma grows with every sample between two filter
steps (``TransferAlignment.attitude_sigma``), though P itself changes only at a step.
"""
from __future__ import annotations

from .alignment_config import AlignmentConfig
from .config import FirmwareConfig
from .grade_id import GradeIdentifier
from .imu_model import ADAPTIVE_GRADE
from .integrity import AttitudeIntegrity, IntegrityConfig, IntegrityState


class EstimateJudge:
    """Grade identification + integrity monitor + the memo of their verdict; see the module
    docstring."""

    def __init__(self, cfg: FirmwareConfig):
        self._cfg = cfg
        a = cfg.alignment
        self.integrity = AttitudeIntegrity(IntegrityConfig.from_thresholds(cfg.thresholds), a.integrity_monitor)
        self.grade_id = GradeIdentifier() if a.imu_grade == ADAPTIVE_GRADE else None
        self._memo: tuple | None = None     # (engine, reported sigma, IntegrityState)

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
        """The estimate is about to change (the engine is fed): the memo no longer holds."""
        self._memo = None

    def start(self, ta) -> None:
        """``ta`` just started: a fresh integrity window."""
        self.integrity.start(ta)
        self._memo = None

    def on_update(self, result) -> None:
        """One filter step (:class:`firmware_py.alignment_types.UpdateResult`)."""
        self.integrity.on_update(result)
        self._memo = None

    def judgement(self, ta) -> tuple[tuple[float, float, float], IntegrityState]:
        """(reported sigma, :class:`IntegrityState`) of the running engine ``ta`` now."""
        j = self._memo
        if j is None or j[0] is not ta:
            sig = self.integrity.sigma(ta)
            j = self._memo = (ta, sig, self.integrity.assess(sig))
        return j[1], j[2]

    def no_estimate(self) -> IntegrityState:
        """The verdict of an output that carries no estimate."""
        return self.integrity.assess(None)

    def converged(self, ta) -> bool:
        """Are the engine's learned values worth storing? (:meth:`AttitudeIntegrity.converged`)"""
        return self.integrity.converged(ta)
