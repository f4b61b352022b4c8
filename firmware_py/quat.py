"""Quaternion algebra of the firmware: plain-float tuples, scalar first, Hamilton product.

The one quaternion library of firmware_py/ (hot paths: math on floats, no numpy; a numpy call
on a 4-vector costs more than the arithmetic). Conventions: ``q_nb`` rotates body to navigation
frame (ENU), body RFU; Euler angles (roll, pitch, heading), sequence heading-pitch-roll (3-1-2),
heading clockwise from north in [0, 2 pi). :mod:`firmware_py.attitude` is the array (numpy)
counterpart used by the simulator, tools and tests as an independent reference.
"""
from __future__ import annotations

import math

import numpy as np


def rv2q(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """Quaternion (scalar first) of rotation vector (x, y, z)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-10:
        k = 0.5 - a2 / 48.0
        return (1.0 - a2 / 8.0, x * k, y * k, z * k)
    a = math.sqrt(a2)
    k = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), x * k, y * k, z * k)


def q2rv(q) -> tuple[float, float, float]:
    """Rotation vector of a unit quaternion (angle in [0, pi])."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-9:
        k = 2.0 / w
    else:
        k = 2.0 * math.atan2(s, w) / s
    return (x * k, y * k, z * k)


def qmul(p, q) -> tuple[float, float, float, float]:
    """Hamilton product p ⊗ q (scalar first)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)


def qconj(q) -> tuple[float, float, float, float]:
    return (q[0], -q[1], -q[2], -q[3])


def qrot(q, v) -> tuple[float, float, float]:
    """C(q) v for a unit quaternion q (v_n = C_nb v_b when q = q_nb)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec x v ;  v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty,
            vy + w * ty + z * tx - x * tz,
            vz + w * tz + x * ty - y * tx)


def qrot_t(q, v) -> tuple[float, float, float]:
    """C(q)^T v (v_b = C_nb^T v_n)."""
    return qrot((q[0], -q[1], -q[2], -q[3]), v)


def qnormalize(q) -> tuple[float, float, float, float]:
    w, x, y, z = q
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return (w * n, x * n, y * n, z * n)


def q2euler(q) -> tuple[float, float, float]:
    """(roll, pitch, heading) of q_nb, conventions of :mod:`firmware_py.attitude`."""
    w, x, y, z = q
    c21 = 2.0 * (y * z + w * x)
    c20 = 2.0 * (x * z - w * y)
    c22 = w * w - x * x - y * y + z * z
    c01 = 2.0 * (x * y - w * z)
    c11 = w * w - x * x + y * y - z * z
    pitch = math.asin(max(-1.0, min(1.0, c21)))
    roll = math.atan2(-c20, c22)
    heading = math.atan2(c01, c11) % (2.0 * math.pi)
    return roll, pitch, heading


def euler2q(roll: float, pitch: float, heading: float) -> tuple[float, float, float, float]:
    """q_nb for C_nb = Rz(-heading) Rx(pitch) Ry(roll) (3-1-2), scalar first, w >= 0."""
    ch, sh = math.cos(0.5 * heading), -math.sin(0.5 * heading)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    # qz(-heading) ⊗ qx(pitch) = (ch cp, ch sp, sh sp, sh cp); then ⊗ qy(roll)
    a, b, c, d = ch * cp, ch * sp, sh * sp, sh * cp
    q = (a * cr - c * sr, b * cr - d * sr, a * sr + c * cr, d * cr + b * sr)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def qnlerp(q0, q1, f: float) -> tuple[float, float, float, float]:
    """Normalized linear interpolation (q0 at f=0, q1 at f=1); exact enough for tiny steps."""
    s = 1.0 if (q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]) >= 0.0 else -1.0
    g = 1.0 - f
    return qnormalize((g * q0[0] + s * f * q1[0], g * q0[1] + s * f * q1[1],
                       g * q0[2] + s * f * q1[2], g * q0[3] + s * f * q1[3]))


def q2dcm(q) -> np.ndarray:
    """C(q) as a 3x3 array (C_nb for q = q_nb)."""
    w, x, y, z = q
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])


def euler_jacobian(q, right: bool = False) -> np.ndarray:
    """d(roll, pitch, heading)/d(phi) for C_true = (I + [phi x]) C (numeric, 1e-6 rad); with
    ``right``, for a rotation on the body side, C_true = C (I + [phi x]) (the mounting's)."""
    e0 = np.array(q2euler(q))
    J = np.empty((3, 3))
    for k in range(3):
        v = [0.0, 0.0, 0.0]
        v[k] = 1e-6
        e1 = np.array(q2euler(qmul(q, rv2q(*v)) if right else qmul(rv2q(*v), q)))
        d = e1 - e0
        d[2] = (d[2] + math.pi) % (2 * math.pi) - math.pi
        d[0] = (d[0] + math.pi) % (2 * math.pi) - math.pi
        J[:, k] = d / 1e-6
    return J
