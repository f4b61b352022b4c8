"""``shipatt``: one command-line entry with a subcommand per program.

Each subcommand lives in its own module with a ``main(argv) -> int``; modules are imported only
when their subcommand runs, so ``shipatt --help`` is instant and a broken optional dependency
(e.g. matplotlib) only affects the commands that need it.
"""
from __future__ import annotations

import importlib
import os
import sys

# One BLAS thread per process, unless the user set otherwise. The firmware's matrices are at most
# 40 x 40, where a BLAS thread pool only adds hand-overs (OpenBLAS's worker spins after each call
# it shares: ~0.1 s of CPU beside the loop in a 600 s replay here, none of the loop's own time),
# and where work is parallel it is parallel across processes (Dask workers, benchmark jobs), which
# a pool in every process would oversubscribe.
# Read once, when numpy loads: set before any subcommand imports it.
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("tools.demo:main", "simulated ship, emulators, firmware and receiver on a virtual bus; accuracy summary"),
    "run": ("tools.run:main", "the firmware on a live bus (socketcan can0/vcan0, virtual, udp_multicast)"),
    "emulate": ("tools.emulate:main", "bow master and stern IMU emulators transmitting a scenario in real time"),
    "replay": ("tools.replay:main", "the firmware over a recorded inbound candump log, in log time"),
    "listen": ("tools.listen:main", "receiver-side consumer printing decoded corrected attitude and status"),
    "sim": ("tools.sim.run:main_sim", "simulate a named scenario: candump log, truth, scenario TOML"),
    "import": ("tools.sim.importer:main", "turn recorded IMU.csv and MASTER.csv into bus traffic"),
    "busload": ("tools.busload:main", "bus load from the DBC cycle times or measured from a candump log"),
    "decode": ("tools.decode:main", "every DBC message of a candump log into its own CSV, with E2E/decoding failure counts"),
    "report": ("tools.report:main", "plots and summary (json, md) of a firmware output log, against truth if given"),
    "monitor": ("tools.monitor:main", "live terminal view of inbound/outbound data and the unit's health"),
    "batch": ("tools.batch:main", "replay + decode + report summary of many logs (Dask cluster or local), one table"),
    "bench": ("tools.bench:main", "benchmarks: accuracy matrix (bench accuracy) and speed (bench speed)"),
    "selftest": ("tools.selftest:main", "power-on self-test: listen a few seconds, one PASS/FAIL line per check"),
    "config": ("tools.configtool:main", "print the default configuration or check a configuration file"),
}


def usage() -> str:
    width = max(len(c) for c in COMMANDS)
    lines = ["usage: shipatt COMMAND [options]   (shipatt COMMAND --help for its options; shipatt --version)",
             "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version
    try:
        return dist_version("shipatt")
    except PackageNotFoundError:   # run from a source tree that was never installed
        return "unknown (not installed)"


def user_error(exc: BaseException) -> str | None:
    """The one line for an error caused by what the user gave (a file, an option, a bus), or None
    for a bug (which keeps its traceback). Each command reports its own errors first; this is the
    net under them, so that no bad input ever ends in a traceback."""
    from drivers.bus import BusConfigError, BusOpenError
    from drivers.candump import CandumpFormatError
    from drivers.outfiles import OutputError
    from firmware_py.config import ConfigError
    if isinstance(exc, (OutputError, ConfigError, BusOpenError, CandumpFormatError)):
        return str(exc)
    if isinstance(exc, BusConfigError):
        return f"bus (--interface/--channel): {exc}"
    if isinstance(exc, UnicodeDecodeError):
        return f"not a text file (byte {exc.start} is not {exc.encoding}): give a candump -L log or CSV"
    if isinstance(exc, OSError) and exc.filename:
        return f"{exc.filename}: {exc.strerror}"
    return None


def one_blas_thread() -> None:
    for var in BLAS_THREAD_VARS:
        os.environ.setdefault(var, "1")


def main(argv: list[str] | None = None) -> int:
    one_blas_thread()
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print(usage(), file=sys.stderr)
        return 2
    if argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    if argv[0] == "--version":
        import firmware_py
        print(f"shipatt {version()} ({firmware_py.build_name()} build)")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"shipatt: unknown command '{name}'\n\n{usage()}", file=sys.stderr)
        return 2
    module, func = COMMANDS[name][0].split(":")
    try:
        rc = getattr(importlib.import_module(module), func)(rest)
    except KeyboardInterrupt:
        from drivers.outfiles import interrupted_report
        for line in interrupted_report() or ["interrupted"]:
            print(f"shipatt {name}: {line}", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `shipatt listen | head`
        return 0
    except Exception as exc:  # noqa: BLE001 - only user errors are turned into a line, see user_error
        line = user_error(exc)
        if line is None:
            raise
        print(f"shipatt {name}: {line}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
