"""systemd service notification (sd_notify) over the plain ``$NOTIFY_SOCKET`` datagram protocol.

Why not a library: the protocol is one ``sendto`` of ``KEY=VALUE`` lines to an AF_UNIX datagram
socket (sd_notify(3)); the `sdnotify` package adds nothing we need, hides every error and does not
read ``WATCHDOG_USEC``/``WATCHDOG_PID``. Without ``NOTIFY_SOCKET`` (not started by systemd, or
``Type=`` is not ``notify``) every call is a no-op.

:class:`ServiceHeartbeat` is the policy for the live loop: the host calls :meth:`ServiceHeartbeat.tick`
from the loop thread after every firmware tick, so ``WATCHDOG=1`` is sent only while the loop is
really ticking. A stalled loop stops petting and systemd kills and restarts the service
(``WatchdogSec=``); there is deliberately no side thread that could keep a dead loop alive.
"""
from __future__ import annotations

import logging
import os
import socket
from typing import Callable

log = logging.getLogger(__name__)

US = 1_000_000
#: pet the watchdog this often, as a fraction of WATCHDOG_USEC (sd_watchdog_enabled(3): "half")
WATCHDOG_FRACTION = 0.5
#: STATUS= (shown by ``systemctl status``) is refreshed this often at most, and on every mode change
STATUS_INTERVAL_S = 1.0


class Notifier:
    """Sends sd_notify messages; a no-op when ``$NOTIFY_SOCKET`` is not set."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        path = env.get("NOTIFY_SOCKET") or None
        self.path = path
        self._addr: str | bytes | None = None
        self._sock: socket.socket | None = None
        self._failed = False
        if path is not None:
            # "@name" is the Linux abstract namespace (leading NUL byte)
            self._addr = b"\0" + path[1:].encode() if path.startswith("@") else path
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)
        self.watchdog_usec = _watchdog_usec(env)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, **fields: object) -> bool:
        """Send ``KEY=value`` lines (e.g. ``notify(READY=1, STATUS="...")``); True when sent.

        Never raises: the supervisor being gone or its queue full must not stop the unit."""
        if self._sock is None or not fields:
            return False
        msg = "\n".join(f"{k}={v}" for k, v in fields.items()).encode()
        try:
            self._sock.sendto(msg, self._addr)
            return True
        except OSError as exc:
            if not self._failed:        # once: a broken socket would otherwise log 200 times/s
                self._failed = True
                log.warning("sd_notify to %s failed: %s", self.path, exc)
            return False

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _watchdog_usec(env) -> int | None:
    """WATCHDOG_USEC if the watchdog is meant for this process (WATCHDOG_PID absent or ours)."""
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.strip() != str(os.getpid()):
        return None
    return usec if usec > 0 else None


class ServiceHeartbeat:
    """READY / STATUS / WATCHDOG / STOPPING policy of ``shipatt run`` (time comes in as data).

    ``tick(now_s, mode, status)`` after every loop tick: the first call sends ``READY=1`` (the bus is
    open and the first tick ran); then ``WATCHDOG=1`` every ``WATCHDOG_FRACTION`` of the
    watchdog interval and ``STATUS=`` when the text changes (at most every ``STATUS_INTERVAL_S``,
    at once when the mode in it changes).
    """

    def __init__(self, notifier: Notifier, pet_interval_s: float | None = None) -> None:
        self.notifier = notifier
        if pet_interval_s is None and notifier.watchdog_usec:
            pet_interval_s = notifier.watchdog_usec / US * WATCHDOG_FRACTION
        self.pet_interval_s = pet_interval_s
        self.ready = False
        self._next_pet = 0.0
        self._next_status = 0.0
        self._status: str | None = None
        self._mode: str | None = None

    def tick(self, now_s: float, mode: str, status: Callable[[], str]) -> None:
        """``status()`` is called only when STATUS= may be due (a 200 Hz loop must not format
        text it does not send); nothing at all happens without a notify socket."""
        if not self.notifier.enabled:
            return
        fields: dict[str, object] = {}
        if not self.ready:
            self.ready = True
            fields["READY"] = 1
        if self.pet_interval_s is not None and now_s >= self._next_pet:
            self._next_pet = now_s + self.pet_interval_s
            fields["WATCHDOG"] = 1
        if mode != self._mode or now_s >= self._next_status:
            self._next_status = now_s + STATUS_INTERVAL_S
            self._mode = mode
            text = status()
            if text != self._status:
                self._status = text
                fields["STATUS"] = text
        if fields:
            self.notifier.notify(**fields)

    def waiting(self, status: str, extend_s: float) -> None:
        """Before READY (e.g. waiting for the bus): say why, and extend the start timeout."""
        self.notifier.notify(STATUS=status, EXTEND_TIMEOUT_USEC=int(extend_s * US))

    def stopping(self, status: str = "stopping") -> None:
        self.notifier.notify(STOPPING=1, STATUS=status)
