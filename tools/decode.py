"""``shipatt decode LOG -o DIR``: every DBC message of a candump -L log into its own CSV.

``DIR/<MESSAGE>.csv`` (one per DBC message, header only if the log has none): ``log_time_s``, then
every signal of the message in DBC physical units (column ``NAME (unit)``), in DBC order; enums as
numbers. Times of validity (``*_TOV``) additionally get an ``unwrapped`` column: the wire carries
them modulo 2^bits (IMU_TOV wraps every 16.8 s), the column continues them monotonically within
the file. Only frames that pass the receive checks are written: E2E CRC, alive counter (not
repeated) and DBC [min|max]. Frames that fail go to ``DIR/rejected.csv`` with the reason,
``DIR/decode_summary.txt`` holds the per-message counts (also printed).

The checks are the firmware's own (its replay guard, ``firmware_py.inbound.ReplayGuard``, then
its codec, ``firmware_py.codec.Codec.decode``), so the counts here are what the unit itself counts
for the same traffic (tests/test_inbound.py compares them over hostile traffic).
"""
from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Callable, Iterable

from drivers.logframes import LogFrames
from firmware_py.codec import Codec, Rejection
from firmware_py.frames import Reject
from firmware_py.inbound import ReplayGuard
from tools.args import Parser, warn_skipped

TIME_COLUMN = "log_time_s"
REJECTED_FILE = "rejected.csv"
SUMMARY_FILE = "decode_summary.txt"
TOV_SUFFIX = "_TOV"
# Frame-level rejections: the frame itself is bad and is not written to its message's CSV.
# INCOMPLETE is about an earlier, abandoned set: the frame that reports it is good.
FRAME_REJECTS = (Reject.UNKNOWN_ID, Reject.DLC, Reject.CRC, Reject.COUNTER, Reject.RANGE)


@dataclass
class MessageCounts:
    name: str
    can_id: int
    frames: int = 0              # frames with this id in the log
    written: int = 0             # passed every check, in the CSV
    rejected: dict[str, int] = field(default_factory=dict)    # reason name -> frames
    lost: int = 0                # frames missing according to alive-counter skips

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())


@dataclass
class DecodeStats:
    lines: int = 0                               # frames read (data, remote and error frames)
    per_message: dict[str, MessageCounts] = field(default_factory=dict)
    unknown_ids: dict[int, int] = field(default_factory=dict)   # id -> frames not in the DBC
    error_frames: int = 0                        # controller error reports (CAN_ERR_FLAG)
    remote_frames: int = 0
    incomplete_sets: dict[str, int] = field(default_factory=dict)
    first_t_us: int | None = None
    last_t_us: int | None = None

    @property
    def written(self) -> int:
        return sum(m.written for m in self.per_message.values())

    @property
    def e2e_failures(self) -> int:
        """Frames failing the E2E protection (CRC or alive counter)."""
        return sum(m.rejected.get("CRC", 0) + m.rejected.get("COUNTER", 0) for m in self.per_message.values())

    @property
    def decode_failures(self) -> int:
        """Frames of a known id that cannot be decoded: wrong DLC or a signal outside [min|max]."""
        return sum(m.rejected.get("DLC", 0) + m.rejected.get("RANGE", 0) for m in self.per_message.values())

    def table(self) -> str:
        reasons = ("CRC", "COUNTER", "DLC", "RANGE")
        head = f"{'message':<22} {'id':>6} {'frames':>8} {'ok':>8} " + " ".join(f"{r:>7}" for r in reasons) + \
            f" {'lost':>6}"
        lines = [head, "-" * len(head)]
        for m in self.per_message.values():
            if not m.frames:
                continue
            lines.append(f"{m.name:<22} {m.can_id:#6x} {m.frames:8d} {m.written:8d} "
                         + " ".join(f"{m.rejected.get(r, 0):7d}" for r in reasons) + f" {m.lost:6d}")
        lines.append("-" * len(head))
        span = ((self.last_t_us - self.first_t_us) / 1e6) if self.first_t_us is not None else 0.0
        lines.append(f"{self.lines} frames over {span:.3f} s; {self.written} decoded; "
                     f"{self.e2e_failures} failed E2E (CRC or alive counter), "
                     f"{self.decode_failures} failed decoding (DLC or range)")
        absent = [m.name for m in self.per_message.values() if not m.frames]
        if absent:
            lines.append(f"not in the log: {', '.join(absent)}")
        if self.unknown_ids:
            ids = ", ".join(f"{i:#x} ({n})" for i, n in sorted(self.unknown_ids.items()))
            lines.append(f"ids not in the DBC: {ids}")
        if self.error_frames or self.remote_frames:
            lines.append(f"error frames {self.error_frames}, remote frames {self.remote_frames}")
        if any(self.incomplete_sets.values()):
            sets = ", ".join(f"{k} {v}" for k, v in self.incomplete_sets.items() if v)
            lines.append(f"incomplete data sets (a frame of the set lost or rejected): {sets}")
        return "\n".join(lines)


