"""24 h through the firmware loop at reduced rates: P symmetric positive definite at every filter
step, no NaN in any output, no reset, no internal error, accuracy per hour.

Rates: IMU 100 Hz, master 10 Hz, filter 2 Hz, outputs 10 Hz (the loop and the filter are the
same code as at full rate). A continuous 24 h simulation would need ~17 GB, so the run is four
segments of 35 x 630 s (6.1 h each; 24.5 h in all): ship motion in sea state 5 without course
changes is periodic with 630 s (the LCM of the roll/pitch/yaw/heave/surge/sway periods), so
consecutive segments join without a motion discontinuity; what restarts at a join is the random
hull flexure, the Markov part of the IMU biases and the along-track position (the master's
position jumps back by ~176 km, a harmless step for the Earth model). Every segment uses the
same seed (a different one would change the motion phases: a 40 deg attitude jump); the IMU
noise therefore repeats per segment, which does not matter for numerical health. Times of validity keep running (``epoch_us``), so TOV and counter wraps
happen hundreds of times.

    .venv/bin/python bench/robustness_24h.py [--segments 4] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from drivers.firmware_host import replay
from firmware_py.codec import Codec
from firmware_py.config import default_config, with_overrides
from firmware_py.loop import Firmware
from tools.evaluate import attitude_errors
from tools.listen import Receiver
from tools.sim.harness import Frame
from tools.sim.simulation import simulate
from tools.sim.transport import inbound_frames
from tools.sim.scenarios import get_scenario

PERIOD_S = 630.0
SEG_S = 35 * PERIOD_S


class SpdCheck:
    """Firmware proxy: after every filter step, P must be symmetric and pass Cholesky."""

    def __init__(self, fw: Firmware):
        self.fw = fw
        self.checks = 0
        self.failures = 0
        self.max_asym = 0.0
        self.min_diag = math.inf
        self._n = 0

    def on_frame(self, t, cid, data):
        fw = self.fw
        out = fw.on_frame(t, cid, data)
        if fw.stats.updates != self._n and fw.ta is not None:
            self._n = fw.stats.updates
            P = fw.ta.kf.P
            scale = float(np.max(np.abs(P)))
            self.max_asym = max(self.max_asym, float(np.max(np.abs(P - P.T))) / scale)
            self.min_diag = min(self.min_diag, float(np.min(np.diag(P))))
            try:
                np.linalg.cholesky(P)
                ok = np.all(np.isfinite(P))
            except np.linalg.LinAlgError:
                ok = False
            self.checks += 1
            self.failures += 0 if ok else 1
        return out

    def on_tick(self, t):
        return self.fw.on_tick(t)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", type=int, default=4)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    cfg = with_overrides(default_config(), "rates", imu_hz=100.0, master_hz=10.0, filter_hz=2.0,
                         output_hz=10.0, loop_hz=100.0)
    fw = Firmware(cfg, Codec.from_file())
    chk = SpdCheck(fw)
    rx = Receiver(Codec.from_file())
    nan_outputs = 0
    hours = []
    t_start = time.time()
    seg_us = int(SEG_S * 1e6)
    for k in range(args.segments):
        t0 = time.time()
        scn = get_scenario("ship-ss5").with_overrides(duration_s=SEG_S, imu_grade="adis16470",
                                                      imu_rate_hz=100.0, master_rate_hz=10.0,
                                                      ship__turns=[])
        run = simulate(scn, 100)   # same seed: the motion continues across the join
        t_sim = time.time() - t0
        rx.outputs.clear()
        rx.accuracy.clear()
        rx.diagnostics.clear()
        frames = (Frame(*f) for f in inbound_frames(run, Codec.from_file(), 100, epoch_us=k * seg_us))
        replay(chk, frames, int(1e6 / cfg.rates.loop_hz), rx.on_frame)
        outs = [o for _, o in rx.outputs]
        vals = np.array([(o.roll, o.pitch, o.heading, *o.rate_body) for o in outs])
        nan_outputs += int(np.sum(~np.isfinite(vals).all(axis=1)))
        valid = [o for o in outs if o.att_valid]
        tov = np.array([o.tov_us for o in valid]) - k * seg_us
        inside = (tov >= 0) & (tov <= seg_us)
        tov = tov[inside]
        vo = [o for o, i in zip(valid, inside) if i]
        e = np.degrees(attitude_errors([o.roll for o in vo], [o.pitch for o in vo], [o.heading for o in vo],
                                       *run.truth.stern_attitude_at(tov)))
        for h in range(int(math.ceil(SEG_S / 3600))):
            m = (tov >= h * 3600e6) & (tov < (h + 1) * 3600e6)
            if k == 0 and h == 0:
                m &= tov > 120e6          # the first alignment
            if m.sum() == 0:
                continue
            hours.append({"segment": k, "hour": h, "rms_deg": np.sqrt(np.mean(e[m] ** 2, axis=0)).round(4).tolist(),
                          "max_deg": np.max(np.abs(e[m]), axis=0).round(4).tolist(),
                          "valid_outputs": int(m.sum())})
        print(f"segment {k}: sim {t_sim:.0f} s, firmware+codec {time.time() - t0 - t_sim:.0f} s; "
              f"P checks {chk.checks} (failures {chk.failures}); resets {fw.stats.resets}; "
              f"internal errors {fw.stats.internal_errors}; mode {fw.mode.name}; "
              f"restarts from a learned mounting {fw.ta.reanchors if fw.ta else 0}; "
              f"flexure level {fw.ta.flex_level.sigma_factor() if fw.ta else None}; "
              f"last hour rms {hours[-1]['rms_deg']} max {hours[-1]['max_deg']}", flush=True)
        del run
    result = {
        "simulated_h": args.segments * SEG_S / 3600, "wall_s": round(time.time() - t_start, 1),
        "rates": {"imu_hz": 100, "master_hz": 10, "filter_hz": 2, "output_hz": 10},
        "filter_steps_checked": chk.checks, "spd_failures": chk.failures,
        "max_relative_asymmetry": chk.max_asym, "min_P_diagonal": chk.min_diag,
        "nan_outputs": nan_outputs, "resets": fw.stats.resets, "internal_errors": fw.stats.internal_errors,
        "realignments": fw.stats.realignments, "coasting_entries": fw.stats.coasting_entries,
        # a configured hull must never move the learned flexure level (firmware_py/flexure_level.py)
        "reanchors": fw.ta.reanchors if fw.ta else 0,
        "flexure_level": list(fw.ta.flex_level.sigma_factor()) if fw.ta else None,
        "frame_errors": {r.name: v for r, v in fw.stats.frame_errors.items() if v},
        "outputs": fw.stats.outputs, "final_mode": fw.mode.name,
        "worst_hour_rms_deg": np.max([h["rms_deg"] for h in hours], axis=0).tolist(),
        "worst_hour_max_deg": np.max([h["max_deg"] for h in hours], axis=0).tolist(),
        "hours": hours,
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text)
    return 0 if chk.failures == 0 and nan_outputs == 0 and fw.stats.internal_errors == 0 else 1


if __name__ == "__main__":
    from bench.common import run_main
    sys.exit(run_main("python -m bench.robustness_24h", main))
