"""Simulate a scenario: truth, sensor outputs, inbound CAN traffic, output files, CLI entries.

Time base: "ship time" = the stern unit's clock = truth time, integer microseconds from the
start of the run. IMU sample k (k = 1..N) covers [t_{k-1}, t_k] and is stamped t_k; truth row k
is the state at t_k (row 0 = the initial state, no IMU sample). Master outputs are stamped on
the master's clock (ship time + transport.clock_offset_us) at the measurement time.
"""
from __future__ import annotations

import argparse
import heapq
import math
import sys
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Iterator

import numpy as np

from firmware_py import attitude as att
from firmware_py import earth
from tools.sim.scenarios import SCENARIOS, Scenario, get_scenario
from tools.sim.sensors import (MasterErrors, TriadErrors, corrupt_triad, get_imu_grade,
                               master_errors)
from tools.sim.truth import TwoBodyModel, build_model, imu_increments
from tools.args import Parser

DEG = math.pi / 180.0

# independent random streams per component, so changing e.g. the IMU grade does not change the
# sea motion or the flexure of the same seed
STREAM_MOTION, STREAM_FLEX, STREAM_GYRO, STREAM_ACCEL, STREAM_MASTER, STREAM_POS = range(6)
N_STREAMS = 6


def _rngs(seed: int, n: int = N_STREAMS):
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


@dataclass
class Truth:
    """Truth at the IMU rate (rows k = 0..N at ``t_us``), SI units, attitude as (roll, pitch, heading)."""
    t_us: np.ndarray               # (N+1,) int64
    stern_att: np.ndarray          # (N+1, 3) rad, stern IMU in stern-local ENU
    stern_vel: np.ndarray          # (N+1, 3) m/s ENU
    stern_lla: np.ndarray          # (N+1, 3) rad, rad, m
    bow_att: np.ndarray
    bow_vel: np.ndarray
    bow_lla: np.ndarray
    lever_arm: np.ndarray          # (3,) m, master body RFU
    mounting: np.ndarray           # (3,) rad rotation vector, stern section -> IMU case
    flexure: np.ndarray            # (N+1, 3) rad rotation vector bow -> stern section (incl. static)
    relative_att: np.ndarray       # (N+1, 3) C_bs = flexure * mounting as (roll, pitch, heading in
                                   # [-pi, pi)), the Diagnostics.mounting convention
    gyro_bias: np.ndarray          # (N+1, 3) rad/s (turn-on + Markov; row 0 = row 1)
    accel_bias: np.ndarray         # (N+1, 3) m/s^2
    gyro_matrix: np.ndarray        # (3, 3) I + scale factor + misalignment
    accel_matrix: np.ndarray
    imu_dtheta: np.ndarray         # (N, 3) ideal increments of sample k = 1..N (rad)
    imu_dv: np.ndarray             # (N, 3) (m/s)
    model: TwoBodyModel = field(repr=False)

    @property
    def stern_roll(self):
        return self.stern_att[:, 0]

    @property
    def stern_pitch(self):
        return self.stern_att[:, 1]

    @property
    def stern_heading(self):
        return self.stern_att[:, 2]

    def stern_dcm_at(self, t_us) -> np.ndarray:
        """Exact C_n's of the stern IMU at arbitrary ship times (evaluated, not interpolated)."""
        t = np.atleast_1d(np.asarray(t_us, dtype=float)) * 1e-6
        return self.model.evaluate(t).c_ns

    def stern_attitude_at(self, t_us):
        """(roll, pitch, heading) rad of the stern IMU at arbitrary ship times (arrays)."""
        return att.dcm_to_euler(self.stern_dcm_at(t_us))


