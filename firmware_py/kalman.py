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


def _nis3(a, b, c, d, f, g, h, i, j, x, y, z) -> float:
    """e^T S^-1 e of a 3x3 S (rows (a, b, c), (d, f, g), (h, i, j)) and e = (x, y, z) by the
    adjugate in floats (~10x cheaper than a LAPACK solve per call); an exactly singular S gives
    NaN, as the LinAlgError branch of :func:`_nis` does."""
    c0, c1, c2 = f * j - g * i, g * h - d * j, d * i - f * h
    det = a * c0 + b * c1 + c * c2
    if det == 0.0:
        return float("nan")
    u0 = c0 * x + (c * i - b * j) * y + (b * g - c * f) * z
    u1 = c1 * x + (a * j - c * h) * y + (c * d - a * g) * z
    u2 = c2 * x + (b * h - a * i) * y + (a * f - b * d) * z
    return (x * u0 + y * u1 + z * u2) / det


def _nis(e: np.ndarray, s: np.ndarray) -> float:
    if s.shape == (3, 3):      # the measurement groups are 3x3
        (a, b, c), (d, f, g), (h, i, j) = s.tolist()
        return _nis3(a, b, c, d, f, g, h, i, j, *e.tolist())
    try:
        return float(e @ np.linalg.solve(s, e))
    except np.linalg.LinAlgError:
        return float("nan")


def _nis_groups(e: list, s: list) -> tuple[float, float]:
    """NIS of the velocity and attitude groups (:data:`GROUPS`) of a 6-row measurement from
    ``e.tolist()`` and ``S.tolist()`` (one conversion each instead of one per group)."""
    s0, s1, s2, s3, s4, s5 = s
    return (_nis3(s0[0], s0[1], s0[2], s1[0], s1[1], s1[2], s2[0], s2[1], s2[2], e[0], e[1], e[2]),
            _nis3(s3[3], s3[4], s3[5], s4[3], s4[4], s4[5], s5[3], s5[4], s5[5], e[3], e[4], e[5]))


def _group_nis(e: np.ndarray, S: np.ndarray, el: list | None = None,
               sl: list | None = None) -> tuple[float, float]:
    """NIS per measurement group (:data:`GROUPS`); ``el``/``sl``: ``e.tolist()``/``S.tolist()``
    where the caller has them already."""
    if e.size == 6:
        return _nis_groups(e.tolist() if el is None else el, S.tolist() if sl is None else sl)
    return tuple(_nis(e[g], S[g, g]) for g in GROUPS)


# np.linalg.solve / cholesky are these gufuncs inside an errstate that turns LAPACK's failure
# into LinAlgError; called directly here (same kernels, same results) because the public
# wrappers' argument checks cost as much as the 6x6 work itself, once per filter step
try:
    from numpy.linalg import _umath_linalg
    with np.errstate(invalid="ignore"):     # a NumPy whose gufuncs differ: the public functions
        _umath_linalg.solve(np.eye(2), np.ones((2, 1)), signature="dd->d")
        _umath_linalg.cholesky_lo(np.eye(2), signature="d->d")
except Exception:           # noqa: BLE001 - ImportError, TypeError, ...: any doubt, the public API
    _umath_linalg = None


def _singular(err, flag):
    raise np.linalg.LinAlgError("Singular matrix")


def _not_pd(err, flag):
    raise np.linalg.LinAlgError("Matrix is not positive definite")


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` for float64 matrices (b 2-D)."""
    if _umath_linalg is None:
        return np.linalg.solve(a, b)
    with np.errstate(call=_singular, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _umath_linalg.solve(a, b, signature="dd->d")


def _cholesky(a: np.ndarray) -> np.ndarray:
    """``np.linalg.cholesky(a)`` for a float64 matrix."""
    if _umath_linalg is None:
        return np.linalg.cholesky(a)
    with np.errstate(call=_not_pd, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _umath_linalg.cholesky_lo(a, signature="d->d")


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
        K = _solve(S, PHt.T).T
        self.x = self.x + K @ e
        A = self._eye - K @ H
        P = A @ P @ A.T
        P += K @ R @ K.T
        self.P = 0.5 * (P + P.T)

    def update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> UpdateInfo:
        e = z - H @ self.x
        S = H @ self.P @ H.T + R
        nis = _group_nis(e, S)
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
        nis = _group_nis(e, S)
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
        el, sl = e.tolist(), S.tolist()
        nis = _group_nis(e, S, el, sl)
        accepted = tuple(bool(v <= gt) for v, gt in zip(nis, self.gate))  # NaN -> rejected
        # ---- R adaptation (uses every innovation: they are the evidence about R)
        d = (1.0 - self.b) / (1.0 - self.b ** (self.k + 1 + self.prior_count))
        self.ratio = np.array(_adapt_ratio(el, sl, HPH.diagonal().tolist(), r_use.tolist(), r0.tolist(),
                                           self.ratio.tolist(), d, self.clip, self.r_floor, self.r_ceiling))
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


def _adapt_ratio(e, s, hph, r_use, r0, ratio, d, clip, r_floor, r_ceiling) -> list[float]:
    """The robust filter's new R ratios per channel: the element-wise array expressions

        e2 = minimum(e * e, clip * diag(S));  est = (1 - d) r_use + d (e2 - hph)
        ratio = clip(where(est > 0, est / r0, ratio), r_floor, r_ceiling)

    in floats on six channels, with NumPy's results for NaN (minimum and clip propagate it,
    ``where`` keeps the old ratio) and for a zero r0 (a signed infinity, no exception)."""
    out = []
    for i in range(len(e)):
        ee = e[i] * e[i]
        cs = clip * s[i][i]
        e2 = ee if (ee <= cs or ee != ee) else cs          # np.minimum: NaN if either is
        est = (1.0 - d) * r_use[i] + d * (e2 - hph[i])
        if est > 0.0:                       # a negative variance estimate is never used
            q = r0[i]
            v = est / q if q else math.copysign(math.inf, q)
        else:
            v = ratio[i]
        out.append(r_floor if v < r_floor else (r_ceiling if v > r_ceiling else v))
    return out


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
        _cholesky(P)
        return True
    except np.linalg.LinAlgError:
        return False