class _MessageWriter:
    """One message's CSV: physical values in DBC signal order, plus unwrapped TOV columns."""

    __slots__ = ("fh", "writer", "names", "tov", "tov_prev", "tov_bits")

    def __init__(self, path: Path, codec: Codec, name: str):
        layouts = codec.layouts[name]
        msg = codec.messages[name]
        self.names = [s.name for s in msg.signals]
        self.tov = [i for i, n in enumerate(self.names) if n.endswith(TOV_SUFFIX)]
        self.tov_bits = [layouts[self.names[i]].length for i in self.tov]
        self.tov_prev: list[int | None] = [None] * len(self.tov)
        header = [TIME_COLUMN] + [f"{n} ({layouts[n].unit})" if layouts[n].unit else n for n in self.names]
        header += [f"{self.names[i]} unwrapped (us)" for i in self.tov]
        self.fh = open(path, "w", newline="", encoding="ascii")
        self.writer = csv.writer(self.fh, lineterminator="\n")
        self.writer.writerow(header)

    def write(self, t_us: int, values: Iterable) -> None:
        row = [f"{t_us // 1_000_000}.{t_us % 1_000_000:06d}"]
        vals = list(values)
        row += [f"{v:.10g}" if isinstance(v, float) else v for v in vals]
        for k, i in enumerate(self.tov):
            wire = vals[i]
            prev = self.tov_prev[k]
            if prev is None:
                t = wire
            else:
                bits = self.tov_bits[k]
                half = 1 << (bits - 1)
                t = prev + ((wire - prev + half) & ((1 << bits) - 1)) - half
            self.tov_prev[k] = t
            row.append(t)
        self.writer.writerow(row)

    def close(self) -> None:
        self.fh.close()


def decode_log(frames: Iterable, outdir: str | Path, codec: Codec | None = None,
               progress: Callable[[int], None] | None = None, progress_every: int = 20000,
               inputs: Iterable[str | Path] = (), require_frames: bool = False) -> DecodeStats:
    """Decode candump frames (``drivers.candump.LogFrame`` iterable) into ``outdir``.

    Raises ``drivers.candump.CandumpFormatError`` (with the line number) on a bad log line; no
    file is written then (every file goes under its final name only at the end, and none may be
    one of ``inputs``)."""
    from drivers.outfiles import OutputFiles
    with OutputFiles(inputs=inputs) as outs:
        stats = _decode_log(frames, Path(outdir), codec or Codec.from_file(), progress, progress_every, outs)
        if stats.lines == 0 and require_frames:
            raise EmptyLogError("no frames in the log; nothing written")
    return stats


class EmptyLogError(ValueError):
    """A log without a single frame: decoding it would only write empty CSVs."""


