"""Short history of the stern solution, for comparing it with master data of an earlier instant.

A ring of the newest ``size`` IMU epochs: time, attitude q_nb, velocity, corrected body rate and
the cumulative sums (body angle, nav-frame velocity increment) from which the mean rate and
specific force over any interval are differences. :meth:`at` interpolates the solution to a
master time of validity (or extrapolates a little past the newest epoch); :meth:`correct`
applies a filter correction to the epochs after the comparison instant so the next interpolation
sees a consistent solution.
"""
from __future__ import annotations

from .quat import qmul, qnlerp, qnormalize, rv2q

RATE_AVG = 8   # stern-rate samples averaged around the comparison instant (noise / sqrt 8)


class SternHistory:
    __slots__ = ("size", "t", "q", "v", "w", "cum", "newest", "count")

    def __init__(self, size: int):
        self.size = int(size)
        self.t = [0] * self.size
        self.q: list = [None] * self.size
        self.v: list = [None] * self.size
        self.w: list = [None] * self.size
        self.cum: list = [None] * self.size
        self.newest = -1            # index of the newest epoch
        self.count = 0              # epochs held (<= size)

    def push(self, t_us: int, q, v, w, cum) -> None:
        i = self.newest + 1
        if i == self.size:
            i = 0
        self.newest = i
        self.t[i] = t_us
        self.q[i] = q
        self.v[i] = v
        self.w[i] = w
        self.cum[i] = cum
        if self.count < self.size:
            self.count += 1

    @property
    def newest_t(self) -> int:
        return self.t[self.newest]

    def at(self, t: int, max_extrapolation_s: float):
        """Stern (q, v, w, cum) at time t; None when outside the history."""
        size = self.size
        i = self.newest
        ht = self.t
        if t >= ht[i]:
            dt = (t - ht[i]) * 1e-6
            if dt > max_extrapolation_s:
                return None
            w = self.w[i]
            q = qmul(self.q[i], rv2q(w[0] * dt, w[1] * dt, w[2] * dt))
            c = self.cum[i]
            return q, self.v[i], w, (c[0] + w[0] * dt, c[1] + w[1] * dt, c[2] + w[2] * dt,
                                     c[3], c[4], c[5])
        for _ in range(self.count - 1):
            j = i - 1 if i > 0 else size - 1
            if ht[j] <= t:
                f = (t - ht[j]) / (ht[i] - ht[j])
                v0, v1 = self.v[j], self.v[i]
                g = 1.0 - f
                v = (g * v0[0] + f * v1[0], g * v0[1] + f * v1[1], g * v0[2] + f * v1[2])
                c0, c1 = self.cum[j], self.cum[i]
                c = tuple(g * a + f * b for a, b in zip(c0, c1))
                return qnlerp(self.q[j], self.q[i], f), v, self.mean_rate(i), c
            i = j
        return None

    def mean_rate(self, i: int) -> tuple[float, float, float]:
        """Mean stern body rate of up to RATE_AVG epochs centred on index i."""
        size, n = self.size, min(RATE_AVG, self.count)
        # newest index allowed: do not run past the newest sample
        ahead = (self.newest - i) % size
        k = (i + min(n // 2, ahead)) % size
        n = min(n, self.count - (self.newest - k) % size)    # never walk past the oldest entry
        sx = sy = sz = 0.0
        for _ in range(n):
            w = self.w[k]
            sx += w[0]
            sy += w[1]
            sz += w[2]
            k = k - 1 if k > 0 else size - 1
        return (sx / n, sy / n, sz / n)

    def correct(self, qc, dvx: float, dvy: float, dvz: float, t_from: int) -> None:
        """Apply the attitude correction qc (left) and velocity correction to the epochs from the
        newest back to the first at or before ``t_from``."""
        i, size = self.newest, self.size
        for _ in range(self.count):
            self.q[i] = qnormalize(qmul(qc, self.q[i]))
            hv = self.v[i]
            self.v[i] = (hv[0] - dvx, hv[1] - dvy, hv[2] - dvz)
            if self.t[i] <= t_from:
                break
            i = i - 1 if i > 0 else size - 1
