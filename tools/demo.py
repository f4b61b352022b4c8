"""``shipatt demo``: the whole chain on an in-process python-can virtual bus, no CAN hardware.

A simulated ship (sea state 5, 24 m lever arm, mounting misalignment and flexure on) drives the bow
master and stern IMU emulators; their frames cross a python-can ``virtual`` bus to the firmware;
the firmware's frames cross it to a receiver, which decodes the corrected attitude and compares it
with the simulated truth. Ship time is virtual (events in time order, as fast as the CPU allows)
unless ``--realtime`` paces it to the wall clock.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tools.args import Parser, nonneg_float, positive_float

DEFAULT_SCENARIO = "ship-ss5"
DEFAULT_DURATION_S = 180.0


@dataclass
class CosimResult:
    scenario: object
    run: object                 # tools.sim SimRun (truth inside)
    receiver: object            # tools.listen.Receiver
    firmware: object            # firmware_py.loop.Firmware
    wall_s: float
    frames_in: int
    frames_out: int
    events: list


def _bus(channel: str, ids=None):
    import can
    filters = None if ids is None else [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
    return can.Bus(interface="virtual", channel=channel, preserve_timestamps=True,
                   receive_own_messages=False, can_filters=filters)


def cosimulate(scenario, seed: int, cfg=None, realtime: bool = False, progress=None,
               channel: str = "shipatt-demo") -> CosimResult:
    """Run emulators -> virtual bus -> firmware -> virtual bus -> receiver over one scenario."""
    import can
    from firmware_py.codec import Codec, load_database
    from firmware_py.config import default_config
    from firmware_py.loop import Firmware
    from tools.listen import Receiver
    from tools.sim.simulation import simulate
    from tools.sim.transport import inbound_frames

    cfg = cfg or default_config()
    db = load_database()      # strict, as Codec.from_file
    run = simulate(scenario, seed)
    fw_codec = Codec(db, cfg.ids or None)
    fw = Firmware(cfg, fw_codec)
    rx = Receiver(Codec(db, cfg.ids or None))

    devices = _bus(channel)                                   # bow master + stern IMU emulators
    fw_bus = _bus(channel, fw_codec.inbound_ids())
    rx_bus = _bus(channel, rx.codec.outbound_ids())
    period_us = int(round(1e6 / cfg.rates.loop_hz))
    frames_in = frames_out = 0
    events: list = []
    t_wall0 = time.perf_counter()
    t_sim0 = None
    msg = can.Message(is_extended_id=False, dlc=8)

    def send(bus, t_us, cid, data):
        msg.timestamp = t_us / 1e6
        msg.arbitration_id = cid
        msg.data = bytearray(data)
        msg.dlc = len(data)
        bus.send(msg)

    def pump(now_us):
        nonlocal frames_out
        while True:  # firmware side: everything that arrived
            m = fw_bus.recv(0)
            if m is None:
                break
            for cid, data in fw.on_frame(now_us, m.arbitration_id, bytes(m.data)):
                send(fw_bus, now_us, cid, data)
                frames_out += 1
        while True:  # receiver side
            m = rx_bus.recv(0)
            if m is None:
                break
            rx.on_frame(now_us, m.arbitration_id, bytes(m.data))
        while devices.recv(0) is not None:  # the emulators ignore what they hear
            pass

    next_tick = None
    last_progress = 0.0
    try:
        for t_us, cid, data in inbound_frames(run, Codec(db), seed):
            if t_sim0 is None:
                t_sim0 = t_us
                next_tick = t_us - t_us % period_us + period_us
            while t_us >= next_tick:
                for ocid, odata in fw.on_tick(next_tick):
                    send(fw_bus, next_tick, ocid, odata)
                    frames_out += 1
                pump(next_tick)
                next_tick += period_us
            if realtime:
                delay = (t_us - t_sim0) / 1e6 - (time.perf_counter() - t_wall0)
                if delay > 0:
                    time.sleep(delay)
            send(devices, t_us, cid, data)
            frames_in += 1
            pump(t_us)
            if fw.events:
                events += fw.drain_events()
            if progress is not None and (t_us - t_sim0) / 1e6 - last_progress >= 10.0:
                last_progress = (t_us - t_sim0) / 1e6
                progress(last_progress)
    finally:
        for b in (devices, fw_bus, rx_bus):
            b.shutdown()
    events += fw.drain_events()
    return CosimResult(scenario=scenario, run=run, receiver=rx, firmware=fw,
                       wall_s=time.perf_counter() - t_wall0, frames_in=frames_in, frames_out=frames_out,
                       events=events)


def output_arrays(rx) -> dict[str, np.ndarray]:
    """The receiver's decoded attitude outputs as arrays (SI units)."""
    outs = [o for _, o in rx.outputs]
    return {
        "tov_us": np.array([o.tov_us for o in outs], dtype=np.int64),
        "roll": np.array([o.roll for o in outs]),
        "pitch": np.array([o.pitch for o in outs]),
        "heading": np.array([o.heading for o in outs]),
        "valid": np.array([o.att_valid for o in outs], dtype=bool),
        "mode": np.array([int(o.mode) for o in outs], dtype=np.int8),
    }


