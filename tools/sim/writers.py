"""Writers: a simulated run as files (bus.log, truth.npz / truth.csv, scenario.toml)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tools.sim.simulation import SimRun, Truth
from tools.sim.transport import inbound_frames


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
