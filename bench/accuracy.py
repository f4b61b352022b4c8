"""Accuracy matrix: scenarios x IMU grades x filter variants x seeds, in parallel.

One job = one (scenario, grade, seed): the scenario is simulated once and every filter variant
runs on the same inbound frames (variants are compared on identical data), plus the uncorrected
MEMS solution (free-inertial strapdown started from the truth). The firmware runs through
:func:`drivers.firmware_host.replay` exactly as ``shipatt replay`` does, and its frames are decoded
by the receiver (:class:`tools.listen.Receiver`), so what is scored is what goes on the wire.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.common import Frame, Spread, spread
from firmware_py.imu_model import IMU_GRADES
from firmware_py.kalman import FILTERS as KALMAN_FILTERS
from tools.args import nonneg_float, positive_float

SCENARIOS = ("paper-vehicle-1", "paper-vehicle-2", "ship-ss3", "ship-ss4", "ship-ss5", "ship-ss6",
             "ship-flexure", "ship-dropouts")
GRADES = IMU_GRADES                     # every firmware IMU preset


def add_cell_arguments(ap, scenarios: str, grades: str, seeds: int, duration_s: float) -> None:
    """The options every per-cell bench script takes: --scenarios, --grades, --seeds, --duration,
    --jobs (their defaults the script's)."""
    ap.add_argument("--scenarios", default=scenarios)
    ap.add_argument("--grades", default=grades)
    ap.add_argument("--seeds", type=int, default=seeds)
    ap.add_argument("--duration", type=positive_float, default=duration_s)
    ap.add_argument("--jobs", type=int, default=2)


def parse_cells(ap, argv, prog: str):
    """``ap.parse_args(argv)`` and :func:`cells_from_args`: (options, scenarios, grades), or None
    after the one line on stderr that names the bad option."""
    import sys

    a = ap.parse_args(argv)
    try:
        scenarios, grades = cells_from_args(a)
    except ValueError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
    return a, scenarios, grades


def cells_from_args(a) -> tuple[list[str], list[str]]:
    """The scenarios and grades of :func:`add_cell_arguments`' parsed options, checked with the
    seeds, duration, jobs and (where the script has one) convergence window by
    :func:`check_matrix`; ValueError naming the option (the bench scripts print it as their one
    line)."""
    scenarios = [s for s in a.scenarios.split(",") if s]
    grades = [g for g in a.grades.split(",") if g]
    converge = getattr(a, "converge", None)
    check_matrix(scenarios, grades, a.seeds, a.duration, 0.0 if converge is None else converge, a.jobs)
    return scenarios, grades


def check_matrix(scenarios, grades, n_seeds: int, duration_s: float, converge_s: float, jobs: int) -> None:
    """The matrix options of ``shipatt bench accuracy`` and ``bench consistency`` checked before a
    run (a bad name would stop a worker with a traceback; zero seeds would write an empty table
    over the section); ValueError naming the option."""
    from tools.sim.scenarios import get_scenario

    for s in scenarios:
        try:
            get_scenario(s)
        except (KeyError, ValueError) as exc:
            raise ValueError(f"--scenarios: {exc}") from None
    bad = [g for g in grades if g not in GRADES]
    if bad:
        raise ValueError(f"--grades: unknown {', '.join(bad)}; known: {', '.join(GRADES)}")
    if not scenarios or not grades:
        raise ValueError("--scenarios and --grades need at least one name each")
    if n_seeds < 1:
        raise ValueError("--seeds must be at least 1")
    if jobs < 1:
        raise ValueError("--jobs must be at least 1")
    if not duration_s > 0:
        raise ValueError("--duration must be above 0")
    if not 0 <= converge_s < duration_s:
        raise ValueError("need 0 <= --converge < --duration")


FILTERS = KALMAN_FILTERS                # every filter engine
FREE = "free-inertial"
EXTENSION_KEYS = ("estimate_lever_arm", "estimate_mounting", "estimate_delay", "estimate_flexure")
TAPE_SIGMA_M = 0.1          # lever arm as an integrator measures it with a tape, per axis
SERIES_DECIMATION = 10      # keep every 10th output (10 Hz) for the plots
NEES_DOF = 3


@dataclass(frozen=True)
class Variant:
    filter: str
    extensions: bool

    @property
    def name(self) -> str:
        return f"{self.filter}{'+ext' if self.extensions else ''}"


VARIANTS = tuple(Variant(f, e) for f in FILTERS for e in (True, False))


@dataclass
class MatrixSpec:
    scenarios: tuple = SCENARIOS
    grades: tuple = GRADES
    variants: tuple = VARIANTS
    seeds: tuple = (1, 2, 3)
    duration_s: float = 180.0
    converge_s: float = 60.0
    jobs: int = field(default_factory=lambda: os.cpu_count() or 1)
    scheduler: str | None = None      # a Dask scheduler address; None: a LocalCluster of `jobs` workers


@dataclass
class RunResult:
    """One variant on one simulated run (scenario, grade, seed)."""
    scenario: str
    grade: str
    seed: int
    variant: str
    rms_deg: tuple            # (roll, pitch, heading) after convergence
    max_deg: tuple
    conv_0p5_s: float          # inf: never settled below the bound
    conv_0p1_s: float
    nees: float                # mean (e/sigma)^2 summed over the 3 axes after convergence; 3 = consistent
    rejected_frac: float
    updates: int
    valid_frac: float
    final_mode: str
    wall_s: float
    series: dict               # decimated time series for plots: t_s, err_deg (N,3), sigma_deg (N,3)
    max_all_deg: float = math.nan   # worst-axis max after convergence over all outputs, valid or not

    @property
    def worst_max_deg(self) -> float:
        return float(np.nanmax(self.max_deg)) if not all(math.isnan(x) for x in self.max_deg) else math.nan


def tape_lever_arm(scenario, seed: int) -> list[float]:
    rng = np.random.default_rng([seed, 0x7A9E])
    return [float(x) for x in np.asarray(scenario.lever_arm_m, float) + rng.normal(0.0, TAPE_SIGMA_M, 3)]


def firmware_config(variant: Variant, grade: str, lever_arm_m):
    from firmware_py.config import default_config, with_overrides
    ext = {k: variant.extensions for k in EXTENSION_KEYS}
    # mounting left at the configured nominal 0: the integrator does not know the true misalignment
    return with_overrides(default_config(), "alignment", filter=variant.filter, imu_grade=grade,
                          lever_arm_m=list(lever_arm_m), **ext)


def _inf(x):
    return math.inf if x is None else float(x)


def score_firmware(run, frames, cfg, converge_s: float):
    """Replay ``frames`` through a fresh firmware; returns (summary, nees, fw, series)."""
    from drivers.firmware_host import replay
    from firmware_py.codec import Codec
    from firmware_py.frames import SternOutput
    from firmware_py.loop import Firmware
    from tools.evaluate import attitude_errors, summarize
    from tools.listen import Receiver

    fw = Firmware(cfg, Codec.from_file())
    rx = Receiver(Codec.from_file())
    sigmas: list = []
    def sink(t_us, cid, data):
        r = rx.on_frame(t_us, cid, data)
        if isinstance(r, SternOutput):
            # the filter's own sigma at the moment this output was produced (full precision)
            sigmas.append(fw.attitude_sigma())     # the sigma the unit reports

    replay(fw, frames, int(round(1e6 / cfg.rates.loop_hz)), sink)
    outs = [o for _, o in rx.outputs]
    tov = np.array([o.tov_us for o in outs], dtype=np.int64)
    truth = run.truth.stern_attitude_at(tov)
    err = attitude_errors([o.roll for o in outs], [o.pitch for o in outs], [o.heading for o in outs], *truth)
    valid = np.array([o.att_valid for o in outs], dtype=bool)
    t_s = tov / 1e6
    summ = summarize(t_s, err, valid, converge_s=converge_s)
    # the same error over every output, whatever its valid flag: convergence is about the error
    # (the flag is the unit's own claim, scored by 'valid %' and NEES), and a filter whose outputs
    # are all flagged invalid still shows what it would have delivered
    # (outputs in WAITING/FAULT carry a zero attitude, not an estimate: left out)
    from firmware_py.frames import Mode
    computed = np.array([o.mode in (Mode.COARSE, Mode.FINE, Mode.ALIGNED, Mode.COASTING) for o in outs], dtype=bool)
    summ_all = summarize(t_s, err, computed, converge_s=converge_s)
    sig = np.array(sigmas, dtype=float).reshape(-1, 3)
    late = valid & (t_s >= t_s[0] + converge_s) & np.all(sig > 0, axis=1) if len(t_s) else valid
    nees = float(np.mean(np.sum((err[late] / sig[late]) ** 2, axis=1))) if np.any(late) else math.nan
    k = slice(None, None, SERIES_DECIMATION)
    series = {"t_s": (t_s[k] - (t_s[0] if len(t_s) else 0.0)).tolist(),
              "err_deg": np.degrees(err)[k].tolist(), "valid": valid[k].tolist(),
              "sigma_deg": np.degrees(sig)[k].tolist()}
    return summ, summ_all, nees, fw, series


def free_inertial(run, converge_s: float):
    """Uncorrected MEMS solution: strapdown from the true initial state, measured IMU, no filter."""
    from firmware_py.strapdown import Strapdown, euler2q, q2euler
    from firmware_py.attitude import wrap_pi

    tr = run.truth
    lat, lon, h = tr.stern_lla[0]
    sd = Strapdown(lat, lon, h, euler2q(*tr.stern_att[0]), tuple(tr.stern_vel[0]))
    t = run.imu_t_us
    dt = np.diff(np.concatenate([[tr.t_us[0]], t])) * 1e-6
    gyro, accel = run.imu_gyro.tolist(), run.imu_accel.tolist()
    n = len(t)
    est = np.empty((n, 3))
    for k in range(n):
        sd.update_rates(gyro[k], accel[k], float(dt[k]))
        est[k] = q2euler(sd.q)
    ref = tr.stern_att[1:n + 1]
    err = est - ref
    err[:, 2] = wrap_pi(err[:, 2])
    t_s = (t - t[0]) / 1e6
    e = np.degrees(err[t_s >= converge_s])
    rms = tuple(float(x) for x in np.sqrt(np.mean(e ** 2, axis=0))) if len(e) else (math.nan,) * 3
    mx = tuple(float(x) for x in np.max(np.abs(e), axis=0)) if len(e) else (math.nan,) * 3
    return rms, mx, t_s, err


def run_job(args: tuple) -> list[RunResult]:
    """All variants (and the free-inertial solution) on one simulated (scenario, grade, seed)."""
    scenario_name, grade, seed, duration_s, converge_s, variants = args
    from firmware_py.codec import Codec
    from tools.evaluate import settle_time
    from tools.sim.simulation import simulate
    from tools.sim.transport import inbound_frames
    from tools.sim.scenarios import get_scenario

    scn = get_scenario(scenario_name).with_overrides(duration_s=duration_s, imu_grade=grade)
    run = simulate(scn, seed)
    frames = [Frame(t, c, d) for t, c, d in inbound_frames(run, Codec.from_file(), seed)]
    lever = tape_lever_arm(scn, seed)
    out: list[RunResult] = []
    for v in variants:
        t0 = time.perf_counter()
        summ, summ_all, nees, fw, series = score_firmware(run, frames, firmware_config(v, grade, lever),
                                                          converge_s)
        st = fw.stats
        out.append(RunResult(
            scenario=scenario_name, grade=grade, seed=seed, variant=v.name,
            rms_deg=(summ.roll.rms_deg, summ.pitch.rms_deg, summ.heading.rms_deg),
            max_deg=(summ.roll.max_deg, summ.pitch.max_deg, summ.heading.max_deg),
            conv_0p5_s=_inf(summ_all.convergence_s_0p5), conv_0p1_s=_inf(summ_all.convergence_s_0p1),
            max_all_deg=summ_all.max_deg,
            nees=nees, rejected_frac=st.rejected_updates / st.updates if st.updates else math.nan,
            updates=st.updates, valid_frac=summ.valid_fraction, final_mode=fw.mode.name,
            wall_s=time.perf_counter() - t0, series=series))
    t0 = time.perf_counter()
    rms, mx, t_s, err = free_inertial(run, converge_s)
    err_deg = np.degrees(err)
    every = 2 * SERIES_DECIMATION  # IMU rate is twice the output rate
    out.append(RunResult(
        scenario=scenario_name, grade=grade, seed=seed, variant=FREE, rms_deg=rms, max_deg=mx,
        conv_0p5_s=_inf(settle_time(t_s, err_deg, 0.5)), conv_0p1_s=_inf(settle_time(t_s, err_deg, 0.1)),
        nees=math.nan, rejected_frac=math.nan, updates=0, valid_frac=1.0, final_mode="-",
        max_all_deg=float(max(mx)),
        wall_s=time.perf_counter() - t0,
        series={"t_s": t_s[::every].tolist(), "err_deg": err_deg[::every].tolist(), "sigma_deg": []}))
    return out


def run_matrix(spec: MatrixSpec, progress=None) -> tuple[list[RunResult], float]:
    """Run every job through :func:`tools.jobs.run_jobs` (``spec.jobs`` local workers or the cluster at
    ``spec.scheduler``); returns (results, wall seconds)."""
    jobs = [(s, g, seed, spec.duration_s, spec.converge_s, spec.variants)
            for s in spec.scenarios for g in spec.grades for seed in spec.seeds]
    from tools.jobs import run_jobs
    t0 = time.perf_counter()
    results: list[RunResult] = []
    for res in run_jobs(run_job, jobs, workers=spec.jobs, scheduler=spec.scheduler, progress=progress):
        results += res
    order = {(s, g, seed): i for i, (s, g, seed, *_r) in enumerate(jobs)}
    results.sort(key=lambda r: (order[(r.scenario, r.grade, r.seed)], r.variant))
    return results, time.perf_counter() - t0


# --------------------------------------------------------------------------- aggregation

@dataclass
class Cell:
    scenario: str
    grade: str
    variant: str
    runs: list

    def metric(self, fn) -> Spread:
        return spread(fn(r) for r in self.runs)

    @property
    def worst_max(self) -> Spread:
        return self.metric(lambda r: r.worst_max_deg)


def cells(results: list[RunResult]) -> list[Cell]:
    groups: dict = {}
    for r in results:
        groups.setdefault((r.scenario, r.grade, r.variant), []).append(r)
    return [Cell(s, g, v, rs) for (s, g, v), rs in groups.items()]


def worst_cells(cs: list[Cell], n: int = 4) -> list[Cell]:
    """The filter cells with the largest median max error over all outputs after convergence (what
    the filter delivers, valid flag or not), plus the worst default (robust+ext) cell."""
    def key(c: Cell) -> float:
        m = c.metric(lambda r: r.max_all_deg).median
        return math.inf if math.isnan(m) else m
    ranked = sorted((c for c in cs if c.variant != FREE), key=lambda c: -key(c))
    pick = ranked[:n]
    default = [c for c in ranked if c.variant == "robust+ext"][:1]
    for c in default:
        if c not in pick:
            pick.append(c)
    return pick


def plot_cell(cell: Cell, path: Path, converge_s: float, free: Cell | None = None) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = max(cell.runs, key=lambda r: math.inf if math.isnan(r.max_all_deg) else r.max_all_deg)
    fr = None
    if free is not None:
        fr = next((r for r in free.runs if r.seed == run.seed), None)
    t = np.array(run.series["t_s"])
    e = np.array(run.series["err_deg"]).reshape(-1, 3)
    s = np.array(run.series["sigma_deg"]).reshape(-1, 3)
    ok = np.array(run.series.get("valid", [True] * len(t)), dtype=bool)
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "heading"))):
        ax.plot(t, np.where(ok, e[:, i], np.nan), lw=0.7, label=f"{name} error ({run.variant})")
        if not ok.all():
            ax.plot(t, np.where(ok, np.nan, e[:, i]), lw=0.7, color="orange", alpha=0.6,
                    label="flagged invalid by the unit")
        if len(s):
            ax.plot(t, 3 * s[:, i], "r--", lw=0.7, label="filter ±3σ")
            ax.plot(t, -3 * s[:, i], "r--", lw=0.7)
        if fr is not None:
            ft = np.array(fr.series["t_s"])
            fe = np.array(fr.series["err_deg"]).reshape(-1, 3)
            ax.plot(ft, fe[:, i], color="0.6", lw=0.7, label="uncorrected MEMS")
        for b in (0.5, -0.5):
            ax.axhline(b, color="k", lw=0.5, ls=":")
        ax.axvline(converge_s, color="g", lw=0.8, ls="-.")
        late = t >= converge_s
        lim = 1.0
        if np.any(late) and np.any(np.isfinite(e[late, i])):
            lim = min(max(0.6, 1.3 * float(np.nanmax(np.abs(e[late, i])))), 10.0)
        ax.set_ylim(-lim, lim)
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time since first output (s)")
    what = (f"max {run.max_all_deg:.3f} deg after {converge_s:.0f} s, "
            + ("no valid output" if math.isnan(run.worst_max_deg) else f"{run.worst_max_deg:.3f} deg valid only"))
    fig.suptitle(f"{cell.scenario}, {cell.grade}, {cell.variant}, seed {run.seed} (worst seed; {what})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- report

def _f3(sp: Spread, digits=3) -> str:
    return sp.fmt(digits)


def _axes(cell: Cell, attr: str, digits=3) -> list[str]:
    return [cell.metric(lambda r, i=i: getattr(r, attr)[i]).fmt(digits) for i in range(3)]


def report_markdown(spec: MatrixSpec, results: list[RunResult], wall_s: float, command: str,
                    machine: str, plots: list[tuple[Cell, str]]) -> str:
    cs = cells(results)
    by = {(c.scenario, c.grade, c.variant): c for c in cs}
    variant_names = [v.name for v in spec.variants] + [FREE]
    L: list[str] = []
    L.append("## Accuracy (`shipatt bench accuracy`)\n")
    L.append(f"Command: `{command}`  ")
    L.append(f"Machine: {machine}  ")
    L.append(f"Ran {len(results)} runs ({len(spec.scenarios)} scenarios x {len(spec.grades)} grades x "
             f"{len(spec.seeds)} seeds x {len(variant_names)} variants) in {wall_s:.0f} s on {spec.jobs} "
             f"worker processes, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.\n")
    L.append("What was run:\n")
    L.append(f"- {spec.duration_s:.0f} s of ship time per run, statistics over the valid outputs after the "
             f"first {spec.converge_s:.0f} s (the convergence window); seeds {', '.join(map(str, spec.seeds))}. "
             "Each (scenario, grade, seed) is simulated once and every variant runs on the same frames.")
    L.append("- Firmware through `drivers.firmware_host.replay` (as `shipatt replay`), outputs decoded from the "
             "wire by the receiver and compared with the simulated stern truth at their time of validity.")
    L.append(f"- Lever arm configured as the scenario's plus a seeded tape-measure error, N(0, {TAPE_SIGMA_M} m) "
             "per axis; mounting configured as nominal 0 (the true misalignment is unknown to the integrator).")
    L.append("- Variants: `paper` = Sage-Husa as published, `robust` = the default filter, `kf` = fixed-noise "
             "Kalman filter; `+ext` = lever-arm, mounting, delay and flexure states estimated (without: all four "
             f"off). `{FREE}` = the uncorrected MEMS solution: strapdown from the true initial state, no filter.")
    L.append("- Cells: median over seeds with [min–max]. RMS / max: valid outputs after convergence; 'all outputs': "
             "worst-axis max over every output carrying an estimate (modes COARSE..COASTING) after convergence, "
             "valid flag or not. Convergence: first time "
             "after which |error| of every output stays below the bound on all axes, from the first output "
             "(`never` = not within the run). NEES: mean "
             "of sum over the 3 axes of (error / filter 1σ)² after convergence; 3 = consistent, much larger = "
             "over-confident. Rejected: fraction of filter updates rejected by the innovation gate. Valid: "
             "fraction of all outputs the unit flagged valid; errors are scored on valid outputs only, so a "
             "cell with none after convergence shows `–` and counts as failing.\n")

    # summary per grade x variant
    L.append("### Summary (all scenarios)\n")
    L.append("| grade | variant | median worst-axis max (deg) | runs < 0.5 deg | runs < 0.1 deg | "
             "median worst-axis max, all outputs (deg) | median t(0.5 deg) s | median t(0.1 deg) s | "
             "median NEES | median valid % |")
    L.append("|---|---|---|---|---|---|---|---|---|---|")
    for g in spec.grades:
        for v in variant_names:
            rs = [r for r in results if r.grade == g and r.variant == v]
            if not rs:
                continue
            mx = spread(r.worst_max_deg for r in rs)
            p5 = sum(1 for r in rs if r.worst_max_deg < 0.5)
            p1 = sum(1 for r in rs if r.worst_max_deg < 0.1)
            L.append(f"| {g} | {v} | {mx.fmt(3)} | {p5}/{len(rs)} | {p1}/{len(rs)} | "
                     f"{spread(r.max_all_deg for r in rs).fmt(3)} | "
                     f"{spread(r.conv_0p5_s for r in rs).fmt(1)} | {spread(r.conv_0p1_s for r in rs).fmt(1)} | "
                     f"{spread(r.nees for r in rs).fmt(1)} | {spread(100 * r.valid_frac for r in rs).fmt(0)} |")
    L.append("")

    if plots:
        L.append("### Worst cells\n")
        for c, rel in plots:
            L.append(f"- {c.scenario}, {c.grade}, {c.variant}: worst-axis max {c.worst_max.fmt(3)} deg on valid "
                     f"outputs, {c.metric(lambda r: r.max_all_deg).fmt(3)} deg on all outputs")
        L.append("")
        for c, rel in plots:
            L.append(f"![{c.scenario} {c.grade} {c.variant}]({rel})\n")

    L.append("### Full table\n")
    L.append("Errors in degrees (RMS and max after convergence, roll / pitch / heading), times in seconds.\n")
    for s in spec.scenarios:
        L.append(f"#### {s}\n")
        L.append("| grade | variant | RMS roll | RMS pitch | RMS heading | max roll | max pitch | max heading | "
                 "max all outputs | t(0.5°) | t(0.1°) | NEES | rejected % | valid % |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for g in spec.grades:
            for v in variant_names:
                c = by.get((s, g, v))
                if c is None:
                    continue
                rej = c.metric(lambda r: 100 * r.rejected_frac)
                L.append("| " + " | ".join([g, v, *_axes(c, "rms_deg"), *_axes(c, "max_deg"),
                                             c.metric(lambda r: r.max_all_deg).fmt(3),
                                             c.metric(lambda r: r.conv_0p5_s).fmt(1),
                                             c.metric(lambda r: r.conv_0p1_s).fmt(1),
                                             c.metric(lambda r: r.nees).fmt(1), rej.fmt(1),
                                             c.metric(lambda r: 100 * r.valid_frac).fmt(0)]) + " |")
        L.append("")
    return "\n".join(L)


def results_json(results: list[RunResult]) -> list[dict]:
    out = []
    for r in results:
        d = {k: getattr(r, k) for k in ("scenario", "grade", "seed", "variant", "rms_deg", "max_deg",
                                        "conv_0p5_s", "conv_0p1_s", "max_all_deg", "nees", "rejected_frac", "updates",
                                        "valid_frac", "final_mode", "wall_s")}
        out.append({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()})
    return out


# --------------------------------------------------------------------------- consistency (issue 13)
# Monte Carlo of the DEFAULT configuration on the widened sensor models: is the reported sigma
# honest, and is the default as good as the best preset? One job = one simulated (scenario, grade,
# seed); every configuration runs on the same frames.

CONSISTENCY_SCENARIOS = ("ship-ss2", "ship-ss3", "ship-ss4", "ship-ss5", "ship-ss6", "ship-harbour",
                         "ship-turns", "ship-mounting", "ship-thermal")
PRESETS = ("adis16465", "adis16470", "consumer")        # imu_grade presets of the firmware
DEFAULT = "default"
# named configurations: overrides of the [alignment] section on top of the default configuration
# (the tape-measured lever arm is always set); "default" = nothing else changed (since issue 13:
# imu_grade "adaptive" = grade identified from the samples, honest sigma and integrity on)
CONFIGS: dict[str, dict] = {DEFAULT: {}, **{f"preset:{p}": {"imu_grade": p} for p in PRESETS},
                            "paper": {"filter": "paper"},
                            "wide": {"imu_grade": "wide"},          # the grade-free prior
                            # the flexure level as configured, never learned (phase 20)
                            "fixed-flexure": {"adaptive_flexure": False},
                            # no estimate-increment check on the mounting (phase 21)
                            "no-increment-check": {"increment_check": False},
                            # the configuration before issue 13 (v1.0 rules, ADIS16470 preset)
                            "v1.0": {"imu_grade": "adis16470", "integrity_monitor": False}}
AXES = ("roll", "pitch", "heading")
# the targets of issue 13, and what makes a preset a fair "best" to compare the default with: a
# preset that claims valid beyond 3 sigma for seconds, or whose honest sigma clears the validity
# flag (preset:adis16465 on consumer data: valid 0.7 %, its RMS over the first moments only), is
# not a configuration an integrator could use, so its lower RMS is no target
TARGET_IN_3SIGMA = 0.99
TARGET_BAD_S = 1.0
USABLE_VALID = 0.9


@dataclass
class ConsistencySpec:
    scenarios: tuple = CONSISTENCY_SCENARIOS
    grades: tuple = GRADES
    configs: tuple = (DEFAULT, *(f"preset:{p}" for p in PRESETS))
    seeds: tuple = tuple(range(1, 21))
    duration_s: float = 180.0
    converge_s: float = 60.0
    sensor_model: str = "widened"
    jobs: int = field(default_factory=lambda: os.cpu_count() or 1)


@dataclass
class AxisConsistency:
    rms_deg: float
    inside_3sigma: float          # fraction of valid outputs after convergence with |e| <= 3 sigma
    nees: float                   # mean (e / sigma)^2 over the same outputs; 1 = consistent
    longest_bad_s: float          # longest stretch flagged valid or ALIGNED with |e| > 3 sigma


@dataclass
class ConsistencyResult:
    scenario: str
    grade: str
    seed: int
    config: str
    axes: list                    # AxisConsistency per roll, pitch, heading
    nees: float                   # 3-axis mean NEES after convergence; 3 = consistent
    valid_frac: float             # valid outputs / outputs after convergence
    aligned_frac: float           # ALIGNED outputs / outputs after convergence


def _longest_run_s(t_s: np.ndarray, bad: np.ndarray, period_s: float) -> float:
    """Longest contiguous stretch of ``bad`` outputs, in seconds (one output = one period)."""
    if not np.any(bad):
        return 0.0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(np.int8), [0]])))
    starts, ends = edges[::2], edges[1::2] - 1
    return float(np.max(t_s[ends] - t_s[starts]) + period_s)


