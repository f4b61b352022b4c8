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

Estimator: the second difference ``d = x[k] - 2 x[k-1] + x[k-2]`` of each axis removes the motion
(a ship's roll at 0.14 Hz sampled at 200 Hz leaves ``(2 pi f dt)^2 ~ 2e-5`` of its amplitude,
three orders below the noise), and for white samples ``E[d^2] = 6 sigma^2`` with ``sigma = N
sqrt(f_s)``: ``N^2 = E[d^2] / (6 f_s)``. The median over the three axes ignores one dead or noisy
axis. The class is the preset nearest in log distance over gyro and accelerometer together, so
the answer is always one of the presets (bounded by construction).
"""
from __future__ import annotations

import math

from .imu_model import IMU_PRESETS, imu_preset, widest_preset

IDENTIFY_S = 2.0            # seconds of samples before the grade is decided
MIN_SAMPLES = 100


class GradeIdentifier:
    """Feed every accepted IMU sample (time in us); ``grade`` is set once enough were seen."""

    def __init__(self, identify_s: float = IDENTIFY_S):
        self.identify_us = int(identify_s * 1e6)
        self.grade: str | None = None
        self.rejected: str | None = None    # the identified grade, once the estimates overrule it
        self.gyro_density = math.nan        # rad/s/sqrt(Hz) (= rad/sqrt(s)), median over axes
        self.accel_density = math.nan       # m/s^2/sqrt(Hz)
        self._a = self._b = None            # the two samples before the newest
        self._sum = [0.0] * 6               # sums of squared second differences per axis
        self._n = 0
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
        x = (*gyro, *accel)
        a, b = self._a, self._b
        if a is not None:
            s = self._sum
            for i in range(6):
                d = x[i] - 2.0 * b[i] + a[i]
                s[i] += d * d
            self._n += 1
            if self._t0 is None:
                self._t0 = t_us
        self._a, self._b = b, x
        self._t_last = t_us
        if self._n >= MIN_SAMPLES and t_us - self._t0 >= self.identify_us:
            fs = (self._n - 1) / ((t_us - self._t0) * 1e-6)
            dens = [math.sqrt(v / self._n / (6.0 * fs)) for v in self._sum]
            self.gyro_density = sorted(dens[:3])[1]
            self.accel_density = sorted(dens[3:])[1]
            self.grade = nearest_grade(self.gyro_density, self.accel_density)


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
