"""Values the alignment engine takes and gives: master measurement, update result, estimates and
the solution snapshot the firmware loop reads once per output."""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple


@dataclass(slots=True)
class MasterMeasurement:
    tov_us: int                 # time of validity, us
    vel_enu: tuple              # m/s
    roll: float                 # rad
    pitch: float
    heading: float
    rate_body: tuple | None     # master body rate w_ib^m, rad/s (RFU); None: use the stern gyro
    vel_sigma: float | None = None
    att_sigma: float | None = None
    heading_sigma: float | None = None


NO_WIDENING = (1.0, 1.0, 1.0)      # per-channel sigma factors that change nothing
NO_DRAG = (0.0, 0.0, 0.0)          # per-channel added variances that change nothing


@dataclass(slots=True)
class UpdateResult:
    t_us: int                   # comparison instant (tov - delay estimate)
    innovation: tuple           # (vE, vN, vU, att x, y, z): m/s, rad
    nis_vel: float
    nis_att: float
    accepted_vel: bool
    accepted_att: bool
    r_ratio: tuple              # adapted R / nominal R per channel
    healthy: bool
    # the flexure states' spread over the level this filter run started with, the largest axis
    # (firmware_py/flexure_level.py; 1: as modelled)
    flexure_mismatch: float = 1.0
    # the mounting's estimate-increment check, (roll, pitch, heading) sigma factors
    # (firmware_py/increment_check.py; 1: the estimate moves as its variance allows)
    increment_factor: tuple = NO_WIDENING
    # and the variance it adds, (roll, pitch, heading) rad^2: how far the mounting was dragged
    # beyond its variance over the last windows
    drag_var: tuple = NO_DRAG

    @property
    def accepted(self) -> bool:
        return self.accepted_vel and self.accepted_att


@dataclass(slots=True)
class Estimates:
    gyro_bias: tuple            # rad/s, body
    accel_bias: tuple           # m/s^2, body
    lever_arm: tuple            # m, master body
    mounting: tuple             # (roll, pitch, heading), rad
    delay: float                # s
    nis_vel: float
    nis_att: float
    r_ratio_vel: float          # mean adapted/nominal R ratio of the 3 velocity channels
    r_ratio_att: float
    rejected_updates: int       # measurement groups rejected by the chi-square gate
    updates: int
    faults: int
    r_ratio: tuple = (1.0,) * 6 # per channel
    gyro_scale: tuple = (0.0,) * 6   # s_x, s_y, s_z, m_xy, m_xz, m_yz
    accel_scale: tuple = (0.0,) * 6  # the same for the accelerometers


class Solution(NamedTuple):
    """What the loop needs from the engine for one output, taken at once
    (:meth:`firmware_py.alignment.TransferAlignment.solution`). A NamedTuple: immutable and
    cheap to make (one per output, 100 Hz; a frozen dataclass costs ~1 us more)."""
    attitude: tuple             # corrected stern (roll, pitch, heading), rad, at the asked time
    rate: tuple                 # bias-corrected stern body rate of the last IMU sample, rad/s
    sigma: tuple                # 1-sigma (roll, pitch, heading), rad
    healthy: bool               # False for the step that found a fault (safe restart)
