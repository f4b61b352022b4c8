"""Log analysis: the data model that ``shipatt report``, its plots and ``shipatt batch`` share.

One pass over a candump log through the codec (:func:`scan_log`, the unit's own receive checks)
collects every set into typed columns (stdlib ``array``, a few machine words per set, so a day-long
log stays a few hundred MB at most); :func:`output_data` / :func:`master_data` turn them into numpy
arrays in SI units, :func:`load_truth` reads the simulator's truth, :func:`analyse` puts outputs,
master and truth on one time base.

Time bases: attitude is compared at its time of validity (``STERN_TOV``, ship time);
STERN_ACCURACY, DIAG and DIAG_SIGMA sets carry no time of validity and are placed at the TOV of the
last attitude output logged before them. Frame statistics use the log time; "latency" is log time minus
time of validity, meaningful when the logger's clock is the ship's time base (replays and
simulations; on a real bus only if the logging host is GNSS/PTP synchronised).
"""
from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from firmware_py.codec import SETS, Codec, Rejection
from firmware_py.frames import (Diagnostics, DiagSigma, ImuSample, MasterNav, MasterPosition, Mode, Reject,
                                SternAccuracy, SternOutput)
from tools import evaluate
from tools.args import warn_skipped

# wire widths of the unit's cumulative counters (the DBC's), for unwrapping
REJECTED_BITS = 12
HEALTH_BITS = 12
ERROR_BITS = 10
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


def _q() -> array:
    return array("q")


def _d() -> array:
    return array("d")


def _np(a: array, dtype, width: int = 0) -> np.ndarray:
    """A numpy copy of a column (``width`` > 0: rows of that many values)."""
    v = np.array(a, dtype=dtype) if len(a) else np.zeros(0, dtype=dtype)
    return v.reshape(-1, width) if width else v


# The scan keeps every set as typed columns, not as decoded objects: an attitude output costs
# 10 machine words instead of ~0.3 kB of Python objects (a day-long log holds millions of them).

@dataclass
class OutputColumns:
    """STERN_OUTPUT sets (attitude rad, rate rad/s, mode, status bits, validity) with their log time."""
    log_us: array = field(default_factory=_q)
    tov_us: array = field(default_factory=_q)
    att: array = field(default_factory=_d)          # roll, pitch, heading per set
    rate: array = field(default_factory=_d)         # x, y, z per set
    mode: array = field(default_factory=_q)
    status: array = field(default_factory=_q)
    valid: array = field(default_factory=lambda: array("b"))

    def append(self, log_us: int, o: SternOutput) -> None:
        self.log_us.append(log_us)
        self.tov_us.append(o.tov_us)
        self.att.extend((o.roll, o.pitch, o.heading))
        self.rate.extend(o.rate_body)
        self.mode.append(int(o.mode))
        self.status.append(int(o.status))
        self.valid.append(bool(o.att_valid))

    def __len__(self) -> int:
        return len(self.log_us)


@dataclass
class AccuracyColumns:
    """STERN_ACCURACY sets (1 sigma roll, pitch, heading rad) with their log time."""
    log_us: array = field(default_factory=_q)
    sigma: array = field(default_factory=_d)

    def append(self, log_us: int, a: SternAccuracy) -> None:
        self.log_us.append(log_us)
        self.sigma.extend((a.roll_sigma, a.pitch_sigma, a.heading_sigma))

    def __len__(self) -> int:
        return len(self.log_us)


# DIAG fields the report uses: 3-vectors and scalars (wire counters still modulo 2^bits here)
DIAG_VECTORS = ("gyro_bias", "accel_bias", "lever_arm", "mounting")
DIAG_SCALARS = ("nis_vel", "nis_att", "r_ratio_vel", "r_ratio_att", "loop_load", "max_tick_time",
                "time_delay", "rejected_updates", "overruns", "late_ticks", "lost_frames", "master_age_drift")


@dataclass
class DiagColumns:
    """DIAG sets: one column per field (vectors 3 values per set), frame errors per reason."""
    log_us: array = field(default_factory=_q)
    values: dict[str, array] = field(default_factory=lambda: {k: _d() for k in DIAG_VECTORS + DIAG_SCALARS})
    frame_errors: dict[Reject, array] = field(default_factory=lambda: {r: _q() for r in Reject})

    def append(self, log_us: int, d: Diagnostics) -> None:
        self.log_us.append(log_us)
        for k in DIAG_VECTORS:
            self.values[k].extend(getattr(d, k))
        for k in DIAG_SCALARS:
            self.values[k].append(getattr(d, k))
        for r, col in self.frame_errors.items():
            col.append(d.frame_errors.get(r, 0))

    def __len__(self) -> int:
        return len(self.log_us)


