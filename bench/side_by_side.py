"""Two source trees measured alternately in one run: whole-process replay and the live loop.

    python -m bench.side_by_side BASE_TREE NEW_TREE --log LOG [--repeats 3] [--live-seconds 20]
        [--live-repeats 2] [--rate] [--process-seconds 60] [--process-repeats 3] [-o RESULTS.json]

On a shared machine the load changes from minute to minute, so a figure is only comparable with
one taken right beside it: each repeat runs the base tree, then the new tree (each with its own
``.venv/bin/python``, cwd = the tree, so its code is imported), and records the 1-minute load
average with every figure. Replay: ``shipatt replay LOG`` as a child process, wall time and the
child's user+system CPU time (``resource.getrusage``), peak RSS, and whether the two output logs
are byte-identical. Live: :func:`bench.speed.live_loop` (and with ``--rate`` :func:`bench.speed.max_rate`)
of each tree in a child process, one run per repeat. Process: :func:`bench.live_process.run`, the
tree's ``shipatt run`` alone in its process fed by this tree's ``shipatt emulate`` (the CPU of the
whole firmware process, as a unit runs it), one run per tree and repeat.
"""
from __future__ import annotations

import argparse
import filecmp
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import machine_info, machine_markdown, tree_python, write_section
from bench.profile_replay import log_span_s
from bench.speed import TARGETS

_TARGET_X = TARGETS["replay_x_realtime"]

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


def _commit(tree: Path) -> str:
    res = subprocess.run(["git", "-C", str(tree), "log", "-1", "--format=%h"], capture_output=True, text=True)
    return res.stdout.strip() if res.returncode == 0 else "?"


def _load() -> float:
    return os.getloadavg()[0]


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
            code, err, wall, cpu, rss = _child_run([tree_python(tree), "-m", "tools.cli", "replay", log, "-o", str(out)],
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
            res = subprocess.run([tree_python(tree), "-c", code], cwd=tree, capture_output=True, text=True)
            line = [x for x in res.stdout.splitlines() if x.startswith("RESULT ")]
            if res.returncode != 0 or not line:
                raise SystemExit(f"{tree}: live run failed: {res.stderr.strip().splitlines()[-1:]}")
            r = {"repeat": rep + 1, "tree": name, "load": load, "load_after": _load(), **json.loads(line[0][7:])}
            rows.append(r)
            print(f"live {rep + 1} {name}: cpu {100 * r['cpu_frac']:.2f} %, p99 latency "
                  f"{r['latency_us']['p99']:.0f} us, lost {r['lost']} (load {load:.2f})", flush=True)
    return rows


def process_pair(trees: dict[str, Path], seconds: float, repeats: int) -> list[dict]:
    from bench.live_process import HarnessError, run
    rows = []
    for rep in range(repeats):
        for name, tree in trees.items():
            load = _load()
            try:
                r = run(tree, seconds)
            except HarnessError as exc:
                raise SystemExit(str(exc)) from None
            rows.append({"repeat": rep + 1, "tree": name, "load": load, "load_after": _load(), **r})
            print(f"process {rep + 1} {name}: firmware process {100 * r['cpu_frac']:.2f} % of a core, "
                  f"p99 latency {_p99(r)} us, lost {r.get('lost', '?')} (load {load:.2f})", flush=True)
    return rows


def _pairs(rows: list[dict]) -> list[tuple[int, dict, dict]]:
    """(repeat, base row, new row) of each pair, in order."""
    pairs: dict[int, dict] = {}
    for r in rows:
        pairs.setdefault(r["repeat"], {})[r["tree"]] = r
    return [(k, pr["base"], pr["new"]) for k, pr in sorted(pairs.items())]


def _p99(row: dict) -> str:
    """p99 IMU-to-attitude latency of a process run, us ('–' for results taken before it was measured)."""
    la = row.get("latency_us")
    return "–" if not la or not la.get("n") else f"{la['p99']:.0f}"


def _median(xs):
    xs = sorted(xs)
    n = len(xs)
    return math.nan if n == 0 else (xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2]))