def consistency_metrics(t_s, err, sig, valid, aligned, converge_s: float):
    """Per-axis consistency of one run; ``err``/``sig`` (N, 3) rad, ``valid``/``aligned`` (N,) bool.

    Scored after ``converge_s`` from the first output: RMS and the 3-sigma fraction on valid
    outputs; the longest time an output was claimed good (valid flag or ALIGNED mode) while its
    error exceeded 3 sigma. Returns (axes, nees3, valid_frac, aligned_frac).
    """
    t_s = np.asarray(t_s, float)
    err, sig = np.asarray(err, float).reshape(-1, 3), np.asarray(sig, float).reshape(-1, 3)
    valid, aligned = np.asarray(valid, bool), np.asarray(aligned, bool)
    if len(t_s) == 0:
        return [AxisConsistency(math.nan, math.nan, math.nan, 0.0)] * 3, math.nan, 0.0, 0.0
    late = t_s >= t_s[0] + converge_s
    period = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 0.0
    use = late & valid & np.all(sig > 0, axis=1)
    z = np.abs(err) / np.where(sig > 0, sig, np.nan)
    axes = []
    for i in range(3):
        e, zi = err[use, i], z[use, i]
        claimed_bad = late & (valid | aligned) & ~(z[:, i] <= 3.0)
        axes.append(AxisConsistency(
            rms_deg=float(np.degrees(np.sqrt(np.mean(e * e)))) if len(e) else math.nan,
            inside_3sigma=float(np.mean(zi <= 3.0)) if len(zi) else math.nan,
            nees=float(np.mean(zi * zi)) if len(zi) else math.nan,
            longest_bad_s=_longest_run_s(t_s, claimed_bad, period)))
    nees3 = float(np.mean(np.sum(z[use] ** 2, axis=1))) if np.any(use) else math.nan
    n_late = max(int(np.sum(late)), 1)
    return axes, nees3, float(np.sum(valid & late) / n_late), float(np.sum(aligned & late) / n_late)