def _decode_log(frames: Iterable, out: Path, codec: Codec, progress, progress_every: int, outs) -> DecodeStats:
    stats = DecodeStats()
    names = {can_id: codec.name_of(can_id) for can_id in codec.ids.values()}
    for name, can_id in codec.ids.items():
        stats.per_message[name] = MessageCounts(name, can_id)
    stats.per_message = dict(sorted(stats.per_message.items(), key=lambda kv: kv[1].can_id))
    writers = {name: _MessageWriter(outs.path(out / f"{name}.csv"), codec, name) for name in stats.per_message}
    from firmware_py.codec import SETS
    set_of = {m: s for s, members in SETS.items() for m in members}
    stats.incomplete_sets = {s: 0 for s in SETS}
    lost_before = dict(codec.stats.lost_frames)
    rej_fh = open(outs.path(out / REJECTED_FILE), "w", newline="", encoding="ascii")
    rej = csv.writer(rej_fh, lineterminator="\n")
    rej.writerow([TIME_COLUMN, "can_id", "message", "reason", "detail", "data"])
    # the unit's own replay guard in front of the codec: the counts are the unit's
    guard = ReplayGuard(codec)

    def reject(t: int, can_id: int, data: bytes, reason: str, detail: str) -> None:
        name = names[can_id]
        counts = stats.per_message[name]
        counts.rejected[reason] = counts.rejected.get(reason, 0) + 1
        rej.writerow([f"{t // 1_000_000}.{t % 1_000_000:06d}", f"{can_id:#05x}", name, reason,
                      detail, data.hex().upper()])

    def one(t: int, can_id: int, data: bytes) -> None:
        r = codec.decode(can_id, data)
        if isinstance(r, Rejection) and r.reason in FRAME_REJECTS:
            reject(t, can_id, data, r.reason.name, r.detail)
            return
        guard.accepted(t, can_id, data)
        name = names[can_id]
        if isinstance(r, Rejection):    # INCOMPLETE: an earlier set of this frame's set
            stats.incomplete_sets[set_of[name]] += 1
        stats.per_message[name].written += 1
        writers[name].write(t, codec.decode_signals(can_id, data).values())

    log = LogFrames.of(frames, progress, progress_every)
    try:
        for f in log:
            t = f.t_us
            name = names.get(f.can_id) if not f.extended else None
            if name is None:
                stats.unknown_ids[f.can_id] = stats.unknown_ids.get(f.can_id, 0) + 1
                continue
            stats.per_message[name].frames += 1
            admitted = guard.admit(t, f.can_id, f.data)
            if admitted is None:
                one(t, f.can_id, f.data)
                continue
            for rt, rid, rdata in guard.drain_replays():
                reject(rt, rid, rdata, Reject.COUNTER.name, "replay: repeats a frame accepted "
                       "recently, out of its set's counter sequence or time of validity")
            for ft, fid, fdata in admitted:
                one(ft, fid, fdata)
    finally:
        for w in writers.values():
            w.close()
        rej_fh.close()
        stats.lines, stats.error_frames, stats.remote_frames = log.frames, log.error_frames, log.remote_frames
        stats.first_t_us, stats.last_t_us = log.first_us, log.last_us
    for name, c in stats.per_message.items():
        c.lost = codec.stats.lost_frames.get(name, 0) - lost_before.get(name, 0)
    outs.path(out / SUMMARY_FILE).write_text(stats.table() + "\n", encoding="ascii")
    return stats


def main(argv: list[str] | None = None, stdout: IO[str] | None = None) -> int:
    ap = Parser(prog="shipatt decode", description=__doc__)
    ap.add_argument("log", help="candump -L log (inbound, outbound or both)")
    ap.add_argument("-o", "--output", required=True, help="directory for the CSV files")
    ap.add_argument("--dbc", default=None, help="DBC file (default: protocol v1)")
    ap.add_argument("--progress", action="store_true", default=None, help="force the progress bar (default: only on a terminal)")
    from drivers.candump import add_strict_option
    add_strict_option(ap)
    args = ap.parse_args(argv)
    stdout = stdout or sys.stdout

    from drivers.candump import CandumpFormatError
    from drivers.logframes import count_lines
    from drivers.outfiles import OutputError
    from tools.replay import Progress

    if not Path(args.log).is_file():
        print(f"shipatt decode: {args.log}: no such file", file=sys.stderr)
        return 2
    try:
        codec = Codec.from_file(args.dbc)
    except (OSError, ValueError) as exc:
        print(f"shipatt decode: {args.dbc}: {exc}", file=sys.stderr)
        return 2
    bar = Progress(count_lines(args.log), "decode", args.progress)
    try:
        log = LogFrames(args.log, args.strict, progress=bar)
        stats = decode_log(log, args.output, codec, inputs=[args.log, args.dbc], require_frames=True)
    except CandumpFormatError as exc:
        print(f"shipatt decode: {args.log}: {exc}", file=sys.stderr)
        return 2
    except OutputError as exc:
        print(f"shipatt decode: {exc}", file=sys.stderr)
        return 2
    except EmptyLogError as exc:
        print(f"shipatt decode: {args.log}: {exc}{log.skipped.why_empty() if log.skipped else ''}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"shipatt decode: {exc}", file=sys.stderr)
        return 2
    bar.done(stats.lines)
    warn_skipped("shipatt decode", log.skipped, args.log)
    print(stats.table(), file=stdout)
    print(f"CSV files in {args.output}", file=stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
