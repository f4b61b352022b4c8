"""Sensor error models: stern MEMS IMU grades, the bow master INS output, the CAN transport.

All randomness comes from the ``numpy.random.Generator`` passed in (seeded by the caller).

IMU model per axis (gyro and accelerometer alike), on the mean value over each sample interval:

    y = (I + diag(scale) + misalign) x + b_on + b_m(t) + n,   n ~ N(0, (N_white^2) / dt)

``b_on`` turn-on bias (constant per run), ``b_m`` 1st-order Gauss-Markov bias instability (std =
the datasheet bias instability, correlation time ``bias_tau_s``), ``N_white`` the angle/velocity
random walk in rad/sqrt(s) or m/s/sqrt(s). Then the sensor's own quantization (on the increment,
with the residual carried over like a delta-angle register) and saturation at the range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.signal

DEG = math.pi / 180.0
DPH = DEG / 3600.0                 # deg/h in rad/s
ARW_UNIT = DEG / 60.0              # deg/sqrt(h) in rad/sqrt(s)
VRW_UNIT = 1.0 / 60.0              # m/s/sqrt(h) in m/s/sqrt(s)
G0 = 9.80665
UG = 1e-6 * G0


@dataclass
class SensorAxisGrade:
    """Error parameters of a triad (SI: rad/s or m/s^2)."""
    turn_on_bias: float            # 1-sigma, per axis
    bias_instability: float        # 1-sigma of the Markov bias
    bias_tau_s: float              # Markov correlation time
    white: float                   # ARW (rad/sqrt(s)) or VRW (m/s/sqrt(s))
    scale_factor: float            # 1-sigma, fraction
    misalignment: float            # 1-sigma per off-diagonal element (symmetric: axis
                                   # non-orthogonality), rad
    quantization: float            # LSB of the sensor output, rad/s or m/s^2 (0 = none)
    range: float                   # saturation, rad/s or m/s^2


@dataclass
class ImuGrade:
    name: str
    gyro: SensorAxisGrade
    accel: SensorAxisGrade


# Gyro bias instability and ARW of the two ADIS classes are datasheet numbers (Analog Devices
# ADIS16465 / ADIS16470 data sheets); accelerometer instability and VRW likewise. Turn-on bias,
# scale factor and misalignment are assumed 1-sigma values inside the datasheet limits. The
# quantization is the 32-bit output register (16-bit LSB / 2^16). See docs/simulator.md.
IMU_GRADES: dict[str, ImuGrade] = {
    "adis16465": ImuGrade(
        "adis16465",
        SensorAxisGrade(turn_on_bias=0.05 * DEG, bias_instability=2.0 * DPH, bias_tau_s=300.0,
                        white=0.15 * ARW_UNIT, scale_factor=1e-3, misalignment=0.05 * DEG,
                        quantization=0.00625 * DEG / 65536, range=125.0 * DEG),
        SensorAxisGrade(turn_on_bias=2e-3 * G0, bias_instability=3.6 * UG, bias_tau_s=300.0,
                        white=0.012 * VRW_UNIT, scale_factor=1e-3, misalignment=0.035 * DEG,
                        quantization=0.25e-3 * G0 / 65536, range=8.0 * G0)),
    "adis16470": ImuGrade(
        "adis16470",
        SensorAxisGrade(turn_on_bias=0.2 * DEG, bias_instability=8.0 * DPH, bias_tau_s=300.0,
                        white=0.34 * ARW_UNIT, scale_factor=3e-3, misalignment=0.1 * DEG,
                        quantization=0.1 * DEG / 65536, range=2000.0 * DEG),
        SensorAxisGrade(turn_on_bias=5e-3 * G0, bias_instability=13.0 * UG, bias_tau_s=300.0,
                        white=0.037 * VRW_UNIT, scale_factor=3e-3, misalignment=0.1 * DEG,
                        quantization=1.25e-3 * G0 / 65536, range=40.0 * G0)),
    "consumer": ImuGrade(
        "consumer",
        SensorAxisGrade(turn_on_bias=1.0 * DEG, bias_instability=20.0 * DPH, bias_tau_s=100.0,
                        white=0.6 * ARW_UNIT, scale_factor=1e-2, misalignment=0.5 * DEG,
                        quantization=500.0 * DEG / 32768, range=500.0 * DEG),
        SensorAxisGrade(turn_on_bias=30e-3 * G0, bias_instability=100.0 * UG, bias_tau_s=100.0,
                        white=0.09 * VRW_UNIT, scale_factor=1e-2, misalignment=0.5 * DEG,
                        quantization=8.0 * G0 / 32768, range=8.0 * G0)),
    # error-free sensor (exactness tests, debugging)
    "ideal": ImuGrade(
        "ideal",
        SensorAxisGrade(0.0, 0.0, 300.0, 0.0, 0.0, 0.0, 0.0, 1e9),
        SensorAxisGrade(0.0, 0.0, 300.0, 0.0, 0.0, 0.0, 0.0, 1e9)),
}


def get_imu_grade(name: str) -> ImuGrade:
    try:
        return IMU_GRADES[name]
    except KeyError:
        raise ValueError(f"unknown IMU grade {name!r}; known: {', '.join(IMU_GRADES)}") from None


@dataclass
class TriadErrors:
    """Realized errors of one triad (truth output)."""
    turn_on_bias: np.ndarray       # (3,)
    bias: np.ndarray               # (N, 3) total bias (turn-on + Markov) per sample
    matrix: np.ndarray             # (3, 3) I + scale + misalignment
    saturated: np.ndarray          # (N,) bool


def markov1(n: int, sigma: float, tau_s: float, dt: float, rng: np.random.Generator, dims: int = 3):
    """Stationary 1st-order Gauss-Markov samples (n, dims), exact discretization."""
    if sigma == 0.0:
        return np.zeros((n, dims))
    phi = math.exp(-dt / tau_s)
    e = rng.standard_normal((n, dims))
    e[0] *= sigma                               # stationary start
    e[1:] *= sigma * math.sqrt(1.0 - phi * phi)
    return scipy.signal.lfilter([1.0], [1.0, -phi], e, axis=0)


def quantize_increments(inc: np.ndarray, lsb_times_dt: float) -> np.ndarray:
    """Quantize increments with the residual carried over (sum stays within one LSB of truth)."""
    if lsb_times_dt <= 0.0:
        return inc
    cum = np.cumsum(inc, axis=0) / lsb_times_dt
    q = np.round(cum)
    return np.diff(np.concatenate([np.zeros((1,) + inc.shape[1:]), q]), axis=0) * lsb_times_dt


def corrupt_triad(mean_true: np.ndarray, grade: SensorAxisGrade, dt: float,
                  rng: np.random.Generator):
    """Measured mean values (N, 3) and the realized errors, from true mean values over dt."""
    n = len(mean_true)
    b_on = rng.standard_normal(3) * grade.turn_on_bias
    b_m = markov1(n, grade.bias_instability, grade.bias_tau_s, dt, rng)
    mat = np.eye(3) + np.diag(rng.standard_normal(3) * grade.scale_factor)
    # non-orthogonality only (symmetric): an antisymmetric part would be a rotation of the whole
    # triad against the case, i.e. mounting misalignment, which the scenario models separately
    off = np.triu(rng.standard_normal((3, 3)) * grade.misalignment, 1)
    mat += off + off.T
    noise = rng.standard_normal((n, 3)) * (grade.white / math.sqrt(dt))
    bias = b_on + b_m
    y = mean_true @ mat.T + bias + noise
    y = quantize_increments(y * dt, grade.quantization * dt) / dt
    sat = np.any(np.abs(y) > grade.range, axis=1)
    y = np.clip(y, -grade.range, grade.range)
    return y, TriadErrors(b_on, bias, mat, sat)


# --------------------------------------------------------------------------- master

@dataclass
class MasterParams:
    """Bow master INS output model (navigation grade).

    White noise on each output, plus a slow 1st-order Markov attitude error; ``latency_s`` is the
    delay from measurement time (TOV) to the frames leaving the master.
    """
    att_noise_rad: float = 0.005 * DEG
    heading_noise_rad: float = 0.005 * DEG
    att_slow_sigma_rad: float = 0.003 * DEG
    heading_slow_sigma_rad: float = 0.01 * DEG
    att_slow_tau_s: float = 600.0
    vel_noise_mps: float = 0.02
    rate_noise_rps: float = 0.01 * DEG
    pos_noise_m: float = 0.5
    latency_s: float = 0.010
    mode: int = 2                   # firmware_py.frames.MasterMode.NAVIGATION


@dataclass
class MasterErrors:
    att_err: np.ndarray            # (N, 3) roll, pitch, heading error (output - truth), rad
    vel_err: np.ndarray            # (N, 3)


def master_errors(n: int, p: MasterParams, dt: float, rng: np.random.Generator) -> MasterErrors:
    slow = markov1(n, 1.0, p.att_slow_tau_s, dt, rng)
    slow *= np.array([p.att_slow_sigma_rad, p.att_slow_sigma_rad, p.heading_slow_sigma_rad])
    white = rng.standard_normal((n, 3)) * np.array([p.att_noise_rad, p.att_noise_rad,
                                                    p.heading_noise_rad])
    vel = rng.standard_normal((n, 3)) * p.vel_noise_mps
    return MasterErrors(slow + white, vel)


# --------------------------------------------------------------------------- transport

@dataclass
class Dropout:
    """Master silent (no frames at all) from ``t0_s`` for ``duration_s``."""
    t0_s: float
    duration_s: float


@dataclass
class TransportParams:
    """CAN transport between the devices and the stern unit.

    Arrival = send time + ``*_latency_s`` + U(0, ``*_jitter_s``) per data set + ``frame_time_s``
    per frame position in the set (frames of a set are sent back to back). ``frame_loss``: each
    frame independently lost with this probability. ``clock_offset_us``: master clock minus ship
    (stern) clock; master TOVs are stamped on the master clock.
    """
    imu_latency_s: float = 0.0003
    imu_jitter_s: float = 0.0003
    master_bus_latency_s: float = 0.0005
    master_jitter_s: float = 0.001
    frame_time_s: float = 0.00025       # one 8-byte frame at 500 kbit/s incl. stuffing
    frame_loss: float = 0.0
    clock_offset_us: int = 0
    dropouts: list[Dropout] = field(default_factory=list)


# --------------------------------------------------------------------------- widened model
# Opt-in (``Scenario.sensor_model = "widened"``): errors the filter does NOT model, to test whether
# its sigma stays honest on data it was not designed for (issue 13). The datasheet model above is
# untouched, so every existing scenario keeps producing the same bytes.

SENSOR_MODELS = ("datasheet", "widened")


@dataclass
class WidenedTriad:
    """Extra error terms of one triad, beyond :class:`SensorAxisGrade` (SI units).

    ``turn_on_bias`` is the datasheet-class limit: each axis draws its magnitude uniformly in
    ``turn_on_factor`` x the limit with a random sign (at and beyond the limit, never a benign
    1-sigma draw). ``misalignment`` is the 1-sigma of each of the six off-diagonal elements drawn
    independently (full 3x3, not only the symmetric part). ``scale_factor`` per axis 1-sigma,
    ``scale_asymmetry`` 1-sigma of the difference between positive and negative input scale.
    ``bias_tempco`` 1-sigma bias change per kelvin; ``g_sensitivity`` (gyro only) 1-sigma of each
    element of the 3x3 linear-g matrix, rad/s per m/s^2.
    """
    turn_on_bias: float
    scale_factor: float
    misalignment: float
    scale_asymmetry: float
    bias_tempco: float
    g_sensitivity: float = 0.0


@dataclass
class WidenedGrade:
    gyro: WidenedTriad
    accel: WidenedTriad
    triad_rotation_rad: float       # 1-sigma per axis of the accel triad's rotation vs the gyro triad
    turn_on_factor: tuple[float, float] = (1.0, 1.5)
    warmup_k: float = 8.0           # case temperature rise over the run, K (self heating)
    warmup_tau_s: float = 300.0


MG = 1e-3 * G0
PPM = 1e-6
DPS = DEG                           # deg/s in rad/s

# Magnitudes: the grade's datasheet-class limits (ADIS16465-1 / ADIS16470 data sheets give bias
# repeatability, scale, misalignment, linear-g and tempco limits of this order); consumer values
# from the measured field case (10 mg, 3000 ppm, 0.3 deg per element). The ADIS16465
# accelerometer's turn-on limit is the real recording of such a unit (3-7 mg per axis;
# 4 mg x turn_on_factor draws 4-6 mg), twice the preset's 2 mg prior. Assumed, not per-unit
# measurements; see docs/simulator.md.
WIDENED_GRADES: dict[str, WidenedGrade] = {
    "adis16465": WidenedGrade(
        WidenedTriad(turn_on_bias=0.1 * DPS, scale_factor=1e-3, misalignment=0.05 * DEG,
                     scale_asymmetry=300 * PPM, bias_tempco=0.001 * DPS,
                     g_sensitivity=0.005 * DPS / G0),
        WidenedTriad(turn_on_bias=4 * MG, scale_factor=1e-3, misalignment=0.05 * DEG,
                     scale_asymmetry=300 * PPM, bias_tempco=0.01 * MG),
        triad_rotation_rad=0.05 * DEG),
    "adis16470": WidenedGrade(
        WidenedTriad(turn_on_bias=0.2 * DPS, scale_factor=3e-3, misalignment=0.1 * DEG,
                     scale_asymmetry=1000 * PPM, bias_tempco=0.002 * DPS,
                     g_sensitivity=0.01 * DPS / G0),
        WidenedTriad(turn_on_bias=5 * MG, scale_factor=3e-3, misalignment=0.1 * DEG,
                     scale_asymmetry=1000 * PPM, bias_tempco=0.05 * MG),
        triad_rotation_rad=0.1 * DEG),
    "consumer": WidenedGrade(
        WidenedTriad(turn_on_bias=1.0 * DPS, scale_factor=3000 * PPM, misalignment=0.3 * DEG,
                     scale_asymmetry=1000 * PPM, bias_tempco=0.01 * DPS,
                     g_sensitivity=0.1 * DPS / G0),
        WidenedTriad(turn_on_bias=10 * MG, scale_factor=3000 * PPM, misalignment=0.3 * DEG,
                     scale_asymmetry=1000 * PPM, bias_tempco=0.2 * MG),
        triad_rotation_rad=0.3 * DEG),
}


def get_widened_grade(name: str) -> WidenedGrade:
    try:
        return WIDENED_GRADES[name]
    except KeyError:
        raise ValueError(f"no widened sensor model for IMU grade {name!r}; known: "
                         f"{', '.join(WIDENED_GRADES)}") from None


def rotation_matrix(rv: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([rv x]) (Rodrigues)."""
    a = float(np.linalg.norm(rv))
    k = np.array([[0.0, -rv[2], rv[1]], [rv[2], 0.0, -rv[0]], [-rv[1], rv[0], 0.0]])
    if a < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + math.sin(a) / a * k + (1.0 - math.cos(a)) / (a * a) * (k @ k)


