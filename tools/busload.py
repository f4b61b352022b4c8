"""CAN bus load: worst case from the DBC (cycle times, optional rate overrides) or measured from a log.

Frame length with worst-case bit stuffing (classic CAN, Davis et al., "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised", Real-Time Systems 35, 2007): the
stuffable part is SOF..CRC, ``g + 8*dlc`` bits with g = 34 (11-bit id) or 54 (29-bit id); at most
one stuff bit per 4 bits after the first, i.e. ``floor((g + 8*dlc - 1) / 4)``; then CRC delimiter,
ACK slot and delimiter, 7 EOF bits and 3 bits of intermission (13 bits, never stuffed).

Usage: ``python -m tools.busload [--dbc PATH] [--bitrate N] [--rate SET_OR_MESSAGE=HZ ...]``
       ``python -m tools.busload CANDUMP.log [--bitrate N]`` (measured from a candump -L log; also ``--log``)
"""
from __future__ import annotations

import argparse
import sys
import math
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import cantools
from tools.args import Parser, positive_float, warn_skipped

STUFFABLE_STD = 34      # SOF 1 + id 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + CRC 15
STUFFABLE_EXT = 54      # SOF 1 + id 11 + SRR 1 + IDE 1 + id 18 + RTR 1 + r1 1 + r0 1 + DLC 4 + CRC 15
UNSTUFFED_TAIL = 13     # CRC delimiter 1 + ACK 2 + EOF 7 + intermission 3
LOAD_LIMIT = 0.35       # protocol requirement at default rates
DATASET_ATTRIBUTE = "DataSet"


