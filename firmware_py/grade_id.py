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

Estimator: the noise floor of each axis's spectrum. Over the first :data:`IDENTIFY_S` of samples,
a Welch power spectral density (Hann segments of :data:`SEGMENT` samples, half overlapping, each
segment's mean and slope taken out), and its median over the bins in :data:`BAND` of the sample
rate. For white samples the one-sided density is ``2 N^2`` there (``N`` the density in
units/sqrt(Hz), ARW or VRW). Why the median of a spectrum, not the variance of the samples'
second differences (the estimator until phase 18 of docs/consistency.md): a ship's hull vibrates,
at the propeller's blade rate and the engine's firing rate (5-30 Hz, ISO 6954 allows several mm/s),
and a vibration line is noise to a second difference but only a few bins of the spectrum. A
vibration of 3 mm/s at 25 Hz read an ADIS16465 as the widest class, and the unit reported 0.38 deg
where it had 0.05. Why the band: a ship's motion lies below it (0.05-1 Hz, at the lowest bins; the
Hann window's leakage is ~-70 dB six bins away), and an IMU's own decimation filter rolls off near
the Nyquist frequency above it. The median over the three axes ignores one dead or noisy axis. The
class is the preset nearest in log distance over gyro and accelerometer together, so the answer is
always one of the presets (bounded by construction).
"""
from __future__ import annotations

import math

import numpy as np

from .imu_model import IMU_PRESETS, imu_preset, widest_preset

IDENTIFY_S = 2.0            # seconds of samples before the grade is decided
MIN_SAMPLES = 100
SEGMENT = 64                # samples per Welch segment: 0.32 s at 200 Hz, bins fs/64 apart
BAND = (0.1, 0.4)           # of the sample rate: the bins whose median is the noise floor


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
    ``fs`` Hz): the median of the Welch PSD over :data:`BAND`, unbiased for white noise (the
    median of an average of K periodograms, a chi-square of about 2K degrees of freedom over 2K,
    sits below its mean by the Wilson-Hilferty factor)."""
    n = x.shape[0]
    seg = min(SEGMENT, n)
    step = seg // 2
    k = 1 + (n - seg) // step
    idx = np.arange(seg)[None, :] + step * np.arange(k)[:, None]
    segs = x[idx]                                   # (k, seg, axes)
    u = np.arange(seg) - 0.5 * (seg - 1)
    segs = segs - segs.mean(axis=1, keepdims=True)
    segs = segs - u[None, :, None] * ((u[None, :, None] * segs).sum(axis=1, keepdims=True) / (u @ u))
    w = np.hanning(seg + 2)[1:-1]                   # no zero end points: every sample counts
    f = np.fft.rfft(segs * w[None, :, None], axis=1)
    psd = 2.0 * (np.abs(f) ** 2).mean(axis=0) / (fs * (w @ w))     # one-sided, (bins, axes)
    lo, hi = math.ceil(BAND[0] * seg), math.floor(BAND[1] * seg)
    nu = 2.0 * k / 1.06                             # half-overlapping Hann segments are correlated
    med_over_mean = (1.0 - 2.0 / (9.0 * nu)) ** 3
    return np.sqrt(np.median(psd[lo:hi + 1], axis=0) / (2.0 * med_over_mean))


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
