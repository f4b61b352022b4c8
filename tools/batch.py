"""``shipatt batch LOGS... -o DIR``: replay, decode and summarize many inbound candump logs.

Per log (``DIR/NAME/``, NAME from the log's file name): ``out.log`` (``shipatt replay``),
``decoded/`` (``shipatt decode`` of out.log) and ``summary.json`` / ``summary.md`` (``shipatt
report``'s summary, without plots). One table over all logs: ``DIR/batch_summary.csv`` and
``DIR/batch_summary.md``, one row per log in the order given: duration, time in each mode, the
unit's 1-sigma percentiles, frame errors, rejected filter updates and the verdict against the
0.2 deg pointing limit.

Verdict (fleet logs have no truth): PASS when outputs after the convergence window are valid and
the 99th percentile of the unit's worst-axis 1-sigma, times 3, is below 0.2 deg, i.e. the unit
itself claims the limit at 3 sigma 99 % of the time. That is only as good as the filter's
consistency (NEES in BENCHMARKS.md).

The logs are independent jobs run through :mod:`tools.jobs`: a local Dask cluster of
``--workers`` processes by default, ``--scheduler tcp://HOST:8786`` for an existing cluster (logs
and DIR on storage every worker sees at the same paths), ``--workers 1`` serially. A log that
cannot be processed is one line on stderr and a ``failed`` row; the others go on. Every file is
written under a temporary name and renamed into place; nothing is ever written over an input.
Exit status 0 when every log was processed, 1 when some failed, 2 for a bad command line.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from tools.evaluate import PRODUCT_LIMIT_DEG

TABLE_CSV = "batch_summary.csv"
TABLE_MD = "batch_summary.md"
OUT_LOG = "out.log"
DECODED_DIR = "decoded"
SIGMA_PERCENTILES = (50, 95, 99)
VERDICT_PERCENTILE = 99
VERDICT_SIGMAS = 3.0
DEFAULT_CONVERGE_S = 60.0
#: columns that differ between two runs of the same job (excluded when comparing runs)
TIMING_COLUMNS = ("cpu_s",)


@dataclass(frozen=True)
class LogJob:
    log: str            # inbound candump -L log
    name: str           # DIR/NAME holds this log's outputs
    outdir: str         # DIR
    cfg: object         # firmware_py.config.FirmwareConfig (pickled to the workers)
    converge_s: float = DEFAULT_CONVERGE_S


@dataclass
class LogRow:
    """One row of the batch table (None: not available, e.g. for a failed log)."""
    log: str
    name: str
    status: str = "failed"                  # ok | failed
    error: str = ""
    duration_s: float | None = None          # ship time covered by the unit's outputs
    frames_in: int | None = None
    imu_samples: int | None = None
    updates: int | None = None
    rejected_updates: int | None = None
    frame_errors: int | None = None          # inbound frames the unit rejected (all reasons)
    frame_errors_by_reason: str = ""
    output_e2e_failures: int | None = None   # outbound frames failing E2E when decoded (must be 0)
    mode_s: dict[str, float] = field(default_factory=dict)
    valid_percent: float | None = None
    sigma_deg: dict[int, float] = field(default_factory=dict)   # percentile -> worst-axis 1 sigma
    final_mode: str = ""
    verdict: str = "-"                       # PASS | FAIL | - (no verdict)
    cpu_s: float | None = None

    def flat(self) -> dict:
        """Column -> value, in table order."""
        from firmware_py.frames import Mode
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("mode_s", "sigma_deg",
                                                                                   "verdict", "cpu_s")}
        for m in Mode:
            d[f"{m.name.lower()}_s"] = self.mode_s.get(m.name)
        for p in SIGMA_PERCENTILES:
            d[f"sigma_p{p}_deg"] = self.sigma_deg.get(p)
        d[f"pass_{PRODUCT_LIMIT_DEG:g}_deg".replace(".", "p")] = self.verdict
        d["cpu_s"] = self.cpu_s
        return d


# --------------------------------------------------------------------------- one log (a job)

def process_log(job: LogJob) -> LogRow:
    """Replay, decode and summarize one log into ``DIR/NAME``; never raises for a bad log."""
    from drivers.candump import CandumpFormatError

    row = LogRow(job.log, job.name)
    c0 = time.process_time()
    work = Path(tempfile.mkdtemp(prefix=f".{job.name}.", suffix=".partial", dir=job.outdir))
    work.chmod(0o777 & ~_umask())     # mkdtemp's 0700 would hide the results from the fleet's readers
    try:
        _process_into(job, work, row)
        _swap_into_place(work, Path(job.outdir) / job.name)
        row.status = "ok"
    except CandumpFormatError as exc:
        row = LogRow(job.log, job.name, error=f"{job.log}: {exc}")
    except (ValueError, OSError) as exc:     # includes a non-ASCII (binary) file, an empty log
        row = LogRow(job.log, job.name, error=str(exc) if job.log in str(exc) else f"{job.log}: {exc}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    row.cpu_s = round(time.process_time() - c0, 3)
    return row


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _process_into(job: LogJob, work: Path, row: LogRow) -> None:
    from drivers.candump import read_log
    from tools import report
    from tools.decode import decode_log
    from tools.replay import replay_file

    out_log = work / OUT_LOG
    r = replay_file(job.log, str(out_log), job.cfg, progress=False)
    fw = r["firmware"]
    st = fw.stats
    row.frames_in, row.imu_samples, row.updates = r["frames_in"], st.imu_samples, st.updates
    row.rejected_updates = st.rejected_updates
    errors = {k.name: v for k, v in st.frame_errors.items() if v}
    row.frame_errors = sum(errors.values())
    row.frame_errors_by_reason = " ".join(f"{k}:{v}" for k, v in errors.items())
    row.final_mode = fw.mode.name

    dec = decode_log(read_log(out_log), work / DECODED_DIR)
    row.output_e2e_failures = dec.e2e_failures

    scan = report.read_scan(str(out_log), progress=False)
    scan.path = str(Path(job.outdir) / job.name / OUT_LOG)     # where it is once moved into place
    out = report.output_data(scan)
    if len(out.tov_us) == 0:
        raise ValueError(f"{job.log}: the unit sent no attitude output (no usable IMU/master traffic?)")
    a = report.analyse(out, None, None, job.converge_s)
    s = report.build_summary(a, None, scan, [])
    (work / "summary.json").write_text(json.dumps(s, indent=2, default=report._json_default) + "\n")
    (work / "summary.md").write_text(report.summary_markdown(s))
    row.duration_s = round(s["duration_s"], 3)
    row.mode_s = {k: round(v, 3) for k, v in s["time_in_mode_s"].items()}
    row.valid_percent = round(100.0 * s["valid_fraction"], 3)
    late = (out.tov_us >= out.t0_us + job.converge_s * 1e6) & out.valid
    if a.sigma_at_out is not None and np.any(late):
        worst = np.degrees(a.sigma_at_out[late]).max(axis=1)
        row.sigma_deg = {p: round(float(np.percentile(worst, p)), 6) for p in SIGMA_PERCENTILES}
        claim = VERDICT_SIGMAS * float(np.percentile(worst, VERDICT_PERCENTILE))
        row.verdict = "PASS" if claim < PRODUCT_LIMIT_DEG else "FAIL"
    else:
        row.verdict = "FAIL"        # no valid output after convergence: the unit claims nothing


def _swap_into_place(work: Path, final: Path) -> None:
    """``work`` becomes ``final``; an earlier ``final`` is removed only once the new one is in."""
    old = None
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}-{time.monotonic_ns()}")
        final.rename(old)
    work.rename(final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# --------------------------------------------------------------------------- the batch

def unique_names(logs: list[str]) -> list[str]:
    """A directory name per log: its file stem, with parent folders prepended while two logs share
    it (``ship1/bus.log``, ``ship2/bus.log`` -> ``ship1_bus``, ``ship2_bus``), then ``-2``, ``-3``."""
    parts = [Path(p).resolve().with_suffix("").parts for p in logs]
    depth = [1] * len(logs)

    def name(i: int) -> str:
        return "_".join(parts[i][-depth[i]:]).lstrip("_./") or "log"
    while True:
        names = [name(i) for i in range(len(logs))]
        clash = [i for i, n in enumerate(names) if names.count(n) > 1 and depth[i] < len(parts[i]) - 1]
        if not clash:
            break
        for i in clash:
            depth[i] += 1
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}-{seen[n]}")
    return out


def run_batch(logs: list[str], outdir: str, cfg, *, workers: int | None = None, scheduler: str | None = None,
              converge_s: float = DEFAULT_CONVERGE_S, progress=None) -> list[LogRow]:
    """Every log through :func:`process_log` (via :func:`tools.jobs.run_jobs`); rows in log order.
    Missing files are failed rows without a job. Writes the two tables into ``outdir``."""
    from tools.jobs import run_jobs

    Path(outdir).mkdir(parents=True, exist_ok=True)
    names = unique_names(logs)
    rows: list[LogRow | None] = [None] * len(logs)
    jobs, where = [], []
    for i, (log, name) in enumerate(zip(logs, names)):
        if not Path(log).is_file():
            rows[i] = LogRow(log, name, error=f"{log}: no such file")
        else:
            # absolute: a worker of a remote cluster does not share this process's directory
            jobs.append(LogJob(os.path.abspath(log), name, os.path.abspath(outdir), cfg, converge_s))
            where.append(i)
    for i, row in zip(where, run_jobs(process_log, jobs, workers=workers, scheduler=scheduler,
                                      progress=progress)):
        row.log = logs[i]       # the table names a log as it was given
        rows[i] = row
    write_tables(rows, outdir)
    return rows


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def table_csv(rows: list[LogRow]) -> str:
    buf = io.StringIO()
    flat = [r.flat() for r in rows]
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(flat[0]) if flat else list(LogRow("", "").flat()))
    for d in flat:
        w.writerow([_cell(v) for v in d.values()])
    return buf.getvalue()


def table_markdown(rows: list[LogRow]) -> str:
    from firmware_py.frames import Mode
    head = (["log", "status", "duration s"] + [f"{m.name} s" for m in Mode] + ["valid %"]
            + [f"σ p{p} deg" for p in SIGMA_PERCENTILES]
            + ["frame errors", "rejected updates", f"< {PRODUCT_LIMIT_DEG:g} deg"])
    L = ["# shipatt batch", "",
         f"{len(rows)} logs; verdict: 3 x the 99th percentile of the unit's worst-axis 1-sigma after "
         f"convergence below {PRODUCT_LIMIT_DEG:g} deg. Per-log outputs in `NAME/`.", "",
         "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r.status != "ok":
            L.append("| " + " | ".join([f"`{r.log}`", "failed"] + [""] * (len(head) - 3) + [r.error.replace("|", "/")])
                     + " |")
            continue
        errs = f"{r.frame_errors}" + (f" ({r.frame_errors_by_reason})" if r.frame_errors else "")
        cells = ([f"`{r.log}`", "ok", _cell(r.duration_s)] + [_cell(r.mode_s.get(m.name)) for m in Mode]
                 + [_cell(r.valid_percent)] + [_cell(r.sigma_deg.get(p)) for p in SIGMA_PERCENTILES]
                 + [errs, _cell(r.rejected_updates), r.verdict])
        L.append("| " + " | ".join(cells) + " |")
    return "\n".join(L) + "\n"


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_tables(rows: list[LogRow], outdir: str) -> None:
    _write_atomic(Path(outdir) / TABLE_CSV, table_csv(rows))
    _write_atomic(Path(outdir) / TABLE_MD, table_markdown(rows))


def overwritten_input(logs: list[str], outdir: str, names: list[str]) -> str | None:
    """The first input an output would replace (a table file, or a file inside a NAME dir)."""
    out = Path(outdir).resolve()
    targets = [out / TABLE_CSV, out / TABLE_MD] + [out / n for n in names]
    for log in logs:
        p = Path(log).resolve()
        for t in targets:
            if p == t or t in p.parents:
                return log
    return None


def main(argv: list[str] | None = None) -> int:
    from tools.args import Parser, nonneg_float

    ap = Parser(prog="shipatt batch", description=__doc__)
    ap.add_argument("logs", nargs="+", metavar="LOG", help="inbound candump -L logs")
    ap.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for the table and per-log outputs")
    ap.add_argument("--config", help="firmware TOML configuration (every log)")
    ap.add_argument("--scheduler", metavar="ADDR", help="an existing Dask scheduler, e.g. tcp://HOST:8786")
    ap.add_argument("--workers", type=int, default=None,
                    help="local worker processes (default: cores; 1: serial, in this process)")
    ap.add_argument("--converge", type=nonneg_float, default=DEFAULT_CONVERGE_S,
                    help=f"seconds excluded from the sigma statistics (default {DEFAULT_CONVERGE_S:g})")
    ap.add_argument("--progress", action="store_true", default=None, help="force the progress bar")
    args = ap.parse_args(argv)

    from firmware_py.config import ConfigError
    from tools.configtool import load
    from tools.jobs import JobsError
    from tools.replay import Progress

    if args.workers is not None and args.workers < 1:
        print(f"shipatt batch: --workers {args.workers}: must be at least 1", file=sys.stderr)
        return 2
    try:
        cfg = load(args.config)
    except ConfigError as exc:
        print(f"shipatt batch: {exc}", file=sys.stderr)
        return 2
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        print(f"shipatt batch: -o {args.output}: exists and is not a directory", file=sys.stderr)
        return 2
    # the configuration too: a per-log folder is replaced whole, whatever it held
    clash = overwritten_input([*args.logs, *([args.config] if args.config else [])], args.output,
                              unique_names(args.logs))
    if clash is not None:
        print(f"shipatt batch: {clash}: an input inside the output directory's per-log outputs; "
              f"choose another -o", file=sys.stderr)
        return 2
    bar = Progress(len(args.logs), "batch", args.progress, unit="logs")
    try:
        rows = run_batch(args.logs, args.output, cfg, workers=args.workers, scheduler=args.scheduler,
                         converge_s=args.converge, progress=lambda done, _n: bar(done))
    except JobsError as exc:
        print(f"shipatt batch: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"shipatt batch: {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    bar.done(len(args.logs))
    failed = [r for r in rows if r.status != "ok"]
    for r in failed:
        print(f"shipatt batch: {r.error}", file=sys.stderr)
    ok = len(rows) - len(failed)
    passed = sum(r.verdict == "PASS" for r in rows)
    cpu = sum(r.cpu_s or 0.0 for r in rows)
    print(f"{len(rows)} logs: {ok} processed ({passed} PASS, {ok - passed} FAIL at {PRODUCT_LIMIT_DEG:g} deg), "
          f"{len(failed)} failed; {cpu:.1f} CPU s in the jobs; table: {out / TABLE_CSV}, {out / TABLE_MD}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
