"""Recordings from a simulator the firmware was not written against, fed in the way an integrator
feeds field data: CSV files through ``shipatt import``, then ``shipatt replay`` with the default
configuration and a tape-measured lever arm (tests/test_independent_sim.py).

Kinematics: tests/nav_scenario.Truth (closed-form sinusoidal ship motion, rates by central
differences of the DCM, a lever arm, a mounting rotation and a hull flexure), not tools/sim.
Sensors: a model of their own here, drawn per seed from the preset's data-sheet figures: every
element of each triad's full 3x3 scale/misalignment matrix (so each triad is also turned against
the case, which no filter sees), turn-on biases, white noise. Truth is the IMU case.
"""
from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from firmware_py import attitude as att
from firmware_py import earth
from firmware_py.alignment import ImuNoise
from firmware_py.imu_model import G0
from nav_scenario import Scenario, Truth

DEG = math.pi / 180.0
ARCMIN = DEG / 60.0
IMU_HZ, MASTER_HZ = 200.0, 50.0
MASTER_ATT_SIGMA = 0.005 * DEG
MASTER_VEL_SIGMA = 0.02
TAPE_SIGMA_M = 0.05


@dataclass
class Recording:
    truth: Truth
    bus_log: Path
    config: Path
    case_rotation_deg: np.ndarray   # (roll, pitch, heading) error the gyro triad's turn makes
    master_clock_ppm: float = 0.0   # the master's stamps run this fast against the shared time base


