"""Resident memory along a replay: is it flat in the log length?

    .venv/bin/python -m bench.replay_memory LOG [--every FRAMES]

Replays LOG like ``shipatt replay`` (output to a temporary file) and prints the process's resident
set size every ``--every`` inbound frames (Linux ``/proc/self/statm``), then the peak. A replay
that streams levels off; one that keeps the log or its outputs grows with the log.
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * PAGE / 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.replay_memory", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="inbound candump -L log")
    ap.add_argument("--every", type=int, default=200_000, help="frames between samples (a multiple of 20000)")
    ap.add_argument("--config", help="firmware TOML configuration")
    args = ap.parse_args(argv)

    import cantools

    import dbc
    from drivers.candump import LogWriter, read_rx
    from drivers.firmware_host import replay
    from firmware_py.codec import Codec
    from firmware_py.loop import Firmware
    from tools.configtool import load

    cfg = load(args.config)
    fw = Firmware(cfg, Codec(cantools.database.load_file(dbc.path()), cfg.ids or None))
    points: list[tuple[int, float]] = []

    def sample(n: int) -> None:        # replay() reports every 20000 frames
        if n % args.every == 0:
            points.append((n, rss_mb()))

    # the same reader, host loop and writer as tools/replay.py
    with tempfile.TemporaryDirectory() as tmp, LogWriter(os.path.join(tmp, "out.log"), flush_every=0) as out:
        n = replay(fw, read_rx(args.log), int(round(1e6 / cfg.rates.loop_hz)), out.write, progress=sample)
    for k, mb in points:
        print(f"{k:10d} frames  RSS {mb:7.1f} MB")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6    # Linux: KiB
    print(f"{n} frames; peak RSS {peak:.1f} MB")
    return 0


if __name__ == "__main__":
    from bench.common import run_main
    sys.exit(run_main("python -m bench.replay_memory", main))
