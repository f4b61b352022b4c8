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
  sigma scaled to keep the IMU's random-walk rate 2 sigma^2 / tau; the accelerometer's rate
  also allows its warm-up drift (``ImuNoise.accel_bias_thermal``), and both bias blocks are
  widened by what a measured change of IMU_TEMP allows (firmware_py/thermal.py);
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
* the accelerometer triad's rotation against the gyro triad (3 random constants,
  ``estimate_accel_rotation``, on in the firmware configuration): the velocity matching cannot
  tell it from a tilt, so without it the tilt follows the accelerometers and a road vehicle's
  manoeuvres pull it while P shrinks (docs/consistency.md, phase 8); turning the body against the
  nav frame separates the two;
* the gyros' linear-g sensitivity to the body's x and y specific force (6 random constants,
  ``estimate_gyro_gsens``, on in the firmware configuration): a turn's sideways force times it is
  a rate error lasting the turn, which the bias states cannot follow; without it the filter books
  the attitude error on the mounting and the accelerometer bias and keeps it (docs/consistency.md,
  phase 10);
* the P0 of phi is correlated with mu and the flexure angle (the coarse attitude *is* master x
  configured mounting, so its error is C_ns (mu + theta)).

Health: every step checks the covariance for symmetry and positive definiteness (Cholesky), the
state for NaN/inf and the corrections for plausibility (bounds from the configured sigmas). A
failure is a *safe restart*: the parameters (biases, lever arm, mounting, delay) go back to their
start values (configuration or loaded calibration), attitude and velocity are coarse-aligned on
the current master set and P is re-initialized; ``healthy`` is False for that step and
``last_fault`` says why. Nothing raises out of the per-sample methods.

Parts (one module each): :mod:`~firmware_py.alignment_config` (configuration),
:mod:`~firmware_py.imu_model` (IMU noise presets), :mod:`~firmware_py.state_blocks` (the state
blocks, declared once), :mod:`~firmware_py.sensor_errors` (the fed-back parameters and the IMU
compensation), :mod:`~firmware_py.stern_history` (the solution ring), :mod:`~firmware_py.alignment_types`
(inputs and outputs); this module is the engine that drives them.

