"""Exit codes of ``shipatt run`` and ``shipatt selftest`` (one place; docs/deployment.md lists them).

systemd's ``Restart=on-failure`` restarts on any non-zero code; the unit file's
``RestartPreventExitStatus=`` names CONFIG, because restarting cannot fix a bad configuration.
"""
from __future__ import annotations

OK = 0
CHECK_FAILED = 1    # selftest: at least one check FAILed
CONFIG = 2          # bad option or configuration file (also argparse's usage error)
BUS = 3             # the CAN bus could not be opened (within --bus-wait)
INTERNAL = 4        # an unexpected error inside the program (a bug: the log has the details)

DESCRIPTIONS = {
    OK: "success (run: stopped by SIGTERM/SIGINT or --duration; selftest: every check PASSed)",
    CHECK_FAILED: "selftest: at least one check FAILed",
    CONFIG: "bad command-line option or configuration file",
    BUS: "CAN bus could not be opened (interface missing or down, within --bus-wait)",
    INTERNAL: "internal error (a bug; the log says what, --log-level debug shows the traceback)",
}