def frame_bits_worst_case(dlc: int, extended: bool = False) -> int:
    """Bits on the wire of one classic CAN data frame with worst-case bit stuffing."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC is 0..8, got {dlc}")
    stuffable = (STUFFABLE_EXT if extended else STUFFABLE_STD) + 8 * dlc
    return stuffable + (stuffable - 1) // 4 + UNSTUFFED_TAIL


@dataclass
class LoadRow:
    name: str
    can_id: int
    dataset: str
    dlc: int
    rate_hz: float
    bits: int

    @property
    def bits_per_s(self) -> float:
        return self.rate_hz * self.bits


@dataclass
class LoadReport:
    bitrate: int
    rows: list[LoadRow] = field(default_factory=list)

    @property
    def bits_per_s(self) -> float:
        return sum(r.bits_per_s for r in self.rows)

    @property
    def frames_per_s(self) -> float:
        return sum(r.rate_hz for r in self.rows)

    @property
    def load(self) -> float:
        return self.bits_per_s / self.bitrate

    def by_dataset(self) -> dict[str, tuple[float, float]]:
        """dataset -> (frames/s, bits/s)."""
        out: dict[str, tuple[float, float]] = {}
        for r in self.rows:
            f, b = out.get(r.dataset, (0.0, 0.0))
            out[r.dataset] = (f + r.rate_hz, b + r.bits_per_s)
        return out

    def table(self) -> str:
        lines = [f"{'message':<22} {'id':>6} {'set':<15} {'rate Hz':>8} {'bits':>5} {'bit/s':>9} {'load %':>7}",
                 "-" * 78]
        for r in self.rows:
            lines.append(f"{r.name:<22} {r.can_id:#6x} {r.dataset:<15} {r.rate_hz:8.1f} {r.bits:5d} "
                         f"{r.bits_per_s:9.0f} {100 * r.bits_per_s / self.bitrate:7.2f}")
        lines.append("-" * 78)
        for ds, (f, b) in self.by_dataset().items():
            lines.append(f"{'set ' + ds:<22} {'':>6} {'':<15} {f:8.1f} {'':>5} {b:9.0f} {100 * b / self.bitrate:7.2f}")
        lines.append("-" * 78)
        lines.append(f"{'total':<22} {'':>6} {'':<15} {self.frames_per_s:8.1f} {'':>5} {self.bits_per_s:9.0f} "
                     f"{100 * self.load:7.2f}")
        lines.append(f"bit rate {self.bitrate} bit/s, worst-case bit stuffing")
        return "\n".join(lines)


def _dataset(msg) -> str:
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    a = attrs.get(DATASET_ATTRIBUTE)
    return a.value if a is not None and a.value else msg.name


def dbc_load(db: cantools.database.Database, bitrate: int = 500000,
             rates: dict[str, float] | None = None) -> LoadReport:
    """Worst-case load of all cyclic messages of ``db``: rates from ``GenMsgCycleTime`` unless
    ``rates`` names the message or its data set (DBC attribute ``DataSet``), in Hz."""
    rates = dict(rates or {})
    known = {m.name for m in db.messages} | {_dataset(m) for m in db.messages}
    unknown = set(rates) - known
    if unknown:
        raise ValueError(f"rates: unknown messages/sets {sorted(unknown)}")
    report = LoadReport(bitrate)
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        ds = _dataset(m)
        if m.name in rates:
            hz = float(rates[m.name])
        elif ds in rates:
            hz = float(rates[ds])
        elif m.cycle_time:
            hz = 1000.0 / m.cycle_time
        else:
            continue        # not cyclic: no steady-state load
        report.rows.append(LoadRow(m.name, m.frame_id, ds, m.length, hz,
                                   frame_bits_worst_case(m.length, m.is_extended_frame)))
    return report


@dataclass
class LogLoad:
    duration_s: float
    frames: int
    bits: int
    bitrate: int
    peak_load: float            # highest load over any 1-s window starting at a frame
    per_id_frames: dict[int, int]

    @property
    def load(self) -> float:
        return self.bits / (self.duration_s * self.bitrate) if self.duration_s > 0 else 0.0


def log_load(frames: Iterable[tuple[float, int, int, bool]], bitrate: int = 500000,
             window_s: float = 1.0) -> LogLoad:
    """Load measured from a log of ``(t_seconds, can_id, dlc, extended)``, worst-case stuffing.
    The mean is over the span of the log (first to last frame plus one mean frame interval)."""
    times: list[float] = []
    bits: list[int] = []
    per_id: dict[int, int] = {}
    for t, can_id, dlc, ext in frames:
        times.append(float(t))
        bits.append(frame_bits_worst_case(int(dlc), bool(ext)))
        per_id[can_id] = per_id.get(can_id, 0) + 1
    n = len(times)
    if n == 0:
        return LogLoad(0.0, 0, 0, bitrate, 0.0, {})
    if any(b < a for a, b in zip(times, times[1:])):     # merged logs: the window needs time order
        order = sorted(range(n), key=times.__getitem__)
        times = [times[i] for i in order]
        bits = [bits[i] for i in order]
    span = times[-1] - times[0]
    duration = span + (span / (n - 1) if n > 1 else 0.0)
    # sliding window peak over the time-ordered frames
    peak = 0
    j = 0
    acc = 0
    for i in range(n):
        while j < n and times[j] < times[i] + window_s:
            acc += bits[j]
            j += 1
        peak = max(peak, acc)
        acc -= bits[i]
    return LogLoad(duration, n, sum(bits), bitrate, peak / (window_s * bitrate), per_id)


def log_table(measured: LogLoad, names: dict[int, str] | None = None) -> str:
    """Per-id frame counts and rates of a measured log, and its mean and peak load."""
    names = names or {}
    d = measured.duration_s
    lines = [f"{'id':>10} {'message':<22} {'frames':>8} {'rate Hz':>8}", "-" * 51]
    for can_id in sorted(measured.per_id_frames):
        n = measured.per_id_frames[can_id]
        lines.append(f"{can_id:#10x} {names.get(can_id, '?'):<22} {n:8d} {(n / d if d > 0 else 0.0):8.1f}")
    lines.append("-" * 51)
    lines.append(f"{measured.frames} frames over {d:.3f} s at {measured.bitrate} bit/s, worst-case bit stuffing")
    lines.append(f"mean load {100 * measured.load:.2f} %, peak 1-s window {100 * measured.peak_load:.2f} %")
    return "\n".join(lines)


def frames_from_candump(path, skipped=None) -> Iterator[tuple[float, int, int, bool]]:
    """``(t_seconds, can_id, dlc, extended)`` of the data and remote frames of a candump -L log
    (error frames are the controller's reports, not traffic; a remote frame has no data field)."""
    from drivers.candump import US_PER_S, read_log
    for f in read_log(path, skipped):
        if f.error:
            continue
        yield f.t_us / US_PER_S, f.can_id, 0 if f.remote else len(f.data), f.extended


def _parse_rate(text: str) -> tuple[str, float]:
    name, sep, hz = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=HZ, got {text!r}")
    try:
        value = float(hz)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: rate must be a number") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r}: rate must be positive")
    return name, value


