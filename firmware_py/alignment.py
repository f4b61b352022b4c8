"""Transfer alignment of the stern MEMS strapdown to the bow master INS.

Data flow (all times are integers in microseconds on one time base, supplied as data):

* :meth:`TransferAlignment.on_imu` integrates each stern IMU sample (mean rate and specific force
  over the interval ending at ``t_us``; irregular intervals) with the bias estimates removed, and
  keeps a short history of the stern solution (attitude, velocity, rate) for interpolation;
* :meth:`TransferAlignment.on_master` runs one filter step every ``update_period_s`` of master
  time of validity. Master sets arriving in between are **skipped** (not averaged: averaging
  would blur the time of validity under ship motion, and the master noise is already small).
  The step compares the stern solution interpolated to ``tov - tau_hat`` with the master
  (velocity with lever-arm compensation, attitude through the mounting), so master data older
  than the newest stern sample is handled exactly; the covariance is propagated to that instant;
* after each update the estimated dV, phi, eps, nabla (and lever arm, mounting, delay) are fed back
  into the mechanization / parameter estimates and zeroed in the state (closed loop). The flexure
  states are zero-mean stochastic states and stay in the filter. The corrected stern attitude is
  the stern mechanization's own attitude.

Modelling choices beyond the paper (details in the code comments):

* the mounting/flexure columns of H use ``C_nm C_ms(initial)`` (first-estimate Jacobian): with
  the estimate in it, the unobservable phi/mu direction would leak false information;
* the gyro/accelerometer bias states carry the residual turn-on bias (constant) plus the Markov
  instability, so the filter's Markov tau is at least ``bias_model_tau_s`` (3600 s) with the
  sigma scaled to keep the IMU's random-walk rate 2 sigma^2 / tau;
* gyro scale factors and symmetric misalignment (6 random constants, ``estimate_gyro_scale``):
  under ship roll they make attitude errors that a bias-only model pushes into the mounting
  estimate (0.07 deg of roll error in the simulator's sea state 5 without them, 0.01 with);
  the step's mean body rate and specific force come from cumulative sums stored with the stern
  history, so F describes exactly the interval between two comparison instants;
* accelerometer scale factors and symmetric misalignment (6 random constants,
  ``estimate_accel_scale``, on in the firmware configuration): the stern's specific-force swings
  (roll: +-1.7 m/s^2 on x; pitch x lever arm: +-1.4 m/s^2 on z) times 0.3 % / 0.1 deg are errors
  correlated with the motion that separates tilt from accelerometer bias; a bias-only model
  settles on a wrong tilt (ADIS16470, sea state 5: pitch -0.063 deg, heading -0.034 deg mean
  error, pitch inside its 3 sigma 62 % of the time; with them -0.017 / +0.002 deg, 100 %);
* the P0 of phi is correlated with mu and the flexure angle (the coarse attitude *is* master x
  configured mounting, so its error is C_ns (mu + theta)).

Health: every step checks the covariance for symmetry and positive definiteness (Cholesky), the
state for NaN/inf and the corrections for plausibility (bounds from the configured sigmas). A
failure is a *safe restart*: the parameters (biases, lever arm, mounting, delay) go back to their
start values (configuration or loaded calibration), attitude and velocity are coarse-aligned on
the current master set and P is re-initialized; ``healthy`` is False for that step and
``last_fault`` says why. Nothing raises out of the per-sample methods.

Cost (pure Python, this machine): ``on_imu`` ~4.5 us, a filter step (predict + update, 31
states) ~0.25 ms, ``attitude_at`` ~1.5 us, ``attitude_sigma`` cached per step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from math import radians

import numpy as np

from . import adaptive_noise, consistency, kalman
from . import measurements as meas
from .error_model import ErrorModel, ModelParams, StateLayout
from .strapdown import (Strapdown, euler2q, gravity, q2euler, qconj, qmul, qnlerp, qnormalize, qrot,
                        qrot_t, rv2q)

_DEG_H = math.pi / 180.0 / 3600.0          # deg/h -> rad/s
_ARW = math.pi / 180.0 / 60.0              # deg/sqrt(h) -> rad/sqrt(s)
_VRW = 1.0 / 60.0                          # m/s/sqrt(h) -> m/s/sqrt(s)
_UG = 9.80665e-6                           # micro-g -> m/s^2


@dataclass(frozen=True)
class ImuNoise:
    """Stern IMU error parameters (SI units)."""
    gyro_arw: float                 # rad/sqrt(s)
    accel_vrw: float                # m/s/sqrt(s)
    gyro_bias_instability: float    # rad/s (used as the Markov steady-state sigma)
    gyro_tau: float                 # s
    accel_bias_instability: float   # m/s^2
    accel_tau: float                # s
    gyro_bias_sigma: float          # rad/s, initial (turn-on) bias uncertainty
    accel_bias_sigma: float         # m/s^2, initial bias uncertainty
    gyro_scale_sigma: float = 1e-3          # scale-factor error, fraction
    gyro_misalign_sigma: float = radians(0.05)   # symmetric axis misalignment, rad
    accel_scale_sigma: float = 1e-3              # accelerometer scale-factor error, fraction
    accel_misalign_sigma: float = radians(0.035)  # accelerometer symmetric misalignment, rad

    def __post_init__(self):
        for k in ("gyro_arw", "accel_vrw", "gyro_bias_instability", "accel_bias_instability",
                  "gyro_bias_sigma", "accel_bias_sigma", "gyro_scale_sigma",
                  "gyro_misalign_sigma", "accel_scale_sigma", "accel_misalign_sigma"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"ImuNoise.{k} must be finite and >= 0, got {v!r}")
        for k in ("gyro_tau", "accel_tau"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ImuNoise.{k} must be finite and > 0 s, got {v!r}")

    # Datasheet typicals (in-run bias stability, ARW, VRW; Analog Devices ADIS16465/ADIS16470
    # data sheets). Turn-on sigmas and correlation times are assumptions, the same as the
    # scenario simulator's (tools/sim/sensors.py) so the filter is tuned for what is simulated.
    @classmethod
    def adis16465(cls) -> "ImuNoise":
        return cls(0.15 * _ARW, 0.012 * _VRW, 2.0 * _DEG_H, 300.0, 3.6 * _UG, 300.0,
                   radians(0.05), 2e-3 * 9.80665, 1e-3, radians(0.05),
                   accel_scale_sigma=1e-3, accel_misalign_sigma=radians(0.035))

    @classmethod
    def adis16470(cls) -> "ImuNoise":
        return cls(0.34 * _ARW, 0.037 * _VRW, 8.0 * _DEG_H, 300.0, 13.0 * _UG, 300.0,
                   radians(0.2), 5e-3 * 9.80665, 3e-3, radians(0.1),
                   accel_scale_sigma=3e-3, accel_misalign_sigma=radians(0.1))

    @classmethod
    def consumer(cls) -> "ImuNoise":
        # generic consumer MEMS (assumed values)
        return cls(0.8 * _ARW, 0.1 * _VRW, 20.0 * _DEG_H, 100.0, 100.0 * _UG, 100.0,
                   radians(1.0), 30e-3 * 9.80665, 1e-2, radians(0.5),
                   accel_scale_sigma=1e-2, accel_misalign_sigma=radians(0.5))


def _default_imu() -> ImuNoise:
    return ImuNoise.adis16470()


@dataclass
class AlignmentConfig:
    filter: str = "robust"                 # "robust" | "paper" | "kf"
    h_variant: str = "full"                # "full" (lever-arm column) | "paper" (literal eq. (8))
    rate_source: str = "master"            # angular rate for lever-arm compensation
    lever_arm: tuple = (0.0, -24.0, 0.0)   # initial r, master body frame RFU, m
    lever_arm_sigma: float = 1.0           # m
    mounting: tuple = (0.0, 0.0, 0.0)      # stern w.r.t. master body (roll, pitch, heading), rad
    mounting_sigma: float = radians(1.0)
    estimate_lever_arm: bool = True
    estimate_mounting: bool = True
    estimate_delay: bool = True
    estimate_flexure: bool = True
    estimate_gyro_scale: bool = True       # gyro scale factors + misalignment (6 states)
    # accelerometer scale factors + misalignment (6 states). Off here (a bias-only accelerometer,
    # right for an ideal-scale sensor and a little faster to converge); the firmware configuration
    # (config.AlignmentSection) turns it on: with the ADIS parts' 0.1-0.3 % / 0.1 deg it removes a
    # steady tilt error the bias-only model makes and claims is right
    estimate_accel_scale: bool = False
    update_period_s: float = 0.1           # filter step; master sets in between are skipped
    velocity_matching: bool = True         # False: attitude matching only (velocity rows carry
                                           # no information: R_vel = 1e8 m^2/s^2), for studies
    imu: ImuNoise = field(default_factory=_default_imu)
    master_vel_sigma: float = 0.02         # m/s, per axis
    master_att_sigma: float = radians(0.005)       # roll/pitch, rad
    master_heading_sigma: float = radians(0.005)   # rad
    delay: float = 0.0                     # initial master delay estimate, s
    delay_sigma: float = 0.02              # s
    flexure_sigma: float = radians(1.5 / 60.0)  # rad, per axis (dynamic part)
    flexure_beta: float = 2.146 / 8.0      # rad/s (correlation time ~8 s)
    init_vel_sigma: float = 0.1            # m/s, beyond the lever-arm uncertainty
    bias_model_tau_s: float = 3600.0       # filter's Markov tau for eps/nabla (>= the IMU's)
    sage_husa_b: float = 0.98              # fading factor b (paper and robust)
    sage_husa_k0: int = 0                  # paper: first k of d_k (0 = literal, d_0 = 1)
    r_floor: float = 0.1                   # robust: adapted R bounds (ratio to nominal)
    r_ceiling: float = 100.0
    gate_prob: float = 0.9999              # robust: chi-square gate probability per group
    max_master_age_s: float = 0.5          # master older than this (vs the stern) is skipped
    max_extrapolation_s: float = 0.05      # master newer than the stern by up to this is ok
    history: int = 512                     # stern solution samples kept for interpolation
    integrity_monitor: bool = False        # issue 13 hook: honest sigma (firmware_py/consistency.py)
    adaptive_q: bool = False               # issue 13 hook: online Q scale (adaptive_noise.QScale);
                                           # studies only: measured to hurt accuracy (docs/consistency.md)

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"AlignmentConfig.{name}: {why} (got {getattr(self, name)!r})")
        if self.filter not in kalman.FILTERS:
            bad("filter", f"must be one of {kalman.FILTERS}")
        if self.h_variant not in meas.H_VARIANTS:
            bad("h_variant", f"must be one of {meas.H_VARIANTS}")
        if self.rate_source not in ("master", "stern"):
            bad("rate_source", "must be 'master' or 'stern'")
        for name in ("lever_arm", "mounting"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                bad(name, "must be 3 finite numbers")
            setattr(self, name, v)
        if max(abs(x) for x in self.lever_arm) > 500.0:
            bad("lever_arm", "components must be within +-500 m")
        for name in ("lever_arm_sigma", "mounting_sigma", "update_period_s", "master_vel_sigma",
                     "master_att_sigma", "master_heading_sigma", "delay_sigma", "flexure_sigma",
                     "flexure_beta", "init_vel_sigma", "max_master_age_s", "r_ceiling",
                     "bias_model_tau_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                bad(name, "must be a finite number > 0")
        if not 0.005 <= self.update_period_s <= 2.0:
            bad("update_period_s", "must be within [0.005, 2] s")
        if not 0.0 < self.sage_husa_b < 1.0:
            bad("sage_husa_b", "must be in (0, 1)")
        if not (isinstance(self.sage_husa_k0, int) and self.sage_husa_k0 >= 0):
            bad("sage_husa_k0", "must be an integer >= 0")
        if not 0.0 < self.r_floor <= 1.0 <= self.r_ceiling:
            bad("r_floor", "need 0 < r_floor <= 1 <= r_ceiling")
        if not 0.5 < self.gate_prob < 1.0:
            bad("gate_prob", "must be in (0.5, 1)")
        if not math.isfinite(self.delay) or abs(self.delay) > 1.0:
            bad("delay", "must be within +-1 s")
        if not 0.0 <= self.max_extrapolation_s <= 0.5:
            bad("max_extrapolation_s", "must be within [0, 0.5] s")
        if int(self.history) < 16:
            bad("history", "must be >= 16")
        if not isinstance(self.imu, ImuNoise):
            bad("imu", "must be an ImuNoise")


    @classmethod
    def from_firmware(cls, a, rates) -> "AlignmentConfig":
        """From :class:`firmware_py.config.AlignmentSection` and ``RatesSection``."""
        presets = {"adis16465": ImuNoise.adis16465, "adis16470": ImuNoise.adis16470,
                   "consumer": ImuNoise.consumer,
                   # issue 13 hook: grade-free prior (firmware_py/adaptive_noise.py)
                   "adaptive": lambda: adaptive_noise.wide_prior(ImuNoise.adis16470(), ImuNoise.consumer())}
        return cls(filter=a.filter, h_variant=a.h_variant, rate_source=a.rate_source,
                   lever_arm=tuple(a.lever_arm_m), lever_arm_sigma=a.lever_arm_sigma_m,
                   mounting=tuple(a.mounting_rad), mounting_sigma=radians(a.mounting_sigma_deg),
                   estimate_lever_arm=a.estimate_lever_arm, estimate_mounting=a.estimate_mounting,
                   estimate_delay=a.estimate_delay, estimate_flexure=a.estimate_flexure,
                   estimate_gyro_scale=a.estimate_gyro_scale,
                   estimate_accel_scale=a.estimate_accel_scale,
                   update_period_s=1.0 / rates.filter_hz, imu=presets[a.imu_grade](),
                   master_vel_sigma=a.master_vel_sigma_mps,
                   master_att_sigma=radians(a.master_att_sigma_deg),
                   master_heading_sigma=radians(a.master_heading_sigma_deg),
                   delay=a.delay_s, delay_sigma=a.delay_sigma_s,
                   flexure_sigma=radians(a.flexure_sigma_arcmin / 60.0),
                   # 2nd-order Markov: beta = 2.146 / correlation time
                   flexure_beta=2.146 / a.flexure_tau_s,
                   integrity_monitor=a.integrity_monitor)


@dataclass(slots=True)
class MasterMeasurement:
    tov_us: int                 # time of validity, us
    vel_enu: tuple              # m/s
    roll: float                 # rad
    pitch: float
    heading: float
    rate_body: tuple | None     # master body rate w_ib^m, rad/s (RFU); None: use the stern gyro
    vel_sigma: float | None = None
    att_sigma: float | None = None
    heading_sigma: float | None = None


@dataclass(slots=True)
class UpdateResult:
    t_us: int                   # comparison instant (tov - delay estimate)
    innovation: tuple           # (vE, vN, vU, att x, y, z): m/s, rad
    nis_vel: float
    nis_att: float
    accepted_vel: bool
    accepted_att: bool
    r_ratio: tuple              # adapted R / nominal R per channel
    healthy: bool

    @property
    def accepted(self) -> bool:
        return self.accepted_vel and self.accepted_att


@dataclass(slots=True)
class Estimates:
    gyro_bias: tuple            # rad/s, body
    accel_bias: tuple           # m/s^2, body
    lever_arm: tuple            # m, master body
    mounting: tuple             # (roll, pitch, heading), rad
    delay: float                # s
    nis_vel: float
    nis_att: float
    r_ratio_vel: float          # mean adapted/nominal R ratio of the 3 velocity channels
    r_ratio_att: float
    rejected_updates: int       # measurement groups rejected by the chi-square gate
    updates: int
    faults: int
    r_ratio: tuple = (1.0,) * 6 # per channel
    gyro_scale: tuple = (0.0,) * 6   # s_x, s_y, s_z, m_xy, m_xz, m_yz
    accel_scale: tuple = (0.0,) * 6  # the same for the accelerometers


def _fin3(v) -> bool:
    a, b, c = v
    return (a - a == 0.0) and (b - b == 0.0) and (c - c == 0.0)   # False for NaN and inf


class TransferAlignment:
    """Closed-loop transfer alignment; see the module docstring for the data flow."""

    def __init__(self, config: AlignmentConfig | None = None):
        self.cfg = cfg = config if config is not None else AlignmentConfig()
        self.layout = StateLayout.build(cfg.estimate_lever_arm, cfg.estimate_mounting,
                                        cfg.estimate_delay, cfg.estimate_flexure,
                                        cfg.estimate_gyro_scale, cfg.estimate_accel_scale)
        imu = cfg.imu
        # eps/nabla carry the residual turn-on bias (a constant) plus the Markov instability: a
        # model that decays the whole state with the instability's tau would tell the filter the
        # turn-on bias fades away (false information that makes it overconfident). The filter's
        # tau is therefore at least bias_model_tau_s, with sigma scaled so the driving noise
        # 2 sigma^2 / tau (the short-term random-walk rate) stays the IMU's.
        tg = max(imu.gyro_tau, cfg.bias_model_tau_s)
        ta = max(imu.accel_tau, cfg.bias_model_tau_s)
        self.model = ErrorModel(self.layout, ModelParams(
            imu.gyro_arw, imu.accel_vrw, imu.gyro_bias_instability * math.sqrt(tg / imu.gyro_tau),
            tg, imu.accel_bias_instability * math.sqrt(ta / imu.accel_tau), ta,
            cfg.flexure_sigma, cfg.flexure_beta))
        self._H = np.zeros((meas.N_MEAS, self.layout.n))
        self._period_us = int(round(cfg.update_period_s * 1e6))
        self._hn = int(cfg.history)
        self.nav: Strapdown | None = None
        self.kf = None
        self._started = False
        self.healthy = True
        self.last_fault = ""
        self._faults = 0
        self._updates = 0
        self._last_result: UpdateResult | None = None
        self._lever = cfg.lever_arm
        self._q_ms = euler2q(*cfg.mounting)
        self._delay = float(cfg.delay)
        self._bg = (0.0, 0.0, 0.0)
        self._ba = (0.0, 0.0, 0.0)
        self._gs = (0.0,) * 6            # gyro s_x, s_y, s_z, m_xy, m_xz, m_yz
        self._as = (0.0,) * 6            # accelerometer, the same order
        self._limits = None
        self._sigma_cache = None
        # --- issue 13 hook (phase 1, off by default): innovation-consistency monitor
        self.nis_monitor = consistency.NisMonitor() if cfg.integrity_monitor else None
        self.q_scale = adaptive_noise.QScale() if cfg.adaptive_q else None
        self._p0_nabla = None

    # ------------------------------------------------------------------ start / priors
    def start(self, t_us: int, master: MasterMeasurement, lat: float, lon: float,
              h: float) -> None:
        """Coarse alignment: attitude from master x mounting, velocity from master + lever arm."""
        if not self._started:
            # parameters of the safe state a fault returns to (configured or loaded calibration)
            self._init_params = (self._bg, self._ba, self._lever, self._q_ms, self._delay,
                                 self._gs, self._as)
        q_nm = euler2q(float(master.roll), float(master.pitch), float(master.heading))
        q_ns = qnormalize(qmul(q_nm, self._q_ms))
        self._q_ms0 = self._q_ms
        rb = master.rate_body
        w_m = self._omega_nb(q_nm, tuple(float(c) for c in rb) if rb is not None else (0.0, 0.0, 0.0), lat)
        vl = meas.lever_arm_velocity(q_nm, w_m, self._lever)
        v0 = tuple(float(a) + b for a, b in zip(master.vel_enu, vl))
        self.nav = Strapdown(float(lat), float(lon), float(h), q_ns, v0)
        self.nav.last_fn = (0.0, 0.0, gravity(float(lat), float(h)))   # until the first step
        self._t_imu = int(t_us)
        self._dt_imu = 0.005
        self._t_filter = int(master.tov_us) - int(round(self._delay * 1e6))
        self._last_tov = None
        self._prev_tov = None
        self._m_dt_us = self._period_us
        self._w = qrot_t(self._q_ms, w_m)                 # stern body rate, until the IMU speaks
        self._ht = [0] * self._hn
        self._hq = [None] * self._hn
        self._hv = [None] * self._hn
        self._hw = [None] * self._hn
        self._hcum = [None] * self._hn
        self._wsum = [0.0, 0.0, 0.0]
        self._cum_prev = None
        self._hi = -1
        self._hc = 0
        self._push(self._t_imu)
        self._reset_filter()
        self._started = True

    def _safe_restart(self, m: MasterMeasurement, why: str) -> None:
        """Fault recovery: back to the start parameters and a coarse alignment on ``m``.

        Resetting only the covariance is not enough: a diverging filter has already fed wrong
        corrections (biases, mounting) into the solution before the check trips.
        """
        self._fault(why)
        (self._bg, self._ba, self._lever, self._q_ms, self._delay, self._gs,
         self._as) = self._init_params
        nav = self.nav
        self.start(self._t_imu, m, nav.lat, nav.lon, nav.h)

    def _initial_P(self) -> np.ndarray:
        cfg, L = self.cfg, self.layout
        imu = cfg.imu
        P = np.zeros((L.n, L.n))
        c_ns = self._c(self.nav.q)
        P[L.dv, L.dv] = np.eye(3) * (cfg.init_vel_sigma ** 2 + (0.3 * cfg.lever_arm_sigma) ** 2)
        s_att = np.diag([cfg.master_att_sigma ** 2, cfg.master_att_sigma ** 2,
                         cfg.master_heading_sigma ** 2])
        # phi0 = C_ns (mu + theta0) + master error: the initial attitude *is* master x mounting,
        # so phi starts fully correlated with the mounting and flexure errors
        p_mu = np.eye(3) * cfg.mounting_sigma ** 2
        p_th = np.eye(3) * cfg.flexure_sigma ** 2
        p_phi = s_att + c_ns @ p_mu @ c_ns.T
        if L.flex is not None:
            p_phi = p_phi + c_ns @ p_th @ c_ns.T
            P[L.flex, L.flex] = p_th
            P[L.flex_rate, L.flex_rate] = np.eye(3) * (cfg.flexure_sigma * cfg.flexure_beta) ** 2
            P[L.phi, L.flex] = c_ns @ p_th
            P[L.flex, L.phi] = (c_ns @ p_th).T
        P[L.phi, L.phi] = p_phi
        if L.mount is not None:
            P[L.mount, L.mount] = p_mu
            P[L.phi, L.mount] = c_ns @ p_mu
            P[L.mount, L.phi] = (c_ns @ p_mu).T
        P[L.eps, L.eps] = np.eye(3) * imu.gyro_bias_sigma ** 2
        P[L.nabla, L.nabla] = np.eye(3) * imu.accel_bias_sigma ** 2
        if L.lever is not None:
            P[L.lever, L.lever] = np.eye(3) * cfg.lever_arm_sigma ** 2
        if L.delay is not None:
            P[L.delay, L.delay] = cfg.delay_sigma ** 2
        if L.gscale is not None:
            P[L.gscale, L.gscale] = np.diag([imu.gyro_scale_sigma ** 2] * 3
                                            + [imu.gyro_misalign_sigma ** 2] * 3)
        if L.ascale is not None:
            P[L.ascale, L.ascale] = np.diag([imu.accel_scale_sigma ** 2] * 3
                                            + [imu.accel_misalign_sigma ** 2] * 3)
        # mu and theta are both taken out of phi's variance only through the correlation; add a
        # small independent floor so P0 is strictly positive definite
        P += np.eye(L.n) * 1e-14
        return P

    def _reset_filter(self) -> None:
        cfg = self.cfg
        P0 = self._initial_P()
        x0 = np.zeros(self.layout.n)
        if cfg.filter == "robust":
            self.kf = kalman.make_filter("robust", x0, P0, b=cfg.sage_husa_b, r_floor=cfg.r_floor,
                                         r_ceiling=cfg.r_ceiling, gate_prob=cfg.gate_prob)
        else:
            self.kf = kalman.make_filter(cfg.filter, x0, P0, b=cfg.sage_husa_b, k0=cfg.sage_husa_k0)
        if self.q_scale is not None:         # issue 13 hook: a reset filter relearns Q
            self.q_scale = adaptive_noise.QScale(self.q_scale.cfg)
        if self.nis_monitor is not None:     # issue 13 hook
            self.nis_monitor.reset()
            self._p0_nabla = tuple(float(P0[i, i]) for i in range(self.layout.nabla.start,
                                                                  self.layout.nabla.start + 2))

    # ------------------------------------------------------------------ IMU path (hot)
    def on_imu(self, t_us: int, gyro, accel) -> None:
        nav = self.nav
        if nav is None:
            return
        dt = (t_us - self._t_imu) * 1e-6
        if dt <= 0.0:
            return
        bg, ba = self._bg, self._ba
        # float(): numpy scalars would make every later operation ~5x slower
        ux, uy, uz = float(gyro[0]) - bg[0], float(gyro[1]) - bg[1], float(gyro[2]) - bg[2]
        sx, sy, sz, mxy, mxz, myz = self._gs      # w = (I + S)^-1 u ~ (I - S) u
        wx = ux - (sx * ux + mxy * uy + mxz * uz)
        wy = uy - (mxy * ux + sy * uy + myz * uz)
        wz = uz - (mxz * ux + myz * uy + sz * uz)
        fx, fy, fz = float(accel[0]) - ba[0], float(accel[1]) - ba[1], float(accel[2]) - ba[2]
        sx, sy, sz, mxy, mxz, myz = self._as      # f = (I + S_a)^-1 u ~ (I - S_a) u
        fx, fy, fz = (fx - (sx * fx + mxy * fy + mxz * fz), fy - (mxy * fx + sy * fy + myz * fz),
                      fz - (mxz * fx + myz * fy + sz * fz))
        if not ((wx + wy + wz + fx + fy + fz) - (wx + wy + wz + fx + fy + fz) == 0.0):
            self._fault("non-finite IMU sample skipped")
            self._t_imu = t_us
            nav.reset_history()
            return
        if dt > 0.1:          # a gap: the previous increment no longer describes the motion
            nav.reset_history()
        nav.update(wx * dt, wy * dt, wz * dt, fx * dt, fy * dt, fz * dt, dt)
        self._t_imu = t_us
        self._dt_imu = dt
        self._w = (wx, wy, wz)
        ws = self._wsum                      # cumulative: means over any interval by differences
        ws[0] += wx * dt
        ws[1] += wy * dt
        ws[2] += wz * dt
        fs = nav.fn_sum
        # history ring (times, attitude, velocity, body rate)
        i = self._hi + 1
        if i == self._hn:
            i = 0
        self._hi = i
        self._ht[i] = t_us
        self._hq[i] = nav.q
        self._hv[i] = nav.v
        self._hw[i] = self._w
        self._hcum[i] = (ws[0], ws[1], ws[2], fs[0], fs[1], fs[2])
        if self._hc < self._hn:
            self._hc += 1

    def _push(self, t_us: int) -> None:
        i = (self._hi + 1) % self._hn
        self._hi = i
        self._ht[i] = t_us
        self._hq[i] = self.nav.q
        self._hv[i] = self.nav.v
        self._hw[i] = self._w
        fs = self.nav.fn_sum
        self._hcum[i] = (self._wsum[0], self._wsum[1], self._wsum[2], fs[0], fs[1], fs[2])
        self._hc = min(self._hc + 1, self._hn)

    def on_position(self, lat: float, lon: float, h: float) -> None:
        """Master position for the Earth model (the stern's own position is not observable)."""
        if self.nav is not None and math.isfinite(lat) and math.isfinite(lon) and math.isfinite(h):
            self.nav.lat, self.nav.lon, self.nav.h = float(lat), float(lon), float(h)

    # ------------------------------------------------------------------ outputs
    def attitude_at(self, t_us: int) -> tuple[float, float, float]:
        """Corrected stern (roll, pitch, heading), extrapolated with the current body rate."""
        if self.nav is None:
            return (float("nan"),) * 3
        dt = (t_us - self._t_imu) * 1e-6
        q = self.nav.q
        if dt != 0.0 and -0.5 < dt < 0.5:
            w = self._w
            q = qmul(q, rv2q(w[0] * dt, w[1] * dt, w[2] * dt))
        return q2euler(q)

    def rate_body(self) -> tuple[float, float, float]:
        """Bias-corrected stern body rate of the last IMU sample (rad/s)."""
        return self._w if self.nav is not None else (0.0, 0.0, 0.0)

    def attitude_sigma(self) -> tuple[float, float, float]:
        """1-sigma (roll, pitch, heading) of the stern attitude from the phi covariance (rad)."""
        if self.kf is None:
            return (float("nan"),) * 3
        # P changes only at a filter step: cache per step (the output loop asks at 100 Hz)
        key = (self._updates, self._faults, id(self.kf))
        if self._sigma_cache is None or self._sigma_cache[0] != key:
            L = self.layout
            J = self._euler_jacobian(self.nav.q)
            d = np.diag(J @ self.kf.P[L.phi, L.phi] @ J.T)
            eps2 = float(np.mean(np.diag(self.kf.P)[L.eps]))
            self._sigma_cache = (key, tuple(float(max(x, 0.0)) for x in d), eps2)
        _, var, eps2 = self._sigma_cache
        # growth since the last filter step (master gap / coasting): ARW plus the gyro-bias
        # uncertainty integrated over the gap
        t = max((self._t_imu - self._t_filter) * 1e-6, 0.0)
        grow = self.cfg.imu.gyro_arw ** 2 * t + eps2 * t * t
        sig = tuple(math.sqrt(v + grow) for v in var)
        if self.nis_monitor is None:
            return sig
        # issue 13 hook: the sigma the unit reports, honest about what it cannot see
        n0 = self.layout.nabla.start
        pn = (float(self.kf.P[n0, n0]), float(self.kf.P[n0 + 1, n0 + 1]))
        imu = self.cfg.imu   # consider magnitudes: the IMU model's own misalignment 1-sigmas
        cv = consistency.consider_tilt_variance(pn, self._p0_nabla, imu.accel_misalign_sigma)
        return consistency.honest_sigma(sig, self.nis_monitor.inflation(), cv,
                                        imu.gyro_misalign_sigma ** 2)

    @staticmethod
    def _euler_jacobian(q) -> np.ndarray:
        """d(roll, pitch, heading)/d(phi) for C_true = (I + [phi x]) C (numeric, 1e-6 rad)."""
        e0 = np.array(q2euler(q))
        J = np.empty((3, 3))
        for k in range(3):
            v = [0.0, 0.0, 0.0]
            v[k] = 1e-6
            e1 = np.array(q2euler(qmul(rv2q(*v), q)))
            d = e1 - e0
            d[2] = (d[2] + math.pi) % (2 * math.pi) - math.pi
            d[0] = (d[0] + math.pi) % (2 * math.pi) - math.pi
            J[:, k] = d / 1e-6
        return J

    def estimates(self) -> Estimates:
        r = self._last_result
        ratio = r.r_ratio if r is not None else (1.0,) * 6
        rej = getattr(self.kf, "rejected", 0) if self.kf is not None else 0
        return Estimates(self._bg, self._ba, self._lever, q2euler(self._q_ms),
                         self._delay, r.nis_vel if r else float("nan"),
                         r.nis_att if r else float("nan"), sum(ratio[:3]) / 3.0,
                         sum(ratio[3:]) / 3.0, rej, self._updates, self._faults, tuple(ratio),
                         self._gs, self._as)

    def calibration(self) -> dict:
        """Warm-start values: mounting (rad), lever arm (m), biases, delay (s)."""
        r, p, h = q2euler(self._q_ms)
        # the accelerometer scale estimate is not in the persisted format
        # (firmware_py.calibration.FIELDS): a warm start re-learns it from its prior
        return {"mounting": (r, p, (h + math.pi) % (2 * math.pi) - math.pi),
                "lever_arm": tuple(self._lever), "gyro_bias": tuple(self._bg),
                "accel_bias": tuple(self._ba), "delay": self._delay,
                "gyro_scale": tuple(self._gs)}

    def load_calibration(self, d: dict) -> None:
        """Apply a :meth:`calibration` dict (before :meth:`start`; priors keep their sigmas)."""
        def vec(name, default):
            v = tuple(float(x) for x in d.get(name, default))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"calibration {name!r} must be 3 finite numbers")
            return v
        self._q_ms = euler2q(*vec("mounting", q2euler(self._q_ms)))
        self._lever = vec("lever_arm", self._lever)
        self._bg = vec("gyro_bias", self._bg)
        self._ba = vec("accel_bias", self._ba)
        gs = tuple(float(x) for x in d.get("gyro_scale", self._gs))
        if len(gs) != 6 or not all(math.isfinite(x) and abs(x) < 0.1 for x in gs):
            raise ValueError("calibration 'gyro_scale' must be 6 finite numbers below 0.1")
        self._gs = gs
        acs = tuple(float(x) for x in d.get("accel_scale", self._as))
        if len(acs) != 6 or not all(math.isfinite(x) and abs(x) < 0.1 for x in acs):
            raise ValueError("calibration 'accel_scale' must be 6 finite numbers below 0.1")
        self._as = acs
        dl = float(d.get("delay", self._delay))
        if not math.isfinite(dl) or abs(dl) > 1.0:
            raise ValueError("calibration 'delay' must be within +-1 s")
        self._delay = dl

    # ------------------------------------------------------------------ filter step
    def on_master(self, m: MasterMeasurement) -> UpdateResult | None:
        if not self._started:
            return None
        # skip sets until a filter period has passed; the tolerance is below half the master
        # interval so the update rate is the configured one, not one master set early
        if self._prev_tov is not None and m.tov_us > self._prev_tov:
            self._m_dt_us = m.tov_us - self._prev_tov
        self._prev_tov = m.tov_us
        tol = min(self._period_us // 5, self._m_dt_us // 2)
        if self._last_tov is not None and m.tov_us - self._last_tov < self._period_us - tol:
            return None
        try:
            return self._step(m)
        except Exception as exc:   # never raise into the firmware loop; flag and recover
            try:
                self._safe_restart(m, f"filter exception: {type(exc).__name__}: {exc}")
            except Exception:          # the master set itself is unusable: covariance only
                self._reset_filter()
            return None

    def _fault(self, why: str) -> None:
        self.healthy = False
        self.last_fault = why
        self._faults += 1

    @staticmethod
    def _c(q) -> np.ndarray:
        w, x, y, z = q
        return np.array([
            [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]])

    def _omega_nb(self, q_nb, w_ib, lat=None) -> tuple[float, float, float]:
        """Body rate relative to the nav frame: w_ib - C_bn w_in."""
        if self.nav is not None:
            w_in = self.nav.omega_in()
        else:
            from .earth import RATE
            w_in = (0.0, RATE * math.cos(lat), RATE * math.sin(lat))
        a = qrot_t(q_nb, w_in)
        return (w_ib[0] - a[0], w_ib[1] - a[1], w_ib[2] - a[2])

    def _interp(self, t: int):
        """Stern (q, v, w) at time t from the history; None when outside it."""
        n, hn = self._hc, self._hn
        i = self._hi
        ht = self._ht
        if t >= ht[i]:
            dt = (t - ht[i]) * 1e-6
            if dt > self.cfg.max_extrapolation_s:
                return None
            w = self._hw[i]
            q = qmul(self._hq[i], rv2q(w[0] * dt, w[1] * dt, w[2] * dt))
            c = self._hcum[i]
            return q, self._hv[i], w, (c[0] + w[0] * dt, c[1] + w[1] * dt, c[2] + w[2] * dt,
                                       c[3], c[4], c[5])
        for _ in range(n - 1):
            j = i - 1 if i > 0 else hn - 1
            if ht[j] <= t:
                f = (t - ht[j]) / (ht[i] - ht[j])
                v0, v1 = self._hv[j], self._hv[i]
                g = 1.0 - f
                v = (g * v0[0] + f * v1[0], g * v0[1] + f * v1[1], g * v0[2] + f * v1[2])
                c0, c1 = self._hcum[j], self._hcum[i]
                c = tuple(g * a + f * b for a, b in zip(c0, c1))
                return qnlerp(self._hq[j], self._hq[i], f), v, self._mean_rate(i), c
            i = j
        return None

    _RATE_AVG = 8   # stern-rate samples averaged around the comparison instant (noise / sqrt 8)

    def _mean_rate(self, i: int) -> tuple[float, float, float]:
        """Mean stern body rate of up to _RATE_AVG history entries centred on index i."""
        hn, n = self._hn, min(self._RATE_AVG, self._hc)
        # newest index allowed: do not run past the newest sample
        ahead = (self._hi - i) % hn
        k = (i + min(n // 2, ahead)) % hn
        n = min(n, self._hc - (self._hi - k) % hn)    # never walk past the oldest entry
        sx = sy = sz = 0.0
        for _ in range(n):
            w = self._hw[k]
            sx += w[0]
            sy += w[1]
            sz += w[2]
            k = k - 1 if k > 0 else hn - 1
        return (sx / n, sy / n, sz / n)

    def _step(self, m: MasterMeasurement) -> UpdateResult | None:
        cfg, L, nav = self.cfg, self.layout, self.nav
        t_eval = int(m.tov_us) - int(round(self._delay * 1e6))
        if (self._t_imu - t_eval) * 1e-6 > cfg.max_master_age_s:
            return None
        # a comparison instant ahead of the stern solution (a wrong delay estimate, or a master
        # clock ahead) is clamped rather than skipped: skipping would freeze the delay estimate
        t_max = self._ht[self._hi] + int(cfg.max_extrapolation_s * 1e6)
        if t_eval > t_max:
            t_eval = t_max
        st = self._interp(t_eval)
        if st is None:
            return None
        dt = (t_eval - self._t_filter) * 1e-6
        if dt <= 0.0:
            return None
        q_s, v_s, w_s, cum = st
        if not (_fin3(m.vel_enu) and (m.rate_body is None or _fin3(m.rate_body))
                and _fin3((m.roll, m.pitch, m.heading))):
            self._fault("non-finite master measurement skipped")
            return None
        self._last_tov = m.tov_us

        # ---- predict to t_eval (sub-steps if a gap made dt long)
        # mean body rate and nav specific force over exactly the filter step (t_prev, t_eval]
        c_ns = self._c(q_s)
        cp = self._cum_prev
        self._cum_prev = cum
        if cp is None:
            w_mean, f_n = w_s, nav.last_fn
        else:
            k = 1.0 / dt
            w_mean = ((cum[0] - cp[0]) * k, (cum[1] - cp[1]) * k, (cum[2] - cp[2]) * k)
            f_n = ((cum[3] - cp[3]) * k, (cum[4] - cp[4]) * k, (cum[5] - cp[5]) * k)
            nav.last_fn = f_n
        F = self.model.F(c_ns, f_n, v_s, nav.lat, nav.h, w_mean,
                         c_ns.T @ f_n if L.ascale is not None else None)
        nsub = max(1, int(math.ceil(dt / (2.0 * cfg.update_period_s))))
        phi, qd = self.model.discretize(F, dt / nsub)
        if self.q_scale is not None:         # issue 13 hook: learned process-noise multiplier
            qd = qd * self.q_scale.lam
        for _ in range(nsub):
            self.kf.predict(phi, qd)
        self._t_filter = t_eval

        # ---- measurement
        q_nm = euler2q(float(m.roll), float(m.pitch), float(m.heading))
        c_nm = self._c(q_nm)
        if cfg.rate_source == "master" and m.rate_body is not None:
            w_m = self._omega_nb(q_nm, m.rate_body)
        else:
            w_m = qrot(self._q_ms, self._omega_nb(q_s, w_s))
        vl = meas.lever_arm_velocity(q_nm, w_m, self._lever)
        mv = m.vel_enu
        z = np.empty(6)
        z[0] = v_s[0] - mv[0] - vl[0]
        z[1] = v_s[1] - mv[1] - vl[1]
        z[2] = v_s[2] - mv[2] - vl[2]
        z[3:] = meas.attitude_residual(q_s, qmul(q_nm, self._q_ms))
        a_n = (f_n[0], f_n[1], f_n[2] - gravity(nav.lat, nav.h))   # Coriolis: < 1e-3 m/s^2
        w_ns_n = qrot(q_s, self._omega_nb(q_s, w_s))
        # mounting/flexure columns use master x *initial* mounting, not the estimate: in the
        # unobservable phi/mu direction the estimate wanders, and an H that follows it would
        # feed the filter information that does not exist (EKF inconsistency; first-estimate
        # Jacobian). The master attitude is measured, so this reference carries no such drift.
        c_ref = self._c(qmul(q_nm, self._q_ms0))
        H = meas.build_H(L, c_nm, w_m, c_ref, a_n, w_ns_n, cfg.h_variant, out=self._H)
        vs = m.vel_sigma if m.vel_sigma is not None else cfg.master_vel_sigma
        sa = m.att_sigma if m.att_sigma is not None else cfg.master_att_sigma
        sh = m.heading_sigma if m.heading_sigma is not None else cfg.master_heading_sigma
        rv = vs * vs
        if cfg.rate_source == "stern":   # stern gyro noise enters through w x r
            imu = cfg.imu
            rn = self._lever
            r2 = rn[0] ** 2 + rn[1] ** 2 + rn[2] ** 2
            n_avg = min(self._RATE_AVG, self._hc)
            rv += imu.gyro_arw ** 2 / (self._dt_imu * n_avg) * r2 * (2.0 / 3.0)
        if not cfg.velocity_matching:
            rv = 1e8
        R = np.diag([rv, rv, rv, sa * sa, sa * sa, sh * sh])

        if self.q_scale is not None:         # issue 13 hook: predicted parts, before the update
            hph = float(np.einsum("ij,jk,ik->", H, self.kf.P, H))
            hqh = float(np.einsum("ij,jk,ik->", H, qd, H)) * nsub
        info = self.kf.update(z, H, R)
        if self.nis_monitor is not None:     # issue 13 hook
            self.nis_monitor.update(info.nis)
        if self.q_scale is not None:
            self.q_scale.update(info.innovation, hph - hqh, hqh, float(np.sum(np.diag(R) * info.r_ratio)))

        # ---- health, then feedback
        x, P = self.kf.x, self.kf.P
        ok = bool(np.all(np.isfinite(x))) and kalman.is_positive_definite(P)
        if not ok:
            self._safe_restart(m, "covariance not positive definite or state not finite: "
                                  "filter reset")
        elif not self._plausible(x):
            ok = False
            self._safe_restart(m, "implausible correction (beyond the configured bounds): "
                                  "filter reset")
        else:
            self.healthy = True
            self._feedback(x, t_eval)
        self._updates += 1
        res = UpdateResult(t_eval, tuple(float(v) for v in info.innovation), float(info.nis[0]),
                           float(info.nis[1]), bool(info.accepted[0]), bool(info.accepted[1]),
                           tuple(float(v) for v in info.r_ratio), ok)
        self._last_result = res
        return res

    def _plausible(self, x: np.ndarray) -> bool:
        """Corrections a sane filter cannot produce in one step (a broken one can: 'paper')."""
        L, cfg = self.layout, self.cfg
        lim = self._limits
        if lim is None:
            imu = cfg.imu
            lim = [(L.dv, 20.0), (L.phi, 0.2), (L.eps, 5 * imu.gyro_bias_sigma + 1e-4),
                   (L.nabla, 5 * imu.accel_bias_sigma + 0.01)]
            if L.lever is not None:
                lim.append((L.lever, 10 * cfg.lever_arm_sigma + 1.0))
            if L.mount is not None:
                lim.append((L.mount, 10 * cfg.mounting_sigma + 0.05))
            if L.delay is not None:
                lim.append((L.delay, cfg.max_master_age_s))
            if L.flex is not None:
                lim.append((L.flex, 20 * cfg.flexure_sigma + 0.01))
            if L.gscale is not None:
                lim.append((L.gscale, 10 * max(imu.gyro_scale_sigma, imu.gyro_misalign_sigma)))
            if L.ascale is not None:
                lim.append((L.ascale, 10 * max(imu.accel_scale_sigma, imu.accel_misalign_sigma)))
            self._limits = lim
        for sl, bound in lim:
            if np.max(np.abs(x[sl])) > bound:
                return False
        if L.delay is not None and abs(self._delay + float(x[L.delay][0])) > cfg.max_master_age_s:
            return False
        return True

    def _feedback(self, x: np.ndarray, t_eval: int) -> None:
        L, nav = self.layout, self.nav
        dv = x[L.dv]
        ph = x[L.phi]
        qc = rv2q(float(ph[0]), float(ph[1]), float(ph[2]))
        dvx, dvy, dvz = float(dv[0]), float(dv[1]), float(dv[2])
        nav.q = qnormalize(qmul(qc, nav.q))
        v = nav.v
        nav.v = (v[0] - dvx, v[1] - dvy, v[2] - dvz)
        # history entries at or after the comparison instant get the same correction so the next
        # interpolation sees a consistent solution
        i, hn = self._hi, self._hn
        for _ in range(self._hc):
            self._hq[i] = qnormalize(qmul(qc, self._hq[i]))
            hv = self._hv[i]
            self._hv[i] = (hv[0] - dvx, hv[1] - dvy, hv[2] - dvz)
            if self._ht[i] <= t_eval:
                break
            i = i - 1 if i > 0 else hn - 1
        e = x[L.eps]
        self._bg = (self._bg[0] + float(e[0]), self._bg[1] + float(e[1]), self._bg[2] + float(e[2]))
        a = x[L.nabla]
        self._ba = (self._ba[0] + float(a[0]), self._ba[1] + float(a[1]), self._ba[2] + float(a[2]))
        x[L.dv] = 0.0
        x[L.phi] = 0.0
        x[L.eps] = 0.0
        x[L.nabla] = 0.0
        if L.lever is not None:
            r = x[L.lever]
            self._lever = (self._lever[0] + float(r[0]), self._lever[1] + float(r[1]),
                           self._lever[2] + float(r[2]))
            x[L.lever] = 0.0
        if L.mount is not None:
            mu = x[L.mount]
            self._q_ms = qnormalize(qmul(self._q_ms, rv2q(float(mu[0]), float(mu[1]), float(mu[2]))))
            x[L.mount] = 0.0
        if L.delay is not None:
            self._delay += float(x[L.delay][0])
            x[L.delay] = 0.0
        if L.gscale is not None:
            self._gs = tuple(a + float(b) for a, b in zip(self._gs, x[L.gscale]))
            x[L.gscale] = 0.0
        if L.ascale is not None:
            self._as = tuple(a + float(b) for a, b in zip(self._as, x[L.ascale]))
            x[L.ascale] = 0.0

    # ------------------------------------------------------------------ diagnostics
    @property
    def started(self) -> bool:
        return self._started

    @property
    def fault_count(self) -> int:
        """Faults so far (safe restarts and skipped non-finite inputs); a change means a new one."""
        return self._faults

    def state_sigma(self) -> dict:
        """1-sigma per named state block (for tools and tests)."""
        L = self.layout
        d = np.sqrt(np.maximum(np.diag(self.kf.P), 0.0))
        out = {}
        for name in ("dv", "phi", "eps", "nabla", "lever", "mount", "delay", "flex", "flex_rate",
                     "gscale", "ascale"):
            s = getattr(L, name)
            if s is not None:
                out[name] = tuple(float(v) for v in d[s])
        return out

    def stern_state(self):
        """(q_nb, v_enu) of the corrected stern solution at the last IMU sample."""
        return self.nav.q, self.nav.v