def warmup_temperature(t_s: np.ndarray, w: WidenedGrade) -> np.ndarray:
    """Case temperature rise above the turn-on temperature, K (first-order self-heating)."""
    return w.warmup_k * (1.0 - np.exp(-t_s / w.warmup_tau_s))


@dataclass
class ThermalStep:
    """A change of the surroundings during the run (sun on the radome, a hatch opened, the air
    conditioning failing): the case temperature approaches ``k`` kelvin more, first order with
    ``tau_s``, from ``at_s`` on. Only the widened model turns temperature into bias."""
    k: float = 0.0
    at_s: float = 0.0
    tau_s: float = 120.0

    def validate(self) -> None:
        if not (math.isfinite(self.k) and math.isfinite(self.at_s) and self.at_s >= 0.0):
            raise ValueError(f"thermal_step: k and at_s must be finite, at_s >= 0 (got {self})")
        if not (math.isfinite(self.tau_s) and self.tau_s > 0.0):
            raise ValueError(f"thermal_step.tau_s must be > 0 s, got {self.tau_s!r}")


@dataclass
class VibrationLine:
    """Structural vibration of the hull at the unit: one line of the spectrum (the propeller's
    blade rate, the engine's firing rate or a harmonic). Every axis vibrates at ``freq_hz`` with
    its own random phase: linear velocity amplitude ``velocity_m_s`` (the figure ISO 6954 limits
    on board: a few mm/s) and angular amplitude ``angle_rad``. The master at the bow does not share it."""
    freq_hz: float
    velocity_m_s: float
    angle_rad: float = 0.0

    def validate(self) -> None:
        if not (math.isfinite(self.freq_hz) and self.freq_hz > 0.0):
            raise ValueError(f"hull_vibration.freq_hz must be > 0 Hz, got {self.freq_hz!r}")
        if not (math.isfinite(self.velocity_m_s) and math.isfinite(self.angle_rad)
                and self.velocity_m_s >= 0.0 and self.angle_rad >= 0.0):
            raise ValueError(f"hull_vibration: amplitudes must be finite and >= 0 (got {self})")


