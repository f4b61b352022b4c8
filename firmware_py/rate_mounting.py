"""The mounting from the angular rates alone: a coarse check for a unit installed far from its
configured axes (issue 13; docs/consistency.md, phase 16).

A rigid hull turns at one angular rate everywhere, so the master's body rate and the stern gyros
see the same vector in two frames: ``w_master = C_ms w_stern`` (C_ms the mounting, stern body to
master body, as ``SensorErrors.q_ms``). Over a window of a ship's motion, the rotation that best
maps one set of vectors onto the other is Wahba's problem, solved in closed form by the SVD of
``B = sum (w_m - mean w_m)(w_s - mean w_s)^T``. The means are taken out first, because the gyro
bias is constant over the window and the ship's own mean turn rate carries no direction. The
solution needs two directions of motion (roll and pitch, at sea or in a harbour); a window that
has only one leaves the rotation about it unresolved, and then nothing is decided.

Why: the filter's error model is small-angle. Re-anchoring (firmware_py/reanchor.py) brings a
mounting a few degrees to 20 deg off back, but a unit bolted 90 deg off in heading sends each new
alignment 90 deg astray. Measured on the independent simulator, ADIS16470, 5/2/1 deg, 180 s: 14
restarts, and the first ~0.3 s after each one was reported valid, with a sigma of 1 deg and the
heading 90 deg off. When this solution is more than :data:`GROSS_RAD` from the mounting the filter
runs, the loop aligns again from it (firmware_py/loop.py), once.
"""
from __future__ import annotations

import math

import numpy as np

from .attitude import dcm_to_quat
from .reanchor import rotation_angle

WINDOW_US = 10_000_000          # master sets with rates over this much master time decide it
MIN_PAIRS = 100
# the second singular value against the first: both directions of motion must be present
MIN_SPREAD = 0.05
# the share of the master's rate variance the solved rotation must explain. A flat calm leaves
# the rates in the noise, whose best rotation is a random one that explains nothing: both sets'
# noise stays in the residual (independent noise of equal size, 3000 windows of 100 pairs: at most
# -0.33). A harbour's 0.5 deg roll explains 0.76 (single gyro samples against the master's
# rates), a sea's 0.998.
MIN_EXPLAINED = 0.5
# a solution this far from the mounting the filter runs is an installation error that the
# small-angle filter cannot recover (re-anchoring covers up to ~20 deg: docs/consistency.md)
GROSS_RAD = math.radians(30.0)


class RateMounting:
    """Pair each master set's body rate with the newest stern gyro sample; at the end of each
    :data:`WINDOW_US` window, solve. A window whose motion has two directions and whose rotation
    explains the rates decides (:attr:`done`, :attr:`q_ms`); any other is dropped and the next
    window tried."""

    def __init__(self) -> None:
        self._pairs: list[tuple[tuple, tuple]] = []
        self._t0: int | None = None
        self.done = False
        self.q_ms: tuple | None = None
        self.spread = 0.0               # of the last window solved
        self.explained = 0.0

    def add(self, tov_us: int, master_rate, stern_rate) -> None:
        if self.done:
            return
        if self._t0 is None:
            self._t0 = tov_us
        self._pairs.append((tuple(master_rate), tuple(stern_rate)))
        if tov_us - self._t0 >= WINDOW_US and len(self._pairs) >= MIN_PAIRS:
            self._solve()

    def _solve(self) -> None:
        m = np.array([p[0] for p in self._pairs], float)
        s = np.array([p[1] for p in self._pairs], float)
        self._pairs = []
        self._t0 = None
        m -= m.mean(axis=0)
        s -= s.mean(axis=0)
        b = m.T @ s
        if not np.all(np.isfinite(b)):
            return
        u, sv, vt = np.linalg.svd(b)
        self.spread = float(sv[1] / sv[0]) if sv[0] > 0.0 else 0.0
        c = u @ np.diag([1.0, 1.0, float(np.sign(np.linalg.det(u @ vt)))]) @ vt
        total = float(np.sum(m * m))
        self.explained = 1.0 - float(np.sum((m - s @ c.T) ** 2)) / total if total > 0.0 else 0.0
        if self.spread >= MIN_SPREAD and self.explained >= MIN_EXPLAINED:
            self.done = True
            self.q_ms = tuple(float(x) for x in dcm_to_quat(c))

    def gross_offset(self, q_ms) -> float | None:
        """The angle from ``q_ms`` to the solved mounting, rad, if it is beyond :data:`GROSS_RAD`
        (else, or while not solved, None)."""
        if self.q_ms is None:
            return None
        a = rotation_angle(q_ms, self.q_ms)
        return a if a > GROSS_RAD else None
