"""Simulator truth: analytic building blocks, two-body kinematics, exactness against the strapdown."""
import math

import numpy as np
import pytest

from firmware_py import attitude as att
from firmware_py import earth
from firmware_py.strapdown import Strapdown
from tools.sim.motion import Pulse, ShipMotion, Sinusoid, VehicleMotion, pulse_sum
from tools.sim.simulation import simulate
from tools.sim.scenarios import get_scenario
from tools.sim.truth import (FlexureParams, build_model, dcm_to_quat_vec, euler_rates_to_body_rate,
                             markov2_discrete, simulate_markov2)

DEG = math.pi / 180.0


def _fd(f, t, h):
    return (f(t + h) - f(t - h)) / (2 * h)


def test_pulse_integral_and_derivatives():
    p = [Pulse(10.0, 20.0, 1.5), Pulse(25.0, 5.0, -0.7)]
    t = np.array([0.0, 9.0, 40.0])
    x, x1, _, _ = pulse_sum(t, p)
    assert x[0] == 0.0 and x[1] == 0.0
    assert x[2] == pytest.approx(1.5 - 0.7, abs=1e-12)
    assert np.all(x1[[0, 2]] == 0.0)
    tt = np.linspace(10.5, 29.5, 40)
    h = 1e-4
    for k in range(3):
        fd = _fd(lambda s: pulse_sum(s, p)[k], tt, h)
        an = pulse_sum(tt, p)[k + 1]
        np.testing.assert_allclose(fd, an, atol=1e-6 * (1 + np.abs(an).max()))


def test_body_rate_matches_dcm_derivative():
    m = ShipMotion(roll=[Sinusoid(12 * DEG, 9.0, 0.3)], pitch=[Sinusoid(4 * DEG, 6.0, 1.0)],
                   yaw=[Sinusoid(3 * DEG, 10.0, 2.0)], turns=[Pulse(0.0, 40.0, 1.0)])
    h = 1e-5
    for t0 in (3.0, 11.7, 27.2):
        tt = np.array([t0 - h, t0, t0 + h])
        e = m.evaluate(tt)
        c = att.euler_to_dcm(e.roll, e.pitch, e.heading)
        # C' = C [w x]
        wx = c[1].T @ (c[2] - c[0]) / (2 * h)
        w_fd = np.array([wx[2, 1], wx[0, 2], wx[1, 0]])
        w, wd = euler_rates_to_body_rate(e.roll, e.pitch, e.heading, e.droll, e.dpitch, e.dheading,
                                         e.ddroll, e.ddpitch, e.ddheading)
        np.testing.assert_allclose(w[1], w_fd, atol=1e-9)
        np.testing.assert_allclose(wd[1], (w[2] - w[0]) / (2 * h), atol=1e-7)


def test_vehicle_velocity_derivative_is_consistent():
    v = get_scenario("paper-vehicle-1").vehicle
    tt = np.linspace(55.0, 80.0, 30)
    h = 1e-4
    e = v.evaluate(tt)
    np.testing.assert_allclose(e.a_n, _fd(lambda s: v.evaluate(s).v_n, tt, h), atol=1e-6)
    np.testing.assert_allclose(e.droll, _fd(lambda s: v.evaluate(s).roll, tt, h), atol=1e-8)
    np.testing.assert_allclose(e.ddpitch, _fd(lambda s: v.evaluate(s).dpitch, tt, h), atol=1e-7)


