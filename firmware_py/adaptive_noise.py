"""No tuning knob: a grade-free prior and bounded online process-noise scaling (issue 13).

Two pieces (docs/consistency.md says why these and not others):

* :func:`wide_prior` is the IMU model of ``imu_grade = "adaptive"``: the *uncertainties* of the
  turn-on errors (bias, scale, misalignment) are those of the widest class the unit may be fitted
  with (consumer MEMS), while the *noise densities* start at the mid (ADIS16470) class and are
  learned online. A prior narrower than the truth is what makes a Kalman filter over-confident in
  the directions the motion does not observe (tilt against accelerometer bias in calm water): the
  filter never revisits a variance it was told is small. A prior wider than the truth only costs
  convergence time in the observable directions, and nothing in the unobservable ones (the sigma
  stays large, which is the honest answer).

* :class:`QScale` is bounded covariance matching for a scalar multiplier of the process noise
  (Mehra 1972; Myers & Tapley 1976; the scalar-Q special case of the variational-Bayes adaptive KF
  of Huang, Zhang, Wu & Chambers, IEEE TAC 63(2), 2018, whose fixed point matches the predicted
  innovation covariance to the observed one). With the innovation ``e`` of a step,
  ``S0 = H (Phi P Phi^T) H^T`` the part of its predicted covariance not due to Q,
  ``Sq = H Qd H^T`` the part due to the nominal Q, and ``R``::

      E[e e^T] = S0 + lam * Sq + R   =>   lam_hat = (tr C_e - tr S0 - tr R) / tr Sq

  ``C_e`` is a fading-memory average of ``e e^T`` (weight ``1 - b``); the estimate is clamped to
  ``[lam_min, lam_max]`` so that a burst of outliers or a quiet spell can never drive Q to zero
  (a filter that stops listening) or to infinity (a filter that follows noise). Only traces are
  used: one scalar is identifiable from 6 innovations per step, a full Q is not (and Q and R are
  not jointly identifiable from innovations alone; R stays with the Sage-Husa engine).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


def wide_prior(mid, widest):
    """ImuNoise of the adaptive mode: noise densities of ``mid``, turn-on uncertainties of ``widest``."""
    return replace(mid, gyro_bias_sigma=widest.gyro_bias_sigma, accel_bias_sigma=widest.accel_bias_sigma,
                   gyro_scale_sigma=widest.gyro_scale_sigma, gyro_misalign_sigma=widest.gyro_misalign_sigma,
                   accel_scale_sigma=widest.accel_scale_sigma,
                   accel_misalign_sigma=widest.accel_misalign_sigma)


@dataclass(frozen=True)
class QScaleConfig:
    b: float = 0.98           # fading factor of the innovation average (~50 steps memory)
    lam_min: float = 0.5      # bounds of the Q multiplier
    lam_max: float = 20.0
    warmup: int = 20          # steps before the estimate is used (lam = 1 until then)

    def __post_init__(self):
        if not 0.0 < self.b < 1.0:
            raise ValueError(f"QScaleConfig.b must be in (0, 1), got {self.b}")
        if not 0.0 < self.lam_min <= 1.0 <= self.lam_max:
            raise ValueError(f"QScaleConfig: need 0 < lam_min <= 1 <= lam_max, got "
                             f"{self.lam_min}, {self.lam_max}")


class QScale:
    """Bounded covariance-matching estimate of a scalar process-noise multiplier."""

    def __init__(self, cfg: QScaleConfig | None = None):
        self.cfg = cfg if cfg is not None else QScaleConfig()
        self.lam = 1.0
        self._ce = None           # faded trace of e e^T minus the non-Q predicted parts
        self._sq = None           # faded trace of H Qd H^T
        self.k = 0

    def update(self, e: np.ndarray, s0_trace: float, sq_trace: float, r_trace: float) -> float:
        """One filter step: innovation ``e``, tr(H Phi P Phi^T H^T), tr(H Qd H^T), tr(R).
        Returns the multiplier for the *next* step's Qd."""
        if not (np.all(np.isfinite(e)) and math.isfinite(s0_trace) and sq_trace > 0.0
                and math.isfinite(r_trace)):
            return self.lam
        c = self.cfg
        # the debiased weight (1-b)/(1-b^(k+1)) so the first steps are not dominated by the zero start
        d = (1.0 - c.b) / (1.0 - c.b ** (self.k + 1))
        excess = float(e @ e) - s0_trace - r_trace
        self._ce = excess if self._ce is None else (1.0 - d) * self._ce + d * excess
        self._sq = sq_trace if self._sq is None else (1.0 - d) * self._sq + d * sq_trace
        self.k += 1
        if self.k >= c.warmup:
            self.lam = min(max(self._ce / self._sq, c.lam_min), c.lam_max)
        return self.lam
