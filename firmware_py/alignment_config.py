"""Configuration of the transfer-alignment engine (SI units), built from the validated firmware
configuration by :meth:`AlignmentConfig.from_firmware`.

Bounds shared with the firmware configuration live here once (:data:`LEVER_ARM_MAX_M`,
:data:`DELAY_MAX_S`); the choice lists come from the modules that implement them
(:data:`firmware_py.kalman.FILTERS`, :data:`firmware_py.measurements.H_VARIANTS`,
:data:`RATE_SOURCES`, :data:`firmware_py.imu_model.IMU_GRADES`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from math import radians

from . import kalman
from . import measurements as meas
from .imu_model import ADAPTIVE_GRADE, MID_GRADE, ImuNoise, imu_preset
from .state_blocks import BLOCK_SWITCHES

RATE_SOURCES = ("master", "stern")
# Physical bounds of the configured priors (the firmware configuration validates against the same
# numbers). Before this was one place, AlignmentConfig allowed +-500 m / +-1 s and the firmware
# configuration +-200 m / +-0.5 s; the firmware configuration's (stricter) values were the ones
# that applied on every firmware path, so they are kept.
LEVER_ARM_MAX_M = 200.0
DELAY_MAX_S = 0.5


def _default_imu() -> ImuNoise:
    return imu_preset(MID_GRADE)


@dataclass
class AlignmentConfig:
    filter: str = "robust"                 # "robust" | "paper" | "kf"
    h_variant: str = "full"                # "full" (lever-arm column) | "paper" (literal eq. (8))
    rate_source: str = "master"            # angular rate for lever-arm compensation
    lever_arm: tuple = (0.0, -24.0, 0.0)   # initial r, master body frame RFU, m
    lever_arm_sigma: float = 1.0           # m
    mounting: tuple = (0.0, 0.0, 0.0)      # stern w.r.t. master body (roll, pitch, heading), rad
    mounting_sigma: float = radians(1.0)
    estimate_lever_arm: bool = True
    estimate_mounting: bool = True
    estimate_delay: bool = True
    estimate_flexure: bool = True
    estimate_gyro_scale: bool = True       # gyro scale factors + misalignment (6 states)
    # accelerometer scale factors + misalignment (6 states). Off here (a bias-only accelerometer,
    # right for an ideal-scale sensor and a little faster to converge); the firmware configuration
    # (config.AlignmentSection) turns it on: with the ADIS parts' 0.1-0.3 % / 0.1 deg it removes a
    # steady tilt error the bias-only model makes and claims is right
    estimate_accel_scale: bool = False
    # the accelerometer triad's rotation against the gyro triad (3 states); off here like the
    # accelerometer scale, on in the firmware configuration
    estimate_accel_rotation: bool = False
    # the gyros' linear-g (6 states); off here like the two above, on in the firmware configuration
    estimate_gyro_gsens: bool = False
    update_period_s: float = 0.1           # filter step; master sets in between are skipped
    # nominal master interval; set (the firmware sets it from rates.master_hz), sets are offered
    # to the filter only a filter period after the last offered one (TransferAlignment._due)
    master_period_s: float | None = None
    velocity_matching: bool = True         # False: attitude matching only (velocity rows carry
                                           # no information: R_vel = 1e8 m^2/s^2), for studies
    imu: ImuNoise = field(default_factory=_default_imu)
    master_vel_sigma: float = 0.02         # m/s, per axis
    master_att_sigma: float = radians(0.005)       # roll/pitch, rad
    master_heading_sigma: float = radians(0.005)   # rad
    delay: float = 0.0                     # initial master delay estimate, s
    delay_sigma: float = 0.02              # s
    flexure_sigma: float = radians(1.5 / 60.0)  # rad, per axis (dynamic part)
    flexure_beta: float = 2.146 / 8.0      # rad/s (correlation time ~8 s)
    # robust filter: the flexure level learned from the flexure states' own spread,
    # flexure_sigma the floor (firmware_py/flexure_level.py); False: flexure_sigma as configured
    adaptive_flexure: bool = True
    # robust filter: widen the reported sigma of a channel whose mounting estimate moves further
    # than its own variance allows (firmware_py/increment_check.py); False: no such check
    increment_check: bool = True
    init_vel_sigma: float = 0.1            # m/s, beyond the lever-arm uncertainty
    bias_model_tau_s: float = 3600.0       # filter's Markov tau for eps/nabla (>= the IMU's)
    sage_husa_b: float = 0.98              # fading factor b (paper and robust)
    sage_husa_first_k: int = 0             # paper: first k of d_k (0 = literal, d_0 = 1)
    r_floor: float = 0.1                   # robust: adapted R bounds (ratio to nominal)
    r_ceiling: float = 100.0
    gate_prob: float = 0.9999              # robust: chi-square gate probability per group
    max_master_age_s: float = 0.5          # master older than this (vs the stern) is skipped
    max_extrapolation_s: float = 0.05      # master newer than the stern by up to this is ok
    history: int = 512                     # stern solution samples kept for interpolation

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"AlignmentConfig.{name}: {why} (got {getattr(self, name)!r})")
        if self.filter not in kalman.FILTERS:
            bad("filter", f"must be one of {kalman.FILTERS}")
        if self.h_variant not in meas.H_VARIANTS:
            bad("h_variant", f"must be one of {meas.H_VARIANTS}")
        if self.rate_source not in RATE_SOURCES:
            bad("rate_source", f"must be one of {RATE_SOURCES}")
        for name in ("lever_arm", "mounting"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                bad(name, "must be 3 finite numbers")
            setattr(self, name, v)
        if max(abs(x) for x in self.lever_arm) > LEVER_ARM_MAX_M:
            bad("lever_arm", f"components must be within +-{LEVER_ARM_MAX_M:g} m")
        for name in ("lever_arm_sigma", "mounting_sigma", "update_period_s", "master_vel_sigma",
                     "master_att_sigma", "master_heading_sigma", "delay_sigma", "flexure_sigma",
                     "flexure_beta", "init_vel_sigma", "max_master_age_s", "r_ceiling",
                     "bias_model_tau_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                bad(name, "must be a finite number > 0")
        if self.master_period_s is not None and not (
                isinstance(self.master_period_s, (int, float)) and 0.0 < self.master_period_s <= 1.0):
            bad("master_period_s", "must be None or within (0, 1] s")
        if not 0.005 <= self.update_period_s <= 2.0:
            bad("update_period_s", "must be within [0.005, 2] s")
        if not 0.0 < self.sage_husa_b < 1.0:
            bad("sage_husa_b", "must be in (0, 1)")
        if not (isinstance(self.sage_husa_first_k, int) and self.sage_husa_first_k >= 0):
            bad("sage_husa_first_k", "must be an integer >= 0")
        if not 0.0 < self.r_floor <= 1.0 <= self.r_ceiling:
            bad("r_floor", "need 0 < r_floor <= 1 <= r_ceiling")
        if not 0.5 < self.gate_prob < 1.0:
            bad("gate_prob", "must be in (0.5, 1)")
        if not math.isfinite(self.delay) or abs(self.delay) > DELAY_MAX_S:
            bad("delay", f"must be within +-{DELAY_MAX_S:g} s")
        if not 0.0 <= self.max_extrapolation_s <= 0.5:
            bad("max_extrapolation_s", "must be within [0, 0.5] s")
        if int(self.history) < 16:
            bad("history", "must be >= 16")
        if not isinstance(self.imu, ImuNoise):
            bad("imu", "must be an ImuNoise")

    @classmethod
    def from_firmware(cls, a, rates, grade: str | None = None, *, thresholds) -> "AlignmentConfig":
        """From :class:`firmware_py.config.AlignmentSection`, ``RatesSection`` and
        ``ThresholdsSection`` (its ``max_master_age_s`` is the engine's too: one configured value
        for the loop's stale gate and the engine's age check); ``grade``: the preset the loop
        identified for ``imu_grade = "adaptive"`` (firmware_py/grade_id.py). Without one (a tool
        building an engine with no samples seen) "adaptive" is the mid class."""
        grade = grade if grade is not None else a.imu_grade
        imu = _default_imu() if grade == ADAPTIVE_GRADE else imu_preset(grade)
        return cls(filter=a.filter, h_variant=a.h_variant, rate_source=a.rate_source,
                   lever_arm=tuple(a.lever_arm_m), lever_arm_sigma=a.lever_arm_sigma_m,
                   mounting=tuple(a.mounting_rad), mounting_sigma=radians(a.mounting_sigma_deg),
                   # the block switches have the same names on both sides (state_blocks.BLOCKS)
                   **{sw: getattr(a, sw) for sw in BLOCK_SWITCHES},
                   update_period_s=1.0 / rates.filter_hz, master_period_s=1.0 / rates.master_hz,
                   imu=imu,
                   master_vel_sigma=a.master_vel_sigma_mps,
                   master_att_sigma=radians(a.master_att_sigma_deg),
                   master_heading_sigma=radians(a.master_heading_sigma_deg),
                   delay=a.delay_s, delay_sigma=a.delay_sigma_s,
                   flexure_sigma=radians(a.flexure_sigma_arcmin / 60.0),
                   # 2nd-order Markov: beta = 2.146 / correlation time
                   flexure_beta=2.146 / a.flexure_tau_s,
                   adaptive_flexure=a.adaptive_flexure,
                   increment_check=a.increment_check,
                   max_master_age_s=thresholds.max_master_age_s)
