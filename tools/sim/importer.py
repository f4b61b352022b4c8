"""``shipatt import IMU.csv MASTER.csv -o bus.log``: recorded field data -> inbound bus traffic.

As the paper post-processed its road test, recorded sensor files are turned into the same candump
log the simulator writes, so the firmware can be replayed over them (``shipatt replay``).

IMU.csv (header row required; body right-front-up):
  ``t`` (s, end of the sample interval) and either ``gx,gy,gz`` (rad/s) and ``ax,ay,az`` (m/s^2),
  or ``dthx,dthy,dthz`` (rad) and ``dvx,dvy,dvz`` (m/s), increments over the interval ending at
  ``t`` (divided by the interval to the previous row; the first row uses the median interval).
  Optional ``temp_c``.
MASTER.csv (header row required):
  ``t`` (s, measurement time), ``roll,pitch,heading`` (deg; heading clockwise from north,
  pitch bow up, roll starboard down), ``ve,vn,vu`` (m/s), ``lat,lon`` (deg), ``h`` (m), optional
  ``wx,wy,wz`` (rad/s, master body rate; without them RATE_VALID is false), optional
  ``rp_sigma,heading_sigma`` (deg, the 1-sigma the master reported with each row; without them
  ``--master-rp-sigma-deg`` and ``--master-heading-sigma-deg``).
Times of both files are on one clock; the log's timestamps are arrival times: IMU rows
``--imu-latency-us`` after ``t``, master rows ``--master-latency-us`` after ``t``.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from tools.args import Parser, nonneg_float

DEG = math.pi / 180.0
# wire ranges of protocol v1 (docs/protocol-design.md): beyond them the value is clipped and the
# saturation flag set, as the sensor itself would
WIRE_GYRO_MAX = 163.835 * DEG
WIRE_ACCEL_MAX = 104.85

IMU_RATE_COLS = ("gx", "gy", "gz", "ax", "ay", "az")
IMU_INC_COLS = ("dthx", "dthy", "dthz", "dvx", "dvy", "dvz")
MASTER_COLS = ("t", "roll", "pitch", "heading", "ve", "vn", "vu", "lat", "lon", "h")
MASTER_RATE_COLS = ("wx", "wy", "wz")
MASTER_SIGMA_COLS = ("rp_sigma", "heading_sigma")
# what MASTER_ATT's ROLL_PITCH_SIGMA and MASTER_HEADING's HEADING_SIGMA carry (dbc/shipatt_v1.dbc:
# 0.001 deg steps, 0 = not reported): a reported sigma must round to a step and fit
MASTER_SIGMA_RANGE_DEG = (0.001, 0.255)
DEFAULT_MASTER_RP_SIGMA_DEG = 0.01
DEFAULT_MASTER_HEADING_SIGMA_DEG = 0.03


class ImportFormatError(ValueError):
    """A bad input file; the message names the file and line."""

    def __init__(self, path, lineno: int, reason: str):
        self.path, self.lineno, self.reason = str(path), lineno, reason
        where = f"{self.path}:{lineno}" if lineno else self.path
        super().__init__(f"{where}: {reason}")


@dataclass
class ImuRecord:
    t_us: np.ndarray       # (N,) int64
    gyro: np.ndarray       # (N, 3) mean rate, rad/s
    accel: np.ndarray      # (N, 3) mean specific force, m/s^2
    temp_c: np.ndarray     # (N,)


@dataclass
class MasterRecord:
    t_us: np.ndarray
    att: np.ndarray        # (N, 3) roll, pitch, heading rad
    vel: np.ndarray        # (N, 3) ENU m/s
    lla: np.ndarray        # (N, 3) lat, lon rad, h m
    rate: np.ndarray | None  # (N, 3) rad/s or None
    sigma: np.ndarray | None = None  # (N, 2) reported roll/pitch and heading 1-sigma, deg, or None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_table(path, required: tuple[str, ...], optional: tuple[str, ...] = ()):
    """Header + numeric rows; returns (columns present, array, line numbers)."""
    path = Path(path)
    try:
        fh = open(path, newline="", encoding="utf-8-sig")
    except OSError as e:
        raise ImportFormatError(path, 0, f"cannot open: {e.strerror}") from None
    with fh:
        reader = csv.reader(fh)
        header = None
        rows, lines = [], []
        for row in reader:
            lineno = reader.line_num
            if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                continue
            if header is None:
                header = [c.strip() for c in row]
                if any(_is_number(c) for c in header):
                    raise ImportFormatError(path, lineno, "header row required (column names), "
                                            f"found {row}")
                dup = {c for c in header if header.count(c) > 1}
                if dup:
                    raise ImportFormatError(path, lineno, f"duplicate column(s) {sorted(dup)}")
                missing = [c for c in required if c not in header]
                if missing:
                    raise ImportFormatError(path, lineno, f"missing column(s) {missing}; "
                                            f"header is {header}")
                continue
            if len(row) != len(header):
                raise ImportFormatError(path, lineno, f"{len(row)} fields, header has {len(header)}")
            vals = []
            for name, cell in zip(header, row):
                try:
                    v = float(cell)
                except ValueError:
                    raise ImportFormatError(path, lineno, f"column {name!r}: {cell.strip()!r} is "
                                            "not a number") from None
                if not math.isfinite(v):
                    raise ImportFormatError(path, lineno, f"column {name!r}: {cell.strip()!r} is "
                                            "not finite")
                vals.append(v)
            rows.append(vals)
            lines.append(lineno)
    if header is None:
        raise ImportFormatError(path, 0, "empty file (header row required)")
    if not rows:
        raise ImportFormatError(path, 0, "no data rows")
    arr = np.array(rows)
    cols = {c: arr[:, header.index(c)] for c in required + optional if c in header}
    return cols, np.array(lines)


def _times(path, t: np.ndarray, lines: np.ndarray) -> np.ndarray:
    t_us = np.round(t * 1e6).astype(np.int64)
    bad = np.flatnonzero(np.diff(t_us) <= 0)
    if len(bad):
        i = bad[0] + 1
        raise ImportFormatError(path, int(lines[i]), f"time {float(t[i])!r} s does not increase "
                                f"(previous row {float(t[i - 1])!r} s)")
    if t_us[0] < 0:
        raise ImportFormatError(path, int(lines[0]), "negative time")
    return t_us


def read_imu_csv(path) -> ImuRecord:
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            first = next((r for r in csv.reader(fh) if r and r[0].strip() and
                          not r[0].lstrip().startswith("#")), [])
    except OSError as e:
        raise ImportFormatError(path, 0, f"cannot open: {e.strerror}") from None
    if first and any(_is_number(c) for c in first):
        raise ImportFormatError(path, 1, f"header row required (column names), found {first}")
    names = {c.strip() for c in first}
    has_rate = set(IMU_RATE_COLS) <= names
    has_inc = set(IMU_INC_COLS) <= names
    if has_rate == has_inc:
        raise ImportFormatError(path, 1, "IMU.csv needs t and either gx,gy,gz,ax,ay,az (rates) or "
                                "dthx,dthy,dthz,dvx,dvy,dvz (increments), not "
                                + ("both" if has_rate else f"header {sorted(names)}"))
    cols_needed = ("t",) + (IMU_RATE_COLS if has_rate else IMU_INC_COLS)
    cols, lines = _read_table(path, cols_needed, ("temp_c",))
    t_us = _times(path, cols["t"], lines)
    if has_rate:
        gyro = np.stack([cols[c] for c in IMU_RATE_COLS[:3]], axis=-1)
        accel = np.stack([cols[c] for c in IMU_RATE_COLS[3:]], axis=-1)
    else:
        dt = np.diff(t_us) * 1e-6
        dt = np.concatenate([[np.median(dt) if len(dt) else 0.005], dt])
        gyro = np.stack([cols[c] for c in IMU_INC_COLS[:3]], axis=-1) / dt[:, None]
        accel = np.stack([cols[c] for c in IMU_INC_COLS[3:]], axis=-1) / dt[:, None]
    temp = cols.get("temp_c", np.full(len(t_us), 25.0))
    return ImuRecord(t_us, gyro, accel, temp)


def read_master_csv(path) -> MasterRecord:
    cols, lines = _read_table(path, MASTER_COLS, MASTER_RATE_COLS + MASTER_SIGMA_COLS)
    present = [c for c in MASTER_RATE_COLS if c in cols]
    if present and len(present) != 3:
        raise ImportFormatError(path, 1, f"rate columns need all of wx,wy,wz, found {present}")
    sig_present = [c for c in MASTER_SIGMA_COLS if c in cols]
    if sig_present and len(sig_present) != 2:
        raise ImportFormatError(path, 1, f"sigma columns need both rp_sigma,heading_sigma, found {sig_present}")
    lo, hi = MASTER_SIGMA_RANGE_DEG
    for name in sig_present:
        bad = np.flatnonzero(~((cols[name] >= lo) & (cols[name] <= hi)))
        if len(bad):
            i = bad[0]
            raise ImportFormatError(path, int(lines[i]), f"column {name!r}: {float(cols[name][i]):g} deg "
                                    f"outside {lo:g}..{hi:g} (what MASTER_ATT/MASTER_HEADING carry)")
    t_us = _times(path, cols["t"], lines)
    for name, lim in (("roll", 180.0), ("pitch", 90.0), ("lat", 90.0), ("lon", 360.0)):
        bad = np.flatnonzero(np.abs(cols[name]) > lim)
        if len(bad):
            i = bad[0]
            raise ImportFormatError(path, int(lines[i]), f"column {name!r}: {float(cols[name][i]):g} deg "
                                    f"outside +-{lim:g}")
    att = np.stack([cols["roll"], cols["pitch"], cols["heading"] % 360.0], axis=-1) * DEG
    vel = np.stack([cols["ve"], cols["vn"], cols["vu"]], axis=-1)
    lla = np.stack([cols["lat"] * DEG, cols["lon"] * DEG, cols["h"]], axis=-1)
    rate = np.stack([cols[c] for c in MASTER_RATE_COLS], axis=-1) if present else None
    sigma = np.stack([cols[c] for c in MASTER_SIGMA_COLS], axis=-1) if sig_present else None
    return MasterRecord(t_us, att, vel, lla, rate, sigma)


def imported_frames(imu: ImuRecord, master: MasterRecord, codec, imu_latency_us: int = 300,
                    master_latency_us: int = 0, position_rate_hz: float = 10.0,
                    rp_sigma_deg: float = DEFAULT_MASTER_RP_SIGMA_DEG,
                    heading_sigma_deg: float = DEFAULT_MASTER_HEADING_SIGMA_DEG,
                    vel_sigma: float = 0.05, pos_sigma: float = 1.0,
                    frame_time_us: int = 250) -> Iterator[tuple[int, int, bytes]]:
    """(arrival us, can_id, data) for all IMU, master and position sets, in arrival order
    (``rp_sigma_deg``/``heading_sigma_deg``: the master's sigmas where ``master`` has none)."""
    import heapq

    from firmware_py.frames import ImuSample, MasterMode, MasterNav, MasterPosition

    def imu_sets():
        g = np.clip(imu.gyro, -WIRE_GYRO_MAX, WIRE_GYRO_MAX)
        a = np.clip(imu.accel, -WIRE_ACCEL_MAX, WIRE_ACCEL_MAX)
        gsat = np.any(np.abs(imu.gyro) > WIRE_GYRO_MAX, axis=1).tolist()
        asat = np.any(np.abs(imu.accel) > WIRE_ACCEL_MAX, axis=1).tolist()
        for k, (t, gg, aa, tc) in enumerate(zip(imu.t_us.tolist(), g.tolist(), a.tolist(),
                                               imu.temp_c.tolist())):
            s = ImuSample(tov_us=t, gyro=tuple(gg), accel=tuple(aa), temp_c=tc, gyro_sat=gsat[k],
                          accel_sat=asat[k], fault=False, sample_count=(k + 1) & 31)
            base = t + imu_latency_us
            for i, (cid, data) in enumerate(codec.encode_imu(s)):
                yield base + i * frame_time_us, 0, k, i, cid, data

    def master_sets():
        period = int(round(1e6 / position_rate_hz)) if position_rate_hz > 0 else 0
        next_pos = None
        has_rate = master.rate is not None
        n = len(master.t_us)
        sig = (master.sigma if master.sigma is not None
               else np.tile([rp_sigma_deg, heading_sigma_deg], (n, 1))) * DEG
        for j, t in enumerate(master.t_us.tolist()):
            r, p, h = master.att[j].tolist()
            s_rp, s_h = sig[j].tolist()
            m = MasterNav(tov_us=t, vel_enu=tuple(master.vel[j].tolist()), roll=r, pitch=p,
                          heading=h,
                          rate_body=tuple(master.rate[j].tolist()) if has_rate else (0.0, 0.0, 0.0),
                          mode=MasterMode.NAVIGATION, att_valid=True, vel_valid=True,
                          rate_valid=has_rate, pos_valid=True,
                          roll_pitch_sigma=s_rp, heading_sigma=s_h,
                          vel_sigma=vel_sigma)
            base = t + master_latency_us
            frames = codec.encode_master(m)
            for i, (cid, data) in enumerate(frames):
                yield base + i * frame_time_us, 1, j, i, cid, data
            if period and (next_pos is None or t >= next_pos):
                next_pos = (t // period + 1) * period
                la, lo, hh = master.lla[j].tolist()
                pos = MasterPosition(lat=la, lon=lo, height=hh, pos_sigma=pos_sigma)
                b2 = base + len(frames) * frame_time_us
                for i, (cid, data) in enumerate(codec.encode_position(pos)):
                    yield b2 + i * frame_time_us, 2, j, i, cid, data

    for t, _src, _k, _i, cid, data in heapq.merge(imu_sets(), master_sets()):
        yield t, cid, data


def clock_warnings(imu: ImuRecord, master: MasterRecord) -> list[str]:
    """Why the two files may not be on one clock in seconds: the ranges do not overlap, or the
    IMU steps look like milliseconds (the firmware would see a 1000x slower IMU)."""
    out = []
    def span(t):
        return f"{t[0] / 1e6:.3f}..{t[-1] / 1e6:.3f} s"
    if len(imu.t_us) and len(master.t_us) and (imu.t_us[-1] < master.t_us[0] or master.t_us[-1] < imu.t_us[0]):
        out.append(f"IMU times {span(imu.t_us)} and master times {span(master.t_us)} do not overlap: "
                   "the two files must share one clock (column t in seconds)")
    if len(imu.t_us) > 1:
        step_s = float(np.median(np.diff(imu.t_us))) / 1e6
        if step_s >= MS_STEP_S:
            out.append(f"IMU rows are {step_s:g} s apart ({1 / step_s:.3g} Hz): is column t in "
                       "milliseconds? it must be seconds")
    return out


def _read(reader, path):
    try:
        return reader(path)
    except UnicodeDecodeError as e:
        raise ImportFormatError(path, 0, f"not a text CSV (byte {e.start} is not UTF-8)") from None


#: An IMU row step this long is implausible for a strapdown IMU: column t is likely milliseconds.
MS_STEP_S = 0.5


def main(argv=None) -> int:
    ap = Parser(prog="shipatt import", description=__doc__)
    ap.add_argument("imu_csv", help="IMU.csv (see above)")
    ap.add_argument("master_csv", help="MASTER.csv (see above)")
    ap.add_argument("-o", "--output", required=True, help="candump -L log to write (directories created)")
    ap.add_argument("--imu-latency-us", type=int, default=300,
                    help="IMU arrival after its time of validity, us (default: %(default)s)")
    ap.add_argument("--master-latency-us", type=int, default=0,
                    help="master output latency (arrival after the measurement time), us (default: %(default)s)")
    ap.add_argument("--position-rate", type=nonneg_float, default=10.0,
                    help="position sets per s, 0: none (default: %(default)s)")
    ap.add_argument("--master-rp-sigma-deg", type=nonneg_float, default=DEFAULT_MASTER_RP_SIGMA_DEG,
                    help="the master's roll/pitch 1-sigma, deg, sent where MASTER.csv has no rp_sigma "
                         "column (its data sheet; default: %(default)s)")
    ap.add_argument("--master-heading-sigma-deg", type=nonneg_float, default=DEFAULT_MASTER_HEADING_SIGMA_DEG,
                    help="the master's heading 1-sigma, deg, sent where MASTER.csv has no heading_sigma "
                         "column (default: %(default)s)")
    ap.add_argument("--channel", default="can0", help="channel name written in the log (default: %(default)s)")
    args = ap.parse_args(argv)
    lo, hi = MASTER_SIGMA_RANGE_DEG
    for name in ("master_rp_sigma_deg", "master_heading_sigma_deg"):
        if not lo <= getattr(args, name) <= hi:
            ap.error(f"--{name.replace('_', '-')} must be within {lo:g}..{hi:g} (what MASTER_ATT/MASTER_HEADING carry)")
    from drivers.outfiles import OutputError, OutputFiles, refuse_inputs
    for name in ("imu_latency_us", "master_latency_us"):
        if getattr(args, name) < 0:
            ap.error(f"--{name.replace('_', '-')} must be >= 0")
    try:
        refuse_inputs([args.output], [args.imu_csv, args.master_csv])
        imu = _read(read_imu_csv, args.imu_csv)
        master = _read(read_master_csv, args.master_csv)
    except (ImportFormatError, OutputError) as e:
        print(f"shipatt import: {e}", file=sys.stderr)
        return 2
    for w in clock_warnings(imu, master):
        print(f"shipatt import: warning: {w}", file=sys.stderr)
    from drivers.candump import LogWriter
    from firmware_py.codec import Codec
    n = 0
    with OutputFiles(inputs=[args.imu_csv, args.master_csv]) as outs, \
            LogWriter(outs.path(args.output), args.channel, flush_every=0) as w:
        for t, cid, data in imported_frames(imu, master, Codec.from_file(), args.imu_latency_us,
                                            args.master_latency_us, args.position_rate,
                                            args.master_rp_sigma_deg, args.master_heading_sigma_deg):
            w.write(t, cid, data)
            n += 1
    print(f"shipatt import: {len(imu.t_us)} IMU rows, {len(master.t_us)} master rows -> "
          f"{n} frames in {args.output}")
    return 0