@dataclass
class SimRun:
    scenario: Scenario
    seed: int
    truth: Truth
    imu_t_us: np.ndarray           # (N,) TOV = end of interval, ship time
    imu_gyro: np.ndarray           # (N, 3) measured mean rate, rad/s
    imu_accel: np.ndarray          # (N, 3) measured mean specific force, m/s^2
    imu_gyro_sat: np.ndarray       # (N,) bool
    imu_accel_sat: np.ndarray
    imu_temp_c: float
    gyro_errors: TriadErrors
    accel_errors: TriadErrors
    master_t_us: np.ndarray        # (M,) true measurement time, ship time
    master_tov_us: np.ndarray      # (M,) the master's stamp (master clock)
    master_att: np.ndarray         # (M, 3) output roll, pitch, heading rad
    master_vel: np.ndarray         # (M, 3) output ENU velocity
    master_rate: np.ndarray        # (M, 3) output body inertial rate, rad/s
    master_true_att: np.ndarray    # (M, 3)
    master_true_vel: np.ndarray
    master_errors: MasterErrors
    pos_t_us: np.ndarray           # (P,) true measurement time, ship time
    pos_lla: np.ndarray            # (P, 3) output lat, lon rad, height m
    _imu_list: list | None = field(default=None, repr=False)
    _master_list: list | None = field(default=None, repr=False)
    _pos_list: list | None = field(default=None, repr=False)

    # --- typed samples (firmware_py.frames), built on first use
    def imu_samples(self) -> Iterator:
        from firmware_py.frames import ImuSample
        g, a = self.imu_gyro.tolist(), self.imu_accel.tolist()
        gs, as_ = self.imu_gyro_sat.tolist(), self.imu_accel_sat.tolist()
        for k, t in enumerate(self.imu_t_us.tolist()):
            yield ImuSample(tov_us=t, gyro=tuple(g[k]), accel=tuple(a[k]), temp_c=self.imu_temp_c,
                            gyro_sat=gs[k], accel_sat=as_[k], fault=False,
                            sample_count=(k + 1) & 31)

    @property
    def imu(self) -> list:
        if self._imu_list is None:
            self._imu_list = list(self.imu_samples())
        return self._imu_list

    @property
    def master(self) -> list:
        if self._master_list is None:
            from firmware_py.frames import MasterMode, MasterNav
            p = self.scenario.master
            rp_sig = math.hypot(p.att_noise_rad, p.att_slow_sigma_rad)
            hd_sig = math.hypot(p.heading_noise_rad, p.heading_slow_sigma_rad)
            mode = MasterMode(p.mode)
            out = []
            for j, tov in enumerate(self.master_tov_us.tolist()):
                r, pi, h = self.master_att[j].tolist()
                out.append(MasterNav(tov_us=tov, vel_enu=tuple(self.master_vel[j].tolist()),
                                     roll=r, pitch=pi, heading=h,
                                     rate_body=tuple(self.master_rate[j].tolist()), mode=mode,
                                     att_valid=True, vel_valid=True, rate_valid=True,
                                     pos_valid=True, roll_pitch_sigma=rp_sig,
                                     heading_sigma=hd_sig, vel_sigma=p.vel_noise_mps))
            self._master_list = out
        return self._master_list

    @property
    def positions(self) -> list:
        if self._pos_list is None:
            from firmware_py.frames import MasterPosition
            s = self.scenario.master.pos_noise_m
            self._pos_list = [MasterPosition(lat=la, lon=lo, height=h, pos_sigma=s)
                              for la, lo, h in self.pos_lla.tolist()]
        return self._pos_list


def _relative_att(flex: np.ndarray, mount) -> np.ndarray:
    c_bs = att.rotvec_to_dcm(flex) @ att.rotvec_to_dcm(np.asarray(mount, float))
    r, p, h = att.dcm_to_euler(c_bs)
    return np.stack([r, p, att.wrap_pi(h)], axis=-1)


def _period_us(rate_hz: float) -> int:
    return int(round(1e6 / rate_hz))


