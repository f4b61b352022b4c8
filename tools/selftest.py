"""``shipatt selftest``: power-on built-in test. Listens to the bus for a few seconds and prints one
PASS/FAIL line per check: IMU present and at the configured rate, master present and valid, host
clock within the protocol's limit of ship time, no E2E failures, bus load, configuration sanity.
Exit 0 when every check passes, 1 when one fails (tools/exitcodes.py)."""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass, field

from firmware_py.codec import SETS, Codec, Rejection
from firmware_py.frames import ImuSample, MasterNav
from tools import exitcodes

DEFAULT_DURATION_S = 3.0
RATE_TOLERANCE = 0.10           # measured set rate within +-10 % of the configured one
US = 1_000_000


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"{'PASS' if self.ok else 'FAIL'} {self.name}: {self.detail}"


@dataclass
class Observation:
    """What one listening window saw (inbound protocol traffic decoded, every frame counted)."""
    duration_s: float
    imu_tovs: list[int] = field(default_factory=list)
    imu_faults: int = 0
    master_tovs: list[int] = field(default_factory=list)
    master_valid: int = 0
    clock_offsets_us: list[int] = field(default_factory=list)     # host receive time - master TOV
    rejections: Counter = field(default_factory=Counter)           # reason name -> count
    lost_frames: int = 0
    frames: int = 0
    frame_bits: int = 0


def clock_limit_us(codec: Codec) -> int:
    """The host clock may be this far from ship time: half the IMU time of validity's wrap."""
    return 1 << (codec.layouts["IMU_TIME"]["IMU_TOV"].length - 1)


def listen(port, codec: Codec, duration_s: float) -> Observation:
    """Receive for ``duration_s`` (monotonic) from ``port`` (a CanPort accepting every id)."""
    from tools.busload import frame_bits_worst_case

    inbound = set(codec.inbound_ids())
    set_of = {codec.ids[n]: s for s, members in SETS.items() for n in members}
    synced: set[str] = set()        # sets completed once: before that, a partial first set is normal
    obs = Observation(duration_s)
    lost0 = codec.stats.lost_total
    end = time.monotonic() + duration_s
    while (left := end - time.monotonic()) > 0:
        frame = port.recv(min(left, 0.2))
        if frame is None:
            continue
        t_us, can_id, data = frame
        obs.frames += 1
        obs.frame_bits += frame_bits_worst_case(len(data), can_id > 0x7FF)
        if can_id not in inbound:
            continue
        codec.time_ref_us = t_us
        r = codec.decode(can_id, data)
        if isinstance(r, Rejection):
            if r.reason.name != "INCOMPLETE" or set_of[can_id] in synced:
                obs.rejections[r.reason.name] += 1
        elif r is not None:
            synced.add(set_of[can_id])
            if isinstance(r, ImuSample):
                obs.imu_tovs.append(r.tov_us)
                obs.imu_faults += bool(r.fault)
            elif isinstance(r, MasterNav):
                obs.master_tovs.append(r.tov_us)
                obs.master_valid += bool(r.att_valid and r.vel_valid)
                obs.clock_offsets_us.append(t_us - r.tov_us)
    obs.lost_frames = codec.stats.lost_total - lost0
    return obs


def _rate(tovs: list[int]) -> float | None:
    if len(tovs) < 2 or tovs[-1] <= tovs[0]:
        return None
    return (len(tovs) - 1) * US / (tovs[-1] - tovs[0])


def _rate_check(name: str, tovs: list[int], hz: float, window_s: float, extra: str = "") -> Check:
    rate = _rate(tovs)
    if rate is None:
        return Check(name, False, f"{len(tovs)} sets in {window_s:.1f} s (configured {hz:g} Hz): not present")
    ok = abs(rate - hz) <= RATE_TOLERANCE * hz
    return Check(name, ok, f"{rate:.1f} Hz (configured {hz:g} Hz +-{RATE_TOLERANCE:.0%}), "
                           f"{len(tovs)} sets in {window_s:.1f} s{extra}")


