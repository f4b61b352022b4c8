"""IMU grade identification from the unit's own samples (``imu_grade = "adaptive"``, issue 13).

The filter's worst failure on an unknown unit is a model narrower than the hardware (a consumer
part run with an ADIS preset: certain in the directions the motion does not observe), and its
costliest on a good unit is a model wider than needed (the grade-free prior: 2-6x the error in
calm water). The white-noise density of the samples is measurable in a few seconds and separates
the grades by factors of 2-3 (ARW 0.15 / 0.34 / 0.8 deg/sqrt(h), VRW 0.012 / 0.037 / 0.1
m/s/sqrt(h)); the turn-on errors are not measurable before the filter runs, so the identified
class's preset (its noise *and* its priors) is what the filter starts with. The honest-sigma
machinery (firmware_py/consistency.py, integrity.py) covers a unit whose turn-on errors exceed
its class by the field figures, and the grade check (firmware_py/grade_check.py) overrules the
class once the filter finds them far beyond it (a quiet part that is not calibrated;
docs/consistency.md says what each costs).

Estimator: the noise floor of each axis's spectrum. The first :data:`IDENTIFY_S` of samples, a
quadratic in time taken out, make one Hann-windowed periodogram per axis. The bins in :data:`BAND`
of the sample rate that stand :data:`LINE_FACTOR` above the floor are vibration lines, and they and
their :data:`LINE_GUARD` neighbours are left out. The noise floor is the median of the rest. For
white samples the one-sided density is ``2 N^2`` there (``N`` the density in units/sqrt(Hz), ARW or
VRW), and each bin is that times an exponential variable, whose median is ln 2 of its mean. Why not
the variance of the samples' second differences (the estimator until phase 18 of
docs/consistency.md):

* a ship's hull vibrates, at the propeller's blade rate and the engine's firing rate (5-30 Hz,
  ISO 6954 allows several mm/s on board), and a vibration line is noise to a second difference. To
  the periodogram it is a few bins 0.5 Hz apart, found and left out. 3 mm/s at 25 Hz read an
  ADIS16465 as the widest class before, and the unit reported 0.38 deg where it had 0.05;
* an IMU's own low-pass filter (a consumer part's DLPF, an ADIS part's Bartlett filter at a low
  output rate) takes the noise out near the Nyquist frequency, where second differences look. A
  second-order filter at 0.2 of the sample rate halved the measured density and read an ADIS16470
  as an ADIS16465, whose sigma its heading then left (30-68 % inside 3 sigma). The navigation's
  noise is the density at low frequency, so the band is the low end of the spectrum that the motion
  leaves free: from 0.03 of the sample rate (6 Hz at 200 Hz, 3 Hz at 100 Hz; a ship's or a car's
  motion is below 1-2 Hz, and the quadratic and the window take its leakage out) to 0.2.

Measured on white noise with a ship's or a car's motion, three vibration lines up to 120 times the
per-sample noise and a low-pass at 0.2 of the rate, at 100, 200 and 400 Hz, 40 runs each
(docs/consistency.md, phase 18): the density's mean within 0.88-1.06 of the truth and single runs
within 0.62-1.40. The presets' densities are 2.3-3x
apart, so a class is not mistaken for its neighbour. The median over the three axes ignores one
dead or noisy axis. The class is the preset nearest in log distance over gyro and accelerometer
together, so the answer is always one of the presets (bounded by construction).
"""
from __future__ import annotations

import math

import numpy as np

from .imu_model import IMU_PRESETS, imu_preset, widest_preset

IDENTIFY_S = 2.0            # seconds of samples before the grade is decided
MIN_SAMPLES = 100
BAND = (0.03, 0.2)          # of the sample rate: the bins whose median is the noise floor
LINE_FACTOR = 8.0           # a bin this many times the floor is a line (white: e^-8 = 3e-4 of bins)
LINE_GUARD = 2              # bins either side of a line's that its window leaks into
MIN_BINS = 10               # fewer left than this: the whole band (nothing but lines is noise)