def report_markdown(result: dict, command: str, machine: str, ship_s: float | None) -> str:
    """The BENCHMARKS.md section: every figure with its load, medians and new/base ratios."""
    L = ["## Speed, side by side (`python -m bench.side_by_side`)\n", f"Command: `{command}`  ",
         f"Machine: {machine}  ", f"Run {result['started']}; base `{result['commits']['base']}`, "
         f"new `{result['commits']['new']}`. Each pair ran base then new, one after the other, so both saw "
         "the same load (1-minute load average given with every figure).\n"]
    rp = result.get("replay")
    if rp:
        L.append(f"### Whole-process replay (`shipatt replay`, {ship_s:.0f} s of log)\n" if ship_s else
                 "### Whole-process replay (`shipatt replay`)\n")
        L.append("| pair | base wall s | base CPU s | base RSS MB | new wall s | new CPU s | new RSS MB | outputs | load |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for k, b, n in _pairs(rp):
            L.append(f"| {k} | {b['wall_s']:.2f} | {b['cpu_s']:.2f} | {b['rss_mb']:.1f} | {n['wall_s']:.2f} | "
                     f"{n['cpu_s']:.2f} | {n['rss_mb']:.1f} | {'identical' if n['outputs_identical'] else '**differ**'} | "
                     f"{b['load']:.1f} / {n['load']:.1f} |")
        med = {t: {f: _median([r[f] for r in rp if r["tree"] == t]) for f in ("wall_s", "cpu_s", "rss_mb")}
               for t in ("base", "new")}
        b, n = med["base"], med["new"]
        L.append(f"| **median** | **{b['wall_s']:.2f}** | **{b['cpu_s']:.2f}** | {b['rss_mb']:.1f} | "
                 f"**{n['wall_s']:.2f}** | **{n['cpu_s']:.2f}** | {n['rss_mb']:.1f} | | |")
        line = (f"\nbase/new: **{b['cpu_s'] / n['cpu_s']:.2f}x less CPU** for the same output; wall time base/new "
                f"{b['wall_s'] / n['wall_s']:.2f} (with the load above the core count the wall time is mostly waiting "
                "for a core)")
        if ship_s:
            line += (f"; by CPU time {ship_s / b['cpu_s']:.0f}x -> **{ship_s / n['cpu_s']:.0f}x real time** "
                     f"(target {_TARGET_X:.0f}x)")
        L.append(line + ".\n")
    lv = result.get("live")
    if lv:
        L.append("### Live loop (`bench.speed.live_loop`, virtual bus, real time; one run per tree and pair)\n")
        L.append("| pair | tree | firmware CPU % | busy % | latency p50 / p99 / max us | processing p99 us | "
                 "overruns | lost | load |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for r in lv:
            la = r["latency_us"]
            L.append(f"| {r['repeat']} | {r['tree']} | {100 * r['cpu_frac']:.2f} | {100 * r['busy_frac']:.2f} | "
                     f"{la['p50']:.0f} / {la['p99']:.0f} / {la['max']:.0f} | {r['processing_us']['p99']:.0f} | "
                     f"{r['overruns']} | {r['lost']} | {r['load']:.1f} |")
        for t in ("base", "new"):
            rs = [r for r in lv if r["tree"] == t]
            L.append(f"| median | {t} | {100 * _median([r['cpu_frac'] for r in rs]):.2f} | "
                     f"{100 * _median([r['busy_frac'] for r in rs]):.2f} | "
                     f"{_median([r['latency_us']['p50'] for r in rs]):.0f} / "
                     f"{_median([r['latency_us']['p99'] for r in rs]):.0f} / "
                     f"{_median([r['latency_us']['max'] for r in rs]):.0f} | "
                     f"{_median([r['processing_us']['p99'] for r in rs]):.0f} | "
                     f"{_median([r['overruns'] for r in rs]):.0f} | {_median([r['lost'] for r in rs]):.0f} | |")
        rates = [r for r in lv if "rate" in r]
        if rates:
            L.append("\nHighest sustained inbound rate (`bench.speed.max_rate`, steps of 4 s, first loss ends the "
                     "steps; all-firmware traffic compressed in time k x, and padded with foreign-id frames):\n")
            L.append("| tree | all-firmware frames/s sustained | first step with loss | padded frames/s sustained | load |")
            L.append("|---|---|---|---|---|")
            for r in rates:
                rt = r["rate"]
                lossy = [row for row in rt["compressed"] if row["lost"] > 0]
                first = (f"k={lossy[0]['scale']}: {lossy[0]['offered_fps']:.0f} frames/s, {lossy[0]['lost']} lost"
                         if lossy else "none")
                L.append(f"| {r['tree']} | {rt['max_sustained_compressed_fps']:.0f} | {first} | "
                         f"{rt['max_sustained_padded_fps']:.0f}{'' if rt['padded_limit_reached'] else ' (no loss at the top step)'} | "
                         f"{r['load']:.1f} |")
        L.append("")
    pc = result.get("process")
    if pc:
        L.append("### Live loop, the firmware process alone (`bench.live_process`: `shipatt run` of each tree fed "
                 "by `shipatt emulate` in another process, udp_multicast in a private network namespace)\n")
        L.append("| pair | base CPU % | new CPU % | base / new latency p99 us | base lost | new lost | load |")
        L.append("|---|---|---|---|---|---|---|")
        for k, b, n in _pairs(pc):
            L.append(f"| {k} | {100 * b['cpu_frac']:.2f} | {100 * n['cpu_frac']:.2f} | {_p99(b)} / {_p99(n)} | "
                     f"{b.get('lost', '?')} | {n.get('lost', '?')} | {b['load']:.1f} / {n['load']:.1f} |")
        med = {t: _median([r["cpu_frac"] for r in pc if r["tree"] == t]) for t in ("base", "new")}
        L.append(f"| **median** | **{100 * med['base']:.2f}** | **{100 * med['new']:.2f}** | | | | |")
        L.append(f"\nbase/new: {med['base'] / med['new']:.2f}x less CPU for the whole firmware process (target "
                 f"{100 * TARGETS['live_cpu_frac']:.0f} % of one core).\n")
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.side_by_side", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", nargs="?", help="source tree of the base commit (with its own .venv)")
    ap.add_argument("new", nargs="?", help="source tree of the new commit (with its own .venv)")
    ap.add_argument("--from", dest="from_json", metavar="JSON",
                    help="no runs: render --markdown from the JSON of an earlier run (-o)")
    ap.add_argument("--log", help="inbound candump log for the replay figures (none: no replay)")
    ap.add_argument("--repeats", type=int, default=3, help="replay pairs (default 3)")
    ap.add_argument("--live-seconds", type=float, default=0.0, help="live run length, s (0: no live runs)")
    ap.add_argument("--live-repeats", type=int, default=2, help="live pairs (default 2)")
    ap.add_argument("--rate", action="store_true", help="also the highest sustained frame rate (first live pair)")
    ap.add_argument("--process-seconds", type=float, default=0.0,
                    help="window of the firmware-process-alone runs, s (0: none; bench.live_process)")
    ap.add_argument("--process-repeats", type=int, default=3, help="firmware-process pairs (default 3)")
    ap.add_argument("-o", "--output", help="JSON file for every figure")
    ap.add_argument("--markdown", help="markdown file whose speed-side-by-side section is rewritten "
                                       "(e.g. BENCHMARKS.md)")
    args = ap.parse_args(argv)
    if args.from_json:
        return _render(args, argv)
    if not (args.base and args.new):
        ap.error("give BASE_TREE and NEW_TREE (or --from JSON)")
    trees = {"base": Path(args.base).resolve(), "new": Path(args.new).resolve()}
    for name, tree in trees.items():
        if not Path(tree_python(tree)).exists():
            ap.error(f"{name} tree {tree}: no .venv/bin/python there")
    if args.log and not os.path.isfile(args.log):
        ap.error(f"--log {args.log}: no such file")
    if args.output and os.path.exists(args.output):
        ap.error(f"-o {args.output}: exists (not overwritten)")
    result: dict = {"trees": {k: str(v) for k, v in trees.items()},
                    "commits": {k: _commit(v) for k, v in trees.items()},
                    "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    info = machine_info()
    with tempfile.TemporaryDirectory() as tmp:
        if args.log:
            result["replay"] = replay_pair(trees, os.path.abspath(args.log), args.repeats, Path(tmp))
    if args.live_seconds > 0:
        result["live"] = live_pair(trees, args.live_seconds, args.live_repeats, args.rate)
    if args.process_seconds > 0:
        result["process"] = process_pair(trees, args.process_seconds, args.process_repeats)
    result["machine"] = machine_markdown(info)
    result["command"] = "python -m bench.side_by_side " + " ".join(argv if argv is not None else sys.argv[1:])
    result["ship_s"] = log_span_s(args.log) if args.log else None
    if args.output:
        Path(args.output).write_text(json.dumps(result, indent=1))
    if args.markdown:
        _write_markdown(Path(args.markdown), result)
    return 0


def _write_markdown(path: Path, result: dict) -> None:
    write_section(path, "speed-side-by-side",
                  report_markdown(result, result["command"], result["machine"], result["ship_s"]))
    print(f"wrote {path} (speed-side-by-side section)")


def _render(args, argv) -> int:
    try:
        result = json.loads(Path(args.from_json).read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"--from {args.from_json}: not a side-by-side result ({exc})")
    if not args.markdown or not isinstance(result, dict) or "command" not in result:
        raise SystemExit(f"--from {args.from_json}: needs --markdown FILE and a JSON written by -o")
    _write_markdown(Path(args.markdown), result)
    return 0


if __name__ == "__main__":
    from bench.common import run_main
    sys.exit(run_main("python -m bench.side_by_side", main))
