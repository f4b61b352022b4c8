"""Kalman filter engines for the error state: ``kf``, ``paper`` (Sage-Husa), ``robust``.

All engines share ``predict(Phi, Qd)`` and ``update(z, H, R_nominal) -> UpdateInfo`` on a state
``x`` (n) and covariance ``P`` (n x n). The measurement is split into groups (velocity rows 0-2,
attitude rows 3-5) for NIS and gating.

``kf``: plain Kalman filter, fixed Q and R, Joseph-form update, no gating.

``paper``: the Sage-Husa adaptive filter as the paper's equations (9)-(10), literally::

    d_k     = (1 - b) / (1 - b^(k+1))
    x_k|k-1 = Phi x_k-1 + q_k-1                 P_k|k-1 = Phi P_k-1 Phi^T + Q_k-1
    e_k     = z_k - H x_k|k-1 - r_k-1            K = P_k|k-1 H^T (H P_k|k-1 H^T + R_k-1)^-1
    x_k     = x_k|k-1 + K e_k                    P_k = (I - K H) P_k|k-1
    q_k = (1-d) q_k-1 + d (x_k - Phi x_k-1)
    Q_k = (1-d) Q_k-1 + d (K e e^T K^T + P_k - Phi P_k-1 Phi^T)
    r_k = (1-d) r_k-1 + d (z_k - H x_k|k-1)
    R_k = (1-d) R_k-1 + d (e e^T - H P_k|k-1 H^T)

Nothing keeps ``R_k`` or ``Q_k`` positive: that is the paper's filter, kept for comparison. Taken
literally (k = 0 first, so ``d_0 = 1``) the first step sets ``R_1 = e e^T - H P H^T``, a rank-one
matrix minus a positive definite one, which is indefinite in 6 dimensions; ``Q_1`` likewise when
P shrinks. ``first_k`` (default 0 = literal) starts the weight sequence later, the usual practical
reading, so the estimator itself can be compared.

``robust`` (default): Sage-Husa that cannot break.

* Q fixed (Q and R are not jointly identifiable from innovations alone);
* R diagonal, adapted per channel as a ratio to the nominal R with the fading weight
  ``d_k = (1-b)/(1-b^(k+1+n0))`` (``n0 = prior_count``: the nominal R counts as ``n0`` past
  innovations, so the first innovations cannot pull R to the floor); the squared innovation used
  for adaptation is clipped at ``clip`` x S_ii so one outlier moves R by a bounded factor; a
  negative variance estimate ``e_i^2 - (H P H^T)_ii`` is never used (R keeps its value); the
  ratio is clamped to ``[r_floor, r_ceiling]``;
* chi-square gating per group on the NIS with the current R, rejected groups are not applied
  and counted;
* Joseph-form covariance update, symmetry enforced; P is checked positive definite by the caller.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FILTERS = ("robust", "paper", "kf")
GROUPS = (slice(0, 3), slice(3, 6))


@dataclass(slots=True)
class UpdateInfo:
    innovation: np.ndarray      # z - H x_pred (6)
    nis: tuple                  # per group (velocity, attitude)
    accepted: tuple             # per group, bool
    r_ratio: np.ndarray         # R in use / nominal R per channel (6)


def chi2_sf(x: float, k: int) -> float:
    """Survival function of the chi-square distribution with integer ``k`` degrees of freedom
    (closed form of the regularized upper incomplete gamma Q(k/2, x/2))."""
    if x <= 0.0:
        return 1.0
    y = 0.5 * x
    if k % 2 == 0:
        term, total = 1.0, 1.0            # sum_{i < k/2} y^i / i!
        for i in range(1, k // 2):
            term *= y / i
            total += term
        return math.exp(-y) * total
    term = math.sqrt(y) / math.gamma(1.5)  # y^(i+1/2) / Gamma(i+3/2)
    total = term if k > 1 else 0.0
    for i in range(1, k // 2):
        term *= y / (i + 0.5)
        total += term
    return math.erfc(math.sqrt(y)) + math.exp(-y) * total


def chi2_ppf(p: float, k: int) -> float:
    """Quantile of the chi-square distribution (integer ``k``), by bisection on :func:`chi2_sf`.

    Replaces ``scipy.stats.chi2.ppf`` at filter construction: importing scipy.stats costs about
    a second, a large part of a whole replay's run time."""
    if not 0.0 < p < 1.0 or k < 1:
        raise ValueError(f"chi2_ppf needs 0 < p < 1 and k >= 1, not p={p!r}, k={k!r}")
    q = 1.0 - p
    lo, hi = 0.0, float(k) + 10.0
    while chi2_sf(hi, k) > q:
        hi *= 2.0
    while True:
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:          # interval down to adjacent floats
            return mid
        if chi2_sf(mid, k) > q:
            lo = mid
        else:
            hi = mid


