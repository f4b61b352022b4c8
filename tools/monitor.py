"""``shipatt monitor``: a live terminal view of the bus around the stern unit.

Shows the decoded inbound data (IMU, master), the unit's outputs (attitude, rate, 1-sigma accuracy,
estimates) and its health (mode, status flags, frame errors it counts, overruns, innovation
statistics), plus this monitor's own receive checks (rates, silence, E2E and decoding failures per
reason), redrawn a few times a second (ANSI clear and redraw, no curses).

    shipatt monitor --interface socketcan --channel can0          live bus
    shipatt monitor --log trial.log [--speed 1]                   a candump -L log, paced (0: at once)
    shipatt monitor --log trial.log --once                        one final snapshot, plain text

``MonitorState.on_frame`` takes frames, ``render(state)`` turns the state into text (pure).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import IO

from firmware_py.codec import SETS, Codec, Rejection
from firmware_py.frames import (Diagnostics, ImuSample, MasterNav, MasterPosition, Reject, SternAccuracy,
                                SternOutput, SternStatus)
from tools.args import Parser, bus_options, nonneg_float, positive_float, warn_if_alone_on_virtual, warn_skipped

DEG = 180.0 / math.pi
US = 1_000_000
RATE_WINDOW_US = 2 * US         # rates are counted over this much of the latest traffic
STALE_PERIODS = 3               # a set is flagged SILENT after this many missing periods
NOMINAL_HZ = {"IMU": 200.0, "MASTER": 50.0, "MASTER_POS": 10.0, "STERN_OUTPUT": 100.0,
              "STERN_ACCURACY": 10.0, "DIAG": 1.0}     # DBC defaults, for the silence check only
CLEAR = "\x1b[H\x1b[2J"
FRAME_REJECTS = (Reject.UNKNOWN_ID, Reject.DLC, Reject.CRC, Reject.COUNTER, Reject.RANGE)
_GOOD_FLAGS = SternStatus.ALIGNED | SternStatus.MASTER_OK | SternStatus.IMU_OK


@dataclass
class SetActivity:
    """Completed sets of one kind: total, recent log times (for the rate), last seen."""
    total: int = 0
    recent: deque = field(default_factory=deque)
    last_us: int | None = None

    def add(self, t_us: int) -> None:
        self.total += 1
        self.last_us = t_us
        r = self.recent
        r.append(t_us)
        limit = t_us - RATE_WINDOW_US
        while r[0] < limit:
            r.popleft()

    def rate_hz(self, now_us: int) -> float:
        r = self.recent
        while r and r[0] < now_us - RATE_WINDOW_US:
            r.popleft()
        return len(r) * US / RATE_WINDOW_US


@dataclass
class MonitorState:
    """Everything the view shows, updated frame by frame (no clocks read here)."""
    codec: Codec
    source: str = ""
    frames: int = 0
    first_us: int | None = None
    now_us: int | None = None           # time of the latest frame (or of the caller's clock)
    sets: dict[str, SetActivity] = field(default_factory=lambda: {s: SetActivity() for s in SETS})
    rejected: dict[str, int] = field(default_factory=lambda: {r.name: 0 for r in FRAME_REJECTS})
    incomplete: int = 0
    unknown_ids: dict[int, int] = field(default_factory=dict)
    error_frames: int = 0
    imu: ImuSample | None = None
    master: MasterNav | None = None
    position: MasterPosition | None = None
    output: SternOutput | None = None
    output_log_us: int | None = None
    accuracy: SternAccuracy | None = None
    diag: Diagnostics | None = None
    last_rejection: str = ""
    port_stats: object | None = None    # drivers.bus.PortStats of a live port

    def on_frame(self, t_us: int, can_id: int, data: bytes, extended: bool = False, error: bool = False) -> None:
        self.frames += 1
        if self.first_us is None:
            self.first_us = t_us
        self.now_us = t_us
        if error:
            self.error_frames += 1
            return
        if extended or self.codec.name_of(can_id) is None:
            self.unknown_ids[can_id] = self.unknown_ids.get(can_id, 0) + 1
            return
        r = self.codec.decode(can_id, data)
        if r is None:
            return
        if isinstance(r, Rejection):
            if r.reason in FRAME_REJECTS:
                self.rejected[r.reason.name] += 1
                self.last_rejection = f"{r.reason.name}: {r.detail}"
            else:
                self.incomplete += 1
            return
        if isinstance(r, SternOutput):
            self.output, self.output_log_us = r, t_us
            self.sets["STERN_OUTPUT"].add(t_us)
        elif isinstance(r, ImuSample):
            self.imu = r
            self.sets["IMU"].add(t_us)
        elif isinstance(r, MasterNav):
            self.master = r
            self.sets["MASTER"].add(t_us)
        elif isinstance(r, SternAccuracy):
            self.accuracy = r
            self.sets["STERN_ACCURACY"].add(t_us)
        elif isinstance(r, Diagnostics):
            self.diag = r
            self.sets["DIAG"].add(t_us)
        elif isinstance(r, MasterPosition):
            self.position = r
            self.sets["MASTER_POS"].add(t_us)


def _v3(v, k: float = DEG, fmt: str = "+9.4f") -> str:
    return " ".join(format(x * k, fmt) for x in v)


def _flags(st: SternStatus) -> str:
    names = [f.name for f in SternStatus if st & f]
    return " ".join(n if SternStatus[n] & _GOOD_FLAGS else f"!{n}" for n in names) or "-"


def render(state: MonitorState, now_us: int | None = None, title: str = "shipatt monitor") -> str:
    """The view as plain text (no escape codes), one snapshot of ``state`` at ``now_us``."""
    now = state.now_us if now_us is None else now_us
    L: list[str] = []
    span = (now - state.first_us) / US if (now is not None and state.first_us is not None) else 0.0
    L.append(f"{title}  {state.source}  {state.frames} frames over {span:.1f} s")
    L.append("")
    o, acc, d = state.output, state.accuracy, state.diag
    L.append("UNIT (outbound)")
    if o is None:
        L.append("  no attitude output received")
    else:
        L.append(f"  mode {o.mode.name:<9s} output {'VALID' if o.att_valid else 'INVALID'}   flags {_flags(o.status)}")
        L.append(f"  attitude  roll {o.roll * DEG:+9.4f}  pitch {o.pitch * DEG:+9.4f}  heading "
                 f"{o.heading * DEG:9.4f} deg   TOV {o.tov_us / US:.3f} s")
        L.append(f"  rate      {_v3(o.rate_body, fmt='+8.3f')} deg/s (x right, y forward, z up)")
    if acc is not None:
        L.append(f"  sigma     roll {acc.roll_sigma * DEG:.4f}  pitch {acc.pitch_sigma * DEG:.4f}  heading "
                 f"{acc.heading_sigma * DEG:.4f} deg (1 sigma)")
    if d is not None:
        L.append(f"  gyro bias {_v3(d.gyro_bias, DEG * 3600, '+8.2f')} deg/h   accel bias "
                 f"{_v3(d.accel_bias, 1e3 / 9.80665, '+7.3f')} mg")
        L.append(f"  lever arm {_v3(d.lever_arm, 1.0, '+8.3f')} m   mounting {_v3(d.mounting, DEG, '+8.4f')} deg   "
                 f"delay {d.time_delay * 1e3:+.2f} ms   master age drift {d.master_age_drift * 1e3:+.2f} ms")
        L.append(f"  filter    NIS vel {d.nis_vel:6.2f} att {d.nis_att:6.2f}   R ratio vel "
                 f"{10 * math.log10(max(d.r_ratio_vel, 1e-12)):+5.2f} dB att "
                 f"{10 * math.log10(max(d.r_ratio_att, 1e-12)):+5.2f} dB   rejected updates {d.rejected_updates}")
        L.append(f"  health    overruns {d.overruns}  late ticks {d.late_ticks}  loop load "
                 f"{100 * d.loop_load:.1f} %  max tick {d.max_tick_time * 1e3:.1f} ms")
        errs = "  ".join(f"{r.name} {n}" for r, n in d.frame_errors.items() if n)
        L.append(f"  unit's frame errors: {errs or 'none'}; lost frames {d.lost_frames}")
    L.append("")
    L.append("INBOUND")
    s = state.imu
    if s is None:
        L.append("  IMU     no samples")
    else:
        fl = [n for n, on in (("GYRO_SAT", s.gyro_sat), ("ACC_SAT", s.accel_sat), ("FAULT", s.fault)) if on]
        L.append(f"  IMU     gyro {_v3(s.gyro, DEG, '+8.3f')} deg/s  accel {_v3(s.accel, 1.0, '+8.3f')} m/s^2  "
                 f"{s.temp_c:5.1f} degC  {' '.join('!' + f for f in fl) or 'ok'}")
    m = state.master
    if m is None:
        L.append("  MASTER  no data")
    else:
        valid = "".join(c for c, on in (("A", m.att_valid), ("V", m.vel_valid), ("R", m.rate_valid),
                                          ("P", m.pos_valid)) if on) or "-"
        L.append(f"  MASTER  {m.mode.name:<10s} valid {valid:<4s} roll {m.roll * DEG:+9.4f} pitch "
                 f"{m.pitch * DEG:+9.4f} heading {m.heading * DEG:9.4f} deg  vel ENU "
                 f"{_v3(m.vel_enu, 1.0, '+7.3f')} m/s")
    p = state.position
    if p is not None:
        L.append(f"  POS     lat {p.lat * DEG:+.7f} lon {p.lon * DEG:+.7f} deg  h {p.height:.2f} m  "
                 f"sigma {p.pos_sigma:.1f} m")
    L.append("")
    L.append("BUS (this monitor's checks)")
    L.append(f"  {'set':<15s} {'rate Hz':>8s} {'sets':>8s} {'last':>9s}")
    for name, act in state.sets.items():
        if act.last_us is None:
            L.append(f"  {name:<15s} {'-':>8s} {0:8d} {'never':>9s}")
            continue
        age = (now - act.last_us) / US if now is not None else 0.0
        silent = age > STALE_PERIODS / NOMINAL_HZ[name]
        L.append(f"  {name:<15s} {act.rate_hz(now):8.1f} {act.total:8d} {age:7.2f} s"
                 + ("  SILENT" if silent else ""))
    rej = "  ".join(f"{k} {v}" for k, v in state.rejected.items() if v)
    L.append(f"  rejected frames: {rej or 'none'}; incomplete sets {state.incomplete}")
    if state.last_rejection:
        L.append(f"  last rejection: {state.last_rejection}")
    if state.unknown_ids:
        L.append("  ids not in the DBC: " + ", ".join(f"{i:#x} ({n})" for i, n in sorted(state.unknown_ids.items())))
    ps = state.port_stats
    if ps is not None:
        L.append(f"  port {ps.state.name}: rx {ps.rx}, error frames {ps.rx_error_frames}, overflows "
                 f"{ps.rx_overflows}, bus-off {ps.bus_off_events}, receive errors {ps.rx_errors}")
    elif state.error_frames:
        L.append(f"  error frames {state.error_frames}")
    return "\n".join(L) + "\n"


class Screen:
    """Redraws the view on a terminal (ANSI home + clear), or appends snapshots when not a tty."""

    def __init__(self, stream: IO[str], ansi: bool | None = None):
        self.stream = stream
        self.ansi = stream.isatty() if ansi is None else ansi

    def show(self, text: str) -> None:
        self.stream.write((CLEAR + text) if self.ansi else (text + "\n"))
        self.stream.flush()


def run_log(path: str, state: MonitorState, screen: Screen | None, speed: float, refresh_hz: float,
            duration_s: float = 0.0, skipped=None) -> MonitorState:
    """Feed a candump log. ``speed`` > 0 paces it (1 = real time) and redraws every 1/refresh_hz s of
    wall time; 0 feeds it at once. Stops after ``duration_s`` of log time if > 0."""
    from drivers.replay import ReplaySource
    src = ReplaySource(path, paced=speed > 0, speed=speed if speed > 0 else 1.0, skipped=skipped)
    period = 1.0 / refresh_hz
    next_draw = time.monotonic() + period
    t_end = None
    for f in src:
        if t_end is None and duration_s > 0:
            t_end = f.t_us + round(duration_s * US)
        if t_end is not None and f.t_us > t_end:
            break
        state.on_frame(f.t_us, f.can_id, f.data, f.extended, f.error)
        if screen is not None and speed > 0 and time.monotonic() >= next_draw:
            screen.show(render(state))
            next_draw += period
    return state


def run_live(port, state: MonitorState, screen: Screen | None, refresh_hz: float, duration_s: float = 0.0,
             clock=None, stop=None) -> MonitorState:
    """Feed frames from a ``drivers.bus.CanPort`` until ``duration_s`` (wall) or ``stop.stop``."""
    period = 1.0 / refresh_hz
    t0 = time.monotonic()
    next_draw = t0 + period
    state.port_stats = port.stats
    while stop is None or not stop.stop:
        now = time.monotonic()
        if duration_s and now - t0 >= duration_s:
            break
        frame = port.recv(max(0.0, min(next_draw - now, period)))
        if frame is not None:
            t_us, can_id, data = frame
            state.on_frame(t_us, can_id, data, extended=can_id > 0x7FF)
        if screen is not None and time.monotonic() >= next_draw:
            screen.show(render(state, clock.now_us() if clock else None))
            next_draw = time.monotonic() + period
    return state


def main(argv: list[str] | None = None, stdout: IO[str] | None = None) -> int:
    ap = Parser(prog="shipatt monitor", description=__doc__)
    ap.add_argument("log", nargs="?", metavar="LOG", help="monitor this candump -L log instead of the live bus")
    ap.add_argument("--log", dest="log_option", help=argparse.SUPPRESS)    # old spelling, kept for scripts
    bus_options(ap)
    ap.add_argument("--speed", type=nonneg_float, default=1.0, help="log replay speed (1 = real time, 0 = at once)")
    ap.add_argument("--refresh", type=positive_float, default=4.0, help="redraws per second")
    ap.add_argument("--duration", type=nonneg_float, default=0.0, help="stop after this many seconds (0: never / end of log)")
    ap.add_argument("--once", action="store_true", help="no live view: print one snapshot at the end")
    ap.add_argument("--dbc", default=None, help="DBC file (default: protocol v1)")
    from drivers.candump import add_strict_option, log_reader_for
    add_strict_option(ap)
    args = ap.parse_args(argv)
    if args.log and args.log_option:
        ap.error("give the log once (LOG or --log)")
    args.log = args.log or args.log_option
    stdout = stdout or sys.stdout
    try:
        codec = Codec.from_file(args.dbc)
    except (OSError, ValueError) as exc:
        print(f"shipatt monitor: {exc}", file=sys.stderr)
        return 2
    screen = None if args.once else Screen(stdout)
    if args.log:
        from pathlib import Path

        from drivers.candump import CandumpFormatError
        if not Path(args.log).is_file():
            print(f"shipatt monitor: {args.log}: no such file", file=sys.stderr)
            return 2
        state = MonitorState(codec, source=f"log {args.log}")
        skipped = log_reader_for(args.strict)
        try:
            run_log(args.log, state, screen, args.speed, args.refresh, args.duration, skipped)
        except CandumpFormatError as exc:
            print(f"shipatt monitor: {args.log}: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            pass
        warn_skipped("shipatt monitor", skipped, args.log)
        if state.frames == 0:
            print(f"shipatt monitor: {args.log}: no frames in the log", file=sys.stderr)
            return 2
        (screen.show if screen else stdout.write)(render(state))
        return 0

    from drivers.bus import BusConfig, BusConfigError, BusOpenError, CanPort
    from drivers.firmware_host import ShipClock, StopFlag
    state = MonitorState(codec, source=f"{args.interface} {args.channel}")
    warn_if_alone_on_virtual("shipatt monitor", args.interface)
    try:
        port = CanPort(BusConfig(interface=args.interface, channel=args.channel))
    except (BusConfigError, BusOpenError) as exc:
        print(f"shipatt monitor: {exc}", file=sys.stderr)
        return 2
    clock = ShipClock()
    with port:
        run_live(port, state, screen, args.refresh, args.duration, clock, StopFlag())
    (screen.show if screen else stdout.write)(render(state, clock.now_us()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