def simulate(scenario: Scenario, seed: int) -> SimRun:
    """Run the scenario: exact truth, stern IMU, master outputs; fully determined by ``seed``."""
    scenario.validate()
    r_motion, r_flex, r_gyro, r_accel, r_master, r_pos = _rngs(seed)
    motion = scenario.build_motion(r_motion)
    dt_us = _period_us(scenario.imu_rate_hz)
    dt = dt_us * 1e-6
    n = int(round(scenario.duration_s * 1e6 / dt_us))
    model = build_model(motion, scenario.lat_rad, scenario.lon_rad, scenario.h_m,
                        scenario.lever_arm_m, scenario.mounting_rad, scenario.flexure,
                        n * dt, 1.0 / dt, r_flex)
    t_us = np.arange(n + 1, dtype=np.int64) * dt_us
    t = t_us * 1e-6
    dth, dv = imu_increments(model, t)
    grade = get_imu_grade(scenario.imu_grade)
    gyro, gerr = corrupt_triad(dth / dt, grade.gyro, dt, r_gyro)
    accel, aerr = corrupt_triad(dv / dt, grade.accel, dt, r_accel)

    kin = model.evaluate(t)
    truth = Truth(
        t_us=t_us, stern_att=np.stack(att.dcm_to_euler(kin.c_ns), axis=-1),
        stern_vel=kin.stern_v_n, stern_lla=kin.stern_lla,
        bow_att=np.stack(att.dcm_to_euler(kin.c_nb), axis=-1), bow_vel=kin.bow_v_n,
        bow_lla=kin.bow_lla, lever_arm=np.asarray(scenario.lever_arm_m, float),
        mounting=np.asarray(scenario.mounting_rad, float), flexure=kin.flex_rad,
        relative_att=_relative_att(kin.flex_rad, scenario.mounting_rad),
        gyro_bias=np.vstack([gerr.bias[:1], gerr.bias]),
        accel_bias=np.vstack([aerr.bias[:1], aerr.bias]),
        gyro_matrix=gerr.matrix, accel_matrix=aerr.matrix, imu_dtheta=dth, imu_dv=dv, model=model)

    # --- master: measurement times on the ship clock, stamped on the master clock
    mp = scenario.master
    m_dt_us = _period_us(scenario.master_rate_hz)
    m_t_us = np.arange(0, n * dt_us + 1, m_dt_us, dtype=np.int64)
    mk = model.evaluate(m_t_us * 1e-6)
    m_true_att = np.stack(att.dcm_to_euler(mk.c_nb), axis=-1)
    merr = master_errors(len(m_t_us), mp, m_dt_us * 1e-6, r_master)
    m_att = m_true_att + merr.att_err
    m_att[:, 2] = att.wrap_2pi(m_att[:, 2])
    m_vel = mk.bow_v_n + merr.vel_err
    m_rate = mk.bow_w_ib + r_master.standard_normal(mk.bow_w_ib.shape) * mp.rate_noise_rps

    p_dt_us = _period_us(scenario.position_rate_hz)
    p_t_us = np.arange(0, n * dt_us + 1, p_dt_us, dtype=np.int64)
    pk = model.evaluate(p_t_us * 1e-6)
    d_n = r_pos.standard_normal((len(p_t_us), 3)) * mp.pos_noise_m
    la, lo, hh = earth.offset_lla(pk.bow_lla[:, 0], pk.bow_lla[:, 1], pk.bow_lla[:, 2], d_n)

    return SimRun(scenario=scenario, seed=seed, truth=truth, imu_t_us=t_us[1:], imu_gyro=gyro,
                  imu_accel=accel, imu_gyro_sat=gerr.saturated, imu_accel_sat=aerr.saturated,
                  imu_temp_c=scenario.imu_temp_c, gyro_errors=gerr, accel_errors=aerr,
                  master_t_us=m_t_us, master_tov_us=m_t_us + scenario.transport.clock_offset_us,
                  master_att=m_att, master_vel=m_vel, master_rate=m_rate,
                  master_true_att=m_true_att, master_true_vel=mk.bow_v_n, master_errors=merr,
                  pos_t_us=p_t_us, pos_lla=np.stack([la, lo, hh], axis=-1))


# --------------------------------------------------------------------------- transport

def _in_dropout(t_s: np.ndarray, dropouts) -> np.ndarray:
    out = np.zeros(t_s.shape, dtype=bool)
    for d in dropouts:
        out |= (t_s >= d.t0_s) & (t_s < d.t0_s + d.duration_s)
    return out


def _stream(send_us: np.ndarray, items, encode, frame_us: float, loss: float, rng, order: int):
    """Frames of one source in arrival order: (arrival_us, order, seq, can_id, data).

    ``send_us`` are the arrival times of each set's first frame (sorted); later frames of a set
    follow ``frame_us`` apart. Frames are held in a heap until no later set can precede them.
    """
    heap: list = []
    seq = 0
    nsets = len(send_us)
    for j in range(nsets):
        base = send_us[j]
        while heap and heap[0][0] <= base:
            yield heapq.heappop(heap)
        frames = encode(items[j])
        lost = rng.random(len(frames)) < loss if loss > 0.0 else None
        for i, (can_id, data) in enumerate(frames):
            if lost is not None and lost[i]:
                continue
            heapq.heappush(heap, (int(base + round(i * frame_us)), order, seq, can_id, bytes(data)))
            seq += 1
    while heap:
        yield heapq.heappop(heap)


