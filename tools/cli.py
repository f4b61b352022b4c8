"""``shipatt``: one command-line entry with a subcommand per program.

Each subcommand lives in its own module with a ``main(argv) -> int``; modules are imported only
when their subcommand runs, so ``shipatt --help`` is instant and a broken optional dependency
(e.g. matplotlib) only affects the commands that need it.
"""
from __future__ import annotations

import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("tools.demo:main", "simulated ship, emulators, firmware and receiver on a virtual bus; accuracy summary"),
    "run": ("tools.run:main", "the firmware on a live bus (socketcan can0/vcan0, virtual, udp_multicast)"),
    "emulate": ("tools.emulate:main", "bow master and stern IMU emulators transmitting a scenario in real time"),
    "replay": ("tools.replay:main", "the firmware over a recorded inbound candump log, in log time"),
    "listen": ("tools.listen:main", "receiver-side consumer printing decoded corrected attitude and status"),
    "sim": ("tools.sim.run:main_sim", "simulate a named scenario: candump log, truth, scenario TOML"),
    "import": ("tools.sim.importer:main_import", "turn recorded IMU.csv and MASTER.csv into bus traffic"),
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
    lines = ["usage: shipatt COMMAND [options]   (shipatt COMMAND --help for its options)", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"shipatt: unknown command '{name}'\n\n{usage()}", file=sys.stderr)
        return 2
    module, func = COMMANDS[name][0].split(":")
    try:
        rc = getattr(importlib.import_module(module), func)(rest)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `shipatt listen | head`
        return 0
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