def test_markov2_filter_matches_recursion_and_statistics():
    beta, sigma, dt, n = 2.146 / 8.0, 1e-3, 0.005, 400
    th, thd = simulate_markov2(beta, sigma, dt, n, np.random.default_rng(5))
    # same draws, explicit recursion
    phi, qd = markov2_discrete(beta, sigma, dt)
    rng = np.random.default_rng(5)
    x = np.linalg.cholesky(np.diag([sigma ** 2, (beta * sigma) ** 2])) @ rng.standard_normal(2)
    w = rng.standard_normal((n - 1, 2)) @ np.linalg.cholesky(qd).T
    xs = [x]
    for k in range(n - 1):
        x = phi @ x + w[k]
        xs.append(x)
    xs = np.array(xs)
    np.testing.assert_allclose(th, xs[:, 0], rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(thd, xs[:, 1], rtol=1e-9, atol=1e-15)
    # stationary std, long run (decimated samples ~ independent)
    th, thd = simulate_markov2(beta, sigma, 0.05, 400_000, np.random.default_rng(1))
    assert np.std(th) == pytest.approx(sigma, rel=0.05)
    assert np.std(thd) == pytest.approx(beta * sigma, rel=0.05)


def test_dcm_to_quat_vectorized_matches_reference():
    rng = np.random.default_rng(3)
    c = att.rotvec_to_dcm(rng.normal(size=(200, 3)) * 1.5)
    np.testing.assert_allclose(dcm_to_quat_vec(c), att.dcm_to_quat(c), atol=1e-12)


def _model(sc, seed=1, duration=60.0):
    rng = np.random.default_rng(seed)
    return build_model(sc.build_motion(rng), sc.lat_rad, sc.lon_rad, sc.h_m, sc.lever_arm_m,
                       sc.mounting_rad, sc.flexure, duration, sc.imu_rate_hz, rng)


def test_two_body_geometry_and_stern_velocity():
    sc = get_scenario("ship-ss5")
    model = _model(sc)
    t = np.array([20.0, 33.3, 41.0])
    k = model.evaluate(t)
    r_b = earth.lla_to_ecef(k.bow_lla[:, 0], k.bow_lla[:, 1], k.bow_lla[:, 2])
    r_s = earth.lla_to_ecef(k.stern_lla[:, 0], k.stern_lla[:, 1], k.stern_lla[:, 2])
    np.testing.assert_allclose(np.linalg.norm(r_s - r_b, axis=1), 24.0, atol=1e-6)
    # stern velocity = time derivative of the stern position (ENU at the stern)
    h = 2e-3
    kp, km = model.evaluate(t + h), model.evaluate(t - h)
    rp = earth.lla_to_ecef(*kp.stern_lla.T)
    rm = earth.lla_to_ecef(*km.stern_lla.T)
    v_e = (rp - rm) / (2 * h)
    v_n = np.einsum("kij,kj->ki", earth.dcm_ecef_to_enu(k.stern_lla[:, 0], k.stern_lla[:, 1]), v_e)
    np.testing.assert_allclose(v_n, k.stern_v_n, atol=1e-6)
    # the stern moves differently from the bow (rotation about the lever arm)
    assert np.max(np.abs(k.stern_v_n - k.bow_v_n)) > 0.1
    # stern attitude = bow * flexure * mounting, up to the ENU difference over 24 m (~4 urad)
    c_chain = k.c_nb @ att.rotvec_to_dcm(k.flex_rad) @ att.rotvec_to_dcm(np.array(sc.mounting_rad))
    d = np.abs(att.attitude_difference(k.c_ns, c_chain)).max()
    assert 1e-7 < d < 1e-5


def test_at_rest_imu_measures_gravity_and_earth_rate():
    sc = get_scenario("paper-vehicle-1")
    sc.vehicle = VehicleMotion(speed_mps=0.0, course_rad=0.7)
    sc.mounting_rad = (0.0, 0.0, 0.0)
    sc.flexure = FlexureParams()
    k = _model(sc, duration=2.0).evaluate(np.array([1.0]))
    lat = k.stern_lla[0, 0]
    np.testing.assert_allclose(np.linalg.norm(k.stern_f_s[0]), earth.gravity(lat, k.stern_lla[0, 2]),
                               rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(k.stern_w_is[0]), earth.RATE, rtol=1e-9)
    # level in the stern's own ENU (the rigid body is tilted by 20 m / R there: not in body axes)
    f_n = k.c_ns[0] @ k.stern_f_s[0]
    np.testing.assert_allclose(f_n[:2], 0.0, atol=1e-9)
    assert abs(k.stern_f_s[0, 1]) > 1e-5


def test_stern_attitude_at_agrees_with_rows_and_between():
    run = simulate(get_scenario("ship-flexure").with_overrides(duration=20.0, imu_grade="ideal"), 4)
    tr = run.truth
    r, p, h = tr.stern_attitude_at(tr.t_us[::97])
    np.testing.assert_allclose(r, tr.stern_roll[::97], atol=1e-12)
    np.testing.assert_allclose(p, tr.stern_pitch[::97], atol=1e-12)
    np.testing.assert_allclose(att.wrap_pi(h - tr.stern_heading[::97]), 0.0, atol=1e-12)
    mid = tr.t_us[100:102].mean()
    rm, pm, _ = tr.stern_attitude_at(np.array([mid]))
    assert min(tr.stern_roll[100:102]) - 1e-9 <= rm[0] <= max(tr.stern_roll[100:102]) + 1e-9


def _strapdown_error(name, duration, seed=2):
    sc = get_scenario(name).with_overrides(duration=duration, imu_grade="ideal")
    run = simulate(sc, seed)
    tr = run.truth
    q0 = att.dcm_to_quat(tr.stern_dcm_at(tr.t_us[:1])[0])
    sd = Strapdown(*tr.stern_lla[0], q_nb=tuple(q0), v_n=tuple(tr.stern_vel[0]))
    dt = 1.0 / sc.imu_rate_hz
    for dth, dv in zip(tr.imu_dtheta.tolist(), tr.imu_dv.tolist()):
        sd.update_increments(dth, dv, dt)
    c_end = att.quat_to_dcm(np.array(sd.q))
    c_true = att.euler_to_dcm(*tr.stern_att[-1])
    att_err = np.degrees(np.abs(att.attitude_difference(c_end, c_true)).max())
    vel_err = np.abs(np.array(sd.v) - tr.stern_vel[-1])
    return att_err, vel_err


@pytest.mark.parametrize("name", ["ship-ss6", "ship-flexure", "paper-vehicle-1"])
def test_ideal_stern_imu_through_project_strapdown_10_min(name):
    # the exactness criterion: < 1e-4 deg after 10 min
    att_err, vel_err = _strapdown_error(name, 600.0)
    assert att_err < 1e-4, att_err
    assert vel_err[:2].max() < 0.01, vel_err