# DIAG_SIGMA (protocol v1.1): the 1-sigma of the DIAG_VECTORS estimates and the prior variance left
# of the states of DIAG_OBSERVABILITY, in this order
VAR_LEFT_STATES = ("ACC_BIAS_X", "ACC_BIAS_Y", "GYRO_BIAS_Z")
# The report's observability verdict (docs/diagnostics.md): a pair is "too calm" when more than
# this fraction of a state's prior variance is left at the end of the run, i.e. the motion has not
# even halved its sigma. Measured with the default configuration (3 seeds, 60 s): the accelerometer
# bias x/y keep 52-61 % / 43-46 % in the calm harbour and 2 % / 4 % at sea state 5; the harbour
# drops below this bound after 3-5 min, which is the truth of a long harbour log.
TOO_CALM_LEFT = 0.25


@dataclass
class DiagSigmaColumns:
    """DIAG_SIGMA sets (v1.1): 1-sigma per DIAG vector (3 values per set), prior variance left."""
    log_us: array = field(default_factory=_q)
    sigma: dict[str, array] = field(default_factory=lambda: {k: _d() for k in DIAG_VECTORS})
    left: array = field(default_factory=_d)         # VAR_LEFT_STATES per set (ratio)

    def append(self, log_us: int, d: DiagSigma) -> None:
        self.log_us.append(log_us)
        for k in DIAG_VECTORS:
            self.sigma[k].extend(getattr(d, k))
        self.left.extend((d.accel_bias_left[0], d.accel_bias_left[1], d.gyro_bias_z_left))

    def __len__(self) -> int:
        return len(self.log_us)


@dataclass
class MasterColumns:
    """MASTER sets: TOV, attitude (roll, pitch, heading rad), attitude validity."""
    tov_us: array = field(default_factory=_q)
    att: array = field(default_factory=_d)
    valid: array = field(default_factory=lambda: array("b"))

    def append(self, m: MasterNav) -> None:
        self.tov_us.append(m.tov_us)
        self.att.extend((m.roll, m.pitch, m.heading))
        self.valid.append(bool(m.att_valid))

    def __len__(self) -> int:
        return len(self.tov_us)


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
    outputs: OutputColumns = field(default_factory=lambda: OutputColumns())
    accuracy: AccuracyColumns = field(default_factory=lambda: AccuracyColumns())
    diagnostics: DiagColumns = field(default_factory=lambda: DiagColumns())
    diag_sigma: DiagSigmaColumns = field(default_factory=lambda: DiagSigmaColumns())
    master: MasterColumns = field(default_factory=lambda: MasterColumns())
    imu_flags: dict[str, int] = field(default_factory=lambda: {"gyro_sat": 0, "accel_sat": 0, "fault": 0})

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_us is None else (self.last_us - self.first_us) / 1e6


def scan_log(frames: Iterable, codec: Codec, progress: Callable[[int], None] | None = None,
             path: str = "", progress_every: int = 20000) -> LogScan:
    """Decode every frame (``LogFrame`` iterable) with the codec's receive checks and collect what
    the report needs. TOVs are unwrapped by the codec from the first one on (not from the log
    clock, which may be a host clock unrelated to ship time)."""
    from drivers.logframes import LogFrames
    scan = LogScan(path)
    scan.sets = {s: SetTrace(s) for s in SETS}
    scan.incomplete = {s: 0 for s in SETS}
    set_of = {m: s for s, members in SETS.items() for m in members}
    names = {i: n for n, i in codec.ids.items()}
    lost0 = dict(codec.stats.lost_frames)
    per_id = scan.per_id_log_us
    log = LogFrames.of(frames, progress, progress_every)
    for f in log:
        t = f.t_us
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
            scan.outputs.append(t, r)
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
            scan.accuracy.append(t, r)
        elif isinstance(r, Diagnostics):
            scan.sets["DIAG"].log_us.append(t)
            scan.diagnostics.append(t, r)
        elif isinstance(r, DiagSigma):
            scan.sets["DIAG_SIGMA"].log_us.append(t)
            scan.diag_sigma.append(t, r)
        elif isinstance(r, MasterPosition):
            scan.sets["MASTER_POS"].log_us.append(t)
    scan.frames, scan.first_us, scan.last_us, scan.error_frames = (log.frames, log.first_us, log.last_us,
                                                                   log.error_frames)
    scan.lost = {m: codec.stats.lost_frames.get(m, 0) - lost0.get(m, 0) for m in codec.ids}
    return scan