def _nis(e: np.ndarray, s: np.ndarray) -> float:
    if s.shape == (3, 3):
        # the measurement groups are 3x3: the adjugate in floats is ~10x cheaper than a LAPACK
        # solve per call; an exactly singular S gives NaN, as the LinAlgError branch does
        (a, b, c), (d, f, g), (h, i, j) = s.tolist()
        x, y, z = e.tolist()
        c0, c1, c2 = f * j - g * i, g * h - d * j, d * i - f * h
        det = a * c0 + b * c1 + c * c2
        if det == 0.0:
            return float("nan")
        u0 = c0 * x + (c * i - b * j) * y + (b * g - c * f) * z
        u1 = c1 * x + (a * j - c * h) * y + (c * d - a * g) * z
        u2 = c2 * x + (b * h - a * i) * y + (a * f - b * d) * z
        return (x * u0 + y * u1 + z * u2) / det
    try:
        return float(e @ np.linalg.solve(s, e))
    except np.linalg.LinAlgError:
        return float("nan")


class KalmanFilter:
    """Plain KF, fixed Q and R (Joseph form)."""

    name = "kf"

    def __init__(self, x0: np.ndarray, P0: np.ndarray):
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.n = self.x.size
        self._eye = np.eye(self.n)
        self.k = 0

    def predict(self, phi: np.ndarray, qd: np.ndarray) -> None:
        self.x = phi @ self.x
        self.P = phi @ self.P @ phi.T + qd

    def _joseph(self, H: np.ndarray, R: np.ndarray, e: np.ndarray) -> None:
        P = self.P
        PHt = P @ H.T
        S = H @ PHt + R
        K = np.linalg.solve(S, PHt.T).T
        self.x = self.x + K @ e
        A = self._eye - K @ H
        P = A @ P @ A.T + K @ R @ K.T
        self.P = 0.5 * (P + P.T)

    def update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> UpdateInfo:
        e = z - H @ self.x
        S = H @ self.P @ H.T + R
        nis = tuple(_nis(e[g], S[g, g]) for g in GROUPS)
        self._joseph(H, R, e)
        self.k += 1
        return UpdateInfo(e, nis, (True, True), np.ones(z.size))


class SageHusaPaper(KalmanFilter):
    """The paper's Sage-Husa filter, equations (9)-(10), literally (see module docstring)."""

    name = "paper"

    def __init__(self, x0, P0, b: float = 0.98, first_k: int = 0):
        super().__init__(x0, P0)
        self.b = b
        self.k = int(first_k)   # 0: literal (d_0 = 1); > 0 starts the fading weights later
        self.q = np.zeros(self.n)
        self.Q = None
        self.r = None
        self.R = None
        self._x_prev = self.x.copy()
        self._P_prev = self.P.copy()
        self._phi = np.eye(self.n)

    def predict(self, phi, qd):
        if self.Q is None:
            self.Q = np.array(qd, dtype=float)
        self._x_prev = self.x.copy()
        self._P_prev = self.P.copy()
        self._phi = phi
        self.x = phi @ self.x + self.q
        self.P = phi @ self.P @ phi.T + self.Q

    def update(self, z, H, R):
        if self.R is None:
            self.R = np.array(R, dtype=float)
            self.r = np.zeros(z.size)
        R0 = np.diag(R)
        d = (1.0 - self.b) / (1.0 - self.b ** (self.k + 1))
        x_pred, P_pred = self.x, self.P
        y = z - H @ x_pred                       # innovation without the noise mean
        e = y - self.r
        HPH = H @ P_pred @ H.T
        S = HPH + self.R
        nis = tuple(_nis(e[g], S[g, g]) for g in GROUPS)
        K = P_pred @ H.T @ np.linalg.inv(S)
        self.x = x_pred + K @ e
        self.P = (self._eye - K @ H) @ P_pred
        phi = self._phi
        self.q = (1 - d) * self.q + d * (self.x - phi @ self._x_prev)
        Ke = K @ e
        self.Q = (1 - d) * self.Q + d * (np.outer(Ke, Ke) + self.P - phi @ self._P_prev @ phi.T)
        self.r = (1 - d) * self.r + d * y
        self.R = (1 - d) * self.R + d * (np.outer(e, e) - HPH)
        self.k += 1
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.diag(self.R) / R0
        return UpdateInfo(e, nis, (True, True), ratio)


