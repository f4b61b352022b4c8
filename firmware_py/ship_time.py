"""Ship-time base: the host clock mapped to the IMU's time base; the sole owner of "now".

The host clock need not be synchronized to ship time: the offset (host clock minus ship time) is
learned from the IMU stream as the smallest (arrival - time of validity) seen, which is the clock
offset plus the minimum bus latency; it then creeps up slowly so that clock drift is followed.
Until the first IMU sample the host clock itself is the reference (``valid`` is False).
"""
from __future__ import annotations

from enum import Enum

OFFSET_CREEP_US = 1      # per IMU sample: follows a drifting host clock at up to 200 ppm (200 Hz)


class TimeVerdict(Enum):
    OK = "ok"                    # the sample's time of validity is usable
    FUTURE = "future"            # ahead of ship time: reject the sample (it did not teach the offset)
    RELEARNED = "relearned"      # too many in the future in a row: the offset was learned again


class ShipTimeBase:
    def __init__(self, max_future_us: int, relearn_after: int):
        self.max_future_us = int(max_future_us)
        self.relearn_after = int(relearn_after)   # consecutive future samples before relearning
        self.offset_us: int | None = None
        self._future = 0

    @property
    def valid(self) -> bool:
        return self.offset_us is not None

    def now(self, host_us: int) -> int:
        """Ship time at host clock ``host_us``."""
        return host_us if self.offset_us is None else host_us - self.offset_us

    def learn(self, host_us: int, tov_us: int) -> TimeVerdict:
        """Learn from one IMU sample (arrival ``host_us``, time of validity ``tov_us``)."""
        lag = host_us - tov_us
        if self.offset_us is None:
            self.offset_us = lag
        elif lag < self.offset_us - self.max_future_us:
            self._future += 1
            if self._future > self.relearn_after:
                self.offset_us = lag
                self._future = 0
                return TimeVerdict.RELEARNED
            return TimeVerdict.FUTURE
        elif lag < self.offset_us:
            self.offset_us = lag
        else:
            self.offset_us += OFFSET_CREEP_US
        self._future = 0
        return TimeVerdict.OK

    def follow(self, host_us: int, tov_us: int) -> None:
        """The IMU's time base was reset: take this sample's offset as it is."""
        self.offset_us = host_us - tov_us