def main(argv: list[str] | None = None) -> int:
    p = Parser(prog="shipatt busload", description=__doc__.split("\n")[0])
    p.add_argument("--dbc", nargs="?", const="", default=None, metavar="DBC",
                   help="compute the load from the DBC cycle times (default file: protocol v1)")
    p.add_argument("--bitrate", type=int, default=500000, help="bus bit rate, bit/s")
    p.add_argument("--rate", action="append", type=_parse_rate, default=[], metavar="NAME=HZ",
                   help="override the rate of a data set (IMU, MASTER, ...) or message; repeatable")
    p.add_argument("log_file", nargs="?", metavar="LOG", help="measure the load of this candump -L log")
    p.add_argument("--log", help="the same as LOG (default: none: the load from the DBC)")
    p.add_argument("--limit", type=positive_float, default=LOAD_LIMIT * 100, help="load limit in %% (exit 1 above)")
    from drivers.candump import add_strict_option, log_reader_for
    add_strict_option(p)
    args = p.parse_args(argv)
    from firmware_py.config import RANGES
    lo, hi = RANGES[("bus", "bitrate")]
    if not lo <= args.bitrate <= hi:
        p.error(f"--bitrate {args.bitrate}: outside the plausible range {lo:g}..{hi:g} bit/s")
    if args.log_file is not None:
        if args.log is not None and args.log != args.log_file:
            p.error("give the log once: LOG or --log")
        args.log = args.log_file
    if not args.dbc:            # absent, or --dbc with no file: the protocol's own DBC
        from dbc import path as dbc_path
        args.dbc = dbc_path()
    try:
        db = cantools.database.load_file(args.dbc, strict=True)
    except Exception as exc:    # noqa: BLE001 - cantools raises many types for a bad file
        print(f"shipatt busload: {args.dbc}: not a usable DBC file: {exc}", file=sys.stderr)
        return 2
    if args.log:
        if args.rate:
            p.error("--rate applies to the DBC calculation, not to --log")
        from drivers.candump import CandumpFormatError
        skipped = log_reader_for(args.strict)
        try:
            measured = log_load(frames_from_candump(args.log, skipped), args.bitrate)
        except CandumpFormatError as exc:
            print(f"shipatt busload: {args.log}: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:
            print(f"shipatt busload: {args.log}: {exc.strerror}", file=sys.stderr)
            return 2
        warn_skipped("shipatt busload", skipped, args.log)
        if measured.frames == 0:
            print(f"shipatt busload: {args.log}: no frames in the log: no load to measure", file=sys.stderr)
            return 2
        print(log_table(measured, {m.frame_id: m.name for m in db.messages}))
        load = measured.load
    else:
        try:
            report = dbc_load(db, args.bitrate, dict(args.rate))
        except ValueError as exc:
            p.error(f"--rate: {exc}")
        print(report.table())
        load = report.load
    ok = load <= args.limit / 100
    print(f"load {100 * load:.2f} % {'<=' if ok else '>'} limit {args.limit:.1f} %")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
