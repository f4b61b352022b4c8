"""Profile ``shipatt replay`` end to end and print the time per stage, grouped by module.

    .venv/bin/python -m bench.profile_replay LOG [--repeats N] [--config TOML] [--top K]

Stages: candump (parse + write), codec/e2e (decode, E2E, assembly, encode), loop, alignment,
strapdown, kalman/error_model, other. Library time (numpy, math, builtins) is charged to the
project module that called it, walking the cProfile caller graph and splitting a function's own
time over its callers in proportion to what each caller spent in it, so "kalman/error_model"
includes the numpy work the filter does.

The x-real-time figure comes from separate runs without the profiler (median of ``--repeats``);
the profiled run only gives the shares (cProfile inflates per-call overhead, so shares of
many-small-call stages such as candump parsing are somewhat overstated).

``--pieces``: CPU time per call of the main pieces (:data:`PIECES`, or ``--piece
module:Class.method``, repeatable) in situ: one more in-memory replay (frames read first, outputs
dropped) with each method wrapped by a thread-CPU clock. Why: cProfile's shares hide that the
filter step costs 2-3x more in a replay than in a loop of its own (its matrices are cold in the
cache there); a wrapper adds ~0.5 us per call, so read rows of many cheap calls as upper bounds.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import statistics
import sys
import tempfile
from collections import defaultdict

from bench.common import machine_info, machine_markdown

STAGES = ("candump", "codec/e2e", "loop", "alignment", "strapdown", "kalman/error_model", "other")
_MODULE_STAGE = {
    os.path.join("drivers", "candump.py"): "candump",
    os.path.join("drivers", "candump_fast.py"): "candump",
    os.path.join("firmware_py", "codec.py"): "codec/e2e",
    os.path.join("firmware_py", "e2e.py"): "codec/e2e",
    os.path.join("firmware_py", "inbound.py"): "codec/e2e",
    os.path.join("firmware_py", "inbound_columns.py"): "codec/e2e",
    os.path.join("firmware_py", "loop.py"): "loop",
    os.path.join("drivers", "firmware_host.py"): "loop",
    os.path.join("firmware_py", "alignment.py"): "alignment",
    os.path.join("firmware_py", "measurements.py"): "alignment",
    os.path.join("firmware_py", "strapdown.py"): "strapdown",
    os.path.join("firmware_py", "kalman.py"): "kalman/error_model",
    os.path.join("firmware_py", "error_model.py"): "kalman/error_model",
}
_MAX_DEPTH = 30
# the pieces --pieces times by default (module:Class.method), largest first in a 600 s replay
PIECES = ("firmware_py.alignment:TransferAlignment._step", "firmware_py.loop:Firmware._emit_output",
          "firmware_py.loop:Firmware._on_tick", "firmware_py.codec:Codec.decode",
          "firmware_py.alignment:TransferAlignment.on_imu", "firmware_py.judgement:EstimateJudge.verdict",
          "firmware_py.judgement:EstimateJudge.sigma",
          "firmware_py.inbound_columns:ColumnInbound.plan", "firmware_py.inbound_columns:ChunkPlan.run",
          "firmware_py.loop:Firmware.on_frame",
          "firmware_py.kalman:RobustSageHusa.update", "firmware_py.error_model:ErrorModel.discretize")


def stage_of(filename: str) -> str | None:
    """Stage of a project source file, ``None`` for library code (charged to its callers)."""
    if filename.startswith("<codec:"):      # the codec's generated packers/unpackers
        return "codec/e2e"
    for suffix, stage in _MODULE_STAGE.items():
        if filename.endswith(suffix):
            return stage
    return None


def stage_times(stats: pstats.Stats) -> dict[str, float]:
    """Own time per stage (s), library time charged up the caller graph."""
    raw = stats.stats  # {func: (cc, nc, tt, ct, callers{func: (cc, nc, tt, ct)})}
    shares: dict = {}   # func -> {stage: fraction}

    def share_of(func, visiting: frozenset) -> dict[str, float]:
        if func in shares:
            return shares[func]
        stage = stage_of(func[0])
        if stage is not None:
            res = {stage: 1.0}
        else:
            entry = raw.get(func)
            callers = {c: v[2] for c, v in (entry[4] if entry else {}).items()
                       if v[2] > 0.0 and c not in visiting}
            total = sum(callers.values())
            if not callers or total <= 0.0 or len(visiting) >= _MAX_DEPTH:
                res = {"other": 1.0}
            else:
                res = defaultdict(float)
                for caller, tt in callers.items():
                    for st, fr in share_of(caller, visiting | {func}).items():
                        res[st] += fr * tt / total
                res = dict(res)
        shares[func] = res      # memoized (in a recursion cycle this drops the back edge: fine here)
        return res

    out: dict[str, float] = defaultdict(float)
    for func, (_cc, _nc, tt, _ct, _callers) in raw.items():
        if tt > 0.0:
            for st, fr in share_of(func, frozenset()).items():
                out[st] += tt * fr
    return {s: out.get(s, 0.0) for s in STAGES}


def log_span_s(path: str) -> float:
    """Ship time covered by a candump log (first to last timestamp)."""
    from drivers.candump import read_log
    first = last = None
    for f in read_log(path):
        if first is None:
            first = f.t_us
        last = f.t_us
    return 0.0 if first is None else (last - first) / 1e6


def piece_times(log: str, cfg, pieces=PIECES) -> list[tuple[str, int, float]]:
    """(piece, calls, CPU s) of an in-memory replay of ``log`` with each piece's method wrapped
    by ``time.thread_time``; the classes are restored afterwards."""
    import importlib
    import time

    from drivers import codec_cache
    from drivers.candump_fast import iter_columns
    from drivers.firmware_host import replay_columns
    from firmware_py.codec import Codec
    from firmware_py.loop import Firmware

    chunks = list(iter_columns(log))
    acc = {p: [0, 0.0] for p in pieces}
    saved = []
    clock = time.thread_time

    def wrapped(f, slot):
        def w(*a, **k):
            t = clock()
            try:
                return f(*a, **k)
            finally:
                slot[0] += 1
                slot[1] += clock() - t
        return w

    try:
        for p in pieces:
            mod, _, qual = p.partition(":")
            cls_name, _, meth = qual.rpartition(".")
            cls = getattr(importlib.import_module(mod), cls_name)
            f = cls.__dict__.get(meth)
            if f is None:
                raise AttributeError(f"{p}: {cls_name} defines no {meth}")
            saved.append((cls, meth, f))
            setattr(cls, meth, wrapped(f, acc[p]))
        fw = Firmware(cfg, Codec(codec_cache.summary_for(None), cfg.ids or None))
        replay_columns(fw, chunks, int(round(1e6 / cfg.rates.loop_hz)), lambda t, c, d: None)
    finally:
        for cls, meth, f in reversed(saved):
            setattr(cls, meth, f)
    return [(p, n, s) for p, (n, s) in acc.items()]


def run_once(log: str, out: str, cfg) -> float:
    from tools.replay import replay_file
    return replay_file(log, out, cfg, progress=False)["wall_s"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.profile_replay", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="inbound candump -L log (e.g. the head of a `shipatt sim` bus.log)")
    ap.add_argument("--repeats", type=int, default=5, help="unprofiled runs for the x-real-time median")
    ap.add_argument("--config", help="firmware TOML configuration")
    ap.add_argument("--top", type=int, default=15, help="also list the K functions with most own time")
    ap.add_argument("--pieces", action="store_true", help="also the CPU time per call of the main pieces in situ")
    ap.add_argument("--piece", action="append", default=[], metavar="MODULE:CLASS.METHOD",
                    help="a piece for --pieces (repeatable; default: the built-in list)")
    args = ap.parse_args(argv)
    import firmware_py
    if firmware_py.compiled() and (args.pieces or args.piece):
        # a compiled class's methods cannot be wrapped, and cProfile sees them as one C call
        raise SystemExit("--pieces: the compiled build's methods cannot be wrapped; profile the "
                         "interpreted build (pip install . without SHIPATT_COMPILE)")

    from tools.configtool import load
    cfg = load(args.config)
    span = log_span_s(args.log)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "out.log")
        run_once(args.log, out, cfg)                                    # warm-up (imports, caches)
        walls = [run_once(args.log, out, cfg) for _ in range(max(args.repeats, 1))]
        prof = cProfile.Profile()
        prof.enable()
        run_once(args.log, out, cfg)
        prof.disable()
    stats = pstats.Stats(prof)
    per_stage = stage_times(stats)
    total = sum(per_stage.values())

    info = machine_info()
    wall = statistics.median(walls)
    print(f"machine: {machine_markdown(info)}")
    print(f"log: {args.log}: {span:.1f} s of ship time")
    print(f"replay wall (median of {len(walls)}): {wall:.3f} s "
          f"[{min(walls):.3f} .. {max(walls):.3f}] -> {span / wall:.1f} x real time")
    print(f"\nprofiled run: {total:.3f} s of own time (cProfile overhead included)")
    print(f"{'stage':<20s} {'s':>8s} {'%':>6s} {'est. s unprofiled':>18s}")
    for s in STAGES:
        t = per_stage[s]
        share = t / total if total else 0.0
        print(f"{s:<20s} {t:8.3f} {100 * share:6.1f} {share * wall:18.3f}")
    if args.top:
        print(f"\ntop {args.top} functions by own time (profiled):")
        stats.sort_stats("tottime").print_stats(args.top)
    if args.pieces or args.piece:
        try:
            rows = piece_times(args.log, cfg, tuple(args.piece) or PIECES)
        except (ImportError, AttributeError, ValueError) as exc:
            raise SystemExit(f"--piece: {exc}")
        print("\nCPU time per call in situ (thread-CPU wrappers; nested pieces overlap):")
        print(f"{'piece':<52s} {'calls':>9s} {'us/call':>9s} {'s':>7s}")
        for p, n, sec in sorted(rows, key=lambda r: -r[2]):
            print(f"{p:<52s} {n:9d} {1e6 * sec / max(n, 1):9.2f} {sec:7.3f}")
    return 0


if __name__ == "__main__":
    from bench.common import run_main
    sys.exit(run_main("python -m bench.profile_replay", main))
