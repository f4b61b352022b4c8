"""``shipatt replay IN.log -o OUT.log``: the firmware over recorded inbound traffic, in log time.

As fast as the CPU allows; OUT.log (candump -L) holds every frame the firmware sent, stamped with
the log time at which it was produced. Two replays of one log give identical output logs.
"""
from __future__ import annotations

import argparse
import operator
import sys
import time
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from tools.args import Parser, warn_skipped


class Progress:
    """A one-line progress bar on stderr (only when stderr is a terminal, or when forced)."""

    def __init__(self, total: int, label: str, enabled: bool | None = None, unit: str | None = None):
        """``unit``: show "n/total unit" (e.g. "logs") instead of a frame rate."""
        self.total = max(total, 1)
        self.label = label
        self.unit = unit
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t0 = time.perf_counter()

    def __call__(self, n: int) -> None:
        if not self.enabled:
            return
        frac = min(n / self.total, 1.0)
        bar = "#" * int(30 * frac)
        if self.unit is None:
            rate = n / max(time.perf_counter() - self.t0, 1e-9)
            tail = f"{rate:8.0f} frames/s"
        else:
            tail = f"{n}/{self.total} {self.unit}"
        sys.stderr.write(f"\r{self.label} [{bar:<30s}] {100 * frac:5.1f} % {tail}")
        sys.stderr.flush()

    def done(self, n: int) -> None:
        if self.enabled:
            self(n)
            sys.stderr.write("\n")


class ReplayInputError(ValueError):
    """The input log cannot give an output (empty, or no inbound traffic): nothing is written."""


@dataclass
class LogCheck:
    """What a replay saw of its input log, for the warnings a user needs."""
    frames: int = 0
    backwards: int = 0                  # frames stamped earlier than the one before
    first_backwards: int | None = None  # its frame number (1-based)

    def counted(self, frames):
        prev = -1
        n = 0
        for f in frames:
            n += 1
            if f.t_us < prev:
                self.backwards += 1
                if self.first_backwards is None:
                    self.first_backwards = n
            prev = f.t_us
            yield f
        self.frames = n

    def counted_columns(self, chunks):
        """As :meth:`counted`, over ``(t_us, can_id, data)`` column chunks (drivers.candump_fast)."""
        prev = -1
        n = 0
        for cols in chunks:
            ts = cols[0]
            if ts and (ts[0] < prev or not all(map(operator.le, ts, islice(ts, 1, None)))):
                for k, t in enumerate(ts, n + 1):      # rare: find them frame by frame
                    if t < prev:
                        self.backwards += 1
                        if self.first_backwards is None:
                            self.first_backwards = k
                    prev = t
            elif ts:
                prev = ts[-1]
            n += len(ts)
            yield cols
        self.frames = n


def nmea_file_targets(cfg, nmea_targets: list[str] = ()) -> list[tuple[str, str]]:
    """(option, path) of every ``file:`` NMEA 0183 target (the configuration's and the command
    line's). A bad target raises ValueError (``firmware_py.nmea0183.parse_target``)."""
    from firmware_py.nmea0183 import parse_target
    texts = ([("[nmea0183] target", cfg.nmea0183.target)] if cfg.nmea0183.target else []) + \
        [("--nmea0183", t) for t in nmea_targets]
    targets = [(opt, parse_target(t)) for opt, t in texts]
    return [(opt, t.path) for opt, t in targets if t.kind == "file"]


def file_outputs(out_path: str, cfg, nmea_targets: list[str] = (), n2k_log: str | None = None) -> list[tuple[str, str]]:
    """(option, path) of every file a replay writes: the output log, the ``file:`` NMEA 0183
    targets (:func:`nmea_file_targets`), the NMEA 2000 log."""
    files = [("-o", out_path)] + nmea_file_targets(cfg, nmea_targets)
    if n2k_log:
        files.append(("--n2k-log", n2k_log))
    return files


def replay_file(in_path: str, out_path: str, cfg, progress: bool | None = None,
                nmea_targets: list[str] = (), n2k_log: str | None = None, strict: bool = True,
                inputs: list[str | None] = ()) -> dict:
    """Replay ``in_path`` into ``out_path`` (and the NMEA outputs). Every file goes through one
    ``drivers.outfiles.OutputFiles``: refused if it is an input (``in_path`` or ``inputs``: the
    configuration) or another output's file, written under a temporary name and renamed at the
    end, kept as ``.partial`` on Ctrl-C."""
    from drivers.outfiles import OutputFiles

    files = file_outputs(out_path, cfg, nmea_targets, n2k_log)
    with OutputFiles(inputs=[in_path, *inputs]) as outs:
        temp = {p: outs.path(p, opt) for opt, p in files}      # every refusal before anything is read
        return _replay(in_path, temp, out_path, cfg, progress, nmea_targets, n2k_log, strict)


