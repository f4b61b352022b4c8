"""How far genuine units' turn-on estimates go from zero, in class sigmas: the grade check's margin
(issue 13; docs/consistency.md, "Phase 15").

    .venv/bin/python -m bench.turn_on_outliers [--scenarios A,B] [--grades G,H] [--seeds N]
        [--duration S] [--jobs N] [-o OUT.md]

The grade check (firmware_py/grade_check.py) overrules the identified grade when an IMU turn-on
estimate stays beyond ``OUTLIER_SIGMA`` class sigmas, or when the misalignment estimates together
are less likely than ``FALSE_ALARM`` under the class. A unit of the class must never get there.
This replays simulated units of each grade (the widened sensor model, default configuration)
and records, every 0.5 s of IMU time, :func:`firmware_py.grade_check.turn_on_outlier` and
:func:`firmware_py.grade_check.misalignment_evidence` of the running engine. Per run it prints
the largest outlier, the state and when, and the smallest misalignment probability and when.
Pure simulation: no bus, no files but ``-o``.
"""
from __future__ import annotations

import argparse
import sys

from bench.accuracy import add_cell_arguments, consistency_config, parse_cells, replay_outputs, simulated_case
from bench.common import machine_info, machine_markdown, write_report

SAMPLE_US = 500_000


def outlier_job(args: tuple) -> dict:
    scenario, grade, seed, duration_s = args
    from firmware_py.grade_check import misalignment_evidence, turn_on_outlier
    from tools.sim.scenarios import get_scenario

    scn = get_scenario(scenario).with_overrides(duration_s=duration_s, imu_grade=grade, sensor_model="widened")
    run, frames, lever = simulated_case(scn, seed)
    last = [None]

    def record(fw):
        ta = fw.ta
        if ta is None or ta.kf is None or (last[0] is not None and ta.t_imu_us - last[0] < SAMPLE_US):
            return None
        last[0] = ta.t_imu_us
        return (ta.t_imu_us, *turn_on_outlier(ta), *misalignment_evidence(ta))

    *_, recs = replay_outputs(run, frames, consistency_config("default", lever), record=record)
    recs = [x for x in recs if x is not None]
    t, r, name, *_ = max(recs, key=lambda x: x[1], default=(0, 0.0, "", 1.0, 0))
    tq, *_, q, n = min(recs, key=lambda x: x[3], default=(0, 0.0, "", 1.0, 0))
    return dict(scenario=scenario, grade=grade, seed=seed, outlier=round(r, 2), state=name,
                at_s=round(t / 1e6, 1), misalignment_p=float(f"{q:.3g}"), misalignment_n=n,
                misalignment_at_s=round(tq / 1e6, 1))


def markdown(rows: list[dict], command: str, machine: str, threshold: float, false_alarm: float) -> str:
    out = ["## Turn-on outliers of genuine units (`python -m bench.turn_on_outliers`)", "",
           f"Command: `{command}`  ", machine, "",
           f"The grade check overrules a grade beyond {threshold:g} class sigmas, or below a "
           f"misalignment probability of {false_alarm:g}.", "",
           "| grade | runs | largest outlier (class sigmas) | state | scenario, seed, at "
           "| smallest misalignment probability | elements | scenario, seed, at |",
           "|---|---|---|---|---|---|---|---|"]
    for g in dict.fromkeys(r["grade"] for r in rows):
        rs = [r for r in rows if r["grade"] == g]
        w = max(rs, key=lambda r: r["outlier"])
        m = min(rs, key=lambda r: r["misalignment_p"])
        out.append(f"| {g} | {len(rs)} | {w['outlier']:.2f} | {w['state']} | {w['scenario']}, {w['seed']}, "
                   f"{w['at_s']} s | {m['misalignment_p']:.2g} | {m['misalignment_n']} | {m['scenario']}, "
                   f"{m['seed']}, {m['misalignment_at_s']} s |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    from firmware_py.grade_check import FALSE_ALARM, OUTLIER_SIGMA
    from tools.jobs import run_jobs

    ap = argparse.ArgumentParser(prog="python -m bench.turn_on_outliers", description=__doc__.split("\n")[0])
    # the grades the check applies to (the widest class has nothing wider to go to)
    add_cell_arguments(ap, "ship-ss2,ship-ss5,ship-harbour,ship-thermal,paper-vehicle-2", "adis16465,adis16470", 3, 180.0)
    ap.add_argument("-o", "--output", help="markdown file")
    got = parse_cells(ap, argv, "turn_on_outliers")
    if got is None:
        return 2
    a, scenarios, grades = got
    jobs = [(s, g, k, a.duration) for s in scenarios for g in grades for k in range(1, a.seeds + 1)]
    rows = list(run_jobs(outlier_job, jobs, workers=a.jobs))
    command = "python -m bench.turn_on_outliers " + " ".join(argv if argv is not None else sys.argv[1:])
    text = markdown(rows, command, "Machine: " + machine_markdown(machine_info()) + "  ", OUTLIER_SIGMA,
                    FALSE_ALARM)
    text += ("\n| scenario | grade | seed | outlier | state | at s | misalignment probability | elements "
             "| at s |\n|---|---|---|---|---|---|---|---|---|\n") + "".join(
        f"| {r['scenario']} | {r['grade']} | {r['seed']} | {r['outlier']:.2f} | {r['state']} | {r['at_s']} "
        f"| {r['misalignment_p']:.2g} | {r['misalignment_n']} | {r['misalignment_at_s']} |\n"
        for r in rows)
    return write_report("turn_on_outliers", a.output, text)


if __name__ == "__main__":
    sys.exit(main())