def inbound_frames(run: SimRun, codec, seed: int, epoch_us: int = 0) -> Iterator[tuple[int, int, bytes]]:
    """All frames reaching the stern unit, (arrival ship-time us, can_id, data), sorted by arrival.

    ``epoch_us`` shifts the whole run in ship time (arrival times and every time of validity), e.g.
    to the current wall-clock time when the emulators transmit onto a live bus.

    IMU sets leave right after their TOV (bus latency + jitter); master and position sets leave
    ``master.latency_s`` after the measurement, plus bus latency and jitter, except inside the
    master dropouts; every frame may be lost independently. Deterministic in ``seed``.
    """
    tp = run.scenario.transport
    r_imu, r_master, r_pos, r_loss_i, r_loss_m, r_loss_p = _rngs(seed + 0x5EED, 6)
    imu_send = run.imu_t_us + np.round(
        (tp.imu_latency_s + r_imu.uniform(0.0, tp.imu_jitter_s, len(run.imu_t_us))) * 1e6)
    m_delay = run.scenario.master.latency_s + tp.master_bus_latency_s
    m_send = run.master_t_us + np.round(
        (m_delay + r_master.uniform(0.0, tp.master_jitter_s, len(run.master_t_us))) * 1e6)
    # positions are sent just after the master set of the same epoch
    p_send = run.pos_t_us + np.round(
        (m_delay + r_pos.uniform(0.0, tp.master_jitter_s, len(run.pos_t_us))) * 1e6
        + 6 * tp.frame_time_s * 1e6)
    m_keep = ~_in_dropout(run.master_t_us * 1e-6, tp.dropouts)
    p_keep = ~_in_dropout(run.pos_t_us * 1e-6, tp.dropouts)

    def sorted_stream(send, items, keep, encode, rng, order):
        idx = np.flatnonzero(keep)
        idx = idx[np.argsort(send[idx], kind="stable")]
        return _stream(send[idx].astype(np.int64), _Indexed(items, idx), encode,
                       tp.frame_time_s * 1e6, tp.frame_loss, rng, order)

    imu_items = _LazyImu(run)
    enc_imu, enc_master = codec.encode_imu, codec.encode_master
    if epoch_us:
        def enc_imu(s):  # noqa: E306 - shifted copies only when asked for
            return codec.encode_imu(dc_replace(s, tov_us=s.tov_us + epoch_us))

        def enc_master(m):
            return codec.encode_master(dc_replace(m, tov_us=m.tov_us + epoch_us))
    streams = [
        sorted_stream(imu_send, imu_items, np.ones(len(imu_send), bool), enc_imu, r_loss_i, 0),
        sorted_stream(m_send, run.master, m_keep, enc_master, r_loss_m, 1),
        sorted_stream(p_send, run.positions, p_keep, codec.encode_position, r_loss_p, 2),
    ]
    for arr, _o, _s, can_id, data in heapq.merge(*streams):
        yield arr + epoch_us, can_id, data


class _Indexed:
    def __init__(self, items, idx):
        self.items, self.idx = items, idx

    def __getitem__(self, j):
        return self.items[int(self.idx[j])]


class _LazyImu:
    """IMU samples built on access (avoids a 100k-element list when only frames are wanted)."""

    def __init__(self, run: SimRun):
        from firmware_py.frames import ImuSample
        self.cls = ImuSample
        self.run = run
        self.g = run.imu_gyro.tolist()
        self.a = run.imu_accel.tolist()
        self.t = run.imu_t_us.tolist()
        self.gs = run.imu_gyro_sat.tolist()
        self.as_ = run.imu_accel_sat.tolist()

    def __getitem__(self, k):
        return self.cls(tov_us=self.t[k], gyro=tuple(self.g[k]), accel=tuple(self.a[k]),
                        temp_c=self.run.imu_temp_c, gyro_sat=self.gs[k], accel_sat=self.as_[k],
                        fault=False, sample_count=(k + 1) & 31)


# --------------------------------------------------------------------------- writers