def evaluate(obs: Observation, cfg, codec: Codec, bitrate: int,
             config_problems: list[str]) -> list[Check]:
    from tools.busload import LOAD_LIMIT

    checks = []
    imu = _rate_check("imu", obs.imu_tovs, cfg.rates.imu_hz, obs.duration_s,
                      f", {obs.imu_faults} with IMU_FAULT")
    checks.append(Check(imu.name, imu.ok and obs.imu_faults == 0, imu.detail))
    m = _rate_check("master", obs.master_tovs, cfg.rates.master_hz, obs.duration_s,
                    f", {obs.master_valid} with attitude and velocity valid")
    checks.append(Check(m.name, m.ok and obs.master_valid > 0, m.detail))
    limit = clock_limit_us(codec)
    if obs.clock_offsets_us:
        # the smallest (arrival - time of validity) is the clock offset plus the least bus latency
        offset = min(obs.clock_offsets_us)
        checks.append(Check("clock", abs(offset) < limit,
                            f"host clock - ship time = {offset / US:+.3f} s (from the master's times "
                            f"of validity; limit +-{limit / US:.3f} s)"))
    else:
        checks.append(Check("clock", False, "no master set to compare the host clock with"))
    bad = sum(obs.rejections.values())
    what = ", ".join(f"{k} {v}" for k, v in sorted(obs.rejections.items())) or "none rejected"
    checks.append(Check("e2e", bad == 0 and obs.lost_frames == 0,
                        f"{what}, {obs.lost_frames} lost (counter skips) of {obs.frames} frames"))
    load = obs.frame_bits / (obs.duration_s * bitrate) if obs.duration_s > 0 else 0.0
    checks.append(Check("busload", load <= LOAD_LIMIT,
                        f"{load:.1%} of {bitrate} bit/s (limit {LOAD_LIMIT:.0%}, worst-case stuffing, "
                        f"{obs.frames} frames)"))
    checks.append(Check("config", not config_problems, "; ".join(config_problems) or "ok"))
    return checks


def config_problems(cfg, port) -> list[str]:
    """What in the configuration or the link would defeat the unit (beyond parse-time validation)."""
    from drivers.bus import link_warnings

    problems = []
    info = getattr(port, "link_info", None)
    if info is not None:
        problems += link_warnings(info, port.config)
    state = cfg.calibration.state_file
    if state:
        d = os.path.dirname(os.path.abspath(state))
        if not os.path.isdir(d):
            problems.append(f"calibration state_file directory {d} does not exist")
        elif not os.access(d, os.W_OK):
            problems.append(f"calibration state_file directory {d} is not writable")
    return problems


def run_selftest(port, cfg, duration_s: float = DEFAULT_DURATION_S) -> list[Check]:
    """Listen on ``port`` (every id accepted) with a fresh codec and evaluate."""
    codec = Codec.from_file(None, cfg.ids or None)
    obs = listen(port, codec, duration_s)
    return evaluate(obs, cfg, codec, port.config.bitrate, config_problems(cfg, port))


def main(argv: list[str] | None = None) -> int:
    from tools.args import Parser, positive_float

    ap = Parser(prog="shipatt selftest", description=__doc__)
    from tools.args import bus_options
    bus_options(ap, default_from_config=True)
    ap.add_argument("--config", help="firmware TOML configuration (default: built-in defaults)")
    ap.add_argument("--duration", type=positive_float, default=DEFAULT_DURATION_S,
                    help=f"listen this many seconds (default {DEFAULT_DURATION_S:g})")
    args = ap.parse_args(argv)

    import can

    from drivers.bus import BusConfig, BusConfigError, CanPort
    from firmware_py.config import ConfigError
    from tools.configtool import load

    try:
        cfg = load(args.config)
        bus = BusConfig(interface=args.interface or cfg.bus.interface,
                        channel=args.channel or cfg.bus.channel, bitrate=cfg.bus.bitrate)
    except (ConfigError, BusConfigError) as exc:
        print(f"shipatt selftest: {exc}", file=sys.stderr)
        return exitcodes.CONFIG
    try:
        port = CanPort(bus, receive_ids=None)
    except (can.CanError, OSError) as exc:
        print(f"shipatt selftest: cannot open {bus.interface}:{bus.channel}: {exc}", file=sys.stderr)
        return exitcodes.BUS
    with port:
        checks = run_selftest(port, cfg, args.duration)
    for c in checks:
        print(c.line(), flush=True)
    return exitcodes.OK if all(c.ok for c in checks) else exitcodes.CHECK_FAILED