def consistency_config(name: str, lever_arm_m):
    from firmware_py.config import default_config, with_overrides
    try:
        over = CONFIGS[name]
    except KeyError:
        raise ValueError(f"unknown configuration {name!r}; known: {', '.join(CONFIGS)}") from None
    return with_overrides(default_config(), "alignment", lever_arm_m=list(lever_arm_m), **over)


def simulated_case(scn, seed: int):
    """(run, inbound frames, the lever arm as a tape measure gives it) of one scenario and seed."""
    from firmware_py.codec import Codec
    from tools.sim.simulation import simulate
    from tools.sim.transport import inbound_frames

    run = simulate(scn, seed)
    frames = [Frame(t, c, d) for t, c, d in inbound_frames(run, Codec.from_file(), seed)]
    return run, frames, tape_lever_arm(scn, seed)


def score_replay(run, frames, cfg, converge_s: float):
    """Replay ``frames`` through the firmware configured by ``cfg`` and score it
    (:func:`consistency_metrics`: per-axis results, NEES, valid and ALIGNED fractions)."""
    from firmware_py.frames import Mode

    t_s, err, sig, valid, modes, _ = replay_outputs(run, frames, cfg)
    return consistency_metrics(t_s, err, sig, valid, modes == int(Mode.ALIGNED), converge_s)


