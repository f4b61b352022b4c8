"""One simulated run: exact truth and the sensor outputs (stern IMU, bow master), fully
determined by the seed. The frames on the bus are :mod:`tools.sim.transport`, the files
:mod:`tools.sim.writers`, the command :mod:`tools.sim.run`.

Time base: "ship time" = the stern unit's clock = truth time, integer microseconds from the
start of the run. IMU sample k (k = 1..N) covers [t_{k-1}, t_k] and is stamped t_k; truth row k
is the state at t_k (row 0 = the initial state, no IMU sample). Master outputs are stamped on
the master's clock (ship time + transport.clock_offset_us) at the measurement time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from firmware_py import attitude as att
from firmware_py import earth
from tools.sim.scenarios import Scenario
from tools.sim.sensors import (MasterErrors, TriadErrors, case_temperature_rise, corrupt_imu_widened,
                               corrupt_triad, get_imu_grade, get_widened_grade, master_errors,
                               vibration_increments)
from tools.sim.truth import TwoBodyModel, build_model, imu_increments

# independent random streams per component, so changing e.g. the IMU grade does not change the
# sea motion or the flexure of the same seed
STREAM_MOTION, STREAM_FLEX, STREAM_GYRO, STREAM_ACCEL, STREAM_MASTER, STREAM_POS = range(6)
N_STREAMS = 6
WIDENED_STREAM = 0x51DE         # the widened sensor model's own stream ([seed, this])
VIBRATION_STREAM = 0x71B3       # the hull vibration's phases ([seed, this]): no other draw moves


def spawn_rngs(seed: int, n: int = N_STREAMS):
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
    imu_temp_c: np.ndarray         # (N,) case temperature reported in IMU_TEMP, degC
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
        tc = self.imu_temp_c.tolist()
        for k, t in enumerate(self.imu_t_us.tolist()):
            yield ImuSample(tov_us=t, gyro=tuple(g[k]), accel=tuple(a[k]), temp_c=tc[k],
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
    r_motion, r_flex, r_gyro, r_accel, r_master, r_pos = spawn_rngs(seed)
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
    if scenario.hull_vibration:
        vth, vv = vibration_increments(t, scenario.hull_vibration,
                                       np.random.default_rng([seed, VIBRATION_STREAM]))
        dth, dv = dth + vth, dv + vv
    grade = get_imu_grade(scenario.imu_grade)
    if scenario.sensor_model == "widened":
        # own stream (not r_gyro/r_accel): the datasheet path's draws stay exactly as they were
        r_wide = np.random.default_rng([seed, WIDENED_STREAM])
        rise = case_temperature_rise(t[1:], get_widened_grade(scenario.imu_grade),
                                     scenario.thermal_step)
        (gyro, gerr), (accel, aerr) = corrupt_imu_widened(dth / dt, dv / dt, grade,
                                                          scenario.imu_grade, dt, r_wide,
                                                          temp_rise=rise)
        # the unit reports the case temperature its bias follows, as a real one does
        temp_c = scenario.imu_temp_c + rise
    else:
        gyro, gerr = corrupt_triad(dth / dt, grade.gyro, dt, r_gyro)
        accel, aerr = corrupt_triad(dv / dt, grade.accel, dt, r_accel)
        temp_c = np.full(n, float(scenario.imu_temp_c))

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
                  imu_temp_c=temp_c, gyro_errors=gerr, accel_errors=aerr,
                  master_t_us=m_t_us, master_tov_us=m_t_us + scenario.transport.clock_offset_us,
                  master_att=m_att, master_vel=m_vel, master_rate=m_rate,
                  master_true_att=m_true_att, master_true_vel=mk.bow_v_n, master_errors=merr,
                  pos_t_us=p_t_us, pos_lla=np.stack([la, lo, hh], axis=-1))
