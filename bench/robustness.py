"""Robustness measurements for docs/robustness.md: master dropouts per IMU grade, the hostile-frame
fuzz at full size, warm vs cold start.

    .venv/bin/python bench/robustness.py [--json out.json] [--quick]
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from firmware_py.codec import Codec
from firmware_py.config import default_config
from firmware_py.imu_model import IMU_GRADES
from firmware_py.loop import Firmware
from tools.sim.harness import (CheckingFirmware, checked_frames, convergence_time, dropout_metrics,
                               errors_deg, frames_of, hostile_mix, master_ids, outputs, rms_after,
                               run_firmware, simulate_run, time_to)

GRADES = IMU_GRADES                     # every firmware IMU preset
GAPS = (1.0, 10.0, 60.0, 300.0)
GAP_START = 100.0


def dropouts(gaps=GAPS, grades=GRADES, seed=3):
    codec = Codec.from_file()
    mids = master_ids(codec)
    rows = []
    for grade in grades:
        for gap in gaps:
            run = simulate_run(duration=GAP_START + gap + 60.0, seed=seed, imu_grade=grade)
            g = (GAP_START, GAP_START + gap)
            kept = [f for f in frames_of(run, seed) if not (f.can_id in mids and g[0] * 1e6 <= f.t_us < g[1] * 1e6)]
            cfg = default_config()
            cfg.alignment.imu_grade = grade
            fw, rx, _ = run_firmware(kept, cfg)
            m = dropout_metrics(run, fw, rx, g)
            last = max(f.t_us for f in kept if f.can_id in mids and f.t_us < g[0] * 1e6)
            back_aligned = [t for t, x in fw.events if "-> ALIGNED" in x and t >= g[1] * 1e6]
            coast_out = [o for o in outputs(rx) if g[0] * 1e6 < o.tov_us < g[1] * 1e6]
            rows.append({
                "grade": grade, "gap_s": gap,
                "coast_after_ms": (m["coast_at_us"] - last) / 1e3 if m["coast_at_us"] else None,
                "valid_while_coasting": round(sum(o.att_valid for o in coast_out) / max(1, len(coast_out)), 4),
                "pre_rms_deg": round(m["pre_rms_deg"], 3),
                "err_end_deg": np.round(m["err_end_deg"], 3).tolist(),
                "sigma_end_deg": np.round(m["sigma_end_deg"], 3).tolist(),
                "reconverge_s": m["reconverge_s"], "threshold_deg": round(m["threshold_deg"], 3),
                "aligned_again_s": round((back_aligned[0] - g[1] * 1e6) / 1e6, 2) if back_aligned else None,
                "final_mode": fw.mode.name,
            })
            print(rows[-1], flush=True)
    return rows


def fuzz(duration=300.0, seeds=(11, 12, 13), n_hostile=100_000):
    run = simulate_run(duration=duration, seed=3, imu_grade="adis16470")
    frames = frames_of(run)
    _, clean_rx, _ = run_firmware(frames)
    clean = rms_after(run, clean_rx, 30.0)
    out = {"duration_s": duration, "n_hostile": n_hostile, "clean_rms_deg": np.round(clean, 4).tolist(), "runs": []}
    for seed in seeds:
        merged, hostile = hostile_mix(frames, n_hostile, seed, Codec.from_file())
        fw = Firmware(default_config(), Codec.from_file())
        proxy = CheckingFirmware(fw, hostile)
        t0 = time.time()
        _, rx, _ = run_firmware(checked_frames(merged, proxy), wrap=lambda f: proxy, fw=fw)
        r = rms_after(run, rx, 30.0)
        out["runs"].append({
            "seed": seed, "wall_s": round(time.time() - t0, 1),
            "kinds": dict(collections.Counter(h.kind for h in hostile)),
            "frame_errors": {k.name: v for k, v in fw.stats.frame_errors.items()},
            "lost_frames": fw.codec.stats.lost_total,
            "determined": proxy.checked, "mismatches": len(proxy.mismatches),
            "internal_errors": fw.stats.internal_errors,
            "rms_deg": np.round(r, 4).tolist(),
            "ratio_norm": round(float(np.linalg.norm(r) / np.linalg.norm(clean)), 3),
            "imu_samples_used_vs_clean": fw.stats.imu_samples,
        })
        print(out["runs"][-1], flush=True)
    return out


def warm_vs_cold(seeds=(5, 6, 7, 8, 9)):
    _, f1 = simulate_run(duration=120.0, seed=3, imu_grade="adis16470"), None
    run1 = _
    learned = run_firmware(frames_of(run1, 3))[0].calibration()
    rows = []
    for seed in seeds:
        run = simulate_run(duration=60.0, seed=seed, imu_grade="adis16470")
        f = frames_of(run, seed)
        row = {"seed": seed}
        for name, c in (("cold", None), ("warm", learned)):
            fw, rx, _ = run_firmware(f, calibration=c)
            outs = [o for o in outputs(rx) if o.att_valid]
            t, e = errors_deg(run, outs)
            row[name] = {
                "t_within_0.5deg_s": round(convergence_time(run, rx, 0.5), 2),
                "t_within_0.3deg_s": round(convergence_time(run, rx, 0.3), 2),
                "rms_2_10s_deg": round(float(np.linalg.norm(np.sqrt(np.mean(e[(t > 2) & (t < 10)] ** 2, axis=0)))), 3),
                "t_aligned_s": round(time_to(fw, "-> ALIGNED"), 2),
            }
        rows.append(row)
        print(row, flush=True)
    return {"learned": {k: list(v) if isinstance(v, tuple) else v for k, v in learned.items()}, "runs": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    ap.add_argument("--only", choices=("dropouts", "fuzz", "warm"), default=None)
    args = ap.parse_args(argv)
    res = {}
    if args.only in (None, "warm"):
        res["warm_vs_cold"] = warm_vs_cold()
    if args.only in (None, "fuzz"):
        res["fuzz"] = fuzz()
    if args.only in (None, "dropouts"):
        res["dropouts"] = dropouts()
    text = json.dumps(res, indent=1, default=lambda x: None if isinstance(x, float) and math.isinf(x) else x)
    if args.json:
        Path(args.json).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    from bench.common import run_main
    sys.exit(run_main("python -m bench.robustness", main))
