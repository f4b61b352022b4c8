"""Stern IMU error model: the noise and error parameters the filter is tuned with, and the presets.

One place for the presets: the configuration's ``alignment.imu_grade`` choices are
:data:`IMU_GRADES`, and ``tests/test_imu_presets.py`` pins each preset to the simulator's grade of
the same name (tools/sim/sensors.py), so the filter is tuned for what is simulated.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from math import radians
from typing import Callable

DEG_H = math.pi / 180.0 / 3600.0          # deg/h -> rad/s
ARW = math.pi / 180.0 / 60.0              # deg/sqrt(h) -> rad/sqrt(s)
VRW = 1.0 / 60.0                          # m/s/sqrt(h) -> m/s/sqrt(s)
G0 = 9.80665                              # standard gravity, m/s^2: per-g figures -> per m/s^2
UG = 9.80665e-6                           # micro-g -> m/s^2
MG_K = 9.80665e-3                         # milli-g per kelvin -> m/s^2/K
# Case temperature rise from switch-on to thermal equilibrium (self-heating in a closed enclosure),
# K. An assumption of the same order as the simulator's widened model (tools/sim/sensors.py
# WidenedGrade.warmup_k); it turns a datasheet tempco into the bias change a run can see.
WARMUP_RISE_K = 8.0
# Its time constant, s: a property of the enclosure's thermal mass, not of the sensor grade (the
# same order as the simulator's WidenedGrade.warmup_tau_s).
WARMUP_TAU_S = 300.0


@dataclass(frozen=True)
class ImuNoise:
    """Stern IMU error parameters (SI units)."""
    gyro_arw: float                 # rad/sqrt(s)
    accel_vrw: float                # m/s/sqrt(s)
    gyro_bias_instability: float    # rad/s (used as the Markov steady-state sigma)
    gyro_tau: float                 # s
    accel_bias_instability: float   # m/s^2
    accel_tau: float                # s
    gyro_bias_sigma: float          # rad/s, initial (turn-on) bias uncertainty
    accel_bias_sigma: float         # m/s^2, initial bias uncertainty
    gyro_scale_sigma: float = 1e-3          # scale-factor error, fraction
    gyro_misalign_sigma: float = radians(0.05)   # symmetric axis misalignment, rad
    accel_scale_sigma: float = 1e-3              # accelerometer scale-factor error, fraction
    accel_misalign_sigma: float = radians(0.035)  # accelerometer symmetric misalignment, rad
    # 1-sigma bias change per kelvin of case temperature (the tempco), rad/s/K and m/s^2/K: what
    # a measured temperature change lets the bias move (firmware_py/thermal.py)
    gyro_bias_tempco: float = 0.0
    accel_bias_tempco: float = 0.0
    # 1-sigma of each element of the gyros' linear-g matrix (bias per unit of specific force),
    # rad/s per m/s^2: what a turn's or a roll's sideways specific force adds to the rate
    gyro_g_sensitivity: float = 0.0
    # 1-sigma turn-on accelerometer bias of real units of the grade where it is wider than the
    # estimator's prior ``accel_bias_sigma`` (m/s^2; 0: no wider). Only the reported sigma uses it
    # (:func:`firmware_py.consistency.consider_bias_tail_variance`): widening the prior itself
    # let a road vehicle's manoeuvres move the estimate into an overconfident tilt
    # (docs/consistency.md, phase 13)
    accel_bias_field_sigma: float = 0.0

    def __post_init__(self):
        for k in ("gyro_arw", "accel_vrw", "gyro_bias_instability", "accel_bias_instability",
                  "gyro_bias_sigma", "accel_bias_sigma", "gyro_scale_sigma",
                  "gyro_misalign_sigma", "accel_scale_sigma", "accel_misalign_sigma",
                  "gyro_bias_tempco", "accel_bias_tempco", "gyro_g_sensitivity",
                  "accel_bias_field_sigma"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"ImuNoise.{k} must be finite and >= 0, got {v!r}")
        for k in ("gyro_tau", "accel_tau"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ImuNoise.{k} must be finite and > 0 s, got {v!r}")

    @property
    def accel_rotation_sigma(self) -> float:
        """1-sigma per axis of the accelerometer triad's rotation against the gyro triad, rad.
        Each triad's misalignment figure is the 1-sigma of every off-diagonal element of its full
        matrix; the antisymmetric part is the triad's rotation against the package
        (:func:`firmware_py.consistency.case_rotation_variance`); the two triads' rotations are
        independent, so the relative one has the sum of both variances."""
        from .consistency import case_rotation_variance
        return math.sqrt(case_rotation_variance(self.gyro_misalign_sigma)
                         + case_rotation_variance(self.accel_misalign_sigma))

    @property
    def accel_bias_excess_var(self) -> float:
        """Variance (m^2/s^4) of the turn-on accelerometer bias that real units of the grade have
        beyond the estimator's prior: field^2 - prior^2 (0 where the prior is as wide)."""
        return max(self.accel_bias_field_sigma ** 2 - self.accel_bias_sigma ** 2, 0.0)

    @property
    def accel_bias_thermal(self) -> float:
        """1-sigma change of the accelerometer bias while the unit warms up (tempco x
        WARMUP_RISE_K), m/s^2, allowed whatever IMU_TEMP says. The in-run instability alone (13 ug
        on an ADIS16470) cannot follow a 0.2 mg warm-up ramp; in calm water the filter then puts
        the drift into the tilt while its sigma shrinks (docs/consistency.md, phase 4). The
        filter's bias Markov sigma covers both."""
        return self.accel_bias_tempco * WARMUP_RISE_K

    # Datasheet typicals (in-run bias stability, ARW, VRW; Analog Devices ADIS16465/ADIS16470
    # data sheets; bias tempcos of the class, gyro 0.001/0.002/0.01 deg/s/K, accelerometer
    # 0.01/0.05/0.2 mg/K; gyro linear-g of the class 0.005/0.01/0.1 deg/s/g: ADI's MEMS IMUs
    # specify 0.005-0.015 deg/s/g, consumer gyros ~0.1). Turn-on sigmas and correlation times
    # are assumptions, the same as the scenario simulator's (tools/sim/sensors.py) so the filter
    # is tuned for what is simulated.
    @classmethod
    def adis16465(cls) -> "ImuNoise":
        return cls(0.15 * ARW, 0.012 * VRW, 2.0 * DEG_H, 300.0, 3.6 * UG, 300.0,
                   radians(0.05), 2e-3 * G0, 1e-3, radians(0.05),
                   accel_scale_sigma=1e-3, accel_misalign_sigma=radians(0.035),
                   gyro_bias_tempco=radians(0.001), accel_bias_tempco=0.01 * MG_K,
                   gyro_g_sensitivity=radians(0.005) / G0,
                   # the real recording of an ADIS16465-class unit: 3-7 mg per axis
                   accel_bias_field_sigma=5e-3 * G0)

    @classmethod
    def adis16470(cls) -> "ImuNoise":
        return cls(0.34 * ARW, 0.037 * VRW, 8.0 * DEG_H, 300.0, 13.0 * UG, 300.0,
                   radians(0.2), 5e-3 * G0, 3e-3, radians(0.1),
                   accel_scale_sigma=3e-3, accel_misalign_sigma=radians(0.1),
                   gyro_bias_tempco=radians(0.002), accel_bias_tempco=0.05 * MG_K,
                   gyro_g_sensitivity=radians(0.01) / G0,
                   # no recording of this part: units at 1.5x the data-sheet limit, the issue's
                   # "at and beyond" (the widened simulator's edge; docs/consistency.md, phase 13)
                   accel_bias_field_sigma=7.5e-3 * G0)

    @classmethod
    def consumer(cls) -> "ImuNoise":
        # generic consumer MEMS (assumed values)
        return cls(0.8 * ARW, 0.1 * VRW, 20.0 * DEG_H, 100.0, 100.0 * UG, 100.0,
                   radians(1.0), 30e-3 * G0, 1e-2, radians(0.5),
                   accel_scale_sigma=1e-2, accel_misalign_sigma=radians(0.5),
                   gyro_bias_tempco=radians(0.01), accel_bias_tempco=0.2 * MG_K,
                   gyro_g_sensitivity=radians(0.1) / G0)