TRUTH_COLUMNS: list[tuple[str, str]] = [
    ("t_s", "ship time of the row (IMU sample TOV), s"),
    ("stern_roll_deg", "stern IMU roll in stern-local ENU, deg"),
    ("stern_pitch_deg", "stern IMU pitch, deg"),
    ("stern_heading_deg", "stern IMU heading, deg [0, 360)"),
    ("stern_ve_mps", "stern IMU velocity east, m/s"),
    ("stern_vn_mps", "north"), ("stern_vu_mps", "up"),
    ("stern_lat_deg", "stern IMU latitude, deg"), ("stern_lon_deg", "longitude, deg"),
    ("stern_h_m", "height above WGS-84, m"),
    ("bow_roll_deg", "master body roll, deg"), ("bow_pitch_deg", "pitch"),
    ("bow_heading_deg", "heading"),
    ("bow_ve_mps", "master velocity east"), ("bow_vn_mps", "north"), ("bow_vu_mps", "up"),
    ("bow_lat_deg", "master latitude"), ("bow_lon_deg", "longitude"), ("bow_h_m", "height"),
    ("lever_x_m", "lever arm master -> stern IMU, master body RFU x"), ("lever_y_m", "y"),
    ("lever_z_m", "z"),
    ("mount_x_deg", "mounting rotation vector stern section -> IMU case, x"),
    ("mount_y_deg", "y"), ("mount_z_deg", "z"),
    ("flex_x_arcmin", "flexure rotation vector bow -> stern section (static + dynamic), x"),
    ("flex_y_arcmin", "y"), ("flex_z_arcmin", "z"),
    ("rel_roll_deg", "stern IMU relative to the master body (flexure then mounting) as roll, deg"),
    ("rel_pitch_deg", "pitch"), ("rel_heading_deg", "heading in [-180, 180)"),
    ("gyro_bias_x_dph", "stern gyro bias (turn-on + instability), deg/h, x"),
    ("gyro_bias_y_dph", "y"), ("gyro_bias_z_dph", "z"),
    ("accel_bias_x_mps2", "stern accelerometer bias, m/s^2, x"),
    ("accel_bias_y_mps2", "y"), ("accel_bias_z_mps2", "z"),
]


def truth_table(truth: Truth) -> np.ndarray:
    """The truth as a (N+1, len(TRUTH_COLUMNS)) array in the CSV units."""
    n = len(truth.t_us)
    rd = 180.0 / math.pi
    one = np.ones((n, 1))
    cols = [truth.t_us[:, None] * 1e-6, truth.stern_att * rd, truth.stern_vel,
            truth.stern_lla[:, :2] * rd, truth.stern_lla[:, 2:], truth.bow_att * rd,
            truth.bow_vel, truth.bow_lla[:, :2] * rd, truth.bow_lla[:, 2:],
            one * truth.lever_arm, one * truth.mounting * rd, truth.flexure * rd * 60.0,
            truth.relative_att * rd,
            truth.gyro_bias * rd * 3600.0, truth.accel_bias]
    return np.hstack(cols)


def write_truth(truth: Truth, npz_path: Path, csv_path: Path | None, run: "SimRun | None" = None) -> None:
    extra = {}
    if run is not None:   # master output errors at the master's measurement times
        extra = dict(master_t_us=run.master_t_us, master_tov_us=run.master_tov_us,
                     master_att_err=run.master_errors.att_err,
                     master_vel_err=run.master_errors.vel_err,
                     gyro_turn_on_bias=run.gyro_errors.turn_on_bias,
                     accel_turn_on_bias=run.accel_errors.turn_on_bias,
                     imu_gyro_sat=run.imu_gyro_sat, imu_accel_sat=run.imu_accel_sat)
    np.savez_compressed(
        npz_path, t_us=truth.t_us, stern_att=truth.stern_att, stern_vel=truth.stern_vel,
        stern_lla=truth.stern_lla, bow_att=truth.bow_att, bow_vel=truth.bow_vel,
        bow_lla=truth.bow_lla, lever_arm=truth.lever_arm, mounting=truth.mounting,
        flexure=truth.flexure, relative_att=truth.relative_att, gyro_bias=truth.gyro_bias, accel_bias=truth.accel_bias,
        gyro_matrix=truth.gyro_matrix, accel_matrix=truth.accel_matrix,
        imu_dtheta=truth.imu_dtheta, imu_dv=truth.imu_dv, **extra)
    if csv_path is not None:
        fmt = ["%.6f"] + ["%.9f"] * 9 + ["%.9f"] * 9 + ["%.6f"] * 6 + ["%.6f"] * 3 + ["%.9f"] * 3 + ["%.6g"] * 6
        fmt[7:9] = ["%.10f"] * 2       # lat/lon deg: 1e-10 deg ~ 0.01 mm
        fmt[16:18] = ["%.10f"] * 2
        np.savetxt(csv_path, truth_table(truth), delimiter=",", fmt=fmt,
                   header=",".join(c for c, _ in TRUTH_COLUMNS), comments="")


