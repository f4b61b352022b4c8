"""Re-anchoring: two-stage alignment for a mounting far from the configured one (issue 13).

The coarse attitude is master x *configured* mounting, so a unit mounted degrees away from what
was configured starts the filter with degrees of attitude error. The filter's error model is
small-angle, and the mounting columns of H use the start mounting (first-estimate Jacobian,
firmware_py/alignment.py): both are wrong by second-order terms of the offset (a few degrees
give a tenth of a degree), and in calm water the filter locks that error into its estimate
while its covariance shrinks. Measured (ship-harbour, ADIS16470 widened model, mounting rotation
(2, -1.5, 3) deg, 6 seeds x 60 s, default configuration): pitch 0.43 deg RMS with 83 % of the
valid outputs inside the reported 3 sigma, one run outside it for the whole minute; ship-ss4 the
same, worst run 82 %. A wider mounting prior makes it worse (the start error is the same, the
filter just trusts the wrong linearization longer).

Remedy: once the mounting estimate has stayed more than :data:`MIN_OFFSET_RAD` from the mounting
the filter started from for :data:`HOLD_US`, the filter starts again (coarse alignment, priors)
from the *learned* mounting. Only the mounting is kept: the biases and scale factors were learned
through the same wrong linearization (keeping them left the harbour case at 92 % inside 3 sigma).
With it the cases above are 100 % inside 3 sigma with no run beyond it; a unit mounted as
configured (every named scenario) never restarts, so its output is unchanged.

Thresholds: 1 deg has a second-order error of 0.009 deg, below any sigma the unit reports; the
hold ignores the first steps, where attitude and mounting are one unresolved direction and the
estimate swings by a degree and back, and manoeuvres that move it for a few seconds. A
sigma-relative threshold (restart only where the second-order error matters against the
filter's sigma) spared consumer units some restarts but left the consumer harbour case above
at 69 % inside 3 sigma in its worst run: not adopted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .quat import q2rv, qconj, qmul

MIN_OFFSET_RAD = math.radians(1.0)
HOLD_US = 10_000_000
# each restart starts closer to the true mounting; a mounting that still moves after this many
# is not settling, and restarting again would only keep the unit unaligned
MAX_RESTARTS = 3


def rotation_angle(q_from, q_to) -> float:
    """Angle of the rotation from ``q_from`` to ``q_to``, rad."""
    x, y, z = q2rv(qmul(qconj(q_from), q_to))
    return math.sqrt(x * x + y * y + z * z)


@dataclass
class MountingAnchor:
    """The mounting one filter run started from (its linearization point) and how long the
    estimate has been far from it."""
    q_ms0: tuple                    # stern body -> master body, at the filter's start
    far_since_us: int | None = None

    def restart_due(self, q_ms, t_us: int) -> bool:
        """Feed the mounting estimate after each filter step; True once it has stayed more than
        MIN_OFFSET_RAD from the anchor for HOLD_US."""
        if rotation_angle(self.q_ms0, q_ms) <= MIN_OFFSET_RAD:
            self.far_since_us = None
            return False
        if self.far_since_us is None:
            self.far_since_us = t_us
        return t_us - self.far_since_us >= HOLD_US
