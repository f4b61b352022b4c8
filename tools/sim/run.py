"""``shipatt sim SCENARIO -o DIR``: simulate a named scenario (or a scenario TOML) into a bus log,
the truth and the scenario file. The parts: :mod:`tools.sim.simulation` (truth and sensor
outputs), :mod:`tools.sim.transport` (bus frames), :mod:`tools.sim.writers` (files).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tools.args import Parser, positive_float
from tools.sim.scenarios import SCENARIOS, Scenario, get_scenario
from tools.sim.sensors import IMU_GRADES, SENSOR_MODELS
from tools.sim.simulation import simulate
from tools.sim.writers import write_outputs


def load_scenario(arg: str) -> tuple[Scenario, int | None]:
    """A named scenario, or a TOML file (returns its [run] seed, if any)."""
    if arg in SCENARIOS:
        return get_scenario(arg), None
    p = Path(arg)
    if p.suffix == ".toml" and p.exists():
        import tomllib
        text = p.read_text()
        seed = tomllib.loads(text).get("run", {}).get("seed")
        return Scenario.from_toml(text), seed
    raise ValueError(f"unknown scenario {arg!r}: not a TOML file; named scenarios: "
                     f"{', '.join(SCENARIOS)}")


def main_sim(argv=None) -> int:
    ap = Parser(prog="shipatt sim", description="Simulate a scenario: bus log, "
                                 "truth and scenario file (see docs/simulator.md).")
    ap.add_argument("scenario", help=f"named scenario ({', '.join(SCENARIOS)}) or a scenario .toml")
    ap.add_argument("--seed", type=int, default=None, help="random seed (default: the file's, or 0)")
    ap.add_argument("-o", "--output", help="output directory (created if missing; required)")
    ap.add_argument("--outdir", dest="output", help=argparse.SUPPRESS)   # old spelling, kept for scripts
    ap.add_argument("--duration", type=positive_float, default=None, help="override duration_s, s (default: the scenario's)")
    ap.add_argument("--imu-grade", default=None, help=f"override the stern IMU grade: {' | '.join(IMU_GRADES)} "
                    "(default: the scenario's)")
    ap.add_argument("--sensor-model", default=None, choices=SENSOR_MODELS,
                    help="override the IMU error model: datasheet (what the filter assumes) or "
                         "widened (full misalignment, g-sensitivity, tempco, asymmetry; docs/simulator.md)"
                         " (default: the scenario's)")
    ap.add_argument("--no-csv", action="store_true", help="write truth.npz only")
    args = ap.parse_args(argv)
    if args.output is None:
        ap.error("the following arguments are required: -o/--output")
    try:
        sc, file_seed = load_scenario(args.scenario)
        kw = {}
        if args.duration is not None:
            kw["duration_s"] = args.duration
        if args.imu_grade is not None:
            kw["imu_grade"] = args.imu_grade
        if args.sensor_model is not None:
            kw["sensor_model"] = args.sensor_model
        if kw:
            sc = sc.with_overrides(**kw)
    except ValueError as e:
        print(f"shipatt sim: {e}", file=sys.stderr)
        return 2
    seed = args.seed if args.seed is not None else (file_seed if file_seed is not None else 0)
    from drivers.outfiles import OutputError, refuse_inputs
    scenario_file = args.scenario if args.scenario not in SCENARIOS else None
    out = Path(args.output)
    try:
        refuse_inputs([out / "bus.log", out / "truth.npz", out / "truth.csv", out / "scenario.toml"],
                      [scenario_file])
    except OutputError as e:
        print(f"shipatt sim: {e}", file=sys.stderr)
        return 2
    from firmware_py.codec import Codec
    run = simulate(sc, seed)
    paths = write_outputs(run, out, Codec.from_file(), csv=not args.no_csv, inputs=[scenario_file])
    for k, p in paths.items():
        print(f"{k}: {p}")
    return 0