def run_consistency_job(args: tuple) -> list[ConsistencyResult]:
    scenario_name, grade, seed, duration_s, converge_s, configs, sensor_model = args
    from tools.sim.scenarios import get_scenario

    scn = get_scenario(scenario_name).with_overrides(duration_s=duration_s, imu_grade=grade,
                                                     sensor_model=sensor_model)
    run, frames, lever = simulated_case(scn, seed)
    out, seen = [], {}
    for name in configs:
        cfg = consistency_config(name, lever)
        key = repr(cfg)         # a preset equal to the default (adis16470) is replayed once
        if key not in seen:
            seen[key] = score_replay(run, frames, cfg, converge_s)
        out.append(ConsistencyResult(scenario_name, grade, seed, name, *seen[key]))
    return out


def replay_outputs(run, frames, cfg, record=None):
    """(t_s, err (N,3), sigma (N,3), valid, mode, recorded) of every STERN output of one replay;
    ``record(fw)``, if given, is called at each output and ``recorded`` lists what it returned
    (None otherwise; bench/sigma_budget.py records the sigma's parts that way)."""
    from drivers.firmware_host import replay
    from firmware_py.codec import Codec
    from firmware_py.frames import SternOutput
    from firmware_py.loop import Firmware
    from tools.evaluate import attitude_errors
    from tools.listen import Receiver

    fw = Firmware(cfg, Codec.from_file())
    rx = Receiver(Codec.from_file())
    sigmas: list = []
    recorded: list | None = [] if record is not None else None
    def sink(t_us, cid, data):
        if isinstance(rx.on_frame(t_us, cid, data), SternOutput):
            sigmas.append(fw.attitude_sigma())     # the sigma the unit reports
            if recorded is not None:
                recorded.append(record(fw))

    replay(fw, frames, int(round(1e6 / cfg.rates.loop_hz)), sink)
    outs = [o for _, o in rx.outputs]
    tov = np.array([o.tov_us for o in outs], dtype=np.int64)
    err = attitude_errors([o.roll for o in outs], [o.pitch for o in outs], [o.heading for o in outs],
                          *run.truth.stern_attitude_at(tov))
    return (tov / 1e6, err, np.array(sigmas, float).reshape(-1, 3),
            np.array([o.att_valid for o in outs], bool), np.array([int(o.mode) for o in outs]), recorded)