def write_outputs(run: SimRun, outdir, codec, csv: bool = True, inputs=()) -> dict[str, Path]:
    """bus.log (candump -L), truth.npz (+ truth.csv), scenario.toml in ``outdir`` (created if
    missing); every file appears under its final name only once all are written, and none may be
    one of ``inputs`` (e.g. the scenario TOML the run came from)."""
    from drivers.candump import LogWriter
    from drivers.outfiles import OutputFiles
    outdir = Path(outdir)
    paths = {"bus_log": outdir / "bus.log", "truth_npz": outdir / "truth.npz",
             "scenario": outdir / "scenario.toml"}
    if csv:
        paths["truth_csv"] = outdir / "truth.csv"
    with OutputFiles(inputs=inputs) as outs:
        tmp = {k: outs.path(p) for k, p in paths.items()}
        with LogWriter(str(tmp["bus_log"]), flush_every=0) as writer:
            for t_us, can_id, data in inbound_frames(run, codec, run.seed):
                writer.write(t_us, can_id, data)
        write_truth(run.truth, tmp["truth_npz"], tmp.get("truth_csv"), run)
        header = (f"shipatt simulator scenario {run.scenario.name!r}; reproduce with\n"
                  f"  shipatt sim {paths['scenario'].name} --seed {run.seed} -o DIR")
        text = run.scenario.to_toml(header) + f"\n[run]\nseed = {run.seed}\n"
        tmp["scenario"].write_text(text)
    return paths


def load_scenario(arg: str) -> tuple[Scenario, int | None]:
    """A named scenario, or a TOML file (returns its [run] seed, if any)."""
    if arg in SCENARIOS:
        return get_scenario(arg), None
    p = Path(arg)
    if p.suffix == ".toml" and p.exists():
        import tomllib
        text = p.read_text()
        seed = tomllib.loads(text).get("run", {}).get("seed")
        return Scenario.from_toml(text), seed
    raise ValueError(f"unknown scenario {arg!r}: not a TOML file; named scenarios: "
                     f"{', '.join(SCENARIOS)}")


def _make_codec():
    from firmware_py.codec import Codec
    return Codec.from_file()


def main_sim(argv=None) -> int:
    ap = Parser(prog="shipatt sim", description="Simulate a scenario: bus log, "
                                 "truth and scenario file (see docs/simulator.md).")
    ap.add_argument("scenario", help=f"named scenario ({', '.join(SCENARIOS)}) or a scenario .toml")
    ap.add_argument("--seed", type=int, default=None, help="random seed (default: the file's, or 0)")
    ap.add_argument("-o", "--output", help="output directory (created if missing; required)")
    ap.add_argument("--outdir", dest="output", help=argparse.SUPPRESS)   # old spelling, kept for scripts
    ap.add_argument("--duration", type=float, default=None, help="override duration_s, s (default: the scenario's)")
    ap.add_argument("--imu-grade", default=None, help="override the stern IMU grade (default: the scenario's)")
    ap.add_argument("--no-csv", action="store_true", help="write truth.npz only")
    args = ap.parse_args(argv)
    if args.output is None:
        ap.error("the following arguments are required: -o/--output")
    try:
        sc, file_seed = load_scenario(args.scenario)
        kw = {}
        if args.duration is not None:
            kw["duration_s"] = args.duration
        if args.imu_grade is not None:
            kw["imu_grade"] = args.imu_grade
        if kw:
            sc = sc.with_overrides(**kw)
    except ValueError as e:
        print(f"shipatt sim: {e}", file=sys.stderr)
        return 2
    seed = args.seed if args.seed is not None else (file_seed if file_seed is not None else 0)
    from drivers.outfiles import OutputError, refuse_inputs
    scenario_file = args.scenario if args.scenario not in SCENARIOS else None
    out = Path(args.output)
    try:
        refuse_inputs([out / "bus.log", out / "truth.npz", out / "truth.csv", out / "scenario.toml"],
                      [scenario_file])
    except OutputError as e:
        print(f"shipatt sim: {e}", file=sys.stderr)
        return 2
    run = simulate(sc, seed)
    paths = write_outputs(run, out, _make_codec(), csv=not args.no_csv, inputs=[scenario_file])
    for k, p in paths.items():
        print(f"{k}: {p}")
    return 0


def main_import(argv=None) -> int:
    from tools.sim.importer import main
    return main(argv)
