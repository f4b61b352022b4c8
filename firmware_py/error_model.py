"""Error-state model of the stern strapdown for transfer alignment (ENU, PSINS-style).

State vector (named slices in :class:`StateLayout`, blocks declared in
:mod:`firmware_py.state_blocks`; blocks after ``nabla`` are switchable; 46 states all on)::

    dV    (3)  velocity error of the stern solution, ENU, m/s        (v_hat = v + dV)
    phi   (3)  misalignment, nav frame, rad                          (C_hat = (I - [phi x]) C)
    eps   (3)  gyro drift, body, rad/s, 1st-order Markov (tau_g)     (w_meas = w + eps)
    nabla (3)  accelerometer bias, body, m/s^2, 1st-order Markov (tau_a)
    r     (3)  lever-arm error r_true - r_hat, master body frame, m, random constant
    mu    (3)  mounting misalignment, stern body, rad, random constant
               (C_ms_true = C_ms_hat (I + [mu x]), C_ms = stern body -> master body)
    tau   (1)  time delay error of the master data, s, random constant
    flex  (3+3) hull flexure angle theta and its rate, stern body, rad, 2nd-order Markov per axis
    gscale (6) gyro scale factors s and symmetric misalignment m, random constants:
               w_meas = (I + S) w + eps,  S = [[s_x, m_xy, m_xz], [m_xy, s_y, m_yz], [m_xz, m_yz, s_z]]
    ascale (6) accelerometer scale factors and symmetric misalignment, the same form:
               f_meas = (I + S_a) f + nabla
    arot  (3)  rotation u of the accelerometer triad against the gyro triad, random constant:
               f_meas = (I + S_a) (f + u x f) + nabla
    gsens (6)  gyro linear-g, the x and y columns of G, random constants:
               w_meas = (I + S) w + eps + G (f_x, f_y)

Continuous dynamics X' = F X + w (the paper's equations (1)-(7) in standard form)::

    dV'    = [f^n x] phi + (  [v x] M_av - [(2 w_ie + w_en) x] ) dV + C_nb nabla
             + C_nb W(f) ascale - C_nb [f x] arot + C_nb w_a
    phi'   = -[w_in x] phi + M_av dV - C_nb eps - C_nb W(w) gscale - C_nb W_g(f) gsens - C_nb w_g
    eps'   = -eps / tau_g + w_eps          q_eps   = 2 sigma_g^2 / tau_g
    nabla' = -nabla / tau_a + w_nabla      q_nabla = 2 sigma_a^2 / tau_a
    r' = 0,  mu' = 0,  tau' = 0            (random constants)
    theta'' = -beta^2 theta - 2 beta theta' + w_f,   q_f = 4 beta^3 sigma_f^2

with ``M_av = d w_en / d v = [[0, -1/(R_M+h), 0], [1/(R_N+h), 0, 0], [tan L/(R_N+h), 0, 0]]``
(position errors are not states, as in the paper). White noises ``w_g`` (gyro ARW) and
``w_a`` (VRW) are isotropic, so ``C w`` has covariance ``q I`` and the continuous process-noise
matrix ``Qc`` is a constant diagonal (precomputed).

Discretization over a filter step ``T`` (10-200 ms, ``||F T|| << 1`` for the navigation
states), second-order series, exact to ``O((F T)^3)`` (< 1e-6 here) at a fraction of the cost of
``expm`` on the 46x46 full state (a few matrix products)::

    Phi = I + F T + (F T)^2 / 2
    Qd  = Qc T + (F Qc + Qc F^T) T^2/2 + (F^2 Qc + 2 F Qc F^T + Qc F^T^2) T^3/6

``Qd`` is the same-order truncation of the Van Loan integral ``int_0^T e^{Fs} Qc e^{F^T s} ds``;
:func:`van_loan` gives the exact value (used by the tests to check the truncation). The flexure
block (decoupled in F, and the fastest mode) is replaced by its exact closed form
(:meth:`ErrorModel._flex_block`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from . import earth
from .state_blocks import BLOCKS, Block


class StateLayout:
    """Index slices of the error state, one attribute per declared block
    (:data:`firmware_py.state_blocks.BLOCKS`, in that order); disabled blocks are ``None``."""

    # keyword names of :meth:`build` (older call sites and tests) -> AlignmentConfig switch
    _BUILD_KEYS = {"lever": "estimate_lever_arm", "mount": "estimate_mounting",
                   "delay": "estimate_delay", "flexure": "estimate_flexure",
                   "gyro_scale": "estimate_gyro_scale", "accel_scale": "estimate_accel_scale",
                   "accel_rotation": "estimate_accel_rotation", "gyro_gsens": "estimate_gyro_gsens"}
    _BUILD_DEFAULTS = {"estimate_lever_arm": True, "estimate_mounting": True,
                       "estimate_delay": True, "estimate_flexure": True}

    if TYPE_CHECKING:       # one attribute per block, set by name below
        def __getattr__(self, name: str) -> Any: ...

    def __init__(self, switches: dict[str, bool]):
        i = 0
        self.blocks: list[tuple[Block, slice]] = []     # the enabled blocks and their slices
        for b in BLOCKS:
            if b.switch is None or switches.get(b.switch, False):
                s = slice(i, i + b.size)
                i += b.size
                self.blocks.append((b, s))
            else:
                s = None
            setattr(self, b.name, s)
        self.n = i

    @classmethod
    def from_config(cls, cfg) -> "StateLayout":
        """The layout an AlignmentConfig switches on."""
        return cls({b.switch: bool(getattr(cfg, b.switch)) for b in BLOCKS if b.switch})

    @classmethod
    def build(cls, **on: bool) -> "StateLayout":
        """By switch (``estimate_*``) or short name (``lever``, ``mount``, ``delay``, ``flexure``,
        ``gyro_scale``, ``accel_scale``); lever arm, mounting, delay and flexure default on."""
        sw = dict(cls._BUILD_DEFAULTS)
        for k, v in on.items():
            key = cls._BUILD_KEYS.get(k, k)
            if key not in {b.switch for b in BLOCKS}:
                raise TypeError(f"StateLayout.build: unknown block switch {k!r}")
            sw[key] = bool(v)
        return cls(sw)

    def names(self) -> list[str]:
        out = [""] * self.n
        for b, s in self.blocks:
            for k in range(s.start, s.stop):
                out[k] = f"{b.name}{k - s.start}"
        return out

    def __repr__(self) -> str:
        return "StateLayout(" + ", ".join(f"{b.name}={s.start}:{s.stop}" for b, s in self.blocks) + ")"


@dataclass(frozen=True)
class ModelParams:
    """Noise and correlation parameters of the error model (SI units)."""
    gyro_arw: float            # rad/sqrt(s)
    accel_vrw: float           # m/s/sqrt(s)
    gyro_markov_sigma: float   # rad/s, steady-state sigma of the Markov drift
    gyro_tau: float            # s
    accel_markov_sigma: float  # m/s^2
    accel_tau: float           # s
    flexure_sigma: float = math.radians(0.05)   # rad, steady-state flexure angle sigma per axis
    flexure_beta: float = 1.0                   # rad/s, 2nd-order Markov bandwidth


def gyro_scale_W(w) -> np.ndarray:
    """d(gyro error)/d(s_x, s_y, s_z, m_xy, m_xz, m_yz) at body rate w (symmetric misalignment).

    The same Jacobian serves the accelerometer triad at the body specific force f."""
    x, y, z = w
    return np.array([[x, 0.0, 0.0, y, z, 0.0],
                     [0.0, y, 0.0, x, 0.0, z],
                     [0.0, 0.0, z, 0.0, x, y]])


def gyro_gsens_W(f) -> np.ndarray:
    """d(gyro error)/d(G_xx, G_xy, G_yx, G_yy, G_zx, G_zy) at body specific force f (the linear-g
    matrix's x and y columns; :class:`firmware_py.sensor_errors.SensorErrors`)."""
    x, y = f[0], f[1]
    return np.array([[x, y, 0.0, 0.0, 0.0, 0.0],
                     [0.0, 0.0, x, y, 0.0, 0.0],
                     [0.0, 0.0, 0.0, 0.0, x, y]])


def skew3(v) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class ErrorModel:
    """Builds F (per step) and discretizes it; the constant parts are precomputed."""

    def __init__(self, layout: StateLayout, params: ModelParams):
        self.layout = layout
        self.params = params
        n = layout.n
        L = layout
        f0 = np.zeros((n, n))
        f0[L.eps, L.eps] = -np.eye(3) / params.gyro_tau
        f0[L.nabla, L.nabla] = -np.eye(3) / params.accel_tau
        qc = np.zeros(n)
        qc[L.dv] = params.accel_vrw ** 2
        qc[L.phi] = params.gyro_arw ** 2
        qc[L.eps] = 2.0 * params.gyro_markov_sigma ** 2 / params.gyro_tau
        qc[L.nabla] = 2.0 * params.accel_markov_sigma ** 2 / params.accel_tau
        # lever arm, mounting and delay are random constants (as in the paper): no process noise
        if L.flex is not None:
            b = params.flexure_beta
            f0[L.flex, L.flex_rate] = np.eye(3)
            f0[L.flex_rate, L.flex] = -b * b * np.eye(3)
            f0[L.flex_rate, L.flex_rate] = -2.0 * b * np.eye(3)
            qc[L.flex_rate] = 4.0 * b ** 3 * params.flexure_sigma ** 2
        self.F0 = f0
        self.Qc = np.diag(qc)
        self._qc_diag = qc          # Qc is diagonal: F Qc is a column scaling, no matrix product
        self._eye = np.eye(n)
        self._work = tuple(np.empty((n, n)) for _ in range(4))     # discretize's temporaries
        self._flex_cache: tuple[float, np.ndarray, np.ndarray] | None = None   # (dt, Phi, Qd) blocks
        # the flexure block is decoupled in F and is the fastest mode: its (Phi, Qd) blocks are
        # set to their exact closed forms (see _flex_block)
        self._flex_ix = (np.ix_(np.r_[L.flex, L.flex_rate], np.r_[L.flex, L.flex_rate])
                         if L.flex is not None else None)
        # the flexure's process-noise variance per stern body axis over the configured level
        # (firmware_py/flexure_level.py learns it; 1 = the configured hull)
        self._flex_q_mask = _KRON_I3

    def set_flexure_scale(self, scale) -> None:
        """The flexure's variance per body axis over the configured level (each >= 1)."""
        s = np.asarray(scale, dtype=float)
        self._flex_q_mask = np.kron(np.ones((2, 2)), np.diag(s))
        self._flex_cache = None

    def F(self, c_nb: np.ndarray, f_n, v_n, lat: float, h: float, w_b=None,
          f_b=None) -> np.ndarray:
        """Continuous system matrix at the current stern state (``w_b``: body rate, rad/s,
        needed by the gyro scale/misalignment block; ``f_b``: body specific force, m/s^2, by the
        accelerometer one)."""
        L = self.layout
        F = self.F0.copy()
        # principal radii and the small 3x3 blocks with math on floats: this runs every filter
        # step, and numpy's per-call overhead on 3-vectors dominates the arithmetic
        lat, h = float(lat), float(h)
        sl, cl = math.sin(lat), math.cos(lat)
        rm, rn, _ = earth.radii_of_sin(sl, h)
        tl = math.tan(lat)
        ve, vn, vu = float(v_n[0]), float(v_n[1]), float(v_n[2])
        wie_y, wie_z = earth.RATE * cl, earth.RATE * sl
        wen_x, wen_y, wen_z = -vn / rm, ve / rn, ve * tl / rn
        a, b, c = -1.0 / rm, 1.0 / rn, tl / rn          # M_av = [[0, a, 0], [b, 0, 0], [c, 0, 0]]
        dv, ph = L.dv.start, L.phi.start
        # [v x] M_av - [(2 w_ie + w_en) x]
        cx, cy, cz = wen_x, 2.0 * wie_y + wen_y, 2.0 * wie_z + wen_z
        F[dv:dv + 3, dv:dv + 3] = ((-vu * b + vn * c, cz, -cy),
                                   (-ve * c - cz, vu * a, cx),
                                   (ve * b + cy, -vn * a - cx, 0.0))
        fx, fy, fz = float(f_n[0]), float(f_n[1]), float(f_n[2])
        F[dv:dv + 3, ph:ph + 3] = ((0.0, -fz, fy), (fz, 0.0, -fx), (-fy, fx, 0.0))
        F[L.dv, L.nabla] = c_nb
        F[ph:ph + 3, dv:dv + 3] = ((0.0, a, 0.0), (b, 0.0, 0.0), (c, 0.0, 0.0))
        wx, wy, wz = wen_x, wie_y + wen_y, wie_z + wen_z     # -[w_in x]
        F[ph:ph + 3, ph:ph + 3] = ((0.0, wz, -wy), (-wz, 0.0, wx), (wy, -wx, 0.0))
        F[L.phi, L.eps] = -c_nb
        if L.gscale is not None and w_b is not None:
            F[L.phi, L.gscale] = -c_nb @ gyro_scale_W(w_b)
        if L.ascale is not None and f_b is not None:
            F[L.dv, L.ascale] = c_nb @ gyro_scale_W(f_b)
        if L.arot is not None and f_b is not None:
            F[L.dv, L.arot] = -(c_nb @ skew3(f_b))
        if L.gsens is not None and f_b is not None:
            F[L.phi, L.gsens] = -(c_nb @ gyro_gsens_W(f_b))
        return F

    def discretize(self, F: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi, Qd) by the second-order series described in the module docstring."""
        # the temporaries go to buffers kept between steps (out=): the same operations in the
        # same order, on memory this step touched last time rather than fresh allocations
        w0, w1, w2, w3 = self._work
        Ft = np.multiply(F, dt, out=w0)
        phi = Ft @ Ft
        phi *= 0.5
        phi += Ft
        phi += self._eye
        a = np.multiply(F, self._qc_diag, out=w1)      # F Qc (Qc diagonal)
        fa = np.matmul(F, a, out=w2)                   # F^2 Qc
        b = np.matmul(a, F.T, out=w3)                  # F Qc F^T
        qd = np.add(a, a.T)
        qd *= 0.5 * dt * dt
        s = np.add(fa, fa.T, out=w0)                   # fa + fa.T + 2 b, left to right
        s += np.multiply(b, 2.0, out=w3)
        s *= dt ** 3 / 6.0
        qd += s
        qd += np.multiply(self.Qc, dt, out=w1)
        if self._flex_ix is not None:
            fc = self._flex_cache
            if fc is None or fc[0] != dt:    # the filter step is nearly always the same dt
                fc = self._flex_cache = (dt,) + self._flex_block(dt)
            phi[self._flex_ix] = fc[1]
            qd[self._flex_ix] = fc[2]
        return phi, qd

    def _flex_block(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact (Phi, Qd) of the critically damped 2nd-order Markov flexure, 3 axes.

        ``Phi = e^{-b t} [[1 + b t, t], [-b^2 t, 1 - b t]]``; the process is stationary with
        ``P_inf = diag(s^2, b^2 s^2)``, so ``Qd = P_inf - Phi P_inf Phi^T`` exactly.
        """
        b, sg = self.params.flexure_beta, self.params.flexure_sigma
        e = math.exp(-b * dt)
        # 2x2 algebra in floats and the kron(., I3) by one gather: np.kron costs ~40 us a call
        p11, p12, p21, p22 = e * (1 + b * dt), e * dt, -e * b * b * dt, e * (1 - b * dt)
        s2, bs2 = sg * sg, b * b * sg * sg                  # P_inf = diag(s2, bs2)
        a11, a12, a21, a22 = p11 * s2, p12 * bs2, p21 * s2, p22 * bs2     # Phi P_inf
        q11 = s2 - (a11 * p11 + a12 * p12)
        q12 = 0.0 - (a11 * p21 + a12 * p22)
        q21 = 0.0 - (a21 * p11 + a22 * p12)
        q22 = bs2 - (a21 * p21 + a22 * p22)
        p2 = np.array(((p11, p12), (p21, p22)))
        q2 = np.array(((q11, q12), (q21, q22)))
        # each axis is the same stationary process with its own variance: Qd scales with it
        return p2[_KRON_GATHER] * _KRON_I3, q2[_KRON_GATHER] * self._flex_q_mask


# kron(M, I3) for a 2x2 M as M[gather] * mask: block (i, j) of the 6x6 is M[i, j] I3
_KRON_GATHER = np.ix_((0, 0, 0, 1, 1, 1), (0, 0, 0, 1, 1, 1))
_KRON_I3 = np.kron(np.ones((2, 2)), np.eye(3))


def van_loan(F: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact (Phi, Qd) by Van Loan's matrix exponential (reference for tests and tools)."""
    from scipy.linalg import expm   # here, not at module level: scipy costs ~1 s to import
    n = F.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -F
    m[:n, n:] = Qc
    m[n:, n:] = F.T
    e = expm(m * dt)
    phi = e[n:, n:].T
    return phi, phi @ e[:n, n:]
