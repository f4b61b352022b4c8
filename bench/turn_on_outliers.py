"""How far genuine units' turn-on estimates go from zero, in class sigmas: the grade check's margin
(issue 13; docs/consistency.md, "Phase 15").

    .venv/bin/python -m bench.turn_on_outliers [--scenarios A,B] [--grades G,H] [--seeds N]
        [--duration S] [--jobs N] [-o OUT.md]

The grade check (firmware_py/grade_check.py) overrules the identified grade when an IMU turn-on
estimate stays beyond ``OUTLIER_SIGMA`` class sigmas. A unit of the class must never get there.
This replays simulated units of each grade (the widened sensor model, default configuration)
and records, every 0.5 s of IMU time, :func:`firmware_py.grade_check.turn_on_outlier` of the
running engine. Per run it prints the largest value, the state and when, and whether the grade
was overruled. Pure simulation: no bus, no files but ``-o``.
"""
from __future__ import annotations

import argparse
import sys

from bench.accuracy import GRADES, replay_outputs, simulated_case, consistency_config
from bench.common import machine_info, machine_markdown

SAMPLE_US = 500_000


def outlier_job(args: tuple) -> dict:
    scenario, grade, seed, duration_s = args
    from firmware_py.grade_check import turn_on_outlier
    from tools.sim.scenarios import get_scenario

    scn = get_scenario(scenario).with_overrides(duration_s=duration_s, imu_grade=grade, sensor_model="widened")
    run, frames, lever = simulated_case(scn, seed)
    last = [None]

    def record(fw):
        ta = fw.ta
        if ta is None or ta.kf is None or (last[0] is not None and ta.t_imu_us - last[0] < SAMPLE_US):
            return None
        last[0] = ta.t_imu_us
        return (ta.t_imu_us, *turn_on_outlier(ta))

    *_, recs = replay_outputs(run, frames, consistency_config("default", lever), record=record)
    t, r, name = max((x for x in recs if x is not None), key=lambda x: x[1], default=(0, 0.0, ""))
    return dict(scenario=scenario, grade=grade, seed=seed, outlier=round(r, 2), state=name,
                at_s=round(t / 1e6, 1))


def markdown(rows: list[dict], command: str, machine: str, threshold: float) -> str:
    out = ["## Turn-on outliers of genuine units (`python -m bench.turn_on_outliers`)", "",
           f"Command: `{command}`  ", machine, "",
           f"The grade check overrules a grade beyond {threshold:g} class sigmas.", "",
           "| grade | runs | largest outlier (class sigmas) | state | scenario, seed, at |",
           "|---|---|---|---|---|"]
    for g in dict.fromkeys(r["grade"] for r in rows):
        rs = [r for r in rows if r["grade"] == g]
        w = max(rs, key=lambda r: r["outlier"])
        out.append(f"| {g} | {len(rs)} | {w['outlier']:.2f} | {w['state']} | {w['scenario']}, {w['seed']}, {w['at_s']} s |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    from firmware_py.grade_check import OUTLIER_SIGMA
    from tools.jobs import run_jobs
    from tools.sim.scenarios import get_scenario

    ap = argparse.ArgumentParser(prog="python -m bench.turn_on_outliers", description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", default="ship-ss2,ship-ss5,ship-harbour,ship-thermal,paper-vehicle-2")
    ap.add_argument("--grades", default="adis16465,adis16470")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=180.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("-o", "--output", help="markdown file")
    a = ap.parse_args(argv)
    scenarios = [s for s in a.scenarios.split(",") if s]
    grades = [g for g in a.grades.split(",") if g]
    for s in scenarios:
        try:
            get_scenario(s)
        except (KeyError, ValueError) as exc:
            print(f"turn_on_outliers: --scenarios: {exc}", file=sys.stderr)
            return 2
    bad = [g for g in grades if g not in GRADES]
    if bad:
        print(f"turn_on_outliers: --grades: unknown {', '.join(bad)}; known: {', '.join(GRADES)}", file=sys.stderr)
        return 2
    if a.seeds < 1 or not a.duration > 0:
        print("turn_on_outliers: need --seeds >= 1 and --duration > 0", file=sys.stderr)
        return 2
    jobs = [(s, g, k, a.duration) for s in scenarios for g in grades for k in range(1, a.seeds + 1)]
    rows = list(run_jobs(outlier_job, jobs, workers=a.jobs))
    command = "python -m bench.turn_on_outliers " + " ".join(argv if argv is not None else sys.argv[1:])
    text = markdown(rows, command, "Machine: " + machine_markdown(machine_info()) + "  ", OUTLIER_SIGMA)
    text += "\n| scenario | grade | seed | outlier | state | at s |\n|---|---|---|---|---|---|\n" + "".join(
        f"| {r['scenario']} | {r['grade']} | {r['seed']} | {r['outlier']:.2f} | {r['state']} | {r['at_s']} |\n"
        for r in rows)
    if a.output:
        try:
            with open(a.output, "w") as fh:
                fh.write(text)
        except OSError as exc:
            print(f"turn_on_outliers: -o {a.output}: {exc.strerror}", file=sys.stderr)
            return 2
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