def evaluate(result: CosimResult, converge_s: float = 60.0):
    from tools.evaluate import attitude_errors, summarize
    a = output_arrays(result.receiver)
    tr, tp, th = result.run.truth.stern_attitude_at(a["tov_us"])
    err = attitude_errors(a["roll"], a["pitch"], a["heading"], tr, tp, th)
    t_s = a["tov_us"] / 1e6
    return a, err, summarize(t_s, err, a["valid"], converge_s=converge_s)


def plot(result: CosimResult, arrays, err, path: Path, converge_s: float) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = (arrays["tov_us"] - arrays["tov_us"][0]) / 1e6
    acc = result.receiver.accuracy
    ta = np.array([t_rx for t_rx, _ in acc], dtype=float)   # STERN_ACCURACY has no TOV: receive time
    ta = (ta - arrays["tov_us"][0]) / 1e6 if len(ta) else ta
    sig = np.degrees(np.array([(a.roll_sigma, a.pitch_sigma, a.heading_sigma) for _, a in acc])) if acc else None
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "heading"))):
        e = np.degrees(err[:, i])
        e = np.where(arrays["valid"], e, np.nan)
        ax.plot(t, e, lw=0.6, label=f"{name} error")
        if sig is not None:
            ax.plot(ta, 3 * sig[:, i], "r--", lw=0.8, label="unit's own ±3σ")
            ax.plot(ta, -3 * sig[:, i], "r--", lw=0.8)
        ax.axhline(0.5, color="k", lw=0.5, ls=":")
        ax.axhline(-0.5, color="k", lw=0.5, ls=":")
        ax.axvline(converge_s, color="g", lw=0.8, ls="-.", label="convergence window start")
        lim = max(0.3, 1.2 * np.nanmax(np.abs(e[t >= converge_s]))) if np.any(t >= converge_s) else 1.0
        ax.set_ylim(-lim, lim)
        ax.set_ylabel(f"{name} error (deg)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time since first output (s)")
    fig.suptitle(f"shipatt demo: stern attitude error, {getattr(result.scenario, 'name', '')}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    from firmware_py.imu_model import MID_GRADE
    from tools.sim.scenarios import SCENARIOS
    from tools.sim.sensors import IMU_GRADES
    default_grade = MID_GRADE       # the simulated unit (the firmware identifies it): one place
    ap = Parser(prog="shipatt demo", description=__doc__)
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO, choices=sorted(SCENARIOS), metavar="SCENARIO",
                    help=f"named scenario: {', '.join(SCENARIOS)} (default: %(default)s)")
    ap.add_argument("--duration", type=positive_float, default=DEFAULT_DURATION_S, help="ship time, s (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=1, help="random seed (default: %(default)s)")
    ap.add_argument("--imu-grade", "--imu", dest="imu_grade", default=default_grade, choices=sorted(IMU_GRADES),
                    metavar="GRADE", help=f"stern IMU grade: {' | '.join(IMU_GRADES)} (default: %(default)s, "
                    "the scenarios')")
    ap.add_argument("--config", default=None, help="firmware TOML configuration (default: the built-in one, "
                    "with the scenario's lever arm and IMU grade)")
    ap.add_argument("--converge", type=nonneg_float, default=60.0,
                    help="convergence time excluded from the stats, s (default: %(default)s)")
    ap.add_argument("--realtime", action="store_true", help="pace ship time to the wall clock (default: as fast "
                    "as the CPU allows)")
    ap.add_argument("-o", "--output", default="demo-out",
                    help="directory for the report picture and summary (default: %(default)s)")
    args = ap.parse_args(argv)
    if args.duration <= args.converge:
        ap.error(f"--duration {args.duration:g} s is not longer than --converge {args.converge:g} s: "
                 "no output would be left to judge")

    from drivers.outfiles import OutputError, OutputFiles
    from firmware_py.config import ConfigError, default_config, with_overrides
    from tools.configtool import load
    from tools.evaluate import format_summary
    from tools.sim.scenarios import get_scenario

    scenario = get_scenario(args.scenario).with_overrides(duration_s=args.duration, imu_grade=args.imu_grade)
    try:
        if args.config:
            cfg = load(args.config)
        else:
            # configured as an integrator would: the lever arm from the installation drawing (the
            # scenario's), the IMU grade from its datasheet; mounting unknown (zero)
            cfg = with_overrides(default_config(), "alignment", lever_arm_m=list(scenario.lever_arm_m),
                                 imu_grade=scenario.imu_grade)
        outs = OutputFiles(inputs=[args.config])
        png_path = outs.path(Path(args.output) / "demo_attitude_error.png")
        summary_path = outs.path(Path(args.output) / "summary.json")
    except (ConfigError, OutputError) as exc:
        print(f"shipatt demo: {exc}", file=sys.stderr)
        return 2
    print(f"shipatt demo: {args.scenario}, {args.duration:.0f} s of ship time, seed {args.seed}, "
          f"IMU {scenario.imu_grade}, filter {cfg.alignment.filter}{', real time' if args.realtime else ''}", flush=True)
    result = cosimulate(scenario, args.seed, cfg, realtime=args.realtime,
                        progress=lambda s: print(f"  ... {s:5.0f} s of ship time", flush=True))
    arrays, err, summary = evaluate(result, args.converge)
    with outs:
        plot(result, arrays, err, png_path, args.converge)
        fw = result.firmware
        summary_path.write_text(json.dumps({
        "scenario": args.scenario, "seed": args.seed, "duration_s": args.duration,
        "wall_s": result.wall_s, "frames_in": result.frames_in, "frames_out": result.frames_out,
        "mode_final": fw.mode.name, "accuracy": summary.to_dict(),
            "frame_errors": {k.name: v for k, v in fw.stats.frame_errors.items()},
            "imu_grade": scenario.imu_grade,
        }, indent=2))
    png = Path(args.output) / "demo_attitude_error.png"
    print(f"  {result.frames_in} frames in, {result.frames_out} frames out, "
          f"{args.duration:.0f} s of ship time in {result.wall_s:.1f} s "
          f"({args.duration / max(result.wall_s, 1e-9):.0f}x real time); final mode {fw.mode.name}")
    for t_us, text in result.events[:12]:
        print(f"  event t={t_us / 1e6:10.3f} s  {text}")
    print(format_summary(summary))
    print(f"report picture: {png.resolve()}")
    return 0 if summary.passes_requirement else 2


if __name__ == "__main__":
    sys.exit(main())