def _replay(in_path: str, temp: dict, out_path: str, cfg, progress, nmea_targets, n2k_log, strict: bool) -> dict:
    """replay_file's work; ``temp``: final path -> the temporary path to write."""
    from drivers import codec_cache
    from drivers.candump import LogWriter, log_reader_for
    from drivers.candump_fast import iter_columns
    from drivers.firmware_host import replay_columns
    from firmware_py.codec import Codec
    from firmware_py.loop import Firmware

    show = sys.stderr.isatty() if progress is None else progress
    total = 0
    if show:        # the line count only serves the bar (a pass over the whole log)
        with open(in_path, "rb") as fh:
            total = sum(1 for _ in fh)
    summary = codec_cache.summary_for(None)      # no cantools import when cached
    fw = Firmware(cfg, Codec(summary, cfg.ids or None))
    from drivers import outputs as outputs_mod
    outputs = outputs_mod.build(cfg, lambda: Codec(summary, cfg.ids or None), nmea_targets, n2k_log=n2k_log,
                                file_path=temp.__getitem__)
    bar = Progress(total, "replay", show)
    period_us = int(round(1e6 / cfg.rates.loop_hz))
    t0 = time.perf_counter()
    c0 = time.process_time()    # CPU time too: on a shared machine it varies less than wall time
    channel = "can0"
    skipped = log_reader_for(strict)
    check = LogCheck()
    chunks = check.counted_columns(iter_columns(in_path, skipped))
    try:   # the sinks are closed (flushed) before replay_file renames their files
        with LogWriter(temp[out_path], channel=channel, flush_every=0) as out:  # buffered: offline
            n = replay_columns(fw, chunks, period_us, out.write, progress=bar if show else None,
                               outputs=outputs or None)
            if check.frames == 0:
                raise ReplayInputError(f"{in_path}: no frames in the log{skipped.why_empty() if skipped else ''}; "
                                       "nothing written")
            if fw.stats.imu_samples == 0 and fw.stats.master_sets == 0:
                raise ReplayInputError(f"{in_path}: {check.frames} frames but no usable inbound traffic (not one "
                                       "IMU sample or master set): an output log? nothing written")
    finally:
        outputs.close()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    bar.done(n)
    return {"frames_in": n, "frames_out": fw.stats.outputs, "wall_s": wall, "cpu_s": cpu, "firmware": fw,
            "skipped": skipped, "check": check, "outputs": outputs}


def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="shipatt replay", description=__doc__)
    ap.add_argument("input", help="inbound candump -L log")
    ap.add_argument("-o", "--output", required=True, help="candump -L log of every frame the firmware sent")
    ap.add_argument("--config", help="firmware TOML configuration (default: the built-in one, see shipatt config)")
    ap.add_argument("--progress", action="store_true", default=None, help="force the progress bar (default: only on a terminal)")
    from drivers.candump import add_strict_option
    add_strict_option(ap)
    ap.add_argument("--nmea0183", action="append", default=[], metavar="TARGET",
                    help="NMEA 0183 output, repeatable, e.g. file:OUT.nmea (TAG blocks with ship time; default: none)")
    ap.add_argument("--n2k-log", default=None, metavar="OUT_N2K.log",
                    help="the NMEA 2000 node's traffic as a candump -L log with ship time")
    args = ap.parse_args(argv)

    from drivers.candump import CandumpFormatError
    from firmware_py.config import ConfigError
    from tools.configtool import load

    try:
        cfg = load(args.config)
    except ConfigError as exc:
        print(f"shipatt replay: {exc}", file=sys.stderr)
        return 2
    from drivers.outfiles import OutputError
    if not Path(args.input).is_file():
        print(f"shipatt replay: {args.input}: no such file", file=sys.stderr)
        return 2
    try:
        r = replay_file(args.input, args.output, cfg, args.progress, args.nmea0183, args.n2k_log, strict=args.strict,
                        inputs=[args.config])
    except (OutputError, ReplayInputError) as exc:
        print(f"shipatt replay: {exc}", file=sys.stderr)
        return 2
    except CandumpFormatError as exc:
        print(f"shipatt replay: {args.input}: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:   # a bad --nmea0183 target, an output that cannot be opened
        print(f"shipatt replay: {exc}", file=sys.stderr)
        return 2
    skipped, check = r["skipped"], r["check"]
    warn_skipped("shipatt replay", skipped, args.input)
    if check.backwards:
        print(f"shipatt replay: warning: {args.input}: {check.backwards} frames stamped earlier than the "
              f"frame before them (first: frame {check.first_backwards}); a log must be in time order "
              "(candump -L writes it so): the firmware saw time go backwards", file=sys.stderr)
    fw = r["firmware"]
    errors = {k.name: v for k, v in fw.stats.frame_errors.items() if v}
    print(f"replayed {r['frames_in']} frames in {r['wall_s']:.2f} s; {fw.stats.imu_samples} IMU samples, "
          f"{fw.stats.master_sets} master sets, {fw.stats.updates} filter updates; final mode {fw.mode.name}; "
          f"frame errors {errors or 'none'}; output: {args.output}")
    if r["outputs"]:
        print(r["outputs"].summary())
    for t_us, text in fw.drain_events()[:50]:
        print(f"  event t={t_us / 1e6:.3f} s  {text}")
    return 0