def read_scan(path: str, progress: bool | None = None, dbc: str | None = None, strict: bool = True) -> LogScan:
    """Scan a log; with ``strict`` false, bad lines are skipped (a warning on stderr names them)."""
    from drivers.candump import CandumpFormatError
    from drivers.logframes import LogFrames, count_lines
    from tools.replay import Progress
    bar = Progress(count_lines(path), f"read {Path(path).name}", progress)
    log = LogFrames(path, strict, progress=bar)
    try:
        scan = scan_log(log, Codec.from_file(dbc), path=str(path))
    except CandumpFormatError as exc:
        raise ValueError(f"{path}: {exc}") from None
    bar.done(scan.frames)
    warn_skipped("shipatt report", log.skipped, path)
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
    # DIAG_SIGMA (v1.1; empty in a log of older firmware): 1-sigma per DIAG vector (K, 3) in the
    # DIAG units, prior variance left (K, 3) of VAR_LEFT_STATES (ratio)
    sigma_tov_us: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    diag_sigma: dict[str, np.ndarray] = field(default_factory=dict)
    var_left: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def has_sigma(self) -> bool:
        """The log holds DIAG_SIGMA sets (firmware of protocol v1.1 or later)."""
        return len(self.sigma_tov_us) > 0

    def sigma_at_diag(self, key: str) -> np.ndarray | None:
        """(N, 3) 1-sigma of DIAG vector ``key`` held to each DIAG set's time (None without DIAG_SIGMA)."""
        if not self.has_sigma or not len(self.diag_tov_us):
            return None
        k = np.searchsorted(self.sigma_tov_us, self.diag_tov_us, side="right") - 1
        return self.diag_sigma[key][np.clip(k, 0, len(self.sigma_tov_us) - 1)]

    @property
    def t0_us(self) -> int:
        return int(self.tov_us[0]) if len(self.tov_us) else 0


def output_data(scan: LogScan) -> OutputData:
    o, acc, dg = scan.outputs, scan.accuracy, scan.diagnostics
    log_us = _np(o.log_us, np.int64)
    tov = _np(o.tov_us, np.int64)
    v = dg.values
    diag = {k: _np(v[k], float, 3) for k in DIAG_VECTORS}
    diag.update({k: _np(v[k], float) for k in ("nis_vel", "nis_att", "r_ratio_vel", "r_ratio_att", "loop_load",
                                               "max_tick_time", "time_delay", "master_age_drift")})
    diag["rejected_updates"] = unwrap_counter(_np(v["rejected_updates"], float), REJECTED_BITS)
    diag["overruns"] = unwrap_counter(_np(v["overruns"], float), HEALTH_BITS)
    diag["late_ticks"] = unwrap_counter(_np(v["late_ticks"], float), HEALTH_BITS)
    diag["lost_frames"] = unwrap_counter(_np(v["lost_frames"], float), ERROR_BITS)
    for r in Reject:
        diag[f"err_{r.name}"] = unwrap_counter(_np(dg.frame_errors[r], np.int64), ERROR_BITS)
    ds = scan.diag_sigma
    return OutputData(log_us, tov, _np(o.att, float, 3), _np(o.rate, float, 3),
                      _np(o.mode, np.int64), _np(o.status, np.int64), _np(o.valid, bool),
                      _tov_at_log(_np(acc.log_us, np.int64), log_us, tov), _np(acc.sigma, float, 3),
                      _tov_at_log(_np(dg.log_us, np.int64), log_us, tov), diag,
                      _tov_at_log(_np(ds.log_us, np.int64), log_us, tov),
                      {k: _np(ds.sigma[k], float, 3) for k in DIAG_VECTORS}, _np(ds.left, float, 3))


@dataclass
class MasterData:
    tov_us: np.ndarray
    att: np.ndarray          # (M, 3) rad
    valid: np.ndarray


def master_data(scan: LogScan) -> MasterData:
    m = scan.master
    return MasterData(_np(m.tov_us, np.int64), _np(m.att, float, 3), _np(m.valid, bool))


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
    from tools.sim.writers import TRUTH_COLUMNS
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


