"""``shipatt emulate SCENARIO``: the bow master and the stern IMU as field devices.

Simulates the scenario, then transmits its inbound traffic onto a bus in real time, shifted to the
current ship time (wall clock), as the two devices would. The truth is written to ``-o DIR`` with
the epoch (``emulate.json``: ship time in microseconds of the run's t = 0), so a receiver log can
be compared with it afterwards.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from tools.args import Parser, bus_options, nonneg_float, positive_float, warn_if_alone_on_virtual


@dataclass
class SendStats:
    sent: int = 0
    not_sent: int = 0           # transmit queue full or bus error
    max_late_us: int = 0        # the latest frame: how long after its due time it left
    late_frames: int = 0        # frames that left more than LATE_US after their due time


#: A frame leaving later than this after its due time is counted late: the host did not give the
#: devices real time (a receiver sees their data older than the devices would send it).
LATE_US = 100_000


def send_schedule(frames, port, clock, epoch_us: int, speed: float, stop) -> SendStats:
    """Send ``(t_us, can_id, data)`` frames (ship-time arrival times, already shifted by
    ``epoch_us``) when ``clock`` reaches ``epoch_us + (t_us - epoch_us) / speed``: at speed 1 every
    frame leaves at its time of validity plus the device's configured latency, on the same clock
    the times of validity were stamped with. A host too slow for the schedule sends late (counted),
    never skips."""
    st = SendStats()
    for t_us, can_id, data in frames:
        if stop.stop:
            break
        due_us = epoch_us + (t_us - epoch_us) / speed
        delay = (due_us - clock.now_us()) / 1e6
        if delay > 0:
            time.sleep(delay)
        else:
            late = int(-delay * 1e6)
            st.max_late_us = max(st.max_late_us, late)
            st.late_frames += late > LATE_US
        if port.send(can_id, data, timeout=0.005):
            st.sent += 1
        else:
            st.not_sent += 1
    return st


def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="shipatt emulate", description=__doc__)
    ap.add_argument("scenario", help="named scenario or scenario TOML file")
    bus_options(ap)
    ap.add_argument("--seed", type=int, default=None, help="random seed (default: the file's, or 1)")
    ap.add_argument("--duration", type=positive_float, default=None, help="override the scenario duration, s "
                    "(default: the scenario's)")
    ap.add_argument("--imu-grade", "--imu", dest="imu_grade", default=None,
                    help="IMU grade override (default: the scenario's)")
    ap.add_argument("--speed", type=positive_float, default=1.0, help="ship time per wall time, 1 = real time "
                    "(default: %(default)s)")
    ap.add_argument("--lead", type=nonneg_float, default=0.2, help="the first frame leaves this many seconds "
                    "after the bus is open (default: %(default)s)")
    ap.add_argument("-o", "--output", default=None, help="directory for truth.npz, scenario.toml, "
                    "emulate.json (default: none written)")
    args = ap.parse_args(argv)

    from drivers.bus import BusConfig, BusConfigError, BusOpenError, CanPort
    from drivers.firmware_host import ShipClock, StopFlag
    from drivers.outfiles import OutputError, OutputFiles
    from firmware_py.codec import Codec
    from tools.sim.run import load_scenario
    from tools.sim.simulation import simulate
    from tools.sim.transport import inbound_frames
    from tools.sim.writers import write_truth

    try:
        scenario, file_seed = load_scenario(args.scenario)
        over = {}
        if args.duration is not None:
            over["duration_s"] = args.duration
        if args.imu_grade:
            over["imu_grade"] = args.imu_grade
        if over:
            scenario = scenario.with_overrides(**over)
        config = BusConfig(interface=args.interface, channel=args.channel)
    except (ValueError, BusConfigError) as exc:
        print(f"shipatt emulate: {exc}", file=sys.stderr)
        return 2
    seed = args.seed if args.seed is not None else (file_seed if file_seed is not None else 1)
    run = simulate(scenario, seed)
    inputs = [args.scenario] if Path(args.scenario).suffix == ".toml" else []
    outs = OutputFiles(inputs=inputs)
    try:
        if args.output:
            out = Path(args.output)
            write_truth(run.truth, outs.path(out / "truth.npz"), None, run)
            outs.path(out / "scenario.toml").write_text(
                run.scenario.to_toml(f"emulated scenario, seed {seed}") + f"\n[run]\nseed = {seed}\n")
        stop = StopFlag()
        codec = Codec.from_file()
        warn_if_alone_on_virtual("shipatt emulate", config.interface)
        with CanPort(config, receive_ids=[]) as port:
            print(f"shipatt emulate: {scenario.name}, {scenario.duration_s:.0f} s, seed {seed} on "
                  f"{args.interface}:{args.channel}", file=sys.stderr, flush=True)
            # the epoch (ship time of the run's t = 0) is taken now that the port is open and the
            # truth written, on the clock the send schedule uses: frames leave at TOV + latency
            clock = ShipClock()
            epoch_us = clock.now_us() + int(args.lead * 1e6)
            if args.output:
                outs.path(Path(args.output) / "emulate.json").write_text(json.dumps(
                    {"epoch_us": epoch_us, "seed": seed, "scenario": scenario.name}, indent=2))
                outs.commit()   # the truth is complete; a receiver may read it while we send
            st = send_schedule(inbound_frames(run, codec, seed, epoch_us=epoch_us), port, clock,
                               epoch_us, args.speed, stop)
    except (OutputError, BusOpenError) as exc:
        outs.abort()
        print(f"shipatt emulate: {exc}", file=sys.stderr)
        return 2
    except BaseException as exc:
        outs.abort(interrupted=isinstance(exc, KeyboardInterrupt))
        raise
    print(f"shipatt emulate: sent {st.sent} frames, {st.not_sent} not sent (transmit queue full or bus error)",
          file=sys.stderr)
    if st.late_frames:
        print(f"shipatt emulate: warning: {st.late_frames} frames left more than {LATE_US // 1000} ms after "
              f"their due time (up to {st.max_late_us / 1e6:.3f} s): the host is too slow for real time",
              file=sys.stderr)
    return 0
