"""Physical plausibility of IMU samples, beyond what the DBC range and the E2E CRC catch."""
from __future__ import annotations

import math

from .frames import ImuSample

DEG = math.pi / 180.0
# Physical plausibility of IMU samples beyond what the DBC range allows: the wire can carry
# +-163 deg/s, the sensor's specified range is +-150 deg/s; and no ship's rate or specific force
# changes this much between two samples. An 8-bit E2E CRC passes 1 in 256 random frames, so
# garbage that gets through must still be caught by the physics.
GYRO_MAX = 150.0 * DEG          # rad/s
GYRO_STEP_MAX = 0.5             # rad/s between consecutive samples (~29 deg/s)
ACCEL_STEP_MAX = 30.0           # m/s^2 between consecutive samples (~3 g: slamming shocks pass)


class ImuGate:
    """Judges each received sample against the last accepted one and the last received one."""

    def __init__(self) -> None:
        self._last_raw: ImuSample | None = None    # newest sample received (accepted or not)

    def plausible(self, s: ImuSample, last_accepted: ImuSample | None) -> bool:
        """Beyond the sensor's range, or a jump no ship makes between two samples: rejected.

        The jump is judged against the newest *received* sample too, so a real shock (two
        consistent samples in a row) passes and a rejected sample cannot lock the stream out.
        """
        g, a = s.gyro, s.accel
        if abs(g[0]) > GYRO_MAX or abs(g[1]) > GYRO_MAX or abs(g[2]) > GYRO_MAX:
            self._last_raw = s
            return False
        ok = True
        for ref in (last_accepted, self._last_raw):
            if ref is None:
                break
            rg, ra = ref.gyro, ref.accel
            ok = (abs(g[0] - rg[0]) < GYRO_STEP_MAX and abs(g[1] - rg[1]) < GYRO_STEP_MAX
                  and abs(g[2] - rg[2]) < GYRO_STEP_MAX and abs(a[0] - ra[0]) < ACCEL_STEP_MAX
                  and abs(a[1] - ra[1]) < ACCEL_STEP_MAX and abs(a[2] - ra[2]) < ACCEL_STEP_MAX)
            if ok:
                break
        self._last_raw = s
        return ok
