"""Innovation-consistency monitor and honest attitude sigma (issue 13; docs/consistency.md).

The mechanisms, all pure and cheap (a few multiply-adds per filter step):

* :class:`NisMonitor` keeps the normalized innovation squared (NIS) of the last ``window`` filter
  steps per measurement group (velocity, attitude). Under a correct model the window sum is
  chi-square with ``window * dof`` degrees of freedom (Bar-Shalom, Li, Kirubarajan, *Estimation
  with Applications to Tracking and Navigation*, 2001, sec. 5.4: the time-average NIS test). It
  says whether the filter is *consistent* (the sum inside the two-sided ``prob`` region) and gives
  a sigma *inflation* factor ``sqrt(max(1, mean NIS / dof))``: when the innovations are larger than
  the filter predicts, every covariance it reports is too small by about that factor. The factor
  only scales what is *reported*; it is not fed back into P (that would change the gain, which is
  the adaptive-noise module's job, bounded there).

* :func:`consider_tilt_variance` adds, to the roll/pitch variance, the part of the tilt error that
  unmodelled accelerometer errors (misalignment beyond the symmetric model, the rotation between
  the accelerometer and gyro triads, scale asymmetry, temperature drift) leave behind. Such an
  error acts on the tilt exactly like a horizontal accelerometer bias (an angle u gives g * u), so
  motion separates it from tilt exactly as well as it separates the modelled bias: the fraction of
  the bias prior still left in P, ``P_b / P0_b``, is the fraction of the unmodelled error still in
  the tilt (a Schmidt consider term with the bias's own observability; calm water keeps it ~1).
  Innovations cannot reveal this error (it is in the unobservable direction), which is why the
  NIS monitor alone is not enough.

* :func:`consider_bias_tail_variance`: real units can have turn-on accelerometer biases wider
  than the estimator's prior (the issue's real ADIS16465-class recording: 3-7 mg per axis, its
  preset's prior 2 mg). For a linear filter the estimate's sensitivity to the prior mean is
  ``P P0^-1``, so a prior too narrow by ``dP`` leaves an error covariance of
  ``P + P P0^-1 dP P0^-1 P`` (the consider covariance of an underestimated prior): on the
  attitude, ``S dP S^T`` with ``S = P[phi, nabla] / P0_nabla``. It is the filter's own tilt-bias
  correlation that says how much of a bias beyond the prior reaches the tilt: in calm water
  nearly all of it, at sea almost none (measured, docs/consistency.md, phase 13). Widening the
  prior itself was measured to cost a road case its consistency, so only the sigma considers it.

* the antisymmetric part of a triad's full misalignment matrix is a rotation of the sensing axes
  against the case. Transfer alignment references the *sensor* axes to the master; the case (what
  the antenna is bolted to) differs by that rotation, which no motion reveals (it is a mounting
  error the unit cannot calibrate itself). Its variance is added to every axis, never shrinking
  (:func:`case_rotation_variance`).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from .kalman import chi2_ppf


@dataclass(frozen=True)
class NisMonitorConfig:
    window: int = 50             # filter steps (5 s at the default 10 Hz filter rate)
    prob: float = 0.99           # two-sided acceptance probability of the windowed NIS test
    max_inflation: float = 10.0  # bound on the reported-sigma multiplier
    dofs: tuple = (3, 3)         # degrees of freedom per group (velocity, attitude)

    def __post_init__(self):
        if self.window < 2:
            raise ValueError(f"NisMonitorConfig.window must be >= 2, got {self.window}")
        if not 0.5 < self.prob < 1.0:
            raise ValueError(f"NisMonitorConfig.prob must be in (0.5, 1), got {self.prob}")
        if self.max_inflation < 1.0:
            raise ValueError(f"NisMonitorConfig.max_inflation must be >= 1, got {self.max_inflation}")


class NisMonitor:
    """Windowed NIS per group: consistency verdict and a reported-sigma inflation factor."""

    def __init__(self, cfg: NisMonitorConfig | None = None):
        self.cfg = cfg = cfg if cfg is not None else NisMonitorConfig()
        self._win = [deque(maxlen=cfg.window) for _ in cfg.dofs]
        self._sum = [0.0 for _ in cfg.dofs]
        a = 0.5 * (1.0 - cfg.prob)
        k = [cfg.window * d for d in cfg.dofs]
        self._lo = [chi2_ppf(a, kk) for kk in k]          # bounds of the window *sum*
        self._hi = [chi2_ppf(1.0 - a, kk) for kk in k]

    def reset(self) -> None:
        for w in self._win:
            w.clear()
        self._sum = [0.0 for _ in self._sum]

    def update(self, nis: tuple) -> None:
        """One filter step's NIS per group (a non-finite value, e.g. a skipped group, is ignored)."""
        for i, v in enumerate(nis):
            if not math.isfinite(v):
                continue
            w = self._win[i]
            if len(w) == w.maxlen:
                self._sum[i] -= w[0]
            w.append(v)
            self._sum[i] += v

    def full(self) -> bool:
        return all(len(w) == w.maxlen for w in self._win)

    def ratio(self, group: int) -> float:
        """Mean NIS / dof over the window (1 = consistent); nan before the first step."""
        w = self._win[group]
        return self._sum[group] / (len(w) * self.cfg.dofs[group]) if w else math.nan

    def consistent(self) -> bool:
        """True once the window is full and every group's NIS sum is inside its chi-square bounds.

        A too *small* NIS is an inconsistency too (the filter's P is too large for its data); it
        does not make an attitude wrong, but it means the model is not what the data are.
        """
        if not self.full():
            return False
        return all(lo <= s <= hi for s, lo, hi in zip(self._sum, self._lo, self._hi))

    def too_large(self) -> bool:
        """True when some group's windowed NIS exceeds its upper bound (over-confidence)."""
        return any(len(w) == w.maxlen and s > hi for w, s, hi in zip(self._win, self._sum, self._hi))

    def inflation(self) -> float:
        """Multiplier for every reported sigma: sqrt of the largest mean-NIS/dof ratio, >= 1."""
        r = max((self.ratio(i) for i in range(len(self._win)) if self._win[i]), default=1.0)
        if not math.isfinite(r):
            return 1.0
        return min(math.sqrt(max(r, 1.0)), self.cfg.max_inflation)


