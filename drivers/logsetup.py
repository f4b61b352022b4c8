"""Logging of the long-running commands to stderr, journald-aware.

Under systemd (``$JOURNAL_STREAM`` names our stderr) journald adds the time and the unit, so the
lines carry no timestamp of their own and start with the syslog priority prefix ``<N>``, which
journald turns into the entry's priority (``journalctl -p warning``). On a terminal the lines
carry a local time and the level name.
"""
from __future__ import annotations

import logging
import os
import sys

LEVELS = ("debug", "info", "warning", "error")
_SYSLOG_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
                    logging.CRITICAL: 2}


def stderr_is_journal(stream=None, environ=None) -> bool:
    """True when ``$JOURNAL_STREAM`` ("device:inode") is the file behind ``stream``."""
    env = os.environ if environ is None else environ
    value = env.get("JOURNAL_STREAM", "")
    stream = sys.stderr if stream is None else stream
    try:
        dev, ino = (int(x) for x in value.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


class JournalFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        prio = _SYSLOG_PRIORITY.get(record.levelno, 6)
        return f"<{prio}>" + super().format(record)


def configure(level: str = "info", stream=None, environ=None) -> logging.Handler:
    """Route the root logger to ``stream`` (stderr) at ``level``; returns the handler."""
    stream = sys.stderr if stream is None else stream
    handler = logging.StreamHandler(stream)
    if stderr_is_journal(stream, environ):
        handler.setFormatter(JournalFormatter("%(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S"))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level.upper())
    # python-can says "Created a socket" and the like at INFO: library chatter, not unit events
    logging.getLogger("can").setLevel(logging.DEBUG if level == "debug" else logging.WARNING)
    return handler
