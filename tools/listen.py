"""Receiver-side consumer: decodes the unit's corrected attitude and status, as the satellite
receiver's integrator would (``shipatt listen``)."""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field

from firmware_py.codec import Codec, Rejection
from firmware_py.frames import Diagnostics, SternAccuracy, SternOutput
from tools.args import Parser, bus_options, nonneg_float, warn_if_alone_on_virtual

DEG = 180.0 / math.pi


@dataclass
class Receiver:
    """Collects decoded outputs; keeps arrays for evaluation (bounded by ``keep``)."""
    codec: Codec
    keep: int = 10_000_000
    outputs: list[tuple[int, SternOutput]] = field(default_factory=list)    # (receive t_us, output)
    accuracy: list[tuple[int, SternAccuracy]] = field(default_factory=list)
    diagnostics: list[tuple[int, Diagnostics]] = field(default_factory=list)
    rejected: int = 0

    def __post_init__(self) -> None:
        self._ids = set(self.codec.outbound_ids())

    def wants(self, can_id: int) -> bool:
        return can_id in self._ids

    def on_frame(self, t_us: int, can_id: int, data: bytes):
        if can_id not in self._ids:
            return None
        r = self.codec.decode(can_id, data, t_us)
        if r is None:
            return None
        if isinstance(r, Rejection):
            self.rejected += 1
            return r
        if isinstance(r, SternOutput):
            if len(self.outputs) < self.keep:
                self.outputs.append((t_us, r))
        elif isinstance(r, SternAccuracy):
            if len(self.accuracy) < self.keep:
                self.accuracy.append((t_us, r))
        elif isinstance(r, Diagnostics):
            if len(self.diagnostics) < self.keep:
                self.diagnostics.append((t_us, r))
        return r


def format_output(o: SternOutput) -> str:
    rate = " ".join(f"{v * DEG:+8.3f}" for v in o.rate_body)
    return (f"tov={o.tov_us / 1e6:.6f} roll={o.roll * DEG:+9.4f} pitch={o.pitch * DEG:+9.4f} "
            f"heading={o.heading * DEG:9.4f} deg rate=[{rate}] deg/s mode={o.mode.name} "
            f"valid={int(o.att_valid)} status={status_names(o.status)} "
            f"integrity rp={o.rp_integrity.name} heading={o.heading_integrity.name}")


def status_names(status) -> str:
    """STERN_TIME status flags by name (``ALIGNED|MASTER_OK|IMU_OK``), ``-`` when none is set."""
    return "|".join(f.name for f in type(status) if f in status) or "-"


def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="shipatt listen", description=__doc__)
    bus_options(ap)
    ap.add_argument("--count", type=int, default=0,
                    help="stop after this many attitude outputs, 0: forever (default: %(default)s)")
    ap.add_argument("--every", type=int, default=10, help="print every Nth attitude output (default: %(default)s)")
    ap.add_argument("--timeout", type=nonneg_float, default=0.0,
                    help="give up after this many seconds without frames, 0: never (default: %(default)s)")
    ap.add_argument("--log", default=None, help="also write every received output frame to this candump -L "
                    "log (default: none)")
    args = ap.parse_args(argv)
    if args.count < 0:
        ap.error("--count must be >= 0")
    if args.every < 1:
        ap.error("--every must be >= 1")

    from drivers.firmware_host import ShipClock, StopFlag

    codec = Codec.from_file()
    rx = Receiver(codec, keep=0)
    stop = StopFlag()
    clock = ShipClock()
    from drivers.candump import LogWriter
    from drivers.outfiles import OutputFiles
    outs = OutputFiles()
    # the log appears under its name when listen stops (Ctrl-C and SIGTERM stop it cleanly)
    log = LogWriter(outs.path(args.log), channel=args.channel) if args.log else None
    tap = log.write_frame if log else None
    try:
        rc = _listen(args, codec, rx, stop, clock, tap)
    except BaseException as exc:
        if log is not None:
            log.close()
        outs.abort(interrupted=isinstance(exc, KeyboardInterrupt))
        raise
    if log is not None:
        log.close()
        outs.commit()
    return rc


def _listen(args, codec, rx, stop, clock, tap) -> int:
    from drivers.bus import BusConfig, CanPort
    warn_if_alone_on_virtual("shipatt listen", args.interface)
    n = 0
    with CanPort(BusConfig(interface=args.interface, channel=args.channel), receive_ids=codec.outbound_ids(),
                 tap=tap, tap_tx=False) as port:
        idle = 0.0
        while not stop.stop:
            frame = port.recv(0.2)
            if frame is None:
                idle += 0.2
                if args.timeout and idle >= args.timeout:
                    print(f"shipatt listen: no frames for {args.timeout:.1f} s", file=sys.stderr)
                    return 1
                continue
            idle = 0.0
            _t, can_id, data = frame
            r = rx.on_frame(clock.now_us(), can_id, data)
            if isinstance(r, SternOutput):
                n += 1
                if n % max(args.every, 1) == 0:
                    print(format_output(r), flush=True)
                if args.count and n >= args.count:
                    break
            elif isinstance(r, SternAccuracy) and args.every <= 10:
                print(f"sigma roll={r.roll_sigma * DEG:.4f} pitch={r.pitch_sigma * DEG:.4f} "
                      f"heading={r.heading_sigma * DEG:.4f} deg", flush=True)
            elif isinstance(r, Rejection):
                print(f"rejected frame 0x{r.can_id:03X}: {r.reason.name} {r.detail}", file=sys.stderr)
    return 0