def consider_tilt_variance(bias_var_now: tuple, bias_var_prior: tuple, unmodelled_rad: float) -> float:
    """Roll/pitch variance (rad^2) to add for unmodelled accelerometer errors.

    ``bias_var_now`` / ``bias_var_prior``: the filter's current and initial variance of the two
    horizontal accelerometer-bias states; ``unmodelled_rad``: 1-sigma of the unmodelled error as
    a tilt angle (g * angle is the equivalent bias). The remaining fraction (clamped to [0, 1]) of
    the bias prior is the observability the motion has not yet provided.
    """
    fr = [min(max(n / p, 0.0), 1.0) if p > 0.0 else 1.0 for n, p in zip(bias_var_now, bias_var_prior)]
    kappa = max(fr) if fr else 1.0
    return kappa * unmodelled_rad * unmodelled_rad


def consider_bias_tail_variance(p_phi_nabla, bias_var_prior: tuple, prior_var: float,
                                excess_var: float, jac) -> tuple[float, float, float]:
    """(roll, pitch, heading) variance (rad^2) to add for turn-on accelerometer biases beyond the
    estimator's prior (the module docstring).

    ``p_phi_nabla``: the filter's 3x3 block P[phi, nabla] now (rows nav-frame attitude error,
    columns the body-frame bias states); ``bias_var_prior``: the three bias variances the filter
    started from (a warm start from a learned value starts narrower: the excess scales with it,
    ``excess_var * P0 / prior_var``); ``prior_var``: the grade's turn-on prior, (m/s^2)^2;
    ``excess_var``: the variance real units have beyond it; ``jac``: d(roll, pitch,
    heading)/d(phi) (:func:`firmware_py.quat.euler_jacobian`), 3x3.
    """
    if excess_var <= 0.0 or prior_var <= 0.0:
        return (0.0, 0.0, 0.0)
    # S dP S^T with S_ij = P_ij / P0_j and dP_j = excess * P0_j / prior: sum_j P_ij^2 w_j
    w = [excess_var / (p0 * prior_var) if p0 > 0.0 else 0.0 for p0 in bias_var_prior]
    out = []
    for r in jac:           # the Euler angle's row of d/d(phi), then (J P[phi, nabla])_j
        m = [r[0] * p_phi_nabla[0][j] + r[1] * p_phi_nabla[1][j] + r[2] * p_phi_nabla[2][j] for j in range(3)]
        out.append(m[0] * m[0] * w[0] + m[1] * m[1] * w[1] + m[2] * m[2] * w[2])
    return (out[0], out[1], out[2])