def record(d: Path, seed: int, grade: str, duration_s: float, roll_deg=5.0, pitch_deg=2.0, yaw_deg=1.0,
           heave_m=0.5, speed=8.0, imu_hz: float = IMU_HZ, master_hz: float = MASTER_HZ,
           increments: bool = False, imu: ImuNoise | None = None,
           mounting_deg: tuple | None = None, vibration: tuple = (),
           master_error_deg: tuple = (0.0, 0.0, 0.0), master_sigma_deg: tuple | None = None,
           flexure_scale: float | tuple = 1.0, flexure_wave_arcmin: tuple = (0.0, 0.0, 0.0),
           flexure_wave_lag_deg: float = 90.0, motion_periods_s: tuple | None = None,
           turn: tuple | None = None, imu_gap_s: tuple | None = None,
           master_clock_ppm: float = 0.0) -> Recording:
    """Write ``imu.csv`` (rates, or with ``increments`` angle and velocity increments),
    ``master.csv`` and ``config.toml`` (the tape-measured lever arm) into ``d``; the sensor
    errors are drawn from ``imu``'s figures (default: the ``grade`` preset's); ``mounting_deg``:
    the unit's true mounting (roll, pitch, heading; the configuration always says 0);
    ``vibration``: the hull's lines at the unit, (Hz, velocity amplitude m/s, angle amplitude
    deg) each, on every axis with its own phase (the truth leaves out their thousandths of a
    degree); ``master_error_deg``: the master's own slow attitude error (roll, pitch, heading),
    constant over the run, on top of its white noise; ``master_sigma_deg``: the (roll/pitch,
    heading) 1-sigma the master reports with every row (MASTER.csv's rp_sigma,heading_sigma;
    None: no columns, the importer's defaults); ``flexure_scale``: the hull's dynamic flexure
    between master and unit, times its default 1/1.5/0.5 arcmin (one factor, or one per axis);
    ``flexure_wave_arcmin``: wave-driven bending on top, a sinusoid per axis at the period of the
    motion driving it (x pitch, y roll, z yaw), ``flexure_wave_lag_deg`` behind it
    (nav_scenario.Scenario.flex_wave); ``motion_periods_s``: the (roll, pitch) periods in s
    (None: the scenario's 9 and 6 s); ``turn``: a course change (degrees, start s, duration s),
    nav_scenario.Scenario.turn (None: a straight course); ``imu_gap_s``: (start, end) s, the IMU
    rows in between left out (samples lost on the bus); ``master_clock_ppm``: the master's clock
    runs this much fast (ppm) against the shared time base that the IMU keeps, so its stamps
    (MASTER.csv's t) walk away from the instants they describe while its sets still arrive on
    time (:func:`imported` moves their arrivals back)."""
    imu = imu if imu is not None else getattr(ImuNoise, grade)()     # the figures the draws use
    sc = Scenario(duration=duration_s + 2.0, roll_amp=roll_deg * DEG, pitch_amp=pitch_deg * DEG,
                  yaw_amp=yaw_deg * DEG, heave_amp=heave_m, speed=speed, imu=imu, seed=seed,
                  flex_static=(2 * ARCMIN, 0.5 * ARCMIN, 1 * ARCMIN),
                  flex_sigma=tuple(k * f for k, f in zip(np.broadcast_to(flexure_scale, 3),
                                                         (1 * ARCMIN, 1.5 * ARCMIN, 0.5 * ARCMIN))),
                  flex_wave=tuple(a * ARCMIN for a in flexure_wave_arcmin),
                  flex_wave_lag_deg=flexure_wave_lag_deg,
                  **({} if mounting_deg is None else {"mounting": tuple(m * DEG for m in mounting_deg)}),
                  **({} if motion_periods_s is None else dict(zip(("roll_period", "pitch_period"),
                                                                   motion_periods_s))),
                  **({} if turn is None else dict(turn=turn[0] * DEG, turn_start=turn[1],
                                                  turn_duration=turn[2])))
    tr = Truth(sc)
    rng = np.random.default_rng([seed, 4242])
    dt = 1.0 / imu_hz
    t = np.arange(1, int(duration_s * imu_hz) + 1) * dt
    w, f = tr.mean_imu(t, dt)
    vib_rng = np.random.default_rng([seed, 991])
    for hz, vel, ang in vibration:      # mean rate and specific force over each sample interval
        om = 2 * math.pi * hz
        ph = vib_rng.uniform(0.0, 2 * math.pi, (2, 3))
        edges = np.r_[t[0] - dt, t][:, None]
        w = w + math.radians(ang) * np.diff(np.sin(om * edges + ph[0]), axis=0) / dt
        f = f + vel * np.diff(np.sin(om * edges + ph[1]), axis=0) / dt

    def triad(scale, misalign):
        m = np.eye(3) + np.diag(rng.normal(0.0, scale, 3))
        off = rng.normal(0.0, misalign, (3, 3))
        np.fill_diagonal(off, 0.0)
        return m + off

    mg = triad(imu.gyro_scale_sigma, imu.gyro_misalign_sigma)
    ma = triad(imu.accel_scale_sigma, imu.accel_misalign_sigma)
    gyro = w @ mg.T + rng.normal(0.0, imu.gyro_bias_sigma, 3) + rng.normal(0.0, imu.gyro_arw / math.sqrt(dt), w.shape)
    acc = f @ ma.T + rng.normal(0.0, imu.accel_bias_sigma, 3) + rng.normal(0.0, imu.accel_vrw / math.sqrt(dt), f.shape)
    d.mkdir(parents=True, exist_ok=True)
    k = dt if increments else 1.0
    with open(d / "imu.csv", "w") as fh:
        fh.write("t,dthx,dthy,dthz,dvx,dvy,dvz\n" if increments else "t,gx,gy,gz,ax,ay,az\n")
        for i in range(len(t)):
            if imu_gap_s is not None and imu_gap_s[0] <= t[i] < imu_gap_s[1]:
                continue
            fh.write("%.6f,%.9e,%.9e,%.9e,%.9e,%.9e,%.9e\n" % (t[i], *(gyro[i] * k), *(acc[i] * k)))
    tm = np.arange(0, int(duration_s * master_hz) + 1) / master_hz
    c = tr.c_nm(tm)
    roll, pitch, heading = att.dcm_to_euler(c)
    v = tr.v_m(tm)
    w_m = tr.w_nm_m(tm) + np.einsum("nji,j->ni", c, earth.rate_n(sc.lat))
    rm, rn = earth.principal_radii(sc.lat, 0.0)
    lat = np.degrees(sc.lat + np.cumsum(np.r_[0.0, v[1:, 1]]) / master_hz / rm)
    lon = np.degrees(sc.lon + np.cumsum(np.r_[0.0, v[1:, 0]]) / master_hz / (rn * math.cos(sc.lat)))
    h = tr.heave(tm)
    slow = np.radians(master_error_deg)
    sig_cols = "" if master_sigma_deg is None else ",rp_sigma,heading_sigma"
    sig_vals = "" if master_sigma_deg is None else ",%.3f,%.3f" % tuple(master_sigma_deg)
    with open(d / "master.csv", "w") as fh:
        fh.write("t,roll,pitch,heading,ve,vn,vu,lat,lon,h,wx,wy,wz" + sig_cols + "\n")
        for i in range(len(tm)):
            e = rng.normal(0.0, MASTER_ATT_SIGMA, 3) + slow
            fh.write("%.6f,%.8f,%.8f,%.8f,%.5f,%.5f,%.5f,%.9f,%.9f,%.3f,%.9e,%.9e,%.9e" % (
                tm[i] * (1.0 + master_clock_ppm * 1e-6), math.degrees(roll[i] + e[0]), math.degrees(pitch[i] + e[1]),
                math.degrees(heading[i] + e[2]) % 360.0, *(v[i] + rng.normal(0.0, MASTER_VEL_SIGMA, 3)),
                lat[i], lon[i], h[i], *w_m[i]) + sig_vals + "\n")
    tape = np.array(sc.lever) + rng.normal(0.0, TAPE_SIGMA_M, 3)
    (d / "config.toml").write_text("[alignment]\nlever_arm_m = [%.3f, %.3f, %.3f]\n" % tuple(tape))
    a = 0.5 * (mg - mg.T)       # the triad turned by -a against the case (bench.sigma_budget)
    return Recording(tr, d / "bus.log", d / "config.toml", np.degrees([-a[0, 2], -a[2, 1], a[1, 0]]),
                     master_clock_ppm)


