"""``shipatt report OUT.log [--truth TRUTH.npz] [--inbound IN.log] -o DIR``: sea-trial report.

Reads the unit's output log (every STERN_* and DIAG_* frame, candump -L), optionally the inbound
traffic it received (IMU and master sets) and, for a simulation, the truth (``truth.npz`` of
``shipatt sim``). Writes PNG plots, ``summary.json`` and ``summary.md`` into DIR.

Time bases: attitude is plotted and compared at its time of validity (``STERN_TOV``, ship time);
STERN_ACCURACY and DIAG sets carry no time of validity and are placed at the TOV of the last
attitude output logged before them. Frame statistics use the log time; "latency" is log time minus
time of validity, meaningful when the logger's clock is the ship's time base (replays and
simulations; on a real bus only if the logging host is GNSS/PTP synchronised).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from firmware_py.codec import SETS, Codec, Rejection
from firmware_py.frames import (Diagnostics, ImuSample, MasterNav, MasterPosition, Mode, Reject,
                                SternAccuracy, SternOutput, SternStatus)
from tools import evaluate
from tools.args import Parser, warn_skipped

# wire widths of the unit's cumulative counters (the DBC's), for unwrapping
REJECTED_BITS = 12
HEALTH_BITS = 12
ERROR_BITS = 10
# what the report judges against (the paper's bound and the antenna's need)
BOUNDS_DEG = (evaluate.REQUIREMENT_DEG, evaluate.ANTENNA_DEG)
# sets with a time of validity: set -> its TOV signal's frame (the frame whose log time is used)
TOV_SETS = ("IMU", "MASTER", "STERN_OUTPUT")
FRAME_REJECTS = (Reject.UNKNOWN_ID, Reject.DLC, Reject.CRC, Reject.COUNTER, Reject.RANGE)


# --------------------------------------------------------------------------- log scanning

@dataclass
class SetTrace:
    """Times of one data set in a log: the log time of each completed set, its TOV (if any)."""
    name: str
    log_us: array = field(default_factory=lambda: array("q"))
    tov_us: array = field(default_factory=lambda: array("q"))


@dataclass
class LogScan:
    """One pass over a candump log through the codec (the unit's own receive checks)."""
    path: str
    frames: int = 0
    first_us: int | None = None
    last_us: int | None = None
    per_id_log_us: dict[int, array] = field(default_factory=dict)
    rejections: list[tuple[int, str, str]] = field(default_factory=list)   # (log us, reason, message)
    incomplete: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    unknown_ids: dict[int, int] = field(default_factory=dict)
    error_frames: int = 0
    sets: dict[str, SetTrace] = field(default_factory=dict)
    outputs: list[tuple[int, SternOutput]] = field(default_factory=list)
    accuracy: list[tuple[int, SternAccuracy]] = field(default_factory=list)
    diagnostics: list[tuple[int, Diagnostics]] = field(default_factory=list)
    master: list[MasterNav] = field(default_factory=list)
    imu_flags: dict[str, int] = field(default_factory=lambda: {"gyro_sat": 0, "accel_sat": 0, "fault": 0})

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_us is None else (self.last_us - self.first_us) / 1e6


def scan_log(frames: Iterable, codec: Codec, progress: Callable[[int], None] | None = None,
             path: str = "", progress_every: int = 20000) -> LogScan:
    """Decode every frame (``LogFrame`` iterable) with the codec's receive checks and collect what
    the report needs. TOVs are unwrapped by the codec from the first one on (not from the log
    clock, which may be a host clock unrelated to ship time)."""
    scan = LogScan(path)
    scan.sets = {s: SetTrace(s) for s in SETS}
    scan.incomplete = {s: 0 for s in SETS}
    set_of = {m: s for s, members in SETS.items() for m in members}
    names = {i: n for n, i in codec.ids.items()}
    lost0 = dict(codec.stats.lost_frames)
    per_id = scan.per_id_log_us
    n = 0
    for f in frames:
        n += 1
        if progress is not None and n % progress_every == 0:
            progress(n)
        t = f.t_us
        if scan.first_us is None:
            scan.first_us = t
        scan.last_us = t
        if f.error:
            scan.error_frames += 1
            continue
        if f.remote:
            continue
        ts = per_id.get(f.can_id)
        if ts is None:
            ts = per_id[f.can_id] = array("q")
        ts.append(t)
        name = names.get(f.can_id) if not f.extended else None
        if name is None:
            scan.unknown_ids[f.can_id] = scan.unknown_ids.get(f.can_id, 0) + 1
            continue
        r = codec.decode(f.can_id, f.data)
        if r is None:
            continue
        if isinstance(r, Rejection):
            if r.reason in FRAME_REJECTS:
                scan.rejections.append((t, r.reason.name, name))
            else:
                scan.incomplete[set_of[name]] += 1
            continue
        if isinstance(r, SternOutput):
            tr = scan.sets["STERN_OUTPUT"]
            tr.log_us.append(t)
            tr.tov_us.append(r.tov_us)
            scan.outputs.append((t, r))
        elif isinstance(r, ImuSample):
            tr = scan.sets["IMU"]
            tr.log_us.append(t)
            tr.tov_us.append(r.tov_us)
            scan.imu_flags["gyro_sat"] += r.gyro_sat
            scan.imu_flags["accel_sat"] += r.accel_sat
            scan.imu_flags["fault"] += r.fault
        elif isinstance(r, MasterNav):
            tr = scan.sets["MASTER"]
            tr.log_us.append(t)
            tr.tov_us.append(r.tov_us)
            scan.master.append(r)
        elif isinstance(r, SternAccuracy):
            scan.sets["STERN_ACCURACY"].log_us.append(t)
            scan.accuracy.append((t, r))
        elif isinstance(r, Diagnostics):
            scan.sets["DIAG"].log_us.append(t)
            scan.diagnostics.append((t, r))
        elif isinstance(r, MasterPosition):
            scan.sets["MASTER_POS"].log_us.append(t)
    scan.frames = n
    scan.lost = {m: codec.stats.lost_frames.get(m, 0) - lost0.get(m, 0) for m in codec.ids}
    return scan


def read_scan(path: str, progress: bool | None = None, dbc: str | None = None, strict: bool = True) -> LogScan:
    """Scan a log; with ``strict`` false, bad lines are skipped (a warning on stderr names them)."""
    from drivers.candump import CandumpFormatError, log_reader_for, read_log
    from tools.decode import count_lines
    from tools.replay import Progress
    bar = Progress(count_lines(path), f"read {Path(path).name}", progress)
    skipped = log_reader_for(strict)
    try:
        scan = scan_log(read_log(path, skipped), Codec.from_file(dbc), progress=bar, path=str(path))
    except CandumpFormatError as exc:
        raise ValueError(f"{path}: {exc}") from None
    bar.done(scan.frames)
    warn_skipped("shipatt report", skipped, path)
    return scan


# --------------------------------------------------------------------------- arrays

def unwrap_counter(values: np.ndarray, bits: int) -> np.ndarray:
    """Cumulative counter from its modulo-2^bits wire values (the reader takes differences)."""
    v = np.asarray(values, dtype=np.int64)
    if len(v) == 0:
        return v
    d = np.diff(v) % (1 << bits)
    return np.concatenate([[v[0]], v[0] + np.cumsum(d)])


def _tov_at_log(log_us: np.ndarray, out_log_us: np.ndarray, out_tov_us: np.ndarray) -> np.ndarray:
    """TOV of the last attitude output logged at or before each log time (first output's before it)."""
    if len(out_log_us) == 0:
        return np.asarray(log_us, dtype=np.int64)
    k = np.searchsorted(out_log_us, log_us, side="right") - 1
    return out_tov_us[np.clip(k, 0, len(out_tov_us) - 1)]


@dataclass
class OutputData:
    """The unit's outputs as arrays, SI units; ``*_tov_us`` in ship time."""
    log_us: np.ndarray
    tov_us: np.ndarray
    att: np.ndarray          # (N, 3) roll, pitch, heading rad
    rate: np.ndarray         # (N, 3) rad/s
    mode: np.ndarray         # (N,) int
    status: np.ndarray       # (N,) int (SternStatus bits)
    valid: np.ndarray        # (N,) bool
    acc_tov_us: np.ndarray
    sigma: np.ndarray        # (M, 3) rad, 1 sigma
    diag_tov_us: np.ndarray
    diag: dict[str, np.ndarray]

    @property
    def t0_us(self) -> int:
        return int(self.tov_us[0]) if len(self.tov_us) else 0


def output_data(scan: LogScan) -> OutputData:
    outs = [o for _, o in scan.outputs]
    log_us = np.array([t for t, _ in scan.outputs], dtype=np.int64)
    tov = np.array([o.tov_us for o in outs], dtype=np.int64)
    att = np.array([(o.roll, o.pitch, o.heading) for o in outs], dtype=float).reshape(-1, 3)
    rate = np.array([o.rate_body for o in outs], dtype=float).reshape(-1, 3)
    acc_log = np.array([t for t, _ in scan.accuracy], dtype=np.int64)
    sigma = np.array([(a.roll_sigma, a.pitch_sigma, a.heading_sigma) for _, a in scan.accuracy],
                     dtype=float).reshape(-1, 3)
    diag_log = np.array([t for t, _ in scan.diagnostics], dtype=np.int64)
    ds = [d for _, d in scan.diagnostics]

    def vec(name: str) -> np.ndarray:
        return np.array([getattr(d, name) for d in ds], dtype=float).reshape(-1, 3)

    def col(name: str) -> np.ndarray:
        return np.array([getattr(d, name) for d in ds], dtype=float)

    diag = {k: vec(k) for k in ("gyro_bias", "accel_bias", "lever_arm", "mounting")}
    diag.update({k: col(k) for k in ("nis_vel", "nis_att", "r_ratio_vel", "r_ratio_att", "loop_load",
                                      "max_tick_time", "time_delay")})
    diag["rejected_updates"] = unwrap_counter(col("rejected_updates"), REJECTED_BITS)
    diag["overruns"] = unwrap_counter(col("overruns"), HEALTH_BITS)
    diag["late_ticks"] = unwrap_counter(col("late_ticks"), HEALTH_BITS)
    diag["lost_frames"] = unwrap_counter(col("lost_frames"), ERROR_BITS)
    for r in Reject:
        diag[f"err_{r.name}"] = unwrap_counter(np.array([d.frame_errors.get(r, 0) for d in ds]), ERROR_BITS)
    return OutputData(log_us, tov, att, rate,
                      np.array([int(o.mode) for o in outs], dtype=np.int64),
                      np.array([int(o.status) for o in outs], dtype=np.int64),
                      np.array([o.att_valid for o in outs], dtype=bool),
                      _tov_at_log(acc_log, log_us, tov), sigma,
                      _tov_at_log(diag_log, log_us, tov), diag)


@dataclass
class MasterData:
    tov_us: np.ndarray
    att: np.ndarray          # (M, 3) rad
    valid: np.ndarray


def master_data(scan: LogScan) -> MasterData:
    m = scan.master
    return MasterData(np.array([x.tov_us for x in m], dtype=np.int64),
                      np.array([(x.roll, x.pitch, x.heading) for x in m], dtype=float).reshape(-1, 3),
                      np.array([x.att_valid for x in m], dtype=bool))


@dataclass
class TruthData:
    t_us: np.ndarray
    stern_att: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    lever_arm: np.ndarray
    relative_att: np.ndarray


def load_truth(path: str) -> TruthData:
    """truth.npz or truth.csv as ``shipatt sim`` writes them; anything else is refused by name."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        return _load_truth_csv(p)
    not_truth = f"{path}: not a shipatt truth file (give the truth.npz or truth.csv that shipatt sim wrote)"
    if p.suffix.lower() != ".npz":
        raise ValueError(not_truth)
    try:
        z = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError):
        raise ValueError(not_truth) from None
    if not hasattr(z, "files"):
        raise ValueError(f"{path}: not a shipatt truth file (a single array, not truth.npz)")
    with z:
        missing = {"t_us", "stern_att", "gyro_bias", "accel_bias", "lever_arm", "relative_att"} - set(z.files)
        if missing:
            raise ValueError(f"{path}: not a shipatt truth file (missing {sorted(missing)})")
        return TruthData(z["t_us"].astype(np.int64), z["stern_att"], z["gyro_bias"], z["accel_bias"],
                         z["lever_arm"], z["relative_att"])


def _load_truth_csv(path: Path) -> TruthData:
    from tools.sim.run import TRUTH_COLUMNS
    names = [c for c, _ in TRUTH_COLUMNS]
    try:
        with open(path, encoding="ascii") as fh:
            header = fh.readline().strip().split(",")
            if header != names:
                raise ValueError(f"{path}: not a shipatt truth.csv (header is not the {len(names)} "
                                 f"columns of shipatt sim, starting {names[:3]})")
            a = np.loadtxt(fh, delimiter=",", ndmin=2)
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a shipatt truth.csv (not a text file)") from None
    if a.shape[0] == 0 or a.shape[1] != len(names):
        raise ValueError(f"{path}: not a shipatt truth.csv ({a.shape[0]} rows of {a.shape[1]} columns)")
    col = {n: i for i, n in enumerate(names)}
    rad = math.pi / 180.0

    def cols(*ns):
        return a[:, [col[n] for n in ns]]
    return TruthData(
        np.round(a[:, col["t_s"]] * 1e6).astype(np.int64),
        cols("stern_roll_deg", "stern_pitch_deg", "stern_heading_deg") * rad,
        cols("gyro_bias_x_dph", "gyro_bias_y_dph", "gyro_bias_z_dph") * rad / 3600.0,
        cols("accel_bias_x_mps2", "accel_bias_y_mps2", "accel_bias_z_mps2"),
        cols("lever_x_m", "lever_y_m", "lever_z_m")[0],
        cols("rel_roll_deg", "rel_pitch_deg", "rel_heading_deg") * rad)


def interp_attitude(t_us: np.ndarray, src_t_us: np.ndarray, src_att: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, heading at ``t_us`` by linear interpolation; heading unwrapped first
    (truth is at 200 Hz: the interpolation error is ~1e-5 deg at sea-state-5 motion)."""
    t = np.asarray(t_us, dtype=float)
    st = np.asarray(src_t_us, dtype=float)
    out = np.empty((len(t), 3))
    out[:, 0] = np.interp(t, st, src_att[:, 0])
    out[:, 1] = np.interp(t, st, src_att[:, 1])
    out[:, 2] = np.mod(np.interp(t, st, np.unwrap(src_att[:, 2])), 2 * math.pi)
    return out


def interp_rows(t_us: np.ndarray, src_t_us: np.ndarray, src: np.ndarray) -> np.ndarray:
    t = np.asarray(t_us, dtype=float)
    st = np.asarray(src_t_us, dtype=float)
    return np.stack([np.interp(t, st, src[:, i]) for i in range(src.shape[1])], axis=-1)


# --------------------------------------------------------------------------- frame statistics

@dataclass
class SetStats:
    name: str
    sets: int
    rate_hz: float
    max_gap_s: float
    gaps_over_3_periods: int
    latency_ms: dict[str, float] | None     # p50, p99, max of log time - TOV


def set_statistics(scan: LogScan, set_name: str) -> SetStats | None:
    tr = scan.sets[set_name]
    if len(tr.log_us) == 0:
        return None
    log = np.frombuffer(tr.log_us, dtype=np.int64)
    gaps = np.diff(log) / 1e6
    span = (log[-1] - log[0]) / 1e6
    rate = (len(log) - 1) / span if span > 0 else 0.0
    period = float(np.median(gaps)) if len(gaps) else 0.0
    lat = None
    if len(tr.tov_us):
        d = (log - np.frombuffer(tr.tov_us, dtype=np.int64)) / 1e3
        lat = {"p50": float(np.percentile(d, 50)), "p99": float(np.percentile(d, 99)), "max": float(d.max()),
               "min": float(d.min())}
    return SetStats(set_name, len(log), rate, float(gaps.max()) if len(gaps) else 0.0,
                    int(np.sum(gaps > 3 * period)) if period > 0 else 0, lat)


def scan_summary(scan: LogScan) -> dict:
    rej: dict[str, int] = {}
    for _, reason, _ in scan.rejections:
        rej[reason] = rej.get(reason, 0) + 1
    sets = {}
    for s in SETS:
        st = set_statistics(scan, s)
        if st is not None:
            sets[s] = {"sets": st.sets, "rate_hz": st.rate_hz, "max_gap_s": st.max_gap_s,
                       "gaps_over_3_periods": st.gaps_over_3_periods, "latency_ms": st.latency_ms,
                       "incomplete": scan.incomplete.get(s, 0),
                       "lost_frames": sum(scan.lost.get(m, 0) for m in SETS[s])}
    return {"path": scan.path, "frames": scan.frames, "duration_s": scan.duration_s,
            "rejected_frames": rej, "e2e_failures": rej.get("CRC", 0) + rej.get("COUNTER", 0),
            "decode_failures": rej.get("DLC", 0) + rej.get("RANGE", 0),
            "unknown_ids": {f"{k:#x}": v for k, v in scan.unknown_ids.items()},
            "error_frames": scan.error_frames, "sets": sets,
            "imu_flags": dict(scan.imu_flags) if "IMU" in sets else None}


# --------------------------------------------------------------------------- summary

def mode_durations(tov_us: np.ndarray, mode: np.ndarray) -> dict[str, float]:
    """Seconds spent in each mode: each output holds until the next (the last for the median period)."""
    if len(tov_us) == 0:
        return {m.name: 0.0 for m in Mode}
    dt = np.diff(tov_us) / 1e6
    dt = np.append(dt, np.median(dt) if len(dt) else 0.0)
    return {m.name: float(dt[mode == int(m)].sum()) for m in Mode}


def first_time(tov_us: np.ndarray, t0_us: int, mask: np.ndarray) -> float | None:
    idx = np.nonzero(mask)[0]
    return None if len(idx) == 0 else float((tov_us[idx[0]] - t0_us) / 1e6)


@dataclass
class Analysis:
    out: OutputData
    master: MasterData | None
    truth: TruthData | None
    converge_s: float
    err: np.ndarray | None = None               # (N, 3) rad output - truth
    truth_at_out: np.ndarray | None = None
    master_at_out: np.ndarray | None = None
    sigma_at_out: np.ndarray | None = None      # (N, 3) rad, the unit's sigma held to each output
    accuracy: evaluate.AccuracySummary | None = None


def analyse(out: OutputData, master: MasterData | None, truth: TruthData | None, converge_s: float) -> Analysis:
    a = Analysis(out, master, truth, converge_s)
    if len(out.acc_tov_us):
        k = np.clip(np.searchsorted(out.acc_tov_us, out.tov_us, side="right") - 1, 0, len(out.acc_tov_us) - 1)
        a.sigma_at_out = out.sigma[k]
    if master is not None and len(master.tov_us) > 1:
        a.master_at_out = interp_attitude(out.tov_us, master.tov_us, master.att)
    if truth is not None and len(out.tov_us):
        a.truth_at_out = interp_attitude(out.tov_us, truth.t_us, truth.stern_att)
        a.err = evaluate.attitude_errors(out.att[:, 0], out.att[:, 1], out.att[:, 2],
                                         a.truth_at_out[:, 0], a.truth_at_out[:, 1], a.truth_at_out[:, 2])
        a.accuracy = evaluate.summarize(out.tov_us / 1e6, a.err, out.valid, converge_s=converge_s)
    return a


def _final_vs_truth(a: Analysis) -> dict:
    """Last DIAG estimates against truth at the same time, in engineering units."""
    out, tr = a.out, a.truth
    if not len(out.diag_tov_us):
        return {}
    d = out.diag
    res: dict = {}
    units = {"gyro_bias": ("deg/h", math.degrees(1.0) * 3600.0), "accel_bias": ("mg", 1e3 / 9.80665),
             "lever_arm": ("m", 1.0), "mounting": ("deg", math.degrees(1.0))}
    t_last = out.diag_tov_us[-1:]
    for key, (unit, k) in units.items():
        est = d[key][-1] * k
        entry = {"unit": unit, "estimate": [float(v) for v in est]}
        if tr is not None:
            if key == "lever_arm":
                ref = np.asarray(tr.lever_arm, dtype=float) * k
            elif key == "mounting":
                ref = interp_rows(t_last, tr.t_us, tr.relative_att)[0] * k
            else:
                ref = interp_rows(t_last, tr.t_us, getattr(tr, key))[0] * k
            entry["truth"] = [float(v) for v in ref]
            entry["error"] = [float(v) for v in est - ref]
        res[key] = entry
    return res


def build_summary(a: Analysis, inbound: LogScan | None, outbound: LogScan, plots: list[str]) -> dict:
    out = a.out
    t0 = out.t0_us
    s: dict = {"output_log": outbound.path, "inbound_log": inbound.path if inbound else None,
               "truth": a.truth is not None, "outputs": int(len(out.tov_us)),
               "duration_s": float((out.tov_us[-1] - t0) / 1e6) if len(out.tov_us) else 0.0,
               "converge_s": a.converge_s}
    durations = mode_durations(out.tov_us, out.mode)
    total = sum(durations.values()) or 1.0
    s["time_in_mode_s"] = durations
    s["time_in_mode_percent"] = {k: 100.0 * v / total for k, v in durations.items()}
    s["first_aligned_s"] = first_time(out.tov_us, t0, out.mode == int(Mode.ALIGNED))
    s["first_valid_s"] = first_time(out.tov_us, t0, out.valid)
    s["valid_fraction"] = float(out.valid.mean()) if len(out.valid) else 0.0
    late = out.tov_us >= t0 + a.converge_s * 1e6
    if a.sigma_at_out is not None and np.any(late & out.valid):
        sig = np.degrees(a.sigma_at_out[late & out.valid])
        s["unit_sigma_deg"] = {ax: {"mean": float(sig[:, i].mean()), "max": float(sig[:, i].max()),
                                    "final": float(np.degrees(out.sigma[-1, i]))}
                               for i, ax in enumerate(evaluate.AXES)}
    if a.accuracy is not None:
        acc = a.accuracy.to_dict()
        s["accuracy"] = acc
        s["pass_0p5_deg"] = bool(acc["passes_0p5_deg"])
        s["pass_0p1_deg"] = bool(acc["passes_0p1_deg"])
        if a.sigma_at_out is not None:
            s["within_3sigma_percent"] = evaluate.sigma_consistency(
                out.tov_us / 1e6, a.err, a.sigma_at_out, out.valid, converge_s=a.converge_s)
    s["estimates"] = _final_vs_truth(a)
    d = out.diag
    if len(out.diag_tov_us):
        s["health"] = {"rejected_updates": int(d["rejected_updates"][-1]), "overruns": int(d["overruns"][-1]),
                       "late_ticks": int(d["late_ticks"][-1]), "max_loop_load_percent": float(100 * d["loop_load"].max()),
                       "max_tick_time_ms": float(1e3 * d["max_tick_time"].max()),
                       "time_delay_ms_final": float(1e3 * d["time_delay"][-1]),
                       "unit_frame_errors": {r.name: int(d[f"err_{r.name}"][-1]) for r in Reject},
                       "unit_lost_frames": int(d["lost_frames"][-1])}
        nis_late = out.diag_tov_us >= t0 + a.converge_s * 1e6
        if np.any(nis_late):
            s["health"]["nis_vel_mean"] = float(np.mean(d["nis_vel"][nis_late]))
            s["health"]["nis_att_mean"] = float(np.mean(d["nis_att"][nis_late]))
    flags = {}
    for f in SternStatus:
        on = (out.status & int(f)) != 0
        flags[f.name] = float(100.0 * on.mean()) if len(on) else 0.0
    s["status_percent"] = flags
    s["frames"] = {"outbound": scan_summary(outbound)}
    if inbound is not None:
        s["frames"]["inbound"] = scan_summary(inbound)
    elif outbound.sets["IMU"].log_us or outbound.master:     # one log of all traffic
        s["frames"] = {"all traffic": s["frames"]["outbound"]}
    s["plots"] = plots
    return s


def _fmt(v, spec: str = ".4f", none: str = "-") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return none
    return format(v, spec)


def _secs(v, spec: str = ".1f") -> str:
    return "never" if v is None else f"{format(v, spec)} s"


def summary_markdown(s: dict) -> str:
    """The summary as a document an engineer reads without the code."""
    L: list[str] = ["# shipatt sea-trial report", ""]
    L.append(f"Output log `{s['output_log']}`" + (f", inbound log `{s['inbound_log']}`" if s["inbound_log"] else "")
             + (", with simulated truth." if s["truth"] else ", no truth (accuracy against truth not available)."))
    L.append(f"{s['outputs']} attitude outputs over {s['duration_s']:.1f} s of ship time. Statistics "
             f"after convergence exclude the first {s['converge_s']:.0f} s and invalid outputs.")
    L.append("")
    if s["truth"] and s["accuracy"]["samples"] == 0:
        L += ["## Verdict", "", f"No valid output after the first {s['converge_s']:.0f} s: no verdict (the log is "
              "shorter than the convergence window, or the unit never gave a valid output).", ""]
    elif s["truth"]:
        acc = s["accuracy"]
        L += ["## Verdict", "",
              f"| bound | result | max error after convergence |", "|---|---|---|",
              f"| 0.5 deg (paper's requirement) | **{'PASS' if s['pass_0p5_deg'] else 'FAIL'}** | {acc['max_deg']:.4f} deg |",
              f"| 0.1 deg (antenna pointing) | **{'PASS' if s['pass_0p1_deg'] else 'FAIL'}** | {acc['max_deg']:.4f} deg |",
              "", "## Attitude error against truth (after convergence)", "",
              "| axis | RMS deg | max deg | mean deg | within unit's 3 sigma |", "|---|---|---|---|---|"]
        w3 = s.get("within_3sigma_percent") or {}
        for ax in evaluate.AXES:
            a = acc[ax]
            L.append(f"| {ax} | {a['rms_deg']:.4f} | {a['max_deg']:.4f} | {a['mean_deg']:+.4f} | "
                     f"{_fmt(w3.get(ax), '.1f')} % |")
        L += ["", f"Error stays below 0.5 deg from {_secs(acc['convergence_s_0p5'])}, "
                  f"below 0.1 deg from {_secs(acc['convergence_s_0p1'])} "
                  f"(since the first output). A consistent filter has about 99.7 % of its errors inside "
                  f"its own 3 sigma.", ""]
    L += ["## Modes", "",
          f"First valid output at {_secs(s['first_valid_s'], '.2f')}, mode ALIGNED first at "
          f"{_secs(s['first_aligned_s'], '.2f')}; {100 * s['valid_fraction']:.1f} % of outputs valid.", "",
          "| mode | time s | % |", "|---|---|---|"]
    for m, v in s["time_in_mode_s"].items():
        L.append(f"| {m} | {v:.1f} | {s['time_in_mode_percent'][m]:.1f} |")
    L += ["", "Status flags (percent of outputs with the flag set): " +
          ", ".join(f"{k} {v:.1f} %" for k, v in s["status_percent"].items() if v > 0) + ".", ""]
    if "unit_sigma_deg" in s:
        L += ["## The unit's own accuracy estimate (1 sigma, after convergence)", "",
              "| axis | mean deg | max deg | final deg |", "|---|---|---|---|"]
        for ax, v in s["unit_sigma_deg"].items():
            L.append(f"| {ax} | {v['mean']:.4f} | {v['max']:.4f} | {v['final']:.4f} |")
        L.append("")
    if s["estimates"]:
        L += ["## Final estimates (last DIAG set)", "",
              "| quantity | unit | estimate x, y, z | truth | error |", "|---|---|---|---|---|"]
        for k, e in s["estimates"].items():
            est = ", ".join(f"{v:+.4g}" for v in e["estimate"])
            tru = ", ".join(f"{v:+.4g}" for v in e["truth"]) if "truth" in e else "-"
            err = ", ".join(f"{v:+.4g}" for v in e["error"]) if "error" in e else "-"
            L.append(f"| {k.replace('_', ' ')} | {e['unit']} | {est} | {tru} | {err} |")
        L += ["", "Mounting is the stern body against the master body (roll, pitch, heading), including "
                  "flexure; the lever arm is in the master body frame (x right, y forward, z up).", ""]
    if "health" in s:
        h = s["health"]
        L += ["## Health", "",
              f"- rejected filter updates (innovation gate): {h['rejected_updates']}",
              f"- overruns {h['overruns']}, late ticks {h['late_ticks']}, max loop load "
              f"{h['max_loop_load_percent']:.1f} %, max tick time {h['max_tick_time_ms']:.1f} ms",
              f"- estimated master data delay (final): {h['time_delay_ms_final']:.2f} ms"]
        if "nis_vel_mean" in h:
            L.append(f"- mean NIS after convergence: velocity {h['nis_vel_mean']:.2f}, attitude "
                     f"{h['nis_att_mean']:.2f} (3 expected for a consistent filter, 3 degrees of freedom each)")
        errs = ", ".join(f"{k} {v}" for k, v in h["unit_frame_errors"].items() if v) or "none"
        L += [f"- frame errors counted by the unit: {errs}; lost frames {h['unit_lost_frames']}", ""]
    L += ["## Frames", ""]
    for direction, fs in s["frames"].items():
        L += [f"### {direction} (`{fs['path']}`)", "",
              f"{fs['frames']} frames over {fs['duration_s']:.1f} s; failed E2E (CRC or alive counter): "
              f"{fs['e2e_failures']}, failed decoding (DLC or range): {fs['decode_failures']}"
              + (f"; rejected by reason: {fs['rejected_frames']}" if fs["rejected_frames"] else "")
              + (f"; ids not in the DBC: {fs['unknown_ids']}" if fs["unknown_ids"] else "")
              + (f"; error frames {fs['error_frames']}" if fs["error_frames"] else "") + ".", "",
              "| set | sets | rate Hz | max gap s | gaps > 3 periods | incomplete | lost frames | "
              "latency p50 / p99 / max ms |", "|---|---|---|---|---|---|---|---|"]
        for name, st in fs["sets"].items():
            lat = st["latency_ms"]
            lat_s = f"{lat['p50']:.2f} / {lat['p99']:.2f} / {lat['max']:.2f}" if lat else "-"
            L.append(f"| {name} | {st['sets']} | {st['rate_hz']:.2f} | {st['max_gap_s']:.3f} | "
                     f"{st['gaps_over_3_periods']} | {st['incomplete']} | {st['lost_frames']} | {lat_s} |")
        if fs.get("imu_flags"):
            L.append("")
            L.append("IMU flags in the inbound samples: " + ", ".join(f"{k} {v}" for k, v in fs["imu_flags"].items()))
        L.append("")
    L += ["Latency is log time minus time of validity (meaningful when the log clock is ship time).", "",
          "## Plots", ""]
    L += [f"- [{p}]({p})" for p in s["plots"]]
    return "\n".join(L) + "\n"


# --------------------------------------------------------------------------- CLI

def make_report(out_log: str, outdir: str, truth: str | None = None, inbound: str | None = None,
                converge_s: float = 60.0, progress: bool | None = None, dbc: str | None = None,
                make_plots: bool = True, strict: bool = True) -> dict:
    """Read the logs, write plots (unless ``make_plots`` is false) and summaries into ``outdir``;
    returns the summary dict."""
    if make_plots:
        try:
            from tools import plots
        except ImportError as exc:      # matplotlib is the "plots" extra
            raise ValueError(f"plots need matplotlib ({exc}): pip install 'shipatt[plots]'") from None
    outdir_p = Path(outdir)
    tr = load_truth(truth) if truth else None      # fail before the (long) log reading
    outbound = read_scan(out_log, progress, dbc, strict)
    out = output_data(outbound)
    if len(out.tov_us) == 0:
        raise ValueError(f"{out_log}: no attitude outputs (STERN_OUTPUT sets) in the log")
    same = inbound is not None and Path(inbound).resolve() == Path(out_log).resolve()
    inbound_scan = None if (inbound is None or same) else read_scan(inbound, progress, dbc, strict)
    # a log of all traffic holds the master sets too: use them without --inbound
    source = inbound_scan if inbound_scan is not None else outbound
    master = master_data(source) if source.master else None
    from drivers.outfiles import OutputFiles
    a = analyse(out, master, tr, converge_s)
    with OutputFiles(inputs=[out_log, truth, inbound, dbc]) as outs:
        written = (plots.all_plots(a, outbound, inbound_scan, outdir_p, progress=progress, place=outs.path)
                   if make_plots else [])
        names = [p.name for p in written]
        s = build_summary(a, inbound_scan, outbound, names)
        outs.path(outdir_p / "summary.json").write_text(json.dumps(s, indent=2, default=_json_default) + "\n")
        outs.path(outdir_p / "summary.md").write_text(summary_markdown(s))
    return s


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    raise TypeError(type(o))


def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="shipatt report", description=__doc__)
    ap.add_argument("output_log", help="the unit's output log (candump -L), e.g. from shipatt replay")
    ap.add_argument("--truth", help="truth.npz or truth.csv of shipatt sim (enables errors against truth; default: none)")
    ap.add_argument("--inbound", help="inbound log (IMU and master traffic) for the master's attitude and frame "
                    "statistics; not needed when OUTPUT_LOG holds all traffic")
    ap.add_argument("-o", "--output", required=True, help="directory for plots, summary.json, summary.md")
    ap.add_argument("--converge", type=float, default=60.0, help="seconds excluded from the statistics (default 60)")
    ap.add_argument("--dbc", default=None, help="DBC file (default: protocol v1)")
    ap.add_argument("--progress", action="store_true", default=None, help="force the progress bars (default: only on a terminal)")
    from drivers.candump import add_strict_option
    add_strict_option(ap)
    args = ap.parse_args(argv)

    for label, p in (("output log", args.output_log), ("inbound log", args.inbound), ("truth", args.truth)):
        if p is not None and not Path(p).is_file():
            print(f"shipatt report: {label} {p}: no such file", file=sys.stderr)
            return 2
    try:
        s = make_report(args.output_log, args.output, args.truth, args.inbound, args.converge, args.progress, args.dbc,
                        strict=args.strict)
    except (ValueError, OSError) as exc:
        print(f"shipatt report: {exc}", file=sys.stderr)
        return 2
    if "accuracy" in s and s["accuracy"]["samples"] == 0:
        print(f"no valid outputs after the convergence window ({args.converge:.0f} s): no accuracy verdict "
              f"(a shorter --converge?)")
    elif "accuracy" in s:
        acc = s["accuracy"]
        print(f"max error after {args.converge:.0f} s: {acc['max_deg']:.4f} deg "
              f"(RMS roll {acc['roll']['rms_deg']:.4f}, pitch {acc['pitch']['rms_deg']:.4f}, heading "
              f"{acc['heading']['rms_deg']:.4f} deg); 0.5 deg {'PASS' if s['pass_0p5_deg'] else 'FAIL'}, "
              f"0.1 deg {'PASS' if s['pass_0p1_deg'] else 'FAIL'}")
    print("time in mode: " + (", ".join(f"{k} {v:.1f} s" for k, v in s["time_in_mode_s"].items() if v) or "-"))
    print(f"report in {args.output}: summary.md, summary.json, {', '.join(s['plots'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
