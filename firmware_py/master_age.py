"""The master's age on arrival, watched for a time base that drifts (issue 13, phase 26).

Bow and stern stamp their data in one ship time base (GNSS/PPS, docs/protocol.md); the unit's
ship time is the IMU's clock (firmware_py/ship_time.py). A master set's age on arrival, ship time
when it arrives minus its time of validity, is then the master's output latency plus the bus's:
steady on a sound installation, with jitter that only ever adds (a frame can wait, it cannot come
early). If one of the two clocks leaves the shared time base (a master that lost its GNSS time and
runs on its own oscillator, an IMU clock no longer disciplined), the age walks away at the rate
the two clocks differ: 100 ppm, a plain crystal's tolerance, is 6 ms a minute. The filter's delay
state is a constant by design, so it reads the walk as hull flexure and restarts (docs/
consistency.md, phase 25), and once the age passes ``max_master_age_s`` (or the stamps run
``max_future_s`` ahead) every master set is rejected. The walk itself is measured here, before
either happens, so that the receiver and the integrator learn which fault it is.

Ship time itself is the IMU's stamps mapped to the host clock by the smallest IMU lag seen
(firmware_py/ship_time.py), which a single IMU set that arrives early moves for tens of seconds;
the walk is therefore measured on the host clock against both streams: per window of
:data:`WINDOW_US` the low envelope of the master's lag (arrival minus its time of validity) minus
the low envelope of the IMU's, each its :data:`ENVELOPE_RANK`-th smallest value so that a set or
two with a bad time or an odd arrival cannot move it. The host clock's offset cancels out. The first complete window is the reference; the walk is the latest window's difference minus
it, the rate the least-squares slope over the last :data:`RATE_WINDOWS` windows.
"""
from __future__ import annotations

WINDOW_US = 10_000_000     # 500 master sets at 50 Hz: the envelope is the bus's floor, not its jitter
ENVELOPE_RANK = 2          # the 3rd smallest age of a window (0-based): two outliers cannot move it
MIN_SETS = 5               # a window with fewer sets or samples (a stream mostly silent) is not a measurement
RATE_WINDOWS = 6           # the rate over the last minute of envelopes


_NONE = 1 << 60           # "no value yet" in the low-envelope slots (a short int in the compiled build)


class _Low:
    """The :data:`ENVELOPE_RANK` + 1 smallest values of a window and how many it saw."""

    def __init__(self) -> None:
        self.vals = [_NONE] * (ENVELOPE_RANK + 1)     # ascending
        self.n = 0

    def add(self, v: int) -> None:
        self.n += 1
        vals = self.vals
        if v >= vals[-1]:
            return
        i = len(vals) - 1
        while i > 0 and vals[i - 1] > v:
            vals[i] = vals[i - 1]
            i -= 1
        vals[i] = v

    def envelope(self) -> int | None:
        return self.vals[-1] if self.n >= MIN_SETS else None


class MasterAgeMonitor:
    """The master's age on arrival against the IMU's (the difference of their lags' low
    envelopes, us), its walk from the reference window and its rate."""

    def __init__(self, limit_us: int, window_us: int = WINDOW_US):
        self.limit_us = int(limit_us)
        self.window_us = int(window_us)
        self.reset()

    def reset(self) -> None:
        """Start again (the IMU's time base was learned again: the lags before are another clock's)."""
        self.reference_us: int | None = None
        self.drift_us: int | None = None            # latest complete window - reference
        self._win_start: int | None = None
        self._master = _Low()
        self._imu = _Low()
        self._envelopes: list[tuple[int, int]] = []  # (window end, envelope), the last RATE_WINDOWS

    def on_imu(self, host_us: int, tov_us: int) -> None:
        """One IMU sample arrived at host time ``host_us`` with time of validity ``tov_us``."""
        self._imu.add(host_us - tov_us)

    def on_master(self, host_us: int, tov_us: int) -> None:
        """One master set arrived at host time ``host_us`` with time of validity ``tov_us``."""
        if self._win_start is None:
            self._win_start = host_us
        elif host_us - self._win_start >= self.window_us:
            self._close(host_us)
        self._master.add(host_us - tov_us)

    def _close(self, now_us: int) -> None:
        em, ei = self._master.envelope(), self._imu.envelope()
        if em is not None and ei is not None:
            env = em - ei
            if self.reference_us is None:
                self.reference_us = env
            self.drift_us = env - self.reference_us
            self._envelopes.append((now_us, env))
            del self._envelopes[:-RATE_WINDOWS]
        self._win_start = now_us
        self._master = _Low()
        self._imu = _Low()

    @property
    def beyond(self) -> bool:
        """The age moved further than the limit from the reference: the shared time base is not
        to be trusted (STATUS_TIME_INVALID)."""
        d = self.drift_us
        return d is not None and abs(d) > self.limit_us

    @property
    def rate_ppm(self) -> float | None:
        """The age's rate of change over the last windows, ppm (us per s of ship time); None with
        fewer than three windows."""
        e = self._envelopes
        n = len(e)
        if n < 3:
            return None
        mt = sum(t for t, _ in e) / n
        ma = sum(a for _, a in e) / n
        sxx = sum((t - mt) * (t - mt) for t, _ in e)
        sxy = sum((t - mt) * (a - ma) for t, a in e)
        return 1e6 * sxy / sxx if sxx > 0.0 else None
