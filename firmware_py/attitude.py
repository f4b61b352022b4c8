"""Attitude mathematics: quaternions, direction cosine matrices, Euler angles, rotation vectors.

Conventions (docs/conventions.md):
- navigation frame n = ENU (x east, y north, z up); body frame b = RFU (x right, y forward, z up);
- ``C_nb`` is the direction cosine matrix that maps body vectors to navigation vectors:
  ``v_n = C_nb @ v_b``; ``q_nb`` is the same rotation as a unit quaternion, scalar first
  ``[w, x, y, z]``, with ``v_n = q_nb * v_b * conj(q_nb)``;
- Euler angles ``(roll, pitch, heading)`` in radians: heading clockwise from true north in
  [0, 2*pi), pitch positive bow up, roll positive starboard (right) side down. The body frame is
  reached from ENU by rotating about z by ``-heading``, then about the new x by ``pitch``, then
  about the new y by ``roll`` (3-1-2):  ``C_nb = Rz(-heading) @ Rx(pitch) @ Ry(roll)``.

Every function accepts a single value or arrays with leading dimensions (vectorized along them),
so the simulator and offline tools can use the same code as the firmware.
"""
from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def wrap_pi(a):
    """Wrap an angle (rad) to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % TWO_PI - math.pi


def wrap_2pi(a):
    """Wrap an angle (rad) to [0, 2*pi)."""
    return np.asarray(a) % TWO_PI


# --------------------------------------------------------------------------- Euler <-> DCM

def euler_to_dcm(roll, pitch, heading) -> np.ndarray:
    """``C_nb`` from roll, pitch, heading (rad)."""
    roll = np.asarray(roll, dtype=float)
    pitch = np.asarray(pitch, dtype=float)
    heading = np.asarray(heading, dtype=float)
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    # yaw angle about +z (counter-clockwise) is minus the heading
    ca, sa = np.cos(heading), -np.sin(heading)
    shape = np.broadcast(roll, pitch, heading).shape
    c = np.empty(shape + (3, 3))
    c[..., 0, 0] = ca * cr - sa * sp * sr
    c[..., 0, 1] = -sa * cp
    c[..., 0, 2] = ca * sr + sa * sp * cr
    c[..., 1, 0] = sa * cr + ca * sp * sr
    c[..., 1, 1] = ca * cp
    c[..., 1, 2] = sa * sr - ca * sp * cr
    c[..., 2, 0] = -cp * sr
    c[..., 2, 1] = sp
    c[..., 2, 2] = cp * cr
    return c


def dcm_to_euler(c: np.ndarray):
    """(roll, pitch, heading) in rad from ``C_nb``; heading in [0, 2*pi)."""
    c = np.asarray(c, dtype=float)
    pitch = np.arcsin(np.clip(c[..., 2, 1], -1.0, 1.0))
    roll = np.arctan2(-c[..., 2, 0], c[..., 2, 2])
    heading = wrap_2pi(np.arctan2(c[..., 0, 1], c[..., 1, 1]))
    return roll, pitch, heading


# --------------------------------------------------------------------------- quaternions

def quat_mult(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` (scalar first)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    c = np.empty(q.shape[:-1] + (3, 3))
    c[..., 0, 0] = w * w + x * x - y * y - z * z
    c[..., 0, 1] = 2.0 * (x * y - w * z)
    c[..., 0, 2] = 2.0 * (x * z + w * y)
    c[..., 1, 0] = 2.0 * (x * y + w * z)
    c[..., 1, 1] = w * w - x * x + y * y - z * z
    c[..., 1, 2] = 2.0 * (y * z - w * x)
    c[..., 2, 0] = 2.0 * (x * z - w * y)
    c[..., 2, 1] = 2.0 * (y * z + w * x)
    c[..., 2, 2] = w * w - x * x - y * y + z * z
    return c


def dcm_to_quat(c: np.ndarray) -> np.ndarray:
    """Quaternion (scalar first, w >= 0) from a DCM; numerically stable branch selection."""
    c = np.asarray(c, dtype=float)
    flat = c.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0.0:
            s = 2.0 * math.sqrt(1.0 + tr)
            q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
        else:
            s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
        out[i] = q
    out *= np.where(out[:, :1] < 0.0, -1.0, 1.0)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out.reshape(c.shape[:-2] + (4,))


def euler_to_quat(roll, pitch, heading) -> np.ndarray:
    return dcm_to_quat(euler_to_dcm(roll, pitch, heading))


def quat_to_euler(q: np.ndarray):
    return dcm_to_euler(quat_to_dcm(q))


# --------------------------------------------------------------------------- rotation vectors

def rotvec_to_quat(rv: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation by ``|rv|`` about ``rv`` (series form near zero)."""
    rv = np.asarray(rv, dtype=float)
    a2 = np.sum(rv * rv, axis=-1)
    a = np.sqrt(a2)
    small = a2 < 1e-8
    half = 0.5 * a
    # sin(a/2)/a with a Taylor series where a is tiny (avoids 0/0)
    k = np.where(small, 0.5 - a2 / 48.0, np.sin(half) / np.where(small, 1.0, a))
    w = np.where(small, 1.0 - a2 / 8.0, np.cos(half))
    return np.concatenate([w[..., None], rv * k[..., None]], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector of a unit quaternion (angle in [0, pi])."""
    q = np.asarray(q, dtype=float)
    q = q * np.where(q[..., :1] < 0.0, -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    w = q[..., 0]
    a = 2.0 * np.arctan2(s, w)
    small = s < 1e-9
    k = np.where(small, 2.0 / np.where(small, w, 1.0), a / np.where(small, 1.0, s))
    return v * k[..., None]


def rotvec_to_dcm(rv: np.ndarray) -> np.ndarray:
    return quat_to_dcm(rotvec_to_quat(rv))


def dcm_to_rotvec(c: np.ndarray) -> np.ndarray:
    return quat_to_rotvec(dcm_to_quat(c))


def attitude_difference(c_a: np.ndarray, c_b: np.ndarray) -> np.ndarray:
    """Small-rotation vector ``phi`` (nav frame) with ``C_a = (I - [phi x]) C_b`` to first order.

    That is ``C_a C_b^T = exp(-[phi x])``: ``phi`` is the angle by which attitude ``a`` is
    rotated back from ``b`` in the navigation frame, the misalignment convention of the error
    model (computed frame = true frame turned by ``-phi``).
    """
    c_a = np.asarray(c_a, dtype=float)
    c_b = np.asarray(c_b, dtype=float)
    return -dcm_to_rotvec(c_a @ np.swapaxes(c_b, -1, -2))


def euler_error(roll_a, pitch_a, heading_a, roll_b, pitch_b, heading_b):
    """Per-axis Euler differences a - b (rad), heading wrapped to [-pi, pi)."""
    return (np.asarray(roll_a) - roll_b,
            np.asarray(pitch_a) - pitch_b,
            wrap_pi(np.asarray(heading_a) - heading_b))