# grade name (config key ``alignment.imu_grade``) -> preset; the choice list is derived from it
IMU_PRESETS: dict[str, Callable[[], ImuNoise]] = {
    "adis16465": ImuNoise.adis16465,
    "adis16470": ImuNoise.adis16470,
    "consumer": ImuNoise.consumer,
}
IMU_GRADES: tuple[str, ...] = tuple(IMU_PRESETS)
# Modes that pick the model at run time (issue 13, docs/consistency.md): ``adaptive`` identifies
# the grade from the measured noise of the unit's own samples (firmware_py/grade_id.py) and uses
# that preset; ``wide`` is the grade-free prior (noise of the mid class, turn-on uncertainties of
# the widest), kept as an option for a unit that fits no preset.
ADAPTIVE_GRADE = "adaptive"
# the mid class: the engine's model where no grade is identified yet (study defaults), the mid
# noise of the wide prior, and the unit the simulator's scenarios fit by default
MID_GRADE = "adis16470"
WIDE_GRADE = "wide"
IMU_GRADE_CHOICES: tuple[str, ...] = (ADAPTIVE_GRADE, WIDE_GRADE) + IMU_GRADES
DEFAULT_IMU_GRADE = ADAPTIVE_GRADE


def widest_preset() -> str:
    """The preset with the widest turn-on priors (the safe side where a unit's class is unknown)."""
    return max(IMU_PRESETS, key=lambda g: IMU_PRESETS[g]().accel_bias_sigma)


def imu_preset(grade: str) -> ImuNoise:
    """The model of a preset, or of the ``wide`` prior (``adaptive`` is resolved by the loop's
    grade identification to a preset name first)."""
    if grade == WIDE_GRADE:
        from .adaptive_noise import wide_prior
        return wide_prior(IMU_PRESETS[MID_GRADE](), ImuNoise.consumer())
    return IMU_PRESETS[grade]()
