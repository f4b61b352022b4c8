"""Typed data sets carried by protocol v1 (``dbc/shipatt_v1.dbc``).

SI units inside: angles rad, angular rates rad/s, specific force m/s^2, velocity m/s, lengths m,
times of validity integer microseconds in the ship's shared time base (GNSS/PPS), durations s.
Degrees, dB and the wire's modulo-2^n times exist only on the bus (see ``codec.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

_DEG = math.pi / 180.0
ZERO3 = (0.0, 0.0, 0.0)


class Mode(IntEnum):
    """Stern unit mode (``STERN_TIME.MODE``)."""
    WAITING = 0     # no usable IMU and master data yet; outputs invalid
    COARSE = 1      # attitude initialised from the master and the configured mounting
    FINE = 2        # transfer alignment running, accuracy not yet within thresholds
    ALIGNED = 3     # 1-sigma attitude accuracy within the configured thresholds
    COASTING = 4    # master data lost: free inertial on the stern IMU
    FAULT = 5       # IMU data missing or faulty; outputs invalid


class MasterMode(IntEnum):
    """Bow master INS mode (``MASTER_TIME.MASTER_MODE``)."""
    INVALID = 0
    ALIGNING = 1
    NAVIGATION = 2
    DEGRADED = 3    # navigating without full aiding (e.g. GNSS outage); data usable with its sigmas


class SternStatus(IntFlag):
    """Stern unit status bits (``STERN_TIME.STATUS_*``; bit n of the 16-bit status field)."""
    ALIGNED = 1 << 0            # mode ALIGNED: accuracy within thresholds
    MASTER_OK = 1 << 1          # a valid master set arrived within the master timeout
    IMU_OK = 1 << 2             # IMU samples arrive at the expected rate without fault flag
    COASTING = 1 << 3           # no master aiding, free inertial
    FAULT = 1 << 4              # internal or IMU fault: outputs must not be used
    OVERRUN = 1 << 5            # processing overran its deadline at least once recently
    FRAME_ERRORS = 1 << 6       # at least one received frame was rejected recently
    WARM_START = 1 << 7         # filter started from stored biases/mounting instead of cold
    IMU_SATURATED = 1 << 8      # the IMU reported gyro or accel saturation recently
    UPDATE_REJECTED = 1 << 9    # a filter measurement update was rejected by the innovation gate recently
    TIME_INVALID = 1 << 10      # the shared time base is not (or no longer) trusted
    INCONSISTENT = 1 << 11      # v1.1: windowed NIS outside its bounds (sigma widened, ALIGNED clear)
    # bits 12..15 of the status field carry RP_INTEGRITY and HEADING_INTEGRITY (v1.1)


class Integrity(IntEnum):
    """Per-channel integrity on the wire (STERN_TIME.RP_INTEGRITY / HEADING_INTEGRITY, v1.1).
    0 is what a v1.0 unit sends (the bits were reserved), so a v1.1 receiver never reads GOOD from
    a unit that does not report it."""
    NOT_REPORTED = 0
    GOOD = 1            # sigma within the degraded limit and the filter consistent
    DEGRADED = 2        # usable with the reported sigma: sigma above the degraded limit, or inconsistent
    INVALID = 3         # sigma above the validity limit or not finite: do not use


class Reject(IntEnum):
    """Why a received frame or data set was rejected (counted per reason in DIAG_FRAME_ERRORS_*)."""
    UNKNOWN_ID = 1      # CAN id not in the protocol
    DLC = 2             # payload length is not 8
    CRC = 3             # E2E CRC mismatch: corrupted frame, or a frame sent under the wrong id
    COUNTER = 4         # alive counter repeated (stuck sender or duplicated frame)
    RANGE = 5           # a signal outside its DBC [min|max] plausibility range
    INCOMPLETE = 6      # a multi-frame set abandoned or mixed (counted once per set)
    STALE = 7           # set by the loop: time of validity too old
    TIME = 8            # set by the loop: time of validity in the future / inconsistent


@dataclass(slots=True)
class ImuSample:
    """Stern MEMS IMU sample (IMU_GYRO + IMU_ACCEL + IMU_TIME)."""
    tov_us: int                                 # end of the sample interval
    gyro: tuple[float, float, float]            # rad/s, body RFU, mean over the interval
    accel: tuple[float, float, float]           # m/s^2 specific force, body RFU
    temp_c: float = 25.0
    gyro_sat: bool = False
    accel_sat: bool = False
    fault: bool = False
    sample_count: int = 0                       # sensor sample counter (mod 32 on the wire)


@dataclass(slots=True)
class MasterNav:
    """Bow master navigation data (MASTER_TIME/VEL/ATT/HEADING/RATE)."""
    tov_us: int
    vel_enu: tuple[float, float, float]         # m/s, ENU
    roll: float                                 # rad
    pitch: float                                # rad
    heading: float                              # rad, [0, 2*pi)
    rate_body: tuple[float, float, float]       # rad/s, master body RFU
    mode: MasterMode = MasterMode.NAVIGATION
    att_valid: bool = True
    vel_valid: bool = True
    rate_valid: bool = True
    pos_valid: bool = True
    roll_pitch_sigma: float = 0.01 * _DEG       # rad, 1 sigma (wire saturates at 0.255 deg)
    heading_sigma: float = 0.03 * _DEG          # rad, 1 sigma (wire saturates at 0.255 deg)
    vel_sigma: float = 0.05                     # m/s, 1 sigma (wire saturates at 0.51 m/s)


@dataclass(slots=True)
class MasterPosition:
    """Bow master position (MASTER_POS_LAT + MASTER_POS_LON), WGS-84."""
    lat: float                                  # rad
    lon: float                                  # rad
    height: float                               # m, ellipsoidal
    pos_sigma: float = 1.0                      # m, 1 sigma horizontal (wire saturates at 25.5 m)


@dataclass(slots=True)
class SternOutput:
    """Corrected stern attitude to the receiver (STERN_ATTITUDE + STERN_TIME + STERN_RATE)."""
    tov_us: int
    roll: float                                 # rad
    pitch: float                                # rad
    heading: float                              # rad, [0, 2*pi)
    rate_body: tuple[float, float, float]       # rad/s, stern body RFU
    mode: Mode
    status: SternStatus
    att_valid: bool
    rp_integrity: Integrity = Integrity.NOT_REPORTED        # v1.1 (0 from a v1.0 unit)
    heading_integrity: Integrity = Integrity.NOT_REPORTED


@dataclass(slots=True)
class SternAccuracy:
    """1-sigma attitude accuracy (STERN_ACCURACY), rad; the wire saturates at 6.5535 deg."""
    roll_sigma: float
    pitch_sigma: float
    heading_sigma: float


def _no_errors() -> dict[Reject, int]:
    return {r: 0 for r in Reject}


@dataclass(slots=True)
class Diagnostics:
    """Low-rate diagnostics (DIAG_*). Counters are cumulative; the wire carries them modulo 2^bits."""
    gyro_bias: tuple[float, float, float] = ZERO3       # rad/s, stern body RFU
    accel_bias: tuple[float, float, float] = ZERO3      # m/s^2, stern body RFU
    lever_arm: tuple[float, float, float] = ZERO3       # m, stern IMU relative to the master, master body RFU
    mounting: tuple[float, float, float] = ZERO3        # rad (roll, pitch, heading) of stern body vs master body
    nis_vel: float = 0.0                                # normalized innovation squared, velocity update
    nis_att: float = 0.0                                # normalized innovation squared, attitude update
    r_ratio_vel: float = 1.0                            # adaptive R / configured R (linear; dB on the wire)
    r_ratio_att: float = 1.0
    rejected_updates: int = 0
    overruns: int = 0
    late_ticks: int = 0
    loop_load: float = 0.0                              # fraction of one core
    max_tick_time: float = 0.0                          # s
    time_delay: float = 0.0                             # s, estimated master-to-stern data delay
    frame_errors: dict[Reject, int] = field(default_factory=_no_errors)
    lost_frames: int = 0                                # frames lost (alive counter skips), cumulative
    master_age_drift: float = 0.0                       # s, the master's age on arrival since its reference (v1.1)


@dataclass(slots=True)
class DiagSigma:
    """What the filter knows about its estimates (DIAG_*_SIGMA, DIAG_OBSERVABILITY; protocol v1.1).

    1-sigma of the DIAG estimates in their units and frames, and the observability: the fraction of
    a state's prior variance still left (``P / P_prior``, ratio; 1 = nothing learned). A block the
    configuration does not estimate carries its configured prior sigma and 1.0 left."""
    gyro_bias: tuple[float, float, float] = ZERO3       # rad/s, stern body RFU
    accel_bias: tuple[float, float, float] = ZERO3      # m/s^2, stern body RFU
    lever_arm: tuple[float, float, float] = ZERO3       # m, master body RFU
    mounting: tuple[float, float, float] = ZERO3        # rad (roll, pitch, heading)
    accel_bias_left: tuple[float, float] = (1.0, 1.0)   # accelerometer bias x, y: roll, pitch against it
    gyro_bias_z_left: float = 1.0                       # gyro bias z: heading against it
