"""The attitude solution as the receiver sees it, rebuilt from the frames the firmware sent.

NMEA 0183 sentences and NMEA 2000 PGNs must say exactly what ``STERN_ATTITUDE`` says for the
same instant. So they are not computed from the filter's floats but decoded back from the output
set the firmware put on the bus (STERN_ATTITUDE + STERN_TIME + STERN_RATE, one E2E counter) and
the newest STERN_ACCURACY: the same quantised values, the same validity flag, the same time of
validity. The tap sits at the output side of the host and needs nothing from the loop's internals.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .codec import Codec
from .frames import Mode, SternAccuracy, SternOutput, SternStatus


@dataclass(frozen=True, slots=True)
class Solution:
    """One output instant: STERN_OUTPUT as decoded, plus the newest STERN_ACCURACY (rad)."""
    tov_us: int                                 # ship time of validity (unix microseconds)
    roll: float                                 # rad, positive starboard down
    pitch: float                                # rad, positive bow up
    heading: float                              # rad, [0, 2*pi), clockwise from true north
    rate_body: tuple[float, float, float]       # rad/s, stern body RFU
    mode: Mode
    status: SternStatus
    att_valid: bool
    sigma: SternAccuracy | None                 # None until the first STERN_ACCURACY

    @property
    def heading_rate(self) -> float:
        """Rate of turn (rad/s): the heading's rate, positive turning to starboard (clockwise
        seen from above), i.e. minus the body rate projected on the local vertical."""
        sr, cr = math.sin(self.roll), math.cos(self.roll)
        sp, cp = math.sin(self.pitch), math.cos(self.pitch)
        wx, wy, wz = self.rate_body
        return -(-cp * sr * wx + sp * wy + cp * cr * wz)


class OutputTap:
    """Feed every frame the firmware sent; returns a :class:`Solution` when an output set completes.

    Uses its own :class:`Codec` (same DBC and ids as the firmware's) so its receive state never
    touches the firmware's. ``t_us`` (the host time the frames were sent at) is the reference that
    unwraps the 32-bit STERN_TOV.
    """

    def __init__(self, codec: Codec):
        self.codec = codec
        ids = codec.ids
        self._output_ids = frozenset(ids[n] for n in ("STERN_ATTITUDE", "STERN_TIME", "STERN_RATE"))
        self._accuracy_id = ids["STERN_ACCURACY"]
        self.sigma: SternAccuracy | None = None

    def feed(self, t_us: int, can_id: int, data: bytes) -> Solution | None:
        if can_id != self._accuracy_id and can_id not in self._output_ids:
            return None
        self.codec.time_ref_us = t_us
        res = self.codec.decode(can_id, data)
        if isinstance(res, SternAccuracy):
            self.sigma = res
            return None
        if isinstance(res, SternOutput):
            return Solution(res.tov_us, res.roll, res.pitch, res.heading % (2.0 * math.pi),
                            tuple(res.rate_body), res.mode, res.status, bool(res.att_valid), self.sigma)
        return None     # a partial set (None) or a Rejection (not our own frames): nothing to say