Cost (pure Python, this machine): ``on_imu`` ~4.5 us, a filter step (predict + update, 37
states; 40 since the accelerometer rotation, +4.6 % replay CPU) ~0.25 ms, ``attitude_at`` ~1.5 us, ``attitude_sigma`` cached per step.
"""
from __future__ import annotations

import copy
import math
from dataclasses import replace
from typing import Any

import numpy as np

from . import calibration as calmod
from . import kalman
from . import measurements as meas
from . import observability as obs
from .alignment_config import (DELAY_MAX_S, LEVER_ARM_MAX_M, RATE_SOURCES,  # noqa: F401 (re-exported)
                               AlignmentConfig)
from .alignment_types import NO_DRAG, NO_WIDENING, Estimates, MasterMeasurement, Solution, UpdateResult  # noqa: F401
from .consistency import master_error_variance
from .error_model import ErrorModel, ModelParams, StateLayout
from .flexure_level import FlexureLevel
from .increment_check import IncrementCheck
from .imu_model import IMU_GRADES, IMU_PRESETS, WARMUP_TAU_S, ImuNoise  # noqa: F401 (re-exported)
from .quat import euler2q, euler_jacobian, q2dcm, q2euler, qmul, qnormalize, qrot, qrot_t, rv2q
from .reanchor import MAX_RESTARTS, MountingAnchor
from .sensor_errors import SensorErrors, compensate
from .state_blocks import block_sigmas
from .stern_history import RATE_AVG, SternHistory
from .strapdown import Strapdown, gravity
from .thermal import TemperatureTrack


def _fin3(v) -> bool:
    a, b, c = v
    # False for NaN and inf; bool(): numpy scalars compare to numpy.bool, which a compiled
    # build's bool return refuses
    return bool((a - a == 0.0) and (b - b == 0.0) and (c - c == 0.0))


# a restart on a learned flexure level starts the learned mounting with this many of the level's
# sigmas (the largest axis) as its prior: how far the bending can have pushed it
MOUNT_REACH = 3.0
# an IMU interval this many times the one before it means samples were lost (time stamps
# jittered by +-0.2 ms at 200 Hz give at most 1.17; docs/consistency.md, phase 25)
LOST_SAMPLES_RATIO = 1.5
# the master's timing walk (firmware_py/master_age.py) is given to the delay state in steps of at
# least this: the walk's own floor on a steady bus is under 0.1 ms (tests/test_master_age.py), and a
# filter that sees no walk must run exactly as without the check
TIMING_STEP_S = 5e-4
# a restart on a learned flexure level runs beside the filter it replaces for this long before it
# takes the outputs over (make before break): a filter (re)started under bending beyond its old
# model converges dishonestly for its first seconds (the heading mounting dragged 0.3 deg in 2 s
# at a sigma of 0.1 deg), while the filter it replaces stays honest on its widened sigma
# (firmware_py/integrity.py) until then. 20 s: two flexure correlation times; 40 s kept the
# widened sigma twice as long for no run more inside 3 sigma (docs/consistency.md, phase 28)
HANDOVER_US = 20_000_000


class TransferAlignment:
    """Closed-loop transfer alignment; see the module docstring for the data flow."""

    def __init__(self, config: AlignmentConfig | None = None):
        self.cfg = cfg = config if config is not None else AlignmentConfig()
        self.layout = StateLayout.from_config(cfg)
        imu = cfg.imu
        # eps/nabla carry the residual turn-on bias (a constant) plus the Markov instability: a
        # model that decays the whole state with the instability's tau would tell the filter the
        # turn-on bias fades away (false information that makes it overconfident). The filter's
        # tau is therefore at least bias_model_tau_s, with sigma scaled so the driving noise
        # 2 sigma^2 / tau (the short-term random-walk rate) stays the IMU's.
        # The accelerometer's warm-up drift (tempco x temperature rise, an exponential approach with
        # the enclosure's thermal tau) adds its own rate 2 sigma^2 / tau to the instability's: the
        # change over a run is what the Markov sigma must allow, or calm water turns the drift
        # into tilt (consistency.md, phase 4).
        tg = max(imu.gyro_tau, cfg.bias_model_tau_s)
        ta = max(imu.accel_tau, cfg.bias_model_tau_s)
        accel_rate = (imu.accel_bias_instability ** 2 / imu.accel_tau
                      + imu.accel_bias_thermal ** 2 / WARMUP_TAU_S)
        self.model = ErrorModel(self.layout, ModelParams(
            imu.gyro_arw, imu.accel_vrw, imu.gyro_bias_instability * math.sqrt(tg / imu.gyro_tau),
            tg, math.sqrt(ta * accel_rate), ta,
            cfg.flexure_sigma, cfg.flexure_beta))
        self._H = np.zeros((meas.N_MEAS, self.layout.n))
        # the states _feedback zeroes: dv, phi and every block that feeds a parameter
        self._fed = np.r_[self.layout.dv, self.layout.phi,
                          [i for b, s in self.layout.blocks if b.feed is not None for i in range(s.start, s.stop)]]
        self._period_us = int(round(cfg.update_period_s * 1e6))
        self._offer_tol_us = (None if cfg.master_period_s is None
                              else int(round(cfg.master_period_s * 1e6)) // 2)
        self.nav: Strapdown | None = None
        self.kf: Any = None           # a firmware_py.kalman filter once started
        self._started = False
        self.healthy = True
        self.last_fault = ""
        self._faults = 0
        self._updates = 0
        self._last_update: UpdateResult | None = None
        # the fed-back parameters (biases, scale/misalignment, lever arm, mounting, delay)
        self.errors = SensorErrors.initial(cfg.lever_arm, cfg.mounting, cfg.delay)
        self._limits: np.ndarray | None = None
        self._sigma_cache: tuple | None = None
        self.offered = False          # the last on_master set passed rule (1) of _due
        self.reanchors = 0            # restarts from a learned mounting (firmware_py/reanchor.py)
        self.reanchor_reason = ""     # why the last one (the mounting, or the hull's flexure level)
        # the mounting's prior of the running filter: the configured one, or after a restart on a
        # learned flexure level the reach of that level (TransferAlignment._step)
        self._mount_sigma = cfg.mounting_sigma
        # the master timing walk at this filter's start (follow_master_timing); None: not seen yet
        self._timing_base: float | None = None
        # the master's own attitude error (roll/pitch, heading variance, rad^2) as its newest set
        # states it: a consider term of the reported sigma (consistency.master_error_variance)
        self.master_att_var: tuple[float, float] = (0.0, 0.0)
        # the bias drift a measured temperature change allows: per step, tempco^2 x track.take()
        self.thermal = TemperatureTrack()
        # the hull's flexure level learned from the flexure states (firmware_py/flexure_level.py):
        # a fact of the hull, so it outlives the filter's restarts
        self.flex_level = FlexureLevel(cfg.flexure_sigma)
        self._adapt_flex = (cfg.adaptive_flexure and cfg.filter == "robust"
                            and self.layout.flex is not None)
        # the mounting's estimate-increment check (firmware_py/increment_check.py): per filter run
        self.increments = (IncrementCheck() if cfg.increment_check and cfg.filter == "robust"
                           and self.layout.mount is not None else None)
        self._tempco2 = (imu.gyro_bias_tempco ** 2, imu.accel_bias_tempco ** 2)
        # the restarted engine running beside this one until it takes the outputs over
        # (HANDOVER_US; the loop swaps it in once handover_ready)
        self.successor: TransferAlignment | None = None
        self._successor_since = 0
        self.handover_ready = False
        ix = np.arange(self.layout.n)
        self._bias_diag = (ix[self.layout.eps], ix[self.layout.nabla])

    # ------------------------------------------------------------------ start / priors
    def start(self, t_us: int, master: MasterMeasurement, lat: float, lon: float,
              h: float) -> None:
        """Coarse alignment: attitude from master x mounting, velocity from master + lever arm."""
        if not self._started:
            # the safe state a fault returns to (configuration or loaded calibration)
            self._init_errors = self.errors
        e = self.errors
        q_nm = euler2q(float(master.roll), float(master.pitch), float(master.heading))
        self.master_att_var = master_error_variance(*self._master_att_sigmas(master))
        rb = master.rate_body
        w_m = self._omega_nb(q_nm, tuple(float(c) for c in rb) if rb is not None else (0.0, 0.0, 0.0), lat)
        # The set is valid at its TOV (less the delay estimate), the strapdown starts at t_us: a
        # transport latency later. Carry the master attitude over that interval with its own
        # rate: under 5 deg/s of roll a 50 ms latency is 0.25 deg of start error, and P0 ties
        # the start error to the mounting (the coarse attitude *is* master x mounting), so the
        # filter would learn it as mounting and keep it (master latency 50 ms: +30-50 % RMS).
        lag = (int(t_us) - int(master.tov_us) + int(round(e.delay * 1e6))) * 1e-6
        if rb is not None and 0.0 < lag <= self.cfg.max_master_age_s:
            q_nm = qnormalize(qmul(q_nm, rv2q(w_m[0] * lag, w_m[1] * lag, w_m[2] * lag)))
        q_ns = qnormalize(qmul(q_nm, e.q_ms))
        self.anchor = MountingAnchor(e.q_ms)     # the mounting columns' linearization point
        vl = meas.lever_arm_velocity(q_nm, w_m, e.lever_arm)
        v0 = tuple(float(a) + b for a, b in zip(master.vel_enu, vl))
        self.nav = Strapdown(float(lat), float(lon), float(h), q_ns, v0)
        self.nav.last_fn = (0.0, 0.0, gravity(float(lat), float(h)))   # until the first step
        self._t_imu = int(t_us)
        self._dt_imu = 0.005
        self._t_filter = int(master.tov_us) - int(round(e.delay * 1e6))
        self._last_tov: int | None = None
        self._prev_tov: int | None = None
        self._offered_tov = int(master.tov_us)
        self._m_dt_us = self._period_us
        self._w = qrot_t(e.q_ms, w_m)                 # stern body rate, until the IMU speaks
        self._f: tuple[float, float, float] | None = None   # the last sample's body specific force
        self.hist = SternHistory(self.cfg.history)
        self._wsum = [0.0, 0.0, 0.0]
        self._cum_prev: tuple | None = None
        fs = self.nav.fn_sum
        self.hist.push(self._t_imu, self.nav.q, self.nav.v, self._w, (0.0, 0.0, 0.0, fs[0], fs[1], fs[2]))
        self._reset_filter()
        self._started = True

    def _master_att_sigmas(self, m: MasterMeasurement) -> tuple[float, float]:
        """The (roll/pitch, heading) 1-sigma of ``m``'s attitude: what the master reports, the
        configured sigmas where it reports none (R of each step, and the master's consider term)."""
        cfg = self.cfg
        return (m.att_sigma if m.att_sigma is not None else cfg.master_att_sigma,
                m.heading_sigma if m.heading_sigma is not None else cfg.master_heading_sigma)

    def _safe_restart(self, m: MasterMeasurement, why: str) -> None:
        """Fault recovery: back to the start parameters and a coarse alignment on ``m``.

        Resetting only the covariance is not enough: a diverging filter has already fed wrong
        corrections (biases, mounting) into the solution before the check trips.
        """
        self._fault(why)
        self._mount_sigma = self.cfg.mounting_sigma
        self._start_again(m, self._init_errors)

    def _reanchor(self, m: MasterMeasurement, why: str, mount_sigma: float | None = None) -> None:
        """Start the filter again from the learned mounting, the other parameters back to their
        start values (firmware_py/reanchor.py says why; ``why``: the loop's event says it);
        ``mount_sigma``: the learned mounting's prior for the new run (None: the configured one)."""
        self._reanchor_into(self, m, why, mount_sigma)

    def _reanchor_into(self, eng: TransferAlignment, m: MasterMeasurement, why: str,
                       mount_sigma: float | None) -> None:
        """Start ``eng`` (this engine, or a new one beside it) as this engine re-anchored: one
        restart more, the learned mounting with ``mount_sigma`` as its prior, the other parameters
        back to their start values, the temperature span from now, at this engine's IMU time and
        position."""
        eng.reanchors = self.reanchors + 1
        eng.reanchor_reason = why
        eng._mount_sigma = mount_sigma if mount_sigma is not None else self.cfg.mounting_sigma
        self._start_again(m, replace(self._init_errors, q_ms=self.errors.q_ms), eng)

    def _start_successor(self, m: MasterMeasurement, why: str, mount_sigma: float) -> None:
        """:meth:`_reanchor` as a new engine beside this one (make before break, HANDOVER_US),
        on the learned flexure level, while this engine keeps the outputs. The hull's level goes
        on being learned by each engine on its own filter's states; the successor's is the one
        kept."""
        s = TransferAlignment(self.cfg)
        s._started = True               # a restart: the safe state a fault returns to stays ours
        s._init_errors = self._init_errors
        s._faults, s.last_fault = self._faults, self.last_fault
        s.thermal.ref = self.thermal.ref
        s.flex_level = copy.deepcopy(self.flex_level)
        s.model.set_flexure_scale(s.flex_level.scale)
        self._reanchor_into(s, m, why, mount_sigma)
        self.successor = s
        self._successor_since = m.tov_us
        self.handover_ready = False

    def take_successor(self) -> TransferAlignment:
        """The successor, once :attr:`handover_ready` (the loop's swap); this engine is done."""
        s = self.successor
        assert s is not None
        self.successor = None
        self.handover_ready = False
        return s

    def _start_again(self, m: MasterMeasurement, errors: SensorErrors,
                     eng: TransferAlignment | None = None) -> None:
        """Coarse alignment of ``eng`` (this engine when None) on ``m`` at this engine's position
        and IMU time, from ``errors``."""
        e = eng if eng is not None else self
        nav = self.nav
        assert nav is not None          # restarts follow a start
        e.errors = errors
        e.thermal.restart()           # the prior covers the bias at today's temperature
        e.start(self._t_imu, m, nav.lat, nav.lon, nav.h)

    def _initial_P(self) -> np.ndarray:
        cfg, L = self.cfg, self.layout
        P = np.zeros((L.n, L.n))
        for b, s in L.blocks:
            P[s, s] = np.diag(b.variance(cfg))
        # coupling: phi0 = C_ns (mu + theta0) + master error. The initial attitude *is* master x
        # mounting, so phi starts fully correlated with the mounting and flexure errors (the
        # mounting part of phi's variance is there even when mu is not estimated)
        nav = self.nav
        assert nav is not None          # the filter starts on a started strapdown
        c_ns = q2dcm(nav.q)
        p_mu = np.eye(3) * self._mount_sigma ** 2
        p_th = np.diag([cfg.flexure_sigma ** 2 * k for k in self.flex_level.scale])
        p_phi = P[L.phi, L.phi] + c_ns @ p_mu @ c_ns.T
        if L.flex is not None:
            P[L.flex, L.flex] = p_th            # the level learned before a restart, if any
            P[L.flex_rate, L.flex_rate] = p_th * cfg.flexure_beta ** 2
            p_phi = p_phi + c_ns @ p_th @ c_ns.T
            P[L.phi, L.flex] = c_ns @ p_th
            P[L.flex, L.phi] = (c_ns @ p_th).T
        P[L.phi, L.phi] = p_phi
        if L.mount is not None:
            P[L.mount, L.mount] = p_mu
            P[L.phi, L.mount] = c_ns @ p_mu
            P[L.mount, L.phi] = (c_ns @ p_mu).T
        # mu and theta are both taken out of phi's variance only through the correlation; add a
        # small independent floor so P0 is strictly positive definite
        P += np.eye(L.n) * 1e-14
        return P

    def _reset_filter(self) -> None:
        cfg = self.cfg
        P0 = self._initial_P()
        # the delay's prior (or the delay learned so far) stands for the timing at this start
        self._timing_base = None
        self._flex_start_scale = tuple(self.flex_level.scale)   # the level this run starts at
        if self.increments is not None:
            self.increments.reset()
        self._p0_start = (np.diag(P0).copy(), self._t_filter)     # the observability's reference
        x0 = np.zeros(self.layout.n)
        if cfg.filter == "robust":
            self.kf = kalman.make_filter("robust", x0, P0, b=cfg.sage_husa_b, r_floor=cfg.r_floor,
                                         r_ceiling=cfg.r_ceiling, gate_prob=cfg.gate_prob)
        else:
            self.kf = kalman.make_filter(cfg.filter, x0, P0, b=cfg.sage_husa_b, first_k=cfg.sage_husa_first_k)

    def follow_master_timing(self, walk_s: float) -> None:
        """The master's age on arrival has walked ``walk_s`` from its reference (the loop's
        MasterAgeMonitor). The filter's delay is a constant by design; when the timing moves, each
        move since the last one given (at least :data:`TIMING_STEP_S`) goes into the delay's
        variance as its square, so the filter can follow a clock that walks, as far as the motion
        shows the move in the master's data. A move in the transport alone (its stamps right) leaves
        the data where they were, and the delay estimate stays: the filter decides, the walk only
        frees it (docs/consistency.md, phase 26)."""
        if self.successor is not None:
            self.successor.follow_master_timing(walk_s)
        L = self.layout
        if self.kf is None or L.delay is None:
            return
        base = self._timing_base
        if base is None:
            self._timing_base = walk_s
            return
        move = walk_s - base
        # a walk beyond the master age the loop accepts is a time base that jumped (the loop
        # learns it again and the alignment restarts), not a delay to follow
        if abs(move) >= TIMING_STEP_S and abs(walk_s) <= self.cfg.max_master_age_s:
            i = L.delay.start
            self.kf.P[i, i] += move * move
            self._timing_base = walk_s

    # ------------------------------------------------------------------ IMU path (hot)
    def on_imu(self, t_us: int, gyro, accel) -> None:
        if self.successor is not None:
            self.successor.on_imu(t_us, gyro, accel)
        nav = self.nav
        if nav is None:
            return
        dt = (t_us - self._t_imu) * 1e-6
        if dt <= 0.0:
            return
        wx, wy, wz, fx, fy, fz = compensate(self.errors, gyro, accel)
        if not ((wx + wy + wz + fx + fy + fz) - (wx + wy + wz + fx + fy + fz) == 0.0):
            self._fault("non-finite IMU sample skipped")
            self._t_imu = t_us
            nav.reset_history()
            return
        if dt > 0.1:          # a gap: the previous increment no longer describes the motion
            nav.reset_history()
        pf = self._f
        if pf is not None and dt > LOST_SAMPLES_RATIO * self._dt_imu:
            # samples were lost: the new one is the mean over its own interval only. The lost
            # stretch before it is bridged by the mean of the samples on either side: the new
            # sample alone is off by about half the angular acceleration times the gap squared
            # (0.3 deg over 0.5 s on a ship rolling 5 deg at 9 s), the trapezoid by that times
            # gap x 2 pi / period / 6 (0.06 there; docs/consistency.md, phase 25)
            d0 = self._dt_imu
            dl = 0.5 * (dt - d0)
            pw = self._w
            gx, gy, gz = wx * d0 + (wx + pw[0]) * dl, wy * d0 + (wy + pw[1]) * dl, wz * d0 + (wz + pw[2]) * dl
            nav.update(gx, gy, gz, fx * d0 + (fx + pf[0]) * dl, fy * d0 + (fy + pf[1]) * dl,
                       fz * d0 + (fz + pf[2]) * dl, dt)
        else:
            gx, gy, gz = wx * dt, wy * dt, wz * dt
            nav.update(gx, gy, gz, fx * dt, fy * dt, fz * dt, dt)
        self._t_imu = t_us
        self._dt_imu = dt
        self._w = w = (wx, wy, wz)
        self._f = (fx, fy, fz)
        ws = self._wsum                      # cumulative: means over any interval by differences
        ws[0] += gx
        ws[1] += gy
        ws[2] += gz
        fs = nav.fn_sum
        # SternHistory.push, inlined: this runs for every IMU sample
        h = self.hist
        i = h.newest + 1
        if i == h.size:
            i = 0
        h.newest = i
        h.t[i] = t_us
        h.q[i] = nav.q
        h.v[i] = nav.v
        h.w[i] = w
        h.cum[i] = (ws[0], ws[1], ws[2], fs[0], fs[1], fs[2])
        if h.count < h.size:
            h.count += 1

    def on_temperature(self, temp_c: float) -> None:
        """The IMU's case temperature (IMU_TEMP), degC: a change widens the bias model at the
        next filter step (firmware_py/thermal.py). Cheap: the loop calls it per master set."""
        self.thermal.observe(temp_c)
        if self.successor is not None:
            self.successor.on_temperature(temp_c)

    def on_position(self, lat: float, lon: float, h: float) -> None:
        """Master position for the Earth model (the stern's own position is not observable)."""
        if self.nav is not None and math.isfinite(lat) and math.isfinite(lon) and math.isfinite(h):
            self.nav.lat, self.nav.lon, self.nav.h = float(lat), float(lon), float(h)
        if self.successor is not None:
            self.successor.on_position(lat, lon, h)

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

    def solution(self, t_us: int) -> Solution:
        """Attitude at ``t_us``, body rate, 1-sigma and health in one snapshot (for outputs)."""
        return Solution(self.attitude_at(t_us), self.rate_body(), self.attitude_sigma(), self.healthy)

    @property
    def t_imu_us(self) -> int:
        """Time of the last IMU sample integrated (the time :meth:`attitude_sigma` is at)."""
        return self._t_imu

    def attitude_sigma(self, t_us: int | None = None) -> tuple[float, float, float]:
        """1-sigma (roll, pitch, heading) of the stern attitude from the phi covariance (rad), at
        the last IMU sample or, ``t_us``, at a later IMU time with no filter step in between."""
        if self.kf is None:
            return (float("nan"),) * 3
        _, (vr, vp, vh), eps2, _ = self._step_sigma()
        # growth since the last filter step (master gap / coasting): ARW plus the gyro-bias
        # uncertainty integrated over the gap
        t = max(((self._t_imu if t_us is None else t_us) - self._t_filter) * 1e-6, 0.0)
        grow = self.cfg.imu.gyro_arw ** 2 * t + eps2 * t * t
        sqrt = math.sqrt        # per output and tick: no generator
        return (sqrt(vr + grow), sqrt(vp + grow), sqrt(vh + grow))

    def _step_sigma(self) -> tuple:
        """(key, Euler variances, mean gyro-bias variance, Euler Jacobian as rows) of this filter
        step. P changes only at a filter step: cached per step (the output loop asks at 100 Hz)."""
        key = (self._updates, self._faults, id(self.kf))
        c = self._sigma_cache
        if c is None or c[0] != key:
            L, nav, kf = self.layout, self.nav, self.kf
            assert nav is not None and kf is not None   # a filter runs on a started strapdown
            J = euler_jacobian(nav.q)
            d = np.diag(J @ kf.P[L.phi, L.phi] @ J.T)
            eps2 = float(np.mean(np.diag(kf.P)[L.eps]))
            c = self._sigma_cache = (key, tuple(float(max(x, 0.0)) for x in d), eps2, J.tolist())
        return c

    def attitude_jacobian(self) -> list:
        """d(roll, pitch, heading)/d(phi) at this filter step (rows; the projection
        :meth:`attitude_sigma` uses, shared by the consider terms of firmware_py/integrity.py)."""
        return self._step_sigma()[3]

    def estimates(self) -> Estimates:
        r = self._last_update
        ratio = r.r_ratio if r is not None else (1.0,) * 6
        rej = getattr(self.kf, "rejected", 0) if self.kf is not None else 0
        e = self.errors
        return Estimates(e.gyro_bias, e.accel_bias, e.lever_arm, e.mounting,
                         e.delay, r.nis_vel if r else float("nan"),
                         r.nis_att if r else float("nan"), sum(ratio[:3]) / 3.0,
                         sum(ratio[3:]) / 3.0, rej, self._updates, self._faults, tuple(ratio),
                         e.gyro_scale, e.accel_scale)

    def calibration(self) -> dict:
        """Warm-start values (firmware_py.calibration.FIELDS): mounting (rad), lever arm (m),
        biases, delay (s), gyro scale; the hull's flexure level once one was learned."""
        cal = self.errors.to_calibration()
        if self._adapt_flex and self.flex_level.scale != [1.0, 1.0, 1.0]:
            cal["flexure_level"] = self.flex_level.sigma_factor()
        return cal

    def load_calibration(self, d: dict) -> None:
        """Apply a :meth:`calibration` dict, or part of one (before :meth:`start`; priors keep
        their sigmas). Validated by :func:`firmware_py.calibration.validate` (CalibrationError,
        a ValueError, when unusable)."""
        cal = calmod.validate(d, partial=True)
        self.errors = self.errors.with_calibration(cal)
        if "flexure_level" in cal and self._adapt_flex:     # the hull as learned before
            self.flex_level.preset(cal["flexure_level"])
            self.model.set_flexure_scale(self.flex_level.scale)

    # ------------------------------------------------------------------ filter step
    def _due(self, tov_us: int) -> bool:
        """The one filter-period throttle: is master set ``tov_us`` due for a filter step?

        Two rules, both about the update rate being the configured one and not one master set
        early. (1) With ``master_period_s`` configured (the firmware does), a set is *offered*
        only a filter period (less half a nominal master period) after the last set offered or
        the start; sets in between are skipped before anything else sees them. (2) An offered set
        runs a step when a filter period has passed since the last *step*, with a tolerance below
        half the measured interval between offered sets.
        """
        self.offered = False
        if self._offer_tol_us is not None:
            if tov_us - self._offered_tov < self._period_us - self._offer_tol_us:
                return False
            self._offered_tov = tov_us
        self.offered = True
        if self._prev_tov is not None and tov_us > self._prev_tov:
            self._m_dt_us = tov_us - self._prev_tov
        self._prev_tov = tov_us
        tol = min(self._period_us // 5, self._m_dt_us // 2)
        return self._last_tov is None or tov_us - self._last_tov >= self._period_us - tol

    def on_master(self, m: MasterMeasurement) -> UpdateResult | None:
        s = self.successor
        if s is not None:
            s.on_master(m)
            if m.tov_us - self._successor_since >= HANDOVER_US:
                self.handover_ready = True
        if not self._started or not self._due(m.tov_us):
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

    def _omega_nb(self, q_nb, w_ib, lat=None) -> tuple[float, float, float]:
        """Body rate relative to the nav frame: w_ib - C_bn w_in."""
        if self.nav is not None:
            w_in = self.nav.omega_in()
        else:
            from .earth import RATE
            w_in = (0.0, RATE * math.cos(lat), RATE * math.sin(lat))
        a = qrot_t(q_nb, w_in)
        return (w_ib[0] - a[0], w_ib[1] - a[1], w_ib[2] - a[2])

    def _step(self, m: MasterMeasurement) -> UpdateResult | None:
        cfg, L, nav, e = self.cfg, self.layout, self.nav, self.errors
        t_eval = int(m.tov_us) - int(round(e.delay * 1e6))
        if (self._t_imu - t_eval) * 1e-6 > cfg.max_master_age_s:
            return None
        # a comparison instant ahead of the stern solution (a wrong delay estimate, or a master
        # clock ahead) is clamped rather than skipped: skipping would freeze the delay estimate
        t_max = self.hist.newest_t + int(cfg.max_extrapolation_s * 1e6)
        if t_eval > t_max:
            t_eval = t_max
        st = self.hist.at(t_eval, cfg.max_extrapolation_s)
        if st is None:
            return None
        dt = (t_eval - self._t_filter) * 1e-6
        if dt <= 0.0:
            return None
        q_s, v_s, w_s, cum = st
        assert nav is not None          # a history entry comes from a started strapdown
        if not (_fin3(m.vel_enu) and (m.rate_body is None or _fin3(m.rate_body))
                and _fin3((m.roll, m.pitch, m.heading))):
            self._fault("non-finite master measurement skipped")
            return None
        self._last_tov = m.tov_us

        # ---- predict to t_eval (sub-steps if a gap made dt long)
        # mean body rate and nav specific force over exactly the filter step (t_prev, t_eval]
        c_ns = q2dcm(q_s)
        cp = self._cum_prev
        self._cum_prev = cum
        if cp is None:
            w_mean, f_n = w_s, nav.last_fn
        else:
            k = 1.0 / dt
            w_mean = ((cum[0] - cp[0]) * k, (cum[1] - cp[1]) * k, (cum[2] - cp[2]) * k)
            f_n = ((cum[3] - cp[3]) * k, (cum[4] - cp[4]) * k, (cum[5] - cp[5]) * k)
            nav.last_fn = f_n
        force_blocks = L.ascale is not None or L.arot is not None or L.gsens is not None
        F = self.model.F(c_ns, f_n, v_s, nav.lat, nav.h, w_mean, c_ns.T @ f_n if force_blocks else None)
        nsub = max(1, int(math.ceil(dt / (2.0 * cfg.update_period_s))))
        phi, qd = self.model.discretize(F, dt / nsub)
        dq = self.thermal.take()
        if dq != 0.0:               # the temperature moved since the last step
            dq /= nsub
            ge, ae = self._bias_diag
            qd[ge, ge] += self._tempco2[0] * dq
            qd[ae, ae] += self._tempco2[1] * dq
        for _ in range(nsub):
            self.kf.predict(phi, qd)
        self._t_filter = t_eval

        # ---- measurement
        q_nm = euler2q(float(m.roll), float(m.pitch), float(m.heading))
        c_nm = q2dcm(q_nm)
        if cfg.rate_source == "master" and m.rate_body is not None:
            w_m = self._omega_nb(q_nm, m.rate_body)
        else:
            w_m = qrot(e.q_ms, self._omega_nb(q_s, w_s))
        vl = meas.lever_arm_velocity(q_nm, w_m, e.lever_arm)
        mv = m.vel_enu
        z = np.empty(6)
        z[0] = v_s[0] - mv[0] - vl[0]
        z[1] = v_s[1] - mv[1] - vl[1]
        z[2] = v_s[2] - mv[2] - vl[2]
        z[3:] = meas.attitude_residual(q_s, qmul(q_nm, e.q_ms))
        a_n = (f_n[0], f_n[1], f_n[2] - gravity(nav.lat, nav.h))   # Coriolis: < 1e-3 m/s^2
        w_ns_n = qrot(q_s, self._omega_nb(q_s, w_s))
        # mounting/flexure columns use master x *initial* mounting, not the estimate: in the
        # unobservable phi/mu direction the estimate wanders, and an H that follows it would
        # feed the filter information that does not exist (EKF inconsistency; first-estimate
        # Jacobian). The master attitude is measured, so this reference carries no such drift.
        c_ref = q2dcm(qmul(q_nm, self.anchor.q_ms0))
        H = meas.build_H(L, c_nm, w_m, c_ref, a_n, w_ns_n, cfg.h_variant, out=self._H)
        vs = m.vel_sigma if m.vel_sigma is not None else cfg.master_vel_sigma
        sa, sh = self._master_att_sigmas(m)
        self.master_att_var = master_error_variance(sa, sh)
        rv = vs * vs
        if cfg.rate_source == "stern":   # stern gyro noise enters through w x r
            imu = cfg.imu
            rn = e.lever_arm
            r2 = rn[0] ** 2 + rn[1] ** 2 + rn[2] ** 2
            n_avg = min(RATE_AVG, self.hist.count)
            rv += imu.gyro_arw ** 2 / (self._dt_imu * n_avg) * r2 * (2.0 / 3.0)
        if not cfg.velocity_matching:
            rv = 1e8
        R = np.diag([rv, rv, rv, sa * sa, sa * sa, sh * sh])

        inc = self.increments
        if inc is not None:
            mu = L.mount
            x_mu = self.kf.x[mu].copy()
            p_mu = self.kf.P.diagonal()[mu].tolist()
        info = self.kf.update(z, H, R)
        if inc is not None:
            inc.observe((self.kf.x[mu] - x_mu).tolist(), p_mu, self.kf.P.diagonal()[mu].tolist(), dt)
        if self._adapt_flex:
            fx = L.flex
            fl = self.flex_level
            if fl.observe(self.kf.x[fx].tolist(), self.kf.P.diagonal()[fx].tolist(), dt):
                self.model.set_flexure_scale(fl.scale)

        # ---- health, then feedback
        x, P = self.kf.x, self.kf.P
        ok = bool(np.isfinite(x).all()) and kalman.is_positive_definite(P)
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
            if (self._adapt_flex and self.reanchors < MAX_RESTARTS and self.successor is None
                    and self.flex_level.restart_due(self._flex_start_scale)):
                sf = self.flex_level.sigma_factor()
                fx, fy, fz = (60.0 * math.degrees(cfg.flexure_sigma) * k for k in sf)
                # the learned mounting is off by what the bending pushed into it: a few of the
                # learned level's sigmas, not the configured installation's uncertainty (a fresh
                # 1 deg prior lets the bending drag the heading while the filter converges again:
                # at 6x the configured hull, heading RMS -20 %; docs/consistency.md, phase 20)
                reach = MOUNT_REACH * cfg.flexure_sigma * max(sf)
                p_mount = float(self.kf.P.diagonal()[L.mount].max()) if L.mount is not None else 0.0
                self._start_successor(m, f"the hull flexes more than flexure_sigma_arcmin (learned "
                                         f"{fx:.1f}/{fy:.1f}/{fz:.1f} arcmin about x/y/z)",
                                      min(cfg.mounting_sigma, math.sqrt(reach * reach + p_mount)))
            elif (L.mount is not None and self.reanchors < MAX_RESTARTS
                    and self.anchor.restart_due(self.errors.q_ms, t_eval,
                                                math.sqrt(float(self.kf.P.diagonal()[L.mount].max())))):
                self._reanchor(m, "mounting far from the configured one")
        self._updates += 1
        res = UpdateResult(t_eval, tuple(info.innovation.tolist()), float(info.nis[0]),
                           float(info.nis[1]), bool(info.accepted[0]), bool(info.accepted[1]),
                           tuple(info.r_ratio.tolist()), ok,
                           self.flex_level.mismatch(self._flex_start_scale) if self._adapt_flex else 1.0,
                           inc.factor_rph if inc is not None else NO_WIDENING,
                           inc.drag_var_rph if inc is not None else NO_DRAG)
        self._last_update = res
        return res

    def _plausible(self, x: np.ndarray) -> bool:
        """Corrections a sane filter cannot produce in one step (a broken one can: 'paper')."""
        L, cfg = self.layout, self.cfg
        lim = self._limits
        if lim is None:     # per state: its block's bound (inf: none); one comparison per step
            lim = np.full(L.n, np.inf)
            for b, s in L.blocks:
                if b.bound is not None:
                    lim[s] = b.bound(cfg)
            self._limits = lim
        if (np.abs(x) > lim).any():
            return False
        # the delay estimate itself must stay within the master age the loop accepts
        if L.delay is not None and abs(self.errors.delay + float(x[L.delay][0])) > cfg.max_master_age_s:
            return False
        return True

    def _feedback(self, x: np.ndarray, t_eval: int) -> None:
        L, nav = self.layout, self.nav
        assert nav is not None
        # dv and phi correct the strapdown solution, and the history entries at or after the
        # comparison instant, so the next interpolation sees a consistent solution
        xl = x.tolist()             # floats once (the feeds take float(...) of each element)
        dvx, dvy, dvz = xl[L.dv]
        ph = L.phi.start
        qc = rv2q(xl[ph], xl[ph + 1], xl[ph + 2])
        nav.q = qnormalize(qmul(qc, nav.q))
        v = nav.v
        nav.v = (v[0] - dvx, v[1] - dvy, v[2] - dvz)
        self.hist.correct(qc, dvx, dvy, dvz, t_eval)
        # the parameter blocks go into the SensorErrors value (flexure stays in the filter)
        e = self.errors
        upd: dict[str, Any] = {}
        for b, s in L.blocks:
            if b.feed is not None and b.param is not None:     # a fed block names its field
                upd[b.param] = b.feed(getattr(e, b.param), xl[s])
        x[self._fed] = 0.0           # dv, phi and the parameter blocks: zeroed, fed back
        self.errors = replace(e, **upd)

    # ------------------------------------------------------------------ diagnostics
    @property
    def fault_count(self) -> int:
        """Faults so far (safe restarts and skipped non-finite inputs); a change means a new one."""
        return self._faults

    def state_sigma(self) -> dict:
        """1-sigma per named state block (for tools and tests)."""
        return block_sigmas(self.layout.blocks, self.kf.P)

    def uncertainty(self) -> dict:
        """1-sigma and prior variance left of the reported parameter blocks (firmware_py/observability.py)."""
        if self.kf is None:
            return obs.prior_uncertainty(self.cfg)
        p0, t0 = self._p0_start
        return obs.filter_uncertainty(self.cfg, self.layout, self.kf.P, p0, np.diag(self.model.F0),
                                      np.diag(self.model.Qc), (self._t_filter - t0) * 1e-6, self.errors.q_ms)

    def stern_state(self):
        """(q_nb, v_enu) of the corrected stern solution at the last IMU sample."""
        return self.nav.q, self.nav.v