def run_consistency(spec: ConsistencySpec, progress=None) -> tuple[list[ConsistencyResult], float]:
    jobs = [(s, g, seed, spec.duration_s, spec.converge_s, spec.configs, spec.sensor_model)
            for s in spec.scenarios for g in spec.grades for seed in spec.seeds]
    t0 = time.perf_counter()
    from tools.jobs import run_jobs
    results = [r for rs in run_jobs(run_consistency_job, jobs, workers=spec.jobs, progress=progress)
               for r in rs]
    return results, time.perf_counter() - t0


def consistency_table(spec: ConsistencySpec, results: list[ConsistencyResult]) -> list[dict]:
    """One row per (scenario, grade, config): medians over seeds and the worst seed where it matters."""
    groups: dict = {}
    for r in results:
        groups.setdefault((r.scenario, r.grade, r.config), []).append(r)
    rows = []
    for s in spec.scenarios:
        for g in spec.grades:
            best, usable = {}, set()
            for c in spec.configs:
                rs = groups.get((s, g, c), [])
                if rs:
                    best[c] = [float(np.nanmedian([r.axes[i].rms_deg for r in rs])) for i in range(3)]
                    if usable_preset(rs):
                        usable.add(c)
            preset_best = [min((v[i] for k, v in best.items() if k.startswith("preset:") and k in usable),
                               default=math.nan) for i in range(3)]
            for c in spec.configs:
                rs = groups.get((s, g, c), [])
                if not rs:
                    continue
                row = {"scenario": s, "grade": g, "config": c, "seeds": len(rs),
                       "nees": float(np.nanmedian([r.nees for r in rs])),
                       "valid": float(np.median([r.valid_frac for r in rs])),
                       "aligned": float(np.median([r.aligned_frac for r in rs]))}
                for i, a in enumerate(AXES):
                    row[f"rms_{a}"] = best[c][i]
                    # pooled over seeds: a cell passes only if it passes on (almost) every seed
                    row[f"in3_{a}"] = float(np.nanmean([r.axes[i].inside_3sigma for r in rs]))
                    row[f"in3min_{a}"] = float(np.nanmin([r.axes[i].inside_3sigma for r in rs]))
                    row[f"nees_{a}"] = float(np.nanmedian([r.axes[i].nees for r in rs]))
                    row[f"bad_{a}"] = float(np.max([r.axes[i].longest_bad_s for r in rs]))
                    row[f"vsbest_{a}"] = best[c][i] / preset_best[i] if preset_best[i] > 0 else math.nan
                rows.append(row)
    return rows