def vibration_increments(t_s: np.ndarray, lines: list[VibrationLine], rng: np.random.Generator):
    """(angle increments, velocity increments), (n-1, 3) each, over the sample intervals of
    ``t_s`` (n,): the exact integrals of the vibration's rate and specific force, so increment
    and rate outputs see the same vibration. Its angle (at most ``angle_rad``, thousandths of a
    degree) and displacement (micrometres) are left out of the truth: below what the scoring
    resolves."""
    dth = np.zeros((len(t_s) - 1, 3))
    dv = np.zeros((len(t_s) - 1, 3))
    for line in lines:
        w = 2.0 * math.pi * line.freq_hz
        ph = rng.uniform(0.0, 2.0 * math.pi, (2, 3))
        # rate = a w cos(w t + ph): its integral over [t0, t1] is a (sin(w t1 + ph) - sin(w t0 + ph))
        dth += line.angle_rad * np.diff(np.sin(w * t_s[:, None] + ph[0]), axis=0)
        dv += line.velocity_m_s * np.diff(np.sin(w * t_s[:, None] + ph[1]), axis=0)
    return dth, dv


def case_temperature_rise(t_s: np.ndarray, w: WidenedGrade, step: ThermalStep) -> np.ndarray:
    """Case temperature above the turn-on temperature, K: the warm-up plus the step, if any."""
    rise = warmup_temperature(t_s, w)
    if step.k != 0.0:
        after = np.maximum(t_s - step.at_s, 0.0)
        rise = rise + step.k * (1.0 - np.exp(-after / step.tau_s))
    return rise


