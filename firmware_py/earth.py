"""WGS-84 Earth model: radii of curvature, normal gravity, Earth and transport rates, ECEF.

Navigation frame ENU. Latitude and longitude in radians, height above the ellipsoid in metres.
Vectorized over leading dimensions like :mod:`firmware_py.attitude`.
"""
from __future__ import annotations

import math

import numpy as np

A = 6378137.0                      # semi-major axis, m
F = 1.0 / 298.257223563            # flattening
E2 = F * (2.0 - F)                 # first eccentricity squared
B = A * (1.0 - F)                  # semi-minor axis, m
GM = 3.986004418e14                # gravitational constant incl. atmosphere, m^3/s^2
RATE = 7.2921150e-5                # Earth rotation rate, rad/s
GAMMA_E = 9.7803253359             # normal gravity at the equator, m/s^2
GAMMA_K = 0.00193185265241         # Somigliana constant
M = RATE ** 2 * A ** 2 * B / GM    # geodetic parameter m


def principal_radii(lat, h=0.0):
    """(R_M + h, R_N + h): meridian and prime-vertical radii of curvature plus height."""
    s2 = np.sin(lat) ** 2
    d = 1.0 - E2 * s2
    rn = A / np.sqrt(d)
    rm = rn * (1.0 - E2) / d
    return rm + h, rn + h


def radii_of_sin(sl: float, h: float) -> tuple[float, float, float]:
    """Float twin of :func:`principal_radii` from sin(latitude) (hot paths: math, no numpy);
    the only other place the radii are computed. Returns (R_M + h, R_N + h, 1 - e^2 sin^2 lat)."""
    d = 1.0 - E2 * sl * sl
    rn = A / math.sqrt(d)
    return rn * (1.0 - E2) / d + h, rn + h, d


def gravity(lat, h=0.0):
    """Magnitude of WGS-84 normal gravity (Somigliana, second-order height correction), m/s^2."""
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + GAMMA_K * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M - 2.0 * F * s2) * h + 3.0 * h * h / (A * A))


def gravity_n(lat, h=0.0) -> np.ndarray:
    """Normal gravity vector in ENU (points down)."""
    g = np.asarray(gravity(lat, h))
    out = np.zeros(g.shape + (3,))
    out[..., 2] = -g
    return out


def rate_n(lat) -> np.ndarray:
    """Earth rotation rate omega_ie in ENU, rad/s."""
    lat = np.asarray(lat, dtype=float)
    out = np.zeros(lat.shape + (3,))
    out[..., 1] = RATE * np.cos(lat)
    out[..., 2] = RATE * np.sin(lat)
    return out


def transport_rate_n(lat, h, v_n) -> np.ndarray:
    """Transport rate omega_en in ENU, rad/s, for ENU velocity ``v_n``."""
    v_n = np.asarray(v_n, dtype=float)
    rm, rn = principal_radii(lat, h)
    out = np.empty(np.broadcast(np.asarray(lat), v_n[..., 0]).shape + (3,))
    out[..., 0] = -v_n[..., 1] / rm
    out[..., 1] = v_n[..., 0] / rn
    out[..., 2] = v_n[..., 0] * np.tan(lat) / rn
    return out


def lla_to_ecef(lat, lon, h) -> np.ndarray:
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    h = np.asarray(h, dtype=float)
    rn = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    cl = np.cos(lat)
    return np.stack([(rn + h) * cl * np.cos(lon),
                     (rn + h) * cl * np.sin(lon),
                     (rn * (1.0 - E2) + h) * np.sin(lat)], axis=-1)


def ecef_to_lla(r: np.ndarray):
    """(lat, lon, h) from ECEF metres; Bowring start plus Newton iterations (sub-mm)."""
    r = np.asarray(r, dtype=float)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - E2))
    for _ in range(5):
        rn = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - rn
        lat = np.arctan2(z, p * (1.0 - E2 * rn / (rn + h)))
    rn = A / np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - rn
    return lat, lon, h


def dcm_ecef_to_enu(lat, lon) -> np.ndarray:
    """C_ne^T: maps ECEF vectors to ENU at (lat, lon)."""
    sl, cl = np.sin(lat), np.cos(lat)
    so, co = np.sin(lon), np.cos(lon)
    shape = np.broadcast(np.asarray(lat), np.asarray(lon)).shape
    c = np.empty(shape + (3, 3))
    c[..., 0, :] = np.stack([-so, co, np.zeros_like(co)], axis=-1)
    c[..., 1, :] = np.stack([-sl * co, -sl * so, cl], axis=-1)
    c[..., 2, :] = np.stack([cl * co, cl * so, sl], axis=-1)
    return c


def offset_lla(lat, lon, h, d_n):
    """Position displaced by a small ENU vector ``d_n`` (m), to first order in |d|/R."""
    d_n = np.asarray(d_n, dtype=float)
    rm, rn = principal_radii(lat, h)
    return (lat + d_n[..., 1] / rm,
            lon + d_n[..., 0] / (rn * np.cos(lat)),
            h + d_n[..., 2])


DEG = math.pi / 180.0
