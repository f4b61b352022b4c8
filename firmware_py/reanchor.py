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

Remedy: once the mounting estimate has stayed more than :data:`MIN_OFFSET_RAD` and more than
:data:`SIGNIFICANCE` sigma (the mounting block of P) from the mounting the filter started from for
:data:`HOLD_US`, the filter starts again (coarse alignment, priors) from the *learned* mounting.
Only the mounting is kept: the biases and scale factors were learned through the same wrong
linearization (keeping them left the harbour case at 92 % inside 3 sigma). With it, ship-mounting
(the harbour case above as a named scenario, 20 seeds x 60 s) is inside 3 sigma on every axis
for >= 99.2 % of the worst run's valid outputs, against 0-7 % before. A unit mounted as
configured never restarts (every named scenario: output byte-identical).

Thresholds: 1 deg has a second-order error of 0.009 deg, below any sigma the unit reports; the
hold ignores the first steps, where attitude and mounting are one unresolved direction and the
estimate swings by a degree and back, and manoeuvres that move it for a few seconds; the 3 sigma
keeps a low-grade unit, whose estimate wanders by a degree inside its own uncertainty, from
restarts that cost it its learned biases. A threshold relative to the attitude sigma (restart only
where the second-order error matters against it) spared consumer units more restarts but left
the consumer harbour case at 69 % inside 3 sigma in its worst run: not adopted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .quat import q2rv, qconj, qmul

MIN_OFFSET_RAD = math.radians(1.0)
HOLD_US = 10_000_000
# ... and beyond 3 sigma of the mounting's own uncertainty: a consumer unit's estimate wanders by a
# degree within what its sigma allows (its triads' rotation against the case is of that size),
# and a restart costs it its learned biases (60 s matrix, consumer, median pitch / heading with
# the bare 1 deg rule: harbour 0.152 -> 0.218 deg, turns 0.162 -> 0.201 deg heading; with the
# 3 sigma the harbour and turns cells are back to 0.152 and 0.155)
SIGNIFICANCE = 3.0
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

    def restart_due(self, q_ms, t_us: int, mount_sigma: float = 0.0) -> bool:
        """Feed the mounting estimate and its largest 1-sigma after each filter step; True once
        it has stayed more than MIN_OFFSET_RAD and SIGNIFICANCE sigma from the anchor for HOLD_US."""
        limit = max(MIN_OFFSET_RAD, SIGNIFICANCE * mount_sigma)
        if rotation_angle(self.q_ms0, q_ms) <= limit:
            self.far_since_us = None
            return False
        if self.far_since_us is None:
            self.far_since_us = t_us
        return t_us - self.far_since_us >= HOLD_US