def quiet_uncalibrated(noise_grade: str) -> ImuNoise:
    """A quiet but uncalibrated part (a modern consumer IMU of the ICM-42688 kind): the white noise
    and in-run instability of ``noise_grade``, the turn-on errors of the issue's consumer field
    case (10 mg, 3000 ppm, 0.3 deg per misalignment element) and 0.5 deg/s gyro biases. The grade
    identification reads it as ``noise_grade`` (firmware_py/grade_check.py)."""
    q, c = getattr(ImuNoise, noise_grade)(), ImuNoise.consumer()
    return replace(c, gyro_arw=q.gyro_arw, accel_vrw=q.accel_vrw,
                   gyro_bias_instability=q.gyro_bias_instability,
                   accel_bias_instability=q.accel_bias_instability,
                   gyro_bias_sigma=0.5 * DEG, accel_bias_sigma=10e-3 * G0, accel_scale_sigma=3e-3,
                   gyro_scale_sigma=3e-3, accel_misalign_sigma=0.3 * DEG, gyro_misalign_sigma=0.3 * DEG)


def shipatt(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "tools.cli", *args], check=True, capture_output=True, text=True)


def import_and_replay(rec: Recording, master_latency_us: int = 10_000) -> Path:
    d = rec.bus_log.parent
    imported(rec, master_latency_us)
    out = d / "out.log"
    shipatt("replay", str(rec.bus_log), "-o", str(out), "--config", str(rec.config))
    return out