class GradeIdentifier:
    """Feed every accepted IMU sample (time in us); ``grade`` is set once enough were seen."""

    def __init__(self, identify_s: float = IDENTIFY_S):
        self.identify_us = int(identify_s * 1e6)
        self.grade: str | None = None
        self.rejected: str | None = None    # the identified grade, once the estimates overrule it
        self.gyro_density = math.nan        # rad/s/sqrt(Hz) (= rad/sqrt(s)), median over axes
        self.accel_density = math.nan       # m/s^2/sqrt(Hz)
        self._samples: list[tuple] = []     # (gx, gy, gz, ax, ay, az) until the grade is decided
        self._t0: int | None = None
        self._t_last = -1

    @property
    def ready(self) -> bool:
        return self.grade is not None

    def overrule(self, grade: str) -> None:
        """What the filter learned says the unit is not of the identified class
        (firmware_py/grade_check.py): the engine's model is ``grade`` from now on."""
        if self.rejected is None:
            self.rejected = self.grade
        self.grade = grade

    def push(self, t_us: int, gyro, accel) -> None:
        if self.grade is not None or t_us <= self._t_last:
            return
        self._samples.append((*gyro, *accel))
        n = len(self._samples) - 2
        if n == 1:
            # the window is timed from the third sample, where the second-difference estimator
            # before phase 18 started: the grade is decided at the same sample as then
            self._t0 = t_us
        self._t_last = t_us
        if n >= MIN_SAMPLES and t_us - self._t0 >= self.identify_us:
            fs = (n - 1) / ((t_us - self._t0) * 1e-6)
            dens = noise_densities(np.array(self._samples, dtype=float), fs)
            self._samples = []
            self.gyro_density = float(np.median(dens[:3]))
            self.accel_density = float(np.median(dens[3:]))
            self.grade = nearest_grade(self.gyro_density, self.accel_density)


def noise_densities(x: np.ndarray, fs: float) -> np.ndarray:
    """White-noise density (units/sqrt(Hz)) of each column of ``x`` (samples x axes, sampled at
    ``fs`` Hz): the median of its periodogram over :data:`BAND`, the bins of vibration lines left
    out, unbiased for white noise."""
    n = x.shape[0]
    q, _ = np.linalg.qr(np.vander(np.linspace(-1.0, 1.0, n), 3))      # 1, t, t^2: orthonormal
    x = x - q @ (q.T @ x)
    w = np.hanning(n + 2)[1:-1]                     # no zero end points: every sample counts
    psd = 2.0 * np.abs(np.fft.rfft(x * w[:, None], axis=0)) ** 2 / (fs * (w @ w))   # one-sided
    band = psd[math.ceil(BAND[0] * n):math.floor(BAND[1] * n) + 1]
    # the floor's mean from a low quantile (an exponential's 30 % point is 0.357 of its mean):
    # right while lines hold less than 70 % of the bins
    level = np.quantile(band, 0.3, axis=0) / -math.log(0.7)
    line = band > LINE_FACTOR * level
    near = line.copy()
    for k in range(1, LINE_GUARD + 1):              # and their skirts, below the threshold
        near[k:] |= line[:-k]
        near[:-k] |= line[k:]
    out = np.empty(x.shape[1])
    for a in range(x.shape[1]):
        kept = band[~near[:, a], a]
        out[a] = np.median(kept if kept.size >= MIN_BINS else band[:, a])
    return np.sqrt(out / (2.0 * math.log(2.0)))     # an exponential's median: ln 2 of its mean


def nearest_grade(gyro_density: float, accel_density: float) -> str:
    """The preset whose ARW and VRW are nearest in log distance (a non-finite or zero density,
    e.g. a quantized stuck sensor, counts as the widest class: the safe side)."""
    presets = {g: imu_preset(g) for g in IMU_PRESETS}
    if not (gyro_density > 0.0 and accel_density > 0.0 and math.isfinite(gyro_density + accel_density)):
        return widest_preset()

    def dist(g: str) -> float:
        m = presets[g]
        return math.log(gyro_density / m.gyro_arw) ** 2 + math.log(accel_density / m.accel_vrw) ** 2
    return min(presets, key=dist)