def case_rotation_variance(element_sigma_rad: float) -> float:
    """Per-axis variance (rad^2) of a triad's rotation against the case, from the 1-sigma of each
    off-diagonal element of its full misalignment matrix (the preset's misalignment figure).

    The matrix's antisymmetric part is the rotation: about axis k it is ``(m_ij - m_ji) / 2``;
    with independent elements of 1-sigma ``m`` its variance is ``m^2 / 2``. (Issue 13's first
    version added ``m^2`` per axis: twice that variance, measured 2-3x too large a reported sigma,
    bench/results/consistency-default-*.md.)
    """
    return 0.5 * element_sigma_rad * element_sigma_rad


def honest_sigma(sigma: tuple, inflation: float, tilt_consider_var: float,
                 rotation_var: float = 0.0, bias_tail_var: tuple = (0.0, 0.0, 0.0),
                 master_var: tuple = (0.0, 0.0), widen: tuple | None = None,
                 drag_var: tuple | None = None) -> tuple:
    """(roll, pitch, heading) 1-sigma as reported: filter sigma plus the consider terms (tilt on
    roll and pitch; ``rotation_var``, the triads' rotation against the case, on every axis: no
    motion observes it; ``bias_tail_var``, per axis, :func:`consider_bias_tail_variance`;
    ``master_var``, the master's own attitude error, :func:`master_error_variance`), all scaled
    by the NIS inflation, or per channel by ``widen`` (roll, pitch, heading) where that is
    larger (firmware_py/increment_check.py: two views of one model error, not two errors);
    ``drag_var`` (roll, pitch, heading, rad^2) added after the scaling: how far the mounting was
    dragged beyond its variance (an error of its own size, not a multiple of the filter's)."""
    r, p, h = sigma
    br, bp, bh = bias_tail_var
    mrp, mh = master_var
    kr = kp = kh = inflation
    if widen is not None:
        kr, kp, kh = max(kr, widen[0]), max(kp, widen[1]), max(kh, widen[2])
    sr = kr * math.sqrt(r * r + tilt_consider_var + rotation_var + br + mrp)
    sp = kp * math.sqrt(p * p + tilt_consider_var + rotation_var + bp + mrp)
    sh = kh * math.sqrt(h * h + rotation_var + bh + mh)
    if drag_var is None:
        return (sr, sp, sh)
    return (math.sqrt(sr * sr + drag_var[0]), math.sqrt(sp * sp + drag_var[1]), math.sqrt(sh * sh + drag_var[2]))


def master_error_variance(att_sigma: float, heading_sigma: float) -> tuple:
    """(roll/pitch, heading) variance of the master's own attitude error, from the 1-sigmas it
    reports (or the configured ones), rad^2.

    The filter weighs each master set as if its error were white (R), so averaging many sets
    takes its P below the master's sigma. An INS's attitude error is not white: it is the
    Schuler (84 min) and earth-rate (24 h) oscillations of its own alignment, constant over the
    filter's memory. Attitude matching copies it into the stern solution one to one, and no
    stern measurement can see it: transfer alignment is relative to the master, and the
    stern attitude's error against the world is that plus the master's (a consider term, the
    whole reported sigma counted as slow: a master reports its filter's sigma, which is its
    slow error)."""
    return (att_sigma * att_sigma, heading_sigma * heading_sigma)