def usable_preset(rs: list[ConsistencyResult]) -> bool:
    """Does a configuration meet the honesty targets in a cell (pooled share inside 3 sigma, the
    longest stretch claimed valid beyond it) while keeping its outputs valid (median share)?"""
    return (float(np.median([r.valid_frac for r in rs])) >= USABLE_VALID
            and all(float(np.nanmean([r.axes[i].inside_3sigma for r in rs])) >= TARGET_IN_3SIGMA
                    and max(r.axes[i].longest_bad_s for r in rs) <= TARGET_BAD_S for i in range(3)))


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.1f}"


def consistency_markdown(spec: ConsistencySpec, rows: list[dict], wall_s: float, command: str,
                         machine: str) -> str:
    L = ["## Consistency (`shipatt bench consistency`)\n",
         f"Command: `{command}`  ", f"Machine: {machine}  ",
         f"{len(spec.scenarios)} scenarios x {len(spec.grades)} grades x {len(spec.seeds)} seeds, "
         f"configurations {', '.join(spec.configs)}; {spec.duration_s:.0f} s per run, scored after "
         f"{spec.converge_s:.0f} s; sensor model `{spec.sensor_model}`; {wall_s:.0f} s on {spec.jobs} "
         f"workers, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.\n",
         "Errors against the simulated truth at STERN_TIME's time of validity, sigma = the 1σ the "
         "unit reports at that output (STERN_ACCURACY's value). Per axis (roll / pitch / heading): RMS (median over seeds, deg); "
         "in 3σ = % of valid outputs after convergence with |error| ≤ 3σ (pooled mean over seeds; "
         "target ≥ 99 %), worst seed in brackets; NEES = mean (e/σ)² per axis (1 = consistent; median "
         "over seeds) and over 3 axes (3 = consistent); bad = longest time (s) an output was flagged "
         "valid or ALIGNED while its error exceeded 3σ (worst seed; target ≤ 1 s); vs best = RMS / the "
         "best usable preset's RMS (target ≤ 1.10 for `default`; usable = meets the 3σ and 1 s targets "
         "in the cell with ≥ 90 % of its outputs valid).\n",
         "| scenario | grade | config | RMS r/p/h (deg) | in 3σ % r/p/h [worst] | NEES r/p/h | NEES 3-axis | "
         "bad s r/p/h | vs best r/p/h | valid % | ALIGNED % |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = lambda key, fmt: " / ".join(fmt(r[f"{key}_{a}"]) for a in AXES)  # noqa: E731
        in3 = " / ".join(f"{_pct(r[f'in3_{a}'])} [{_pct(r[f'in3min_{a}'])}]" for a in AXES)
        L.append(f"| {r['scenario']} | {r['grade']} | {r['config']} | {f('rms', lambda x: f'{x:.3f}')} | "
                 f"{in3} | {f('nees', lambda x: f'{x:.1f}')} | {r['nees']:.1f} | "
                 f"{f('bad', lambda x: f'{x:.0f}')} | {f('vsbest', lambda x: f'{x:.2f}')} | "
                 f"{_pct(r['valid'])} | {_pct(r['aligned'])} |")
    L.append("")
    return "\n".join(L)


def consistency_main(argv: list[str]) -> int:
    """``shipatt bench consistency``: the Monte Carlo above -> BENCHMARKS.md (consistency section)."""
    import json

    from bench.common import command_line, machine_info, machine_markdown, write_section
    from tools.args import Parser       # one line per bad option, as every shipatt command

    ap = Parser(prog="shipatt bench consistency",
                description="sigma honesty Monte Carlo -> BENCHMARKS.md (consistency section)")
    ap.add_argument("--quick", action="store_true", help="a few minutes: 3 scenarios, 3 seeds, 90 s")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per cell (default 20)")
    ap.add_argument("--duration", type=positive_float, default=None, help="ship time per run, s (default 180)")
    ap.add_argument("--converge", type=nonneg_float, default=None, help="convergence window, s (default 60)")
    ap.add_argument("--scenarios", default=None, help="comma-separated subset of scenarios")
    ap.add_argument("--grades", default=None, help="comma-separated subset of IMU grades")
    ap.add_argument("--configs", default=None, help=f"comma-separated configurations ({', '.join(CONFIGS)})")
    ap.add_argument("--sensor-model", default=None, choices=("datasheet", "widened"))
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: cores)")
    ap.add_argument("-o", "--output", default="BENCHMARKS.md")
    ap.add_argument("--results", default=None, help="JSON rows (default: bench/results/consistency.json for "
                    "BENCHMARKS.md, else the output's name with .json)")
    args = ap.parse_args(argv)
    spec = ConsistencySpec(jobs=args.jobs)
    if args.quick:
        spec.scenarios = ("ship-ss2", "ship-ss5", "ship-harbour")
        spec.seeds, spec.duration_s, spec.converge_s = (1, 2, 3), 90.0, 30.0
    for name, attr in (("scenarios", "scenarios"), ("grades", "grades"), ("configs", "configs")):
        v = getattr(args, name)
        if v:
            setattr(spec, attr, tuple(x.strip() for x in v.split(",") if x.strip()))
    bad = [c for c in spec.configs if c not in CONFIGS]
    if bad:
        ap.error(f"--configs: unknown {', '.join(bad)}; known: {', '.join(CONFIGS)}")
    if args.seeds is not None:
        spec.seeds = tuple(range(1, args.seeds + 1))
    if args.duration is not None:
        spec.duration_s = args.duration
    if args.converge is not None:
        spec.converge_s = args.converge
    if args.sensor_model:
        spec.sensor_model = args.sensor_model
    try:
        check_matrix(spec.scenarios, spec.grades, len(spec.seeds),
                     spec.duration_s, spec.converge_s, spec.jobs)
        from tools.sim.scenarios import get_scenario
        for s in spec.scenarios:
            for g in spec.grades:
                get_scenario(s).with_overrides(imu_grade=g, sensor_model=spec.sensor_model)
    except ValueError as exc:
        ap.error(str(exc))
    info = machine_info()
    n = len(spec.scenarios) * len(spec.grades) * len(spec.seeds)
    print(f"bench consistency: {n} simulated runs x {len(spec.configs)} configurations, "
          f"{spec.duration_s:.0f} s each, {spec.jobs} workers", flush=True)
    results, wall = run_consistency(spec, progress=lambda i, k: print(f"  {i}/{k} runs done", flush=True))
    rows = consistency_table(spec, results)
    out = Path(args.output)
    write_section(out, "consistency", consistency_markdown(spec, rows, wall, command_line(["consistency", *argv]),
                                                          machine_markdown(info)))
    if args.results:
        res = Path(args.results)
    elif out.name == "BENCHMARKS.md":
        res = out.parent / "bench" / "results" / "consistency.json"
    else:                               # a report elsewhere keeps its rows next to it
        res = out.with_suffix(".json")
    res.parent.mkdir(parents=True, exist_ok=True)
    res.write_text(json.dumps([{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                                for k, v in r.items()} for r in rows], indent=1) + "\n")
    print(f"wrote {out} (consistency section), {res}; {wall:.0f} s")
    return 0
