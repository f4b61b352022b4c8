"""Strapdown inertial mechanization (ENU navigation frame, RFU body frame, WGS-84).

Hot path: plain floats and :mod:`math` (no numpy) so one update costs a few microseconds.

Per interval ``[t_{k-1}, t_k]`` of length ``dt`` (taken from timestamps, so intervals may be
irregular) the inputs are the gyro angle increment ``dθ_k`` and the accelerometer velocity
increment ``dv_k`` in the body frame (or mean rates, multiplied by ``dt``):

* attitude, two-sample ("one plus previous") coning correction::

      φ_k = dθ_k + (1/12) dθ'_{k-1} x dθ_k
      q_nb(k) = q(-ζ_k) ⊗ q_nb(k-1) ⊗ q(φ_k),       ζ_k = ω_in^n dt

  ``q(v)`` is the quaternion of rotation vector ``v``; ``ω_in = ω_ie + ω_en`` (Earth rate plus
  transport rate). ``dθ'_{k-1} = dθ_{k-1} dt_k/dt_{k-1}`` rescales the previous increment to
  the current interval length: for a smooth rate this keeps the coning term equal to the
  equal-interval derivation when the sample spacing jitters.
* velocity, rotation plus two-sample sculling compensation::

      dv_b = dv_k + ½ dθ_k x dv_k + (1/12)(dθ'_{k-1} x dv_k + dv'_{k-1} x dθ_k)
      dv_sf^n = (I - ½[ζ_k x]) C_nb(k-1) dv_b
      v_k = v_{k-1} + dv_sf^n + (g^n - (2ω_ie + ω_en) x v_{k-1}) dt

* position with the mean velocity of the interval::

      lat += v_N dt/(R_M + h),  lon += v_E dt/((R_N + h) cos lat),  h += v_U dt

``g^n`` is WGS-84 normal gravity with the height correction (:func:`firmware_py.earth.gravity`).
Earth-model terms are recomputed every step (cheap with math); the mid-interval extrapolation of
``ω_in`` and ``g`` is not done because they change by parts in 10^7 over 5 ms at ship speeds.
"""
from __future__ import annotations

import math

from . import earth
from .quat import (euler2q, q2euler, q2rv, qconj, qmul, qnlerp, qnormalize,  # noqa: F401 (re-exported)
                   qrot, qrot_t, rv2q)

_W = earth.RATE
_A = earth.A
_E2 = earth.E2
_radii = earth.radii_of_sin
_GE = earth.GAMMA_E
_GK = earth.GAMMA_K
_GH = 2.0 / earth.A * (1.0 + earth.F + earth.M)
_GH2 = 2.0 / earth.A * 2.0 * earth.F
_GHH = 3.0 / (earth.A * earth.A)


def gravity(lat: float, h: float) -> float:
    """Float version of :func:`firmware_py.earth.gravity` (same formula)."""
    s2 = math.sin(lat) ** 2
    g0 = _GE * (1.0 + _GK * s2) / math.sqrt(1.0 - _E2 * s2)
    return g0 * (1.0 - (_GH - _GH2 * s2) * h + _GHH * h * h)


