"""Where the reported sigma and the error come from, per cell (issue 13; docs/consistency.md, "Phase 9").

    .venv/bin/python -m bench.sigma_budget [--scenarios A,B] [--grades G,H] [--seeds N]
        [--duration S] [--converge S] [--jobs N] [-o OUT.md]

The median NEES of a cell (``shipatt bench consistency``) mixes two things that need different
remedies: the filter's own covariance, and the consider terms the unit adds for what no motion
reveals (firmware_py/consistency.py). In simulation one of those is known exactly: the gyro
triad's rotation against the case (the antisymmetric part of its full misalignment matrix, drawn
once per seed). This splits every output's error into that rotation and the remainder, and the
reported sigma into its parts (:class:`firmware_py.integrity.SigmaBudget`), so a cell says

* whether the filter is honest about what it does estimate: the remainder against the reported
  sigma without the rotation term (NEES, 3 = consistent);
* what the seeds drew: the rotation's chi-square against the firmware's rotation variance (over
  many units its mean is 3 and its median 2.37 if the preset's misalignment figure is the unit's;
  seed k draws the same normalized rotation in every scenario and grade, so one unlucky set of
  seeds moves every cell's NEES together).

Scored like the consistency bench: valid outputs after ``--converge`` s. Pure simulation: no bus,
no files but ``-o`` (written next to a .json of the same rows).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import asdict, dataclass

import numpy as np

from bench.accuracy import (GRADES, add_cell_arguments, consistency_config, parse_cells, replay_outputs,
                            simulated_case)
from bench.common import machine_info, machine_markdown, write_report
from firmware_py.consistency import honest_sigma

AXES = ("roll", "pitch", "heading")
CHI2_3_MEDIAN = 2.366       # median of a chi-square with 3 degrees of freedom (its mean is 3)


def case_rotation_error(gyro_matrix: np.ndarray) -> np.ndarray:
    """(roll, pitch, heading) error, rad, that the gyro triad's rotation against the case makes.

    The simulator's gyro reads ``M w`` with ``M = I + diag + off-diagonal``; the antisymmetric part
    ``A = [a x]`` reads ``w + a x w``, what a triad turned by ``-a`` against the case measures. The
    strapdown follows the gyro triad and the mounting estimate absorbs the turn, so the reported
    attitude is the triad's: turned by ``theta = -a`` in body axes (right, front, up). Roll is
    about the front axis (starboard down positive), pitch about the right axis (bow up positive),
    heading about up but clockwise: (theta_y, theta_x, -theta_z), small angles, near level.
    """
    A = 0.5 * (gyro_matrix - gyro_matrix.T)
    theta = -np.array([A[2, 1], A[0, 2], A[1, 0]])
    return np.array([theta[1], theta[0], -theta[2]])


@dataclass
class BudgetRun:
    scenario: str
    grade: str
    seed: int
    rms_deg: tuple              # the error, per axis
    rotation_deg: tuple         # |its case-rotation part| per axis (a constant per run)
    remainder_rms_deg: tuple    # the error without the case rotation
    filter_sigma_deg: tuple     # median over the scored outputs, per axis
    tilt_consider_deg: float    # median sqrt(tilt consider variance)
    bias_tail_deg: tuple        # median sqrt(bias-tail consider variance) per axis (phase 13)
    rotation_sigma_deg: float   # the firmware's rotation 1-sigma per axis
    inflation: float            # median NIS inflation
    nees: float                 # 3-axis NEES against the reported sigma (the consistency bench's)
    nees_remainder: float       # the remainder against the reported sigma without the rotation term
    rotation_chi2: float        # sum over axes of (rotation / rotation sigma)^2


def budget_job(args: tuple) -> BudgetRun | None:
    scenario, grade, seed, duration_s, converge_s = args
    from tools.sim.scenarios import get_scenario

    scn = get_scenario(scenario).with_overrides(duration_s=duration_s, imu_grade=grade,
                                                sensor_model="widened")
    run, frames, lever = simulated_case(scn, seed)
    cfg = consistency_config("default", lever)
    t_s, err, reported, valid, _, budgets = replay_outputs(run, frames, cfg,
                                                           record=lambda fw: fw.sigma_budget())
    if len(t_s) == 0:
        return None
    use = (t_s >= t_s[0] + converge_s) & valid & np.array([b is not None for b in budgets], bool)
    if not np.any(use):
        return None
    b = [budgets[i] for i in np.flatnonzero(use)]
    sf = np.array([x.filter_sigma for x in b])
    tilt = np.array([x.tilt_var for x in b])
    tail = np.array([x.bias_tail_var for x in b])
    rotv = np.array([x.rotation_var for x in b])
    infl = np.array([x.inflation for x in b])
    reported = reported[use]
    without_rot = np.array([honest_sigma(x.filter_sigma, x.inflation, x.tilt_var, 0.0, x.bias_tail_var, x.master_var,
                                         x.widen, x.drag_var)
                            for x in b])
    e = err[use]
    rot = case_rotation_error(run.gyro_errors.matrix)
    rem = e - rot
    deg = lambda x: tuple(float(v) for v in np.degrees(x))
    rv = float(np.median(rotv))
    return BudgetRun(
        scenario, grade, seed, deg(np.sqrt(np.mean(e ** 2, axis=0))), deg(np.abs(rot)),
        deg(np.sqrt(np.mean(rem ** 2, axis=0))), deg(np.median(sf, axis=0)),
        float(np.degrees(np.sqrt(np.median(tilt)))), deg(np.sqrt(np.median(tail, axis=0))),
        float(np.degrees(math.sqrt(rv))),
        float(np.median(infl)), float(np.mean(np.sum((e / reported) ** 2, axis=1))),
        float(np.mean(np.sum((rem / without_rot) ** 2, axis=1))),
        float(np.sum(rot ** 2) / rv) if rv > 0 else math.nan)


def cell_rows(runs: list[BudgetRun]) -> list[dict]:
    cells: dict = {}
    for r in runs:
        cells.setdefault((r.scenario, r.grade), []).append(r)
    rows = []
    for (scn, grade), rs in cells.items():
        med = lambda f: np.median(np.array([f(r) for r in rs], float), axis=0)
        rows.append(dict(scenario=scn, grade=grade, seeds=len(rs),
                         rms_deg=med(lambda r: r.rms_deg).tolist(),
                         rotation_deg=med(lambda r: r.rotation_deg).tolist(),
                         remainder_rms_deg=med(lambda r: r.remainder_rms_deg).tolist(),
                         filter_sigma_deg=med(lambda r: r.filter_sigma_deg).tolist(),
                         tilt_consider_deg=float(med(lambda r: r.tilt_consider_deg)),
                         bias_tail_deg=med(lambda r: r.bias_tail_deg).tolist(),
                         rotation_sigma_deg=float(med(lambda r: r.rotation_sigma_deg)),
                         inflation=float(med(lambda r: r.inflation)),
                         nees=float(med(lambda r: r.nees)),
                         nees_remainder=float(med(lambda r: r.nees_remainder)),
                         rotation_chi2_median=float(med(lambda r: r.rotation_chi2)),
                         rotation_chi2_mean=float(np.mean([r.rotation_chi2 for r in rs]))))
    return rows


def markdown(rows: list[dict], command: str, machine: str) -> str:
    f3 = lambda v: "/".join(f"{x:.3f}" for x in v)
    out = ["# Sigma budget (`python -m bench.sigma_budget`)", "", f"Command: `{command}`  ", machine, "",
           "Medians over seeds; per axis roll/pitch/heading, degrees. NEES: 3-axis, 3 = consistent "
           f"(median of a consistent chi-square {CHI2_3_MEDIAN}). 'remainder' = the error without the "
           "gyro triad's rotation against the case, scored against the reported sigma without the "
           "rotation term. 'bias tail': the consider term of turn-on accelerometer biases beyond the "
           "prior (docs/consistency.md, phase 13), per axis. 'rotation chi2': the seeds' drawn rotation against the firmware's "
           "rotation variance (median 2.37 / mean 3 over many units if the preset's figure is right).",
           "", "| cell | seeds | error RMS | case rotation | remainder RMS | filter sigma | tilt consider "
           "| bias tail | rotation sigma | inflation | NEES | NEES remainder | rotation chi2 med / mean |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['scenario']} {r['grade']} | {r['seeds']} | {f3(r['rms_deg'])} | "
                   f"{f3(r['rotation_deg'])} | {f3(r['remainder_rms_deg'])} | {f3(r['filter_sigma_deg'])} | "
                   f"{r['tilt_consider_deg']:.3f} | {f3(r['bias_tail_deg'])} | {r['rotation_sigma_deg']:.3f} | {r['inflation']:.2f} | "
                   f"{r['nees']:.2f} | {r['nees_remainder']:.2f} | "
                   f"{r['rotation_chi2_median']:.2f} / {r['rotation_chi2_mean']:.2f} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    from tools.jobs import run_jobs

    ap = argparse.ArgumentParser(prog="python -m bench.sigma_budget", description=__doc__.split("\n")[0])
    add_cell_arguments(ap, "ship-ss2,ship-ss5,ship-harbour", ",".join(GRADES), 20, 180.0)
    ap.add_argument("--converge", type=float, default=60.0)
    ap.add_argument("-o", "--output", help="markdown file (a .json of the rows is written beside it)")
    got = parse_cells(ap, argv, "sigma_budget")
    if got is None:
        return 2
    a, scenarios, grades = got
    jobs = [(s, g, k, a.duration, a.converge) for s in scenarios for g in grades for k in range(1, a.seeds + 1)]
    runs = [r for r in run_jobs(budget_job, jobs, workers=a.jobs) if r is not None]
    rows = cell_rows(runs)
    command = "python -m bench.sigma_budget " + " ".join(argv if argv is not None else sys.argv[1:])
    text = markdown(rows, command, "Machine: " + machine_markdown(machine_info()) + "  ")
    return write_report("sigma_budget", a.output, text, dict(rows=rows, runs=[asdict(r) for r in runs]))


if __name__ == "__main__":
    sys.exit(main())
