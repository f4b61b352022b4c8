"""Open the CAN port, waiting for it: at boot ``can0`` may appear after the service starts.

Retrying here, with a backoff and one clear log line per attempt, beats exiting and letting
systemd restart us (which would spam the journal with start/stop lines and restart counters).
A bad configuration is not retried: it cannot fix itself.
"""
from __future__ import annotations

import logging
import math
import time
from typing import Callable, TypeVar

import can

from drivers.bus import BusConfigError, MulticastOutsideNetnsError

log = logging.getLogger(__name__)
T = TypeVar("T")

BACKOFF_FIRST_S = 0.5
BACKOFF_MAX_S = 10.0

#: errors that may go away by themselves (interface not created / not up yet)
TRANSIENT = (can.CanError, OSError)
#: errors that will not (raised at once)
PERMANENT = (BusConfigError, MulticastOutsideNetnsError)


def backoff_delays(first_s: float = BACKOFF_FIRST_S, max_s: float = BACKOFF_MAX_S):
    """0.5, 1, 2, 4, 8, 10, 10, ... seconds."""
    d = first_s
    while True:
        yield d
        d = min(d * 2.0, max_s)


def open_with_retry(open_port: Callable[[], T], what: str, wait_s: float = 0.0,
                    should_stop: Callable[[], bool] = lambda: False,
                    on_wait: Callable[[str, float], None] | None = None,
                    sleep: Callable[[float], None] = time.sleep,
                    clock: Callable[[], float] = time.monotonic) -> T | None:
    """``open_port()`` until it succeeds, for up to ``wait_s`` seconds (``math.inf``: forever).

    Returns the port, or None when ``should_stop()`` became true while waiting. Raises the last
    transient error when the wait is over (``wait_s=0``: one attempt), permanent errors at once.
    ``on_wait(message, delay_s)`` is told before each pause (e.g. sd_notify STATUS).
    """
    start = clock()
    attempt = 0
    for delay in backoff_delays():
        attempt += 1
        try:
            port = open_port()
        except PERMANENT:
            raise
        except TRANSIENT as exc:
            left = wait_s - (clock() - start)
            if left <= 0:
                raise
            delay = min(delay, left)
            msg = f"bus={what} not available yet ({exc}); attempt={attempt} retry_in_s={delay:.1f}"
            # the first line and then every 10th: a bus missing all day must not flood the journal
            (log.warning if attempt == 1 or attempt % 10 == 0 else log.info)(msg)
            if on_wait is not None:
                on_wait(msg, delay)
            end = clock() + delay
            while clock() < end:
                if should_stop():
                    return None
                sleep(min(0.1, max(end - clock(), 0.0)))
            continue
        if attempt > 1:
            log.warning("bus=%s open after attempt=%d waited_s=%.1f", what, attempt, clock() - start)
        return port
    raise AssertionError("unreachable")  # backoff_delays is endless


def parse_wait(text: str) -> float:
    """``--bus-wait`` value: seconds >= 0, or ``inf``/``forever``."""
    if text.strip().lower() in ("inf", "forever", "infinity"):
        return math.inf
    v = float(text)
    if not v >= 0 or math.isnan(v):
        raise ValueError(text)
    return v


#: receive failing this long with nothing received: the interface is gone (a USB adapter
#: re-enumerated under a new index, the netdev deleted); the socket will not recover by itself
BUS_LOST_AFTER_S = 5.0


class BusLostWatch:
    """Tells when a port's receive has only failed for ``BUS_LOST_AFTER_S`` (time comes in).

    The caller then exits with exitcodes.BUS; systemd restarts the service and the bus is opened
    anew (waiting for it with --bus-wait), which a socket bound to a vanished interface cannot do.
    """

    def __init__(self, after_s: float | None = None) -> None:
        self.after_s = BUS_LOST_AFTER_S if after_s is None else after_s
        self._seen = (0, 0)
        self._failing_since: float | None = None

    def lost(self, now_s: float, rx_ok: int, rx_errors: int) -> bool:
        ok_before, err_before = self._seen
        self._seen = (rx_ok, rx_errors)
        if rx_ok != ok_before:
            self._failing_since = None
        elif rx_errors != err_before and self._failing_since is None:
            self._failing_since = now_s
        return self._failing_since is not None and now_s - self._failing_since >= self.after_s