class Strapdown:
    """Strapdown navigator state and update.

    State: ``q`` (q_nb, scalar first), ``v`` (ENU m/s), ``lat``, ``lon`` (rad), ``h`` (m).
    ``fn_sum`` accumulates the nav-frame specific-force increments (never reset): a filter takes
    the mean specific force over its own step as the difference of two readings over the step's
    length. ``last_fn`` is a slot for the filter's latest mean.
    """

    __slots__ = ("q", "v", "lat", "lon", "h", "coning", "sculling", "rotating_earth",
                 "_pdth", "_pdv", "_pdt", "fn_sum", "_n_norm", "last_fn")

    def __init__(self, lat: float, lon: float, h: float, q_nb=(1.0, 0.0, 0.0, 0.0),
                 v_n=(0.0, 0.0, 0.0), *, coning: bool = True, sculling: bool = True,
                 rotating_earth: bool = True):
        self.q = qnormalize(tuple(float(c) for c in q_nb))
        self.v = tuple(float(c) for c in v_n)
        self.lat, self.lon, self.h = float(lat), float(lon), float(h)
        self.coning = coning
        self.sculling = sculling
        self.rotating_earth = rotating_earth  # False: inertial, flat, for pure-kinematics tests
        self._pdth: tuple[float, float, float] | None = None   # the previous increments (coning, sculling)
        self._pdv: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._pdt = 0.0
        self.fn_sum = [0.0, 0.0, 0.0]
        self._n_norm = 0
        self.last_fn = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ public updates
    def update_rates(self, gyro, accel, dt: float) -> None:
        """Mean body rate (rad/s) and specific force (m/s^2) over an interval of ``dt`` s."""
        self.update(gyro[0] * dt, gyro[1] * dt, gyro[2] * dt,
                    accel[0] * dt, accel[1] * dt, accel[2] * dt, dt)

    def update_increments(self, dtheta, dvel, dt: float) -> None:
        """Angle (rad) and velocity (m/s) increments over an interval of ``dt`` s."""
        self.update(dtheta[0], dtheta[1], dtheta[2], dvel[0], dvel[1], dvel[2], dt)

    def reset_history(self) -> None:
        """Forget the previous increment (after a gap the coning term would be wrong)."""
        self._pdth = None

    def update(self, ax: float, ay: float, az: float, bx: float, by: float, bz: float,
               dt: float) -> None:
        """Core step: gyro increment (ax, ay, az), accel increment (bx, by, bz), interval dt."""
        if dt <= 0.0:
            return
        # ---- coning / sculling with the previous increment rescaled to this interval
        px = py = pz = 0.0
        ux = uy = uz = 0.0
        pd = self._pdth
        if pd is not None:
            s = dt / self._pdt
            px, py, pz = pd[0] * s, pd[1] * s, pd[2] * s
            pv = self._pdv
            ux, uy, uz = pv[0] * s, pv[1] * s, pv[2] * s
        self._pdth = (ax, ay, az)
        self._pdv = (bx, by, bz)
        self._pdt = dt
        if self.coning:
            k = 1.0 / 12.0
            rx = ax + k * (py * az - pz * ay)
            ry = ay + k * (pz * ax - px * az)
            rz = az + k * (px * ay - py * ax)
        else:
            rx, ry, rz = ax, ay, az
        if self.sculling:
            k = 1.0 / 12.0
            dx = bx + 0.5 * (ay * bz - az * by) + k * ((py * bz - pz * by) + (uy * az - uz * ay))
            dy = by + 0.5 * (az * bx - ax * bz) + k * ((pz * bx - px * bz) + (uz * ax - ux * az))
            dz = bz + 0.5 * (ax * by - ay * bx) + k * ((px * by - py * bx) + (ux * ay - uy * ax))
        else:
            dx, dy, dz = bx, by, bz

        # ---- Earth model at the start of the interval
        lat, h = self.lat, self.h
        ve, vn, vu = self.v
        if self.rotating_earth:
            sl, cl = math.sin(lat), math.cos(lat)
            rmh, rnh, d = _radii(sl, h)
            s2 = sl * sl
            g = _GE * (1.0 + _GK * s2) / math.sqrt(d) * (1.0 - (_GH - _GH2 * s2) * h + _GHH * h * h)
            wiey, wiez = _W * cl, _W * sl
            wenx, weny, wenz = -vn / rmh, ve / rnh, ve * sl / (cl * rnh)
        else:
            g = 0.0
            rmh = rnh = cl = 1.0
            wiey = wiez = wenx = weny = wenz = 0.0
        wx, wy, wz = wenx, wiey + weny, wiez + wenz          # ω_in
        zx, zy, zz = wx * dt, wy * dt, wz * dt               # ζ

        # ---- velocity (qrot, rv2q and qmul inlined: this runs for every IMU sample; the
        # expressions are the helpers' own, in the same order, so results are bit-identical)
        qw, qx, qy, qz = self.q
        tx = 2.0 * (qy * dz - qz * dy)
        ty = 2.0 * (qz * dx - qx * dz)
        tz = 2.0 * (qx * dy - qy * dx)
        fx = dx + qw * tx + qy * tz - qz * ty
        fy = dy + qw * ty + qz * tx - qx * tz
        fz = dz + qw * tz + qx * ty - qy * tx
        fx, fy, fz = (fx - 0.5 * (zy * fz - zz * fy),
                      fy - 0.5 * (zz * fx - zx * fz),
                      fz - 0.5 * (zx * fy - zy * fx))
        fs = self.fn_sum
        fs[0] += fx
        fs[1] += fy
        fs[2] += fz
        cx, cy, cz = wenx, 2.0 * wiey + weny, 2.0 * wiez + wenz   # 2ω_ie + ω_en
        ve1 = ve + fx - (cy * vu - cz * vn) * dt
        vn1 = vn + fy - (cz * ve - cx * vu) * dt
        vu1 = vu + fz + (-g - (cx * vn - cy * ve)) * dt
        self.v = (ve1, vn1, vu1)

        # ---- attitude: q(-ζ) ⊗ q ⊗ q(φ)
        nx, ny, nz = -zx, -zy, -zz
        a2 = nx * nx + ny * ny + nz * nz
        if a2 < 1e-10:
            k = 0.5 - a2 / 48.0
            pw, px, py, pz = 1.0 - a2 / 8.0, nx * k, ny * k, nz * k
        else:
            a = math.sqrt(a2)
            k = math.sin(0.5 * a) / a
            pw, px, py, pz = math.cos(0.5 * a), nx * k, ny * k, nz * k
        mw = pw * qw - px * qx - py * qy - pz * qz
        mx = pw * qx + px * qw + py * qz - pz * qy
        my = pw * qy - px * qz + py * qw + pz * qx
        mz = pw * qz + px * qy - py * qx + pz * qw
        a2 = rx * rx + ry * ry + rz * rz
        if a2 < 1e-10:
            k = 0.5 - a2 / 48.0
            qw, qx, qy, qz = 1.0 - a2 / 8.0, rx * k, ry * k, rz * k
        else:
            a = math.sqrt(a2)
            k = math.sin(0.5 * a) / a
            qw, qx, qy, qz = math.cos(0.5 * a), rx * k, ry * k, rz * k
        self.q = (mw * qw - mx * qx - my * qy - mz * qz,
                  mw * qx + mx * qw + my * qz - mz * qy,
                  mw * qy - mx * qz + my * qw + mz * qx,
                  mw * qz + mx * qy - my * qx + mz * qw)
        self._n_norm += 1
        if self._n_norm >= 64:  # renormalize now and then; drift per step is ~1e-16
            self._n_norm = 0
            self.q = qnormalize(self.q)

        # ---- position, mean velocity of the interval
        if self.rotating_earth:
            self.lat = lat + 0.5 * (vn + vn1) * dt / rmh
            self.lon += 0.5 * (ve + ve1) * dt / (rnh * cl)
            self.h = h + 0.5 * (vu + vu1) * dt

    def omega_in(self) -> tuple[float, float, float]:
        """ω_in^n = ω_ie + ω_en at the current state (rad/s)."""
        if not self.rotating_earth:
            return (0.0, 0.0, 0.0)
        sl, cl = math.sin(self.lat), math.cos(self.lat)
        rmh, rnh, _ = _radii(sl, self.h)
        ve, vn, _ = self.v
        return (-vn / rmh, _W * cl + ve / rnh, _W * sl + ve * sl / (cl * rnh))
