"""Transfer-alignment measurements: lever-arm compensation, attitude residual, H matrix.

Measurement vector z (6) = [z_v; z_a] at the master's time of validity ``t = tov - tau_hat``
(the stern solution is interpolated to that instant)::

    z_v = V_stern(t) - (V_master + C_nm (w_nm^m x r_hat))            ENU, m/s
    z_a = rho,   C_stern(t) = (I - [rho x]) C_nm C_ms_hat             nav-frame small rotation

Linearized (see :mod:`firmware_py.error_model` for the state definitions)::

    z_v = dV + C_nm [w^m x] dr + a_s^n dtau                      + v_noise
    z_a = phi - C_ns (mu + theta_flex) - w_ns^n dtau             + a_noise

``C_nm [w^m x]`` is ``d(V_LA)/dr`` (with ``dr = r_true - r_hat``); the paper's literal H
(equation (8)) omits it (``h_variant="paper"``), which leaves r unobservable. ``w^m`` is the
master-frame angular rate relative to the navigation frame, from the master gyro or from the stern
gyro rotated by the mounting (``rate_source``). ``a_s^n`` is the stern acceleration and ``w_ns^n``
the stern angular rate in the nav frame: a master delay error ``dtau`` shifts the comparison
instant, so the residual grows with how fast the stern solution changes.
"""
from __future__ import annotations

import numpy as np

from .error_model import StateLayout, skew3
from .strapdown import q2rv, qconj, qmul, qrot

H_VARIANTS = ("full", "paper")
VEL = slice(0, 3)
ATT = slice(3, 6)
N_MEAS = 6


def lever_arm_velocity(q_nm, omega_m, r) -> tuple[float, float, float]:
    """C_nm (w x r): velocity of the point at lever arm r relative to the master (ENU, m/s)."""
    wx, wy, wz = omega_m
    rx, ry, rz = r
    return qrot(q_nm, (wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx))


def attitude_residual(q_hat, q_ref) -> tuple[float, float, float]:
    """rho with C(q_hat) = (I - [rho x]) C(q_ref): nav-frame misalignment of q_hat from q_ref."""
    rx, ry, rz = q2rv(qmul(q_hat, qconj(q_ref)))
    return (-rx, -ry, -rz)


def build_H(layout: StateLayout, c_nm: np.ndarray, omega_m, c_ns: np.ndarray, a_n, w_ns_n,
            h_variant: str = "full", out: np.ndarray | None = None) -> np.ndarray:
    """Measurement matrix (6 x n) for the state layout; ``out`` is reused when given."""
    L = layout
    H = out if out is not None else np.zeros((N_MEAS, L.n))
    # element and slice stores, no temporaries (np.eye, asarray): this runs every filter step
    H.fill(0.0)
    dv, ph = L.dv.start, L.phi.start
    H[0, dv] = H[1, dv + 1] = H[2, dv + 2] = 1.0
    H[3, ph] = H[4, ph + 1] = H[5, ph + 2] = 1.0
    if L.lever is not None and h_variant == "full":
        H[VEL, L.lever] = c_nm @ skew3(omega_m)
    if L.mount is not None or L.flex is not None:
        minus_c = -c_ns
        if L.mount is not None:
            H[ATT, L.mount] = minus_c
        if L.flex is not None:
            H[ATT, L.flex] = minus_c
    if L.delay is not None:
        d = L.delay.start
        H[VEL, d] = a_n
        wx, wy, wz = w_ns_n
        H[ATT, d] = (-wx, -wy, -wz)
    return H
