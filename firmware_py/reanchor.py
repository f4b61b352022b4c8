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

Thresholds: 2 deg, because offsets up to about that size do not need it: with the mounting 2 deg
off in pitch alone, or 3 deg off in heading alone, the same harbour case stays inside 3 sigma
(>= 99 % of valid outputs, 6 seeds) without a restart, and a restart costs the learned biases.
A first rule at 1 deg restarted 6 of 20 consumer runs at sea state 6 whose mounting was as
configured (their estimate wanders by a degree inside its own uncertainty: the triads' rotation
against the case is of that size) and cost them 0.20 -> 0.24 deg roll over the first minute; at
2 deg no run of the 60 s matrix restarts except in ship-mounting. The offset must also be beyond
:data:`SIGNIFICANCE` sigma of the mounting's own uncertainty, and hold for :data:`HOLD_US`: in the
first steps attitude and mounting are one unresolved direction and the estimate swings by a
degree and back, and a manoeuvre moves it for a few seconds. A threshold relative to the
attitude sigma (restart only where the second-order error matters against it) left the consumer
harbour case at 69 % inside 3 sigma in its worst run: not adopted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .quat import q2rv, qconj, qmul

MIN_OFFSET_RAD = math.radians(2.0)
HOLD_US = 10_000_000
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