def imported(rec: Recording, master_latency_us: int = 10_000) -> Path:
    """``shipatt import`` of the recording's CSV files: the bus log."""
    d = rec.bus_log.parent
    shipatt("import", str(d / "imu.csv"), str(d / "master.csv"), "-o", str(rec.bus_log),
            "--master-latency-us", str(master_latency_us))
    if rec.master_clock_ppm:
        _arrive_on_time(rec.bus_log, rec.master_clock_ppm * 1e-6)
    return rec.bus_log


def _arrive_on_time(log: Path, rate: float) -> None:
    """The importer sends each row at its stamp plus the latency; a master whose stamps run
    ``rate`` fast is still heard on time: its sets (every frame the IMU does not send) move back
    by the stamp's excess (to within the latency times ``rate``, under a microsecond)."""
    from drivers.candump import format_line, read_log
    from firmware_py.codec import Codec
    from tools.sim.harness import imu_ids

    imu = imu_ids(Codec.from_file())
    frames = [f if f.can_id in imu else replace(f, t_us=f.t_us - round(f.t_us * rate / (1.0 + rate)))
              for f in read_log(log)]
    frames.sort(key=lambda f: f.t_us)          # stable: a set's frames keep their order
    log.write_text("".join(format_line(f) + "\n" for f in frames))


def replay_in_process(rec: Recording) -> tuple[list, object]:
    """The imported bus log replayed by a Firmware of this process with the recording's
    configuration (a test may patch the firmware first): (the unit's frames, the firmware)."""
    from drivers.candump import read_log
    from drivers.firmware_host import replay
    from firmware_py.codec import Codec
    from firmware_py.config import parse_config
    from bench.common import Frame
    from firmware_py.loop import Firmware

    cfg = parse_config(rec.config.read_text(), str(rec.config))
    fw = Firmware(cfg, Codec.from_file())
    out: list = []
    replay(fw, list(read_log(imported(rec))), int(round(1e6 / cfg.rates.loop_hz)),
           lambda t, cid, data: out.append(Frame(t, cid, data)))
    return out, fw


def scored(rec: Recording, out_log: Path, converge_s: float):
    """(error (N,3) deg, reported sigma (N,3) deg, valid fraction) of the valid outputs after
    ``converge_s``, against the truth at STERN_TIME's time of validity."""
    from drivers.candump import read_rx
    return scored_frames(rec, read_rx(out_log), converge_s)


def scored_frames(rec: Recording, frames, converge_s: float):
    """:func:`scored` of the unit's frames (objects with ``t_us``, ``can_id``, ``data``)."""
    tov, e, sig, valid = series(rec, frames)
    use = valid & (tov > converge_s)
    return e[use], sig[use], float(valid.mean())


def series(rec: Recording, frames):
    """Every output of the unit's frames: (time of validity (N,) s, error (N,3) deg, reported
    sigma (N,3) deg, ATT_VALID (N,)), the error against the truth at the time of validity."""
    from firmware_py.codec import Codec
    from tools.evaluate import attitude_errors
    from tools.listen import Receiver

    rx = Receiver(Codec.from_file())
    for fr in frames:
        rx.on_frame(fr.t_us, fr.can_id, fr.data)
    outs = [o for _, o in rx.outputs]
    tov = np.array([o.tov_us for o in outs]) / 1e6
    valid = np.array([o.att_valid for o in outs])
    r, p, h = att.dcm_to_euler(rec.truth.c_ns(tov))
    e = np.degrees(attitude_errors([o.roll for o in outs], [o.pitch for o in outs],
                                   [o.heading for o in outs], r, p, h))
    t_acc = np.array([t for t, _ in rx.accuracy]) / 1e6
    sg = np.degrees([(a.roll_sigma, a.pitch_sigma, a.heading_sigma) for _, a in rx.accuracy])
    sig = np.stack([np.interp(tov, t_acc, sg[:, i]) for i in range(3)], axis=1)
    return tov, e, sig, valid

