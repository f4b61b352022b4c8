"""Two source trees measured alternately in one run: whole-process replay and the live loop.

    python -m bench.side_by_side BASE_TREE NEW_TREE --log LOG [--repeats 3] [--live-seconds 20]
        [--live-repeats 2] [--rate] [-o RESULTS.json]

On a shared machine the load changes from minute to minute, so a figure is only comparable with
one taken right beside it: each repeat runs the base tree, then the new tree (each with its own
``.venv/bin/python``, cwd = the tree, so its code is imported), and records the 1-minute load
average with every figure. Replay: ``shipatt replay LOG`` as a child process, wall time and the
child's user+system CPU time (``resource.getrusage``), peak RSS, and whether the two output logs
are byte-identical. Live: :func:`bench.speed.live_loop` (and with ``--rate`` :func:`bench.speed.max_rate`)
of each tree in a child process, one run per repeat.
"""
from __future__ import annotations

import argparse
import filecmp
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_LIVE = """
import json, sys
from bench import speed
spec = speed.SpeedSpec(live_s={live_s}, live_repeats=1)
r = speed.live_loop(spec)["runs"][0]
out = {{k: r[k] for k in ("cpu_frac", "busy_frac", "latency_us", "processing_us", "tick_jitter_us",
                         "overruns", "late_ticks", "lost", "offered_fps", "crashed")}}
if {rate}:
    rt = speed.max_rate(speed.SpeedSpec())
    out["rate"] = {{k: rt[k] for k in ("max_sustained_compressed_fps", "max_sustained_padded_fps",
                                      "compressed_limit_reached", "padded_limit_reached")}}
    out["rate"]["compressed"] = [{{k: row[k] for k in ("scale", "offered_fps", "lost", "cpu_frac")}}
                                 for row in rt["compressed"]]
print("RESULT " + json.dumps(out))
"""


def _load() -> float:
    return os.getloadavg()[0]


def _python(tree: Path) -> str:
    return str(tree / ".venv" / "bin" / "python")


def _child_run(cmd: list[str], cwd: Path) -> tuple[int, str, float, float, float]:
    """(exit status, stderr, wall s, CPU s (user + system), peak RSS MB) of one child process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err = proc.stderr.read()
    _, status, ru = os.wait4(proc.pid, 0)       # this child's own resource usage
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, err, wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024.0


def replay_pair(trees: dict[str, Path], log: str, repeats: int, tmp: Path) -> list[dict]:
    rows = []
    for rep in range(repeats):
        outs = {}
        for name, tree in trees.items():
            out = tmp / f"{name}_{rep}.log"
            load = _load()
            code, err, wall, cpu, rss = _child_run([_python(tree), "-m", "tools.cli", "replay", log, "-o", str(out)],
                                                   tree)
            if code != 0:
                raise SystemExit(f"{tree}: replay failed: {err.strip().splitlines()[-1:]}")
            outs[name] = out
            rows.append({"repeat": rep + 1, "tree": name, "wall_s": wall, "cpu_s": cpu, "rss_mb": rss,
                         "load": load})
            print(f"replay {rep + 1} {name}: wall {wall:.2f} s cpu {cpu:.2f} s (load {load:.2f})", flush=True)
        a, b = outs.values()
        same = filecmp.cmp(a, b, shallow=False)
        for r in rows[-2:]:
            r["outputs_identical"] = same
    return rows


def live_pair(trees: dict[str, Path], live_s: float, repeats: int, rate: bool) -> list[dict]:
    rows = []
    for rep in range(repeats):
        for name, tree in trees.items():
            load = _load()
            code = _LIVE.format(live_s=live_s, rate=bool(rate and rep == 0))
            res = subprocess.run([_python(tree), "-c", code], cwd=tree, capture_output=True, text=True)
            line = [x for x in res.stdout.splitlines() if x.startswith("RESULT ")]
            if res.returncode != 0 or not line:
                raise SystemExit(f"{tree}: live run failed: {res.stderr.strip().splitlines()[-1:]}")
            r = {"repeat": rep + 1, "tree": name, "load": load, "load_after": _load(), **json.loads(line[0][7:])}
            rows.append(r)
            print(f"live {rep + 1} {name}: cpu {100 * r['cpu_frac']:.2f} %, p99 latency "
                  f"{r['latency_us']['p99']:.0f} us, lost {r['lost']} (load {load:.2f})", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.side_by_side", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", help="source tree of the base commit (with its own .venv)")
    ap.add_argument("new", help="source tree of the new commit (with its own .venv)")
    ap.add_argument("--log", help="inbound candump log for the replay figures (none: no replay)")
    ap.add_argument("--repeats", type=int, default=3, help="replay pairs (default 3)")
    ap.add_argument("--live-seconds", type=float, default=0.0, help="live run length, s (0: no live runs)")
    ap.add_argument("--live-repeats", type=int, default=2, help="live pairs (default 2)")
    ap.add_argument("--rate", action="store_true", help="also the highest sustained frame rate (first live pair)")
    ap.add_argument("-o", "--output", help="JSON file for every figure")
    args = ap.parse_args(argv)
    trees = {"base": Path(args.base).resolve(), "new": Path(args.new).resolve()}
    for name, tree in trees.items():
        if not Path(_python(tree)).exists():
            ap.error(f"{name} tree {tree}: no .venv/bin/python there")
    if args.log and not os.path.isfile(args.log):
        ap.error(f"--log {args.log}: no such file")
    if args.output and os.path.exists(args.output):
        ap.error(f"-o {args.output}: exists (not overwritten)")
    result: dict = {"trees": {k: str(v) for k, v in trees.items()}, "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    with tempfile.TemporaryDirectory() as tmp:
        if args.log:
            result["replay"] = replay_pair(trees, os.path.abspath(args.log), args.repeats, Path(tmp))
    if args.live_seconds > 0:
        result["live"] = live_pair(trees, args.live_seconds, args.live_repeats, args.rate)
    if args.output:
        Path(args.output).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