def corrupt_triad_widened(mean_true: np.ndarray, grade: SensorAxisGrade, wide: WidenedTriad,
                          w: WidenedGrade, dt: float, rng: np.random.Generator,
                          rotation: np.ndarray | None = None,
                          specific_force: np.ndarray | None = None,
                          temp_rise: np.ndarray | None = None):
    """Measured mean values (N, 3) and realized errors under the widened model.

        y = M (R x) + A |R x| + b_on + b_m(t) + k_T dT(t) + G f + n

    ``R`` a small rotation of the triad (accel vs gyro), ``M = I + diag(s) + full off-diagonal``,
    ``A = diag(asym) / 2`` (scale differs by ``asym`` between positive and negative inputs),
    ``G`` the gyro linear-g matrix applied to the true specific force ``f``; then the grade's
    quantization and saturation as in :func:`corrupt_triad`. Noise and bias instability are the
    datasheet grade's. ``temp_rise`` (N,) is ``dT(t)``, K (default: the warm-up alone).
    """
    n = len(mean_true)
    lo, hi = w.turn_on_factor
    b_on = rng.uniform(lo, hi, 3) * rng.choice([-1.0, 1.0], 3) * wide.turn_on_bias
    b_m = markov1(n, grade.bias_instability, grade.bias_tau_s, dt, rng)
    mat = np.eye(3) + np.diag(rng.standard_normal(3) * wide.scale_factor)
    off = rng.standard_normal((3, 3)) * wide.misalignment
    np.fill_diagonal(off, 0.0)
    mat = mat + off
    if rotation is not None:
        mat = mat @ rotation
    asym = rng.standard_normal(3) * wide.scale_asymmetry
    tempco = rng.standard_normal(3) * wide.bias_tempco
    gsens = rng.standard_normal((3, 3)) * wide.g_sensitivity
    if temp_rise is None:
        temp_rise = warmup_temperature(np.arange(1, n + 1) * dt, w)
    x = mean_true @ mat.T
    y = x + 0.5 * asym * np.abs(x)
    bias = b_on + b_m + np.outer(temp_rise, tempco)
    if specific_force is not None and wide.g_sensitivity > 0.0:
        bias = bias + specific_force @ gsens.T
    y = y + bias + rng.standard_normal((n, 3)) * (grade.white / math.sqrt(dt))
    y = quantize_increments(y * dt, grade.quantization * dt) / dt
    sat = np.any(np.abs(y) > grade.range, axis=1)
    y = np.clip(y, -grade.range, grade.range)
    return y, TriadErrors(b_on, bias, mat, sat)


def corrupt_imu_widened(gyro_true: np.ndarray, accel_true: np.ndarray, grade: ImuGrade,
                        grade_name: str, dt: float, rng: np.random.Generator,
                        temp_rise: np.ndarray | None = None):
    """Both triads under the widened model: ((gyro, gerr), (accel, aerr)); ``temp_rise`` as in
    :func:`corrupt_triad_widened` (both triads share the case temperature)."""
    w = get_widened_grade(grade_name)
    rot = rotation_matrix(rng.standard_normal(3) * w.triad_rotation_rad)
    g = corrupt_triad_widened(gyro_true, grade.gyro, w.gyro, w, dt, rng,
                              specific_force=accel_true, temp_rise=temp_rise)
    a = corrupt_triad_widened(accel_true, grade.accel, w.accel, w, dt, rng, rotation=rot,
                              temp_rise=temp_rise)
    return g, a
