"""``shipatt bench accuracy|speed``: the benchmarks behind BENCHMARKS.md.

accuracy  scenarios x IMU grades x filter variants x seeds in parallel; RMS/max error, convergence,
          NEES, rejected updates, the uncorrected MEMS solution; table + plots of the worst cells.
speed     replay throughput with a per-stage profile, the live loop on a virtual bus in real time
          (CPU, tick jitter, latency, missed deadlines), and the highest inbound frame rate sustained.

Each command rewrites its own section of the output file (default BENCHMARKS.md) and leaves the
other one alone; raw numbers go to bench/results/*.json.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from tools.args import Parser, nonneg_float, positive_float


def _importable_bench() -> None:
    # ``bench/`` lives next to ``tools/`` in the repository but is not an installed package
    root = Path(__file__).resolve().parent.parent
    if (root / "bench" / "__init__.py").exists() and str(root) not in sys.path:
        sys.path.insert(0, str(root))


COMMITTED = "BENCHMARKS.md"


def _output_options(ap, name: str) -> None:
    ap.add_argument("-o", "--output", default=None, help=f"markdown file whose {name} section is rewritten; "
                    "plots and results go next to it under bench/ (default: the committed BENCHMARKS.md, "
                    "or with --quick a new scratch directory)")
    ap.add_argument("--update", action="store_true", help="with --quick: rewrite the committed "
                    "BENCHMARKS.md, bench/plots and bench/results anyway")
    ap.add_argument("--results", default=None, help=f"JSON of every run (default bench/results/{name}.json "
                    "next to the output)")


def _output_path(args) -> str:
    """A quick (smoke) run must not rewrite the committed results unless asked: a scratch dir."""
    if args.output is not None:
        return args.output
    if args.quick and not args.update:
        import tempfile
        scratch = Path(tempfile.mkdtemp(prefix="shipatt-bench-quick-"))
        print(f"bench: --quick writes to the scratch directory {scratch} (--update to rewrite the "
              "committed BENCHMARKS.md)", flush=True)
        return str(scratch / COMMITTED)
    return COMMITTED


def _refuse_results_on_output(ap, args) -> None:
    """The markdown (-o) is edited in place, its other sections kept: --results over it would lose them."""
    from drivers.outfiles import same_file
    if args.results and same_file(args.results, args.output):
        ap.error(f"--results {args.results}: same file as -o {args.output}, whose other sections would be lost")


def _accuracy(argv: list[str]) -> int:
    ap = Parser(prog="shipatt bench accuracy",
                                 description="accuracy matrix -> BENCHMARKS.md (accuracy section)")
    ap.add_argument("--quick", action="store_true",
                    help="smoke size: 2 scenarios, 1 grade, 2 variants, 1 seed, 30 s; writes to a scratch "
                    "directory")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per cell (default 3)")
    ap.add_argument("--duration", type=positive_float, default=None, help="ship time per run, s (default 180)")
    ap.add_argument("--converge", type=nonneg_float, default=None, help="convergence window, s (default 60)")
    ap.add_argument("--jobs", "--workers", type=int, default=os.cpu_count() or 1,
                    help="local worker processes (default: cores; 1: serial, in this process)")
    ap.add_argument("--scheduler", default=None, metavar="ADDR",
                    help="run the jobs on an existing Dask cluster, e.g. tcp://HOST:8786 (docs/batch.md)")
    ap.add_argument("--scenarios", default=None, help="comma-separated subset of scenarios (default: all of the matrix)")
    ap.add_argument("--grades", default=None, help="comma-separated subset of IMU grades (default: all of the matrix)")
    ap.add_argument("--variants", default=None,
                    help="comma-separated subset of variants, e.g. robust+ext,paper (default: all of the matrix)")
    ap.add_argument("--plots", type=int, default=4, help="number of worst cells to plot (default 4)")
    _output_options(ap, "accuracy")
    args = ap.parse_args(argv)
    args.output = _output_path(args)
    _refuse_results_on_output(ap, args)

    from bench import accuracy as acc
    from bench.common import command_line, machine_info, machine_markdown, write_section

    spec = acc.MatrixSpec(jobs=args.jobs, scheduler=args.scheduler)
    if args.quick:
        spec.scenarios = ("ship-ss5", "paper-vehicle-1")
        spec.grades = ("adis16470",)
        spec.variants = (acc.Variant("robust", True), acc.Variant("paper", True))
        spec.seeds = (1,)
        spec.duration_s, spec.converge_s = 30.0, 10.0
    if args.scenarios:
        spec.scenarios = tuple(s.strip() for s in args.scenarios.split(","))
    if args.grades:
        spec.grades = tuple(s.strip() for s in args.grades.split(","))
    if args.variants:
        names = {v.name: v for v in acc.VARIANTS}
        try:
            spec.variants = tuple(names[s.strip()] for s in args.variants.split(","))
        except KeyError as exc:
            ap.error(f"unknown variant {exc}; known: {', '.join(names)}")
    if args.seeds is not None:
        spec.seeds = tuple(range(1, args.seeds + 1))
    if args.duration is not None:
        spec.duration_s = args.duration
    if args.converge is not None:
        spec.converge_s = args.converge
    try:
        acc.check_matrix(spec.scenarios, spec.grades, len(spec.seeds),
                         spec.duration_s, spec.converge_s, spec.jobs)
    except ValueError as exc:
        ap.error(str(exc))

    out = Path(args.output)
    info = machine_info()   # before the run: the load average shows what else the machine was doing
    n_jobs = len(spec.scenarios) * len(spec.grades) * len(spec.seeds)
    print(f"bench accuracy: {n_jobs} simulated runs x {len(spec.variants)} variants (+ free inertial), "
          f"{spec.duration_s:.0f} s each, {spec.jobs} workers", flush=True)
    from tools.jobs import JobsError
    try:
        results, wall = acc.run_matrix(spec, progress=lambda i, n: print(f"  {i}/{n} runs done", flush=True))
    except JobsError as exc:
        print(f"shipatt bench accuracy: {exc}", file=sys.stderr)
        return 2
    cs = acc.cells(results)
    free = {(c.scenario, c.grade): c for c in cs if c.variant == acc.FREE}
    plot_dir = out.parent / "bench" / "plots"
    plots = []
    for old in plot_dir.glob("worst_*.png"):   # plots of an earlier run must not linger
        old.unlink()
    for i, c in enumerate(acc.worst_cells(cs, args.plots) if args.plots > 0 else []):
        name = f"worst_{i + 1}_{c.scenario}_{c.grade}_{c.variant.replace('+', '_')}.png"
        p = acc.plot_cell(c, plot_dir / name, spec.converge_s, free.get((c.scenario, c.grade)))
        plots.append((c, os.path.relpath(p, out.parent)))
    body = acc.report_markdown(spec, results, wall, command_line(["accuracy", *argv]),
                               machine_markdown(info), plots)
    write_section(out, "accuracy", body)
    res_path = Path(args.results) if args.results else out.parent / "bench" / "results" / "accuracy.json"
    res_path.parent.mkdir(parents=True, exist_ok=True)
    res_path.write_text(json.dumps({"machine": info, "wall_s": wall, "runs": acc.results_json(results)},
                                   indent=1))
    print(f"wrote {out} (accuracy section), {res_path}, {len(plots)} plots in {plot_dir}; {wall:.0f} s")
    return 0


def _speed(argv: list[str]) -> int:
    ap = Parser(prog="shipatt bench speed",
                                 description="replay throughput, live loop, max frame rate -> BENCHMARKS.md")
    ap.add_argument("--quick", action="store_true", help="smoke size (seconds); writes to a scratch directory")
    ap.add_argument("--live-seconds", type=positive_float, default=None, help="live loop duration, s (default 60)")
    ap.add_argument("--repeats", type=int, default=None, help="replay repetitions (default 5)")
    ap.add_argument("--replay-seconds", type=positive_float, default=None, help="ship time replayed, s (default 60)")
    _output_options(ap, "speed")
    args = ap.parse_args(argv)
    args.output = _output_path(args)
    _refuse_results_on_output(ap, args)

    from bench import speed
    from bench.common import command_line, machine_info, machine_markdown, write_section

    spec = speed.SpeedSpec.quick() if args.quick else speed.SpeedSpec()
    if args.live_seconds is not None:
        spec.live_s = args.live_seconds
    if args.repeats is not None:
        spec.repeats = args.repeats
    if args.replay_seconds is not None:
        spec.replay_s = args.replay_seconds
    out = Path(args.output)
    info = machine_info()
    res = speed.run_all(spec, progress=lambda s: print(f"  {s}", flush=True))
    body = speed.report_markdown(spec, res, command_line(["speed", *argv]), machine_markdown(info))
    write_section(out, "speed", body)
    res_path = Path(args.results) if args.results else out.parent / "bench" / "results" / "speed.json"
    res_path.parent.mkdir(parents=True, exist_ok=True)
    res_path.write_text(json.dumps({"machine": info, **res}, indent=1, default=float))
    print(body)
    print(f"wrote {out} (speed section), {res_path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _importable_bench()
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        print("\nusage: shipatt bench accuracy [--quick] [--seeds N] [--duration S] [--jobs N] [-o BENCHMARKS.md]\n"
              "       shipatt bench speed [--quick] [--live-seconds S]\n"
              "       shipatt bench consistency [--quick] [--seeds N] [--configs C,..] [--jobs N]")
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "accuracy":
        return _accuracy(rest)
    if cmd == "speed":
        return _speed(rest)
    if cmd == "consistency":        # sigma honesty Monte Carlo (issue 13), bench/accuracy.py
        from bench import accuracy as acc
        return acc.consistency_main(rest)
    print(f"shipatt bench: unknown benchmark {cmd!r} (accuracy | speed | consistency)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