class RobustSageHusa(KalmanFilter):
    """Sage-Husa with per-channel clamped R, fixed Q, chi-square gating, Joseph form."""

    name = "robust"

    def __init__(self, x0, P0, b: float = 0.98, prior_count: float = 20.0,
                 r_floor: float = 0.1, r_ceiling: float = 100.0, gate_prob: float = 0.9999,
                 clip: float = 16.0):
        super().__init__(x0, P0)
        self.b = b
        self.prior_count = prior_count
        self.r_floor = r_floor
        self.r_ceiling = r_ceiling
        self.gate = tuple(chi2_ppf(gate_prob, g.stop - g.start) for g in GROUPS)
        self.clip = clip
        self.ratio = None
        self.rejected = 0

    def update(self, z, H, R):
        if self.ratio is None:
            self.ratio = np.ones(z.size)
        r0 = R.diagonal()          # .diagonal(): np.diag's Python wrapper costs more than the work
        r_use = r0 * self.ratio
        e = z - H @ self.x
        HPH = H @ self.P @ H.T
        r_mat = np.diag(r_use)
        S = HPH + r_mat
        nis = tuple(_nis(e[g], S[g, g]) for g in GROUPS)
        accepted = tuple(bool(v <= gt) for v, gt in zip(nis, self.gate))  # NaN -> rejected
        # ---- R adaptation (uses every innovation: they are the evidence about R)
        d = (1.0 - self.b) / (1.0 - self.b ** (self.k + 1 + self.prior_count))
        s_diag = S.diagonal()
        hph = HPH.diagonal()
        e2 = np.minimum(e * e, self.clip * s_diag)
        est = (1.0 - d) * r_use + d * (e2 - hph)
        ok = est > 0.0                      # a negative variance estimate is never used
        new_ratio = np.where(ok, est / r0, self.ratio)
        self.ratio = np.clip(new_ratio, self.r_floor, self.r_ceiling)
        # ---- gated Joseph update with the rows accepted
        if all(accepted):           # the usual case (GROUPS cover z): no index lists, no fancy indexing copies
            self._joseph(H, r_mat, e)
        else:
            rows = [i for g, a in zip(GROUPS, accepted) if a for i in range(g.start, g.stop)]
            self.rejected += sum(1 for a in accepted if not a)
            if rows:
                idx = np.array(rows)
                self._joseph(H[idx], np.diag(r_use[idx]), e[idx])
        self.k += 1
        return UpdateInfo(e, nis, accepted, self.ratio.copy())


def make_filter(name: str, x0, P0, **kw):
    if name == "kf":
        return KalmanFilter(x0, P0)
    if name == "paper":
        return SageHusaPaper(x0, P0, b=kw.get("b", 0.98), first_k=kw.get("first_k", 0))
    if name == "robust":
        return RobustSageHusa(x0, P0, **kw)
    raise ValueError(f"unknown filter {name!r}; expected one of {FILTERS}")


def is_positive_definite(P: np.ndarray) -> bool:
    if not np.isfinite(P).all():
        return False
    try:
        np.linalg.cholesky(P)
        return True
    except np.linalg.LinAlgError:
        return False

