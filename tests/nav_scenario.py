"""Small ship scenario for transfer-alignment tests (truth, stern IMU, master), seeded.

Master (bow) attitude and velocity are closed-form sinusoids; the stern unit sits at lever arm r
(master body frame) with a mounting rotation and an optional sinusoidal hull flexure;
the stern IMU is derived from the stern attitude/velocity (rates by central differences of the
closed-form DCM, accurate to ~1e-10 rad/s) plus white noise and constant biases. The master
reports with a true delay ``delay_s`` (values from ``tov - delay``). Not the product simulator
(tools/sim); just enough truth for the filter tests.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_py import attitude as att
from firmware_py import earth
from firmware_py.alignment import AlignmentConfig, ImuNoise, MasterMeasurement, TransferAlignment
from nav_truth import Sinusoids

DEG = math.pi / 180.0


@dataclass
class Scenario:
    duration: float = 60.0
    imu_hz: float = 200.0
    master_hz: float = 50.0
    roll_amp: float = 10 * DEG
    roll_period: float = 9.0
    pitch_amp: float = 3 * DEG
    pitch_period: float = 6.0
    yaw_amp: float = 2 * DEG
    yaw_period: float = 12.0
    heading0: float = 60 * DEG
    speed: float = 5.0
    heave_amp: float = 0.5
    lever: tuple = (0.5, -24.0, 1.0)
    mounting: tuple = (0.4 * DEG, -0.3 * DEG, 0.6 * DEG)
    flex_static: tuple = (0.0, 0.0, 0.0)       # rad, static hull bend (rotation vector)
    flex_sigma: tuple = (0.0, 0.0, 0.0)        # rad, dynamic part: 2nd-order Markov per axis
    flex_tau: tuple = (8.0, 8.0, 12.0)         # s (beta = 2.146 / tau)
    # rad, wave-driven bending: amplitude of a sinusoid per axis at the encounter period of the
    # motion that drives it (x: sagging/hogging with the pitch, y: torsion with the roll, z: with
    # the yaw), ``flex_wave_lag_deg`` behind it; not the Markov process the filter models
    flex_wave: tuple = (0.0, 0.0, 0.0)
    flex_wave_lag_deg: float = 90.0
    delay_s: float = 0.0                       # master values describe tov - delay_s
    latency_s: float = 0.02                    # master set arrives this long after its tov
    imu: ImuNoise = field(default_factory=ImuNoise.adis16470)
    gyro_bias: tuple | None = None             # None: drawn from imu.gyro_bias_sigma
    accel_bias: tuple | None = None
    gyro_scale: tuple | None = None            # truth s_x..s_z, m_xy, m_xz, m_yz; None: drawn
    accel_scale: tuple | None = None           # the same for the accelerometers; None: ideal
    master_vel_sigma: float = 0.02
    master_att_sigma: float = 0.005 * DEG
    noisy_master_window: tuple | None = None   # (t0, t1, factor): master noise raised
    lat: float = 45 * DEG
    lon: float = 10 * DEG
    seed: int = 1
    # a course change: the heading and the velocity's direction turn by ``turn`` rad, starting at
    # ``turn_start`` s, over ``turn_duration`` s (a half-cosine ramp: the rate of turn rises and
    # falls smoothly, peak turn * pi / (2 duration)); the yaw oscillation rides on top
    turn: float = 0.0
    turn_start: float = 0.0
    turn_duration: float = 60.0

    def motion(self):
        om = lambda p: 2 * math.pi / p
        if self.roll_amp == 0 and self.pitch_amp == 0 and self.yaw_amp == 0:
            z = Sinusoids(0.0, [])
            return z, z, Sinusoids(self.heading0, []), z
        roll = Sinusoids(0.0, [(self.roll_amp, om(self.roll_period), 0.3)])
        pitch = Sinusoids(0.0, [(self.pitch_amp, om(self.pitch_period), 1.1)])
        yaw = Sinusoids(self.heading0, [(self.yaw_amp, om(self.yaw_period), 0.0)])
        heave = Sinusoids(0.0, [(self.heave_amp, om(self.pitch_period * 1.3), 0.5)])
        return roll, pitch, yaw, heave


class CourseChange:
    """The heading offset of :attr:`Scenario.turn` at times t (rad)."""

    def __init__(self, turn: float, start: float, duration: float):
        self.turn, self.start, self.duration = turn, start, duration

    def __call__(self, t):
        u = np.clip((np.asarray(t, dtype=float) - self.start) / self.duration, 0.0, 1.0)
        return self.turn * 0.5 * (1.0 - np.cos(math.pi * u))


class Truth:
    def __init__(self, sc: Scenario):
        self.sc = sc
        self.roll, self.pitch, yaw, self.heave = sc.motion()
        # no turn: the closed-form yaw itself (so the recordings without one stay the same)
        self.course = CourseChange(sc.turn, sc.turn_start, sc.turn_duration) if sc.turn else None
        self.yaw = yaw if self.course is None else (lambda t: yaw(t) + self.course(t))
        self.c_mount = att.euler_to_dcm(*sc.mounting)
        self.r = np.array(sc.lever, dtype=float)
        self._flex = (self._flex_path(sc) if any(sc.flex_sigma) or any(sc.flex_static)
                      or any(sc.flex_wave) else None)

    @staticmethod
    def _flex_path(sc):
        """Seeded 2nd-order Markov sample path (exact discretization), cubic-spline smooth."""
        from scipy.interpolate import CubicSpline
        from firmware_py.error_model import van_loan
        rng = np.random.default_rng(sc.seed + 1000)
        dt = 0.02
        t = np.arange(-1.0, sc.duration + 1.0, dt)
        th = np.zeros((len(t), 3))
        for k in range(3):
            b, sg = 2.146 / sc.flex_tau[k], sc.flex_sigma[k]
            if sg == 0.0:
                continue
            phi, qd = van_loan(np.array([[0, 1.0], [-b * b, -2 * b]]),
                               np.array([[0, 0], [0, 4 * b ** 3 * sg * sg]]), dt)
            chol = np.linalg.cholesky(0.5 * (qd + qd.T) + 1e-30 * np.eye(2))
            x = np.array([rng.normal(0, sg), rng.normal(0, sg * b)])
            for i in range(len(t)):
                th[i, k] = x[0]
                x = phi @ x + chol @ rng.normal(size=2)
        for k, (period, phase) in enumerate(((sc.pitch_period, 1.1), (sc.roll_period, 0.3),
                                             (sc.yaw_period, 0.0))):
            if sc.flex_wave[k]:
                th[:, k] += sc.flex_wave[k] * np.sin(2 * math.pi / period * t + phase
                                                   - math.radians(sc.flex_wave_lag_deg))
        return CubicSpline(t, th + np.array(sc.flex_static), axis=0)

    def c_nm(self, t):
        return att.euler_to_dcm(self.roll(t), self.pitch(t), self.yaw(t))

    def v_m(self, t):
        t = np.asarray(t, dtype=float)
        h = self.sc.heading0
        if self.course is not None:     # the velocity follows the course, not the yaw oscillation
            h = h + self.course(t)
            ve, vn = self.sc.speed * np.sin(h), self.sc.speed * np.cos(h)
        else:
            ve = np.full(t.shape, self.sc.speed * math.sin(h))
            vn = np.full(t.shape, self.sc.speed * math.cos(h))
        return np.stack([ve, vn, self.heave(t, 1)], axis=-1)

    def flex(self, t):
        t = np.asarray(t, dtype=float)
        if self._flex is None:
            return np.zeros(t.shape + (3,))
        return self._flex(t)

    def c_flex(self, t):
        return att.rotvec_to_dcm(self.flex(t))

    def c_ns(self, t):
        return self.c_nm(t) @ self.c_mount @ self.c_flex(t)

    @staticmethod
    def _rate(cfun, t, h=1e-5):
        c0 = cfun(t)
        dc = (cfun(t + h) - cfun(t - h)) / (2 * h)
        w = np.swapaxes(c0, -1, -2) @ dc
        return np.stack([w[..., 2, 1], w[..., 0, 2], w[..., 1, 0]], -1)

    def w_nm_m(self, t):
        return self._rate(self.c_nm, t)

    def v_s(self, t):
        lv = np.einsum("...ij,...j->...i", self.c_nm(t), np.cross(self.w_nm_m(t), self.r))
        return self.v_m(t) + lv

    def mean_imu(self, t_end, dt):
        """Ideal stern (w_ib^s, f^s) averaged over each interval of ``dt`` ending at ``t_end``
        (2-point Gauss quadrature): what an IMU reports for the interval."""
        g = 0.5 / math.sqrt(3.0)
        w1, f1 = self.imu(t_end - dt * (0.5 - g))
        w2, f2 = self.imu(t_end - dt * (0.5 + g))
        return 0.5 * (w1 + w2), 0.5 * (f1 + f2)

    def imu(self, t):
        """Ideal stern (w_ib^s, f^s) at times t (stationary Earth-rate terms at fixed lat)."""
        lat = self.sc.lat
        w_s = self._rate(self.c_ns, t)
        c = self.c_ns(t)
        ct = np.swapaxes(c, -1, -2)
        v = self.v_s(t)
        h = 1e-4
        a = (self.v_s(t + h) - self.v_s(t - h)) / (2 * h)
        w_ie = earth.rate_n(lat)
        w_en = earth.transport_rate_n(lat, 0.0, v)
        w_ib = w_s + np.einsum("...ij,...j->...i", ct, w_ie + w_en)
        f_n = a - earth.gravity_n(lat, 0.0) + np.cross(2 * w_ie + w_en, v)
        return w_ib, np.einsum("...ij,...j->...i", ct, f_n)


@dataclass
class RunLog:
    t: np.ndarray
    att_err: np.ndarray        # (k, 3) stern attitude error, nav-frame rotation vector, rad
    euler_err: np.ndarray      # (k, 3) roll, pitch, heading error, rad
    phi_cov: np.ndarray        # (k, 3, 3)
    nis_vel: np.ndarray
    nis_att: np.ndarray
    pd_ok: np.ndarray
    r_ratio: np.ndarray        # (k, 6) adapted R / nominal per update
    ta: TransferAlignment


def run(sc: Scenario, cfg: AlignmentConfig | None = None, record_every: int = 1) -> RunLog:
    rng = np.random.default_rng(sc.seed)
    truth = Truth(sc)
    imu = sc.imu
    cfg = cfg or AlignmentConfig(imu=imu, lever_arm=(0.0, -24.0, 0.0))
    bg = np.array(sc.gyro_bias) if sc.gyro_bias is not None else rng.normal(0, imu.gyro_bias_sigma, 3)
    ba = np.array(sc.accel_bias) if sc.accel_bias is not None else rng.normal(0, imu.accel_bias_sigma, 3)
    dt = 1.0 / sc.imu_hz
    t_imu = np.arange(1, int(sc.duration * sc.imu_hz) + 1) * dt
    w_true, f_true = truth.mean_imu(t_imu, dt)
    if sc.gyro_scale is not None:
        gsc = sc.gyro_scale
    else:   # drawn from the grade's sigmas like real parts (a separate stream: same noise)
        r2 = np.random.default_rng(sc.seed + 2000)
        gsc = tuple(r2.normal(0, imu.gyro_scale_sigma, 3)) + tuple(r2.normal(0, imu.gyro_misalign_sigma, 3))
    sx, sy, sz, mxy, mxz, myz = gsc
    S = np.array([[sx, mxy, mxz], [mxy, sy, myz], [mxz, myz, sz]])
    gyro = w_true + w_true @ S.T + bg + rng.normal(0, imu.gyro_arw / math.sqrt(dt), w_true.shape)
    if sc.accel_scale is not None:
        sx, sy, sz, mxy, mxz, myz = sc.accel_scale
        f_true = f_true + f_true @ np.array([[sx, mxy, mxz], [mxy, sy, myz], [mxz, myz, sz]]).T
    acc = f_true + ba + rng.normal(0, imu.accel_vrw / math.sqrt(dt), f_true.shape)

    dtm = 1.0 / sc.master_hz
    t_m = np.arange(0, int(sc.duration * sc.master_hz) + 1) * dtm
    t_val = t_m - sc.delay_s                         # instant the master values describe
    c_m = truth.c_nm(t_val)
    r_m, p_m, h_m = att.dcm_to_euler(c_m)
    v_m = truth.v_m(t_val)
    w_m = truth.w_nm_m(t_val) + np.einsum("nji,j->ni", c_m, earth.rate_n(sc.lat))
    scale = np.ones(len(t_m))
    if sc.noisy_master_window is not None:
        a, b, k = sc.noisy_master_window
        scale[(t_m >= a) & (t_m < b)] = k
    sa = sc.master_att_sigma * scale
    r_m = r_m + rng.normal(0, 1, len(t_m)) * sa
    p_m = p_m + rng.normal(0, 1, len(t_m)) * sa
    h_m = h_m + rng.normal(0, 1, len(t_m)) * sa
    v_m = v_m + rng.normal(0, 1, v_m.shape) * (sc.master_vel_sigma * scale)[:, None]
    masters = [MasterMeasurement(int(round(t_m[i] * 1e6)), tuple(v_m[i]), float(r_m[i]),
                                 float(p_m[i]), float(h_m[i]), tuple(w_m[i]))
               for i in range(len(t_m))]

    ta = TransferAlignment(cfg)
    ta.start(0, masters[0], sc.lat, sc.lon, 0.0)
    latency_us = int(round(sc.latency_s * 1e6))      # transport: master older than the stern
    ts, errs, eul, covs, nv, na, pd, rr = [], [], [], [], [], [], [], []
    j = 1
    n_rec = 0
    for k in range(len(t_imu)):
        tu = int(round(t_imu[k] * 1e6))
        ta.on_imu(tu, tuple(gyro[k]), tuple(acc[k]))
        while j < len(masters) and masters[j].tov_us + latency_us <= tu:
            res = ta.on_master(masters[j])
            j += 1
            if res is not None:
                n_rec += 1
                if n_rec % record_every:
                    continue
                q, _ = ta.stern_state()
                c_est = att.quat_to_dcm(np.array(q))
                c_true = truth.c_ns(t_imu[k])
                ts.append(t_imu[k])
                errs.append(att.attitude_difference(c_est, c_true))
                er = att.euler_error(*att.dcm_to_euler(c_est), *att.dcm_to_euler(c_true))
                eul.append([float(x) for x in er])
                L = ta.layout
                covs.append(ta.kf.P[L.phi, L.phi].copy())
                nv.append(res.nis_vel)
                na.append(res.nis_att)
                pd.append(res.healthy)
                rr.append(res.r_ratio)
    return RunLog(np.array(ts), np.array(errs), np.array(eul), np.array(covs), np.array(nv),
                  np.array(na), np.array(pd), np.array(rr), ta)
