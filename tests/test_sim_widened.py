"""Widened sensor model (opt-in, issue 13): the error terms the filter does not model are really
present in the simulated samples, and the datasheet path is untouched by the option."""
import dataclasses
import math

import numpy as np
import pytest

from tools.sim.simulation import simulate
from tools.sim.scenarios import SCENARIOS, get_scenario
from tools.sim.sensors import (G0, WIDENED_GRADES, corrupt_imu_widened, corrupt_triad_widened,
                               get_imu_grade, get_widened_grade, warmup_temperature)

DEG = math.pi / 180.0


def _quiet(grade):
    """The datasheet grade without noise, instability and quantization (isolates the widened terms)."""
    z = dict(bias_instability=0.0, white=0.0, quantization=0.0)
    return dataclasses.replace(grade, gyro=dataclasses.replace(grade.gyro, **z),
                               accel=dataclasses.replace(grade.accel, **z))


def test_misalignment_is_a_full_matrix_and_triads_are_rotated_against_each_other():
    g = _quiet(get_imu_grade("consumer"))
    n = 10
    f = np.tile([0.0, 0.0, G0], (n, 1))
    w = np.zeros((n, 3))
    (gy, gerr), (ac, aerr) = corrupt_imu_widened(w, f, g, "consumer", 0.005, np.random.default_rng(3))
    off = aerr.matrix - np.diag(np.diag(aerr.matrix))
    # not symmetric: the antisymmetric part (a rotation the symmetric model never produces) is of
    # the order of the per-element misalignment
    asym = 0.5 * (off - off.T)
    assert np.max(np.abs(asym)) > 0.1 * get_widened_grade("consumer").accel.misalignment
    # the accelerometer matrix contains the accel-vs-gyro rotation: it is not the gyro matrix
    assert not np.allclose(aerr.matrix, gerr.matrix)


def test_turn_on_bias_at_or_beyond_the_limit_and_scale_asymmetry():
    g = _quiet(get_imu_grade("adis16470")).accel
    wg = get_widened_grade("adis16470")
    wide = dataclasses.replace(wg.accel, bias_tempco=0.0, scale_factor=0.0, misalignment=0.0)
    x = np.array([[5.0, 5.0, 5.0], [-5.0, -5.0, -5.0]])
    y, err = corrupt_triad_widened(x, g, wide, wg, 0.005, np.random.default_rng(7))
    mag = np.abs(err.turn_on_bias) / wide.turn_on_bias
    assert np.all(mag >= wg.turn_on_factor[0]) and np.all(mag <= wg.turn_on_factor[1])
    # +x and -x give different magnitudes once the bias is removed: scale asymmetry
    pos, neg = y[0] - err.bias[0], -(y[1] - err.bias[1])
    assert np.all(np.abs(pos - neg) > 0.0)


def test_gyro_g_sensitivity_and_temperature_drift():
    g = _quiet(get_imu_grade("consumer"))
    wg = get_widened_grade("consumer")
    n = 2000
    dt = 0.5
    w = np.zeros((n, 3))
    f_up = np.tile([0.0, 0.0, G0], (n, 1))
    f_side = np.tile([G0, 0.0, 0.0], (n, 1))
    (a, ea), _ = corrupt_imu_widened(w, f_up, g, "consumer", dt, np.random.default_rng(5))
    (b, eb), _ = corrupt_imu_widened(w, f_side, g, "consumer", dt, np.random.default_rng(5))
    # same seed, same turn-on: the difference is only the linear-g term G (f_up - f_side)
    d = a - b
    assert np.max(np.abs(d[0])) > 0.1 * wg.gyro.g_sensitivity * G0
    # bias drifts with the warm-up temperature
    assert warmup_temperature(np.array([n * dt]), wg)[0] == pytest.approx(wg.warmup_k, rel=0.05)
    assert np.max(np.abs(ea.bias[-1] - ea.bias[0])) > 0.1 * wg.gyro.bias_tempco * wg.warmup_k


def test_widened_is_opt_in_and_seeded():
    sc = get_scenario("ship-ss3").with_overrides(duration_s=5.0)
    base = simulate(sc, 4)
    wide = simulate(sc.with_overrides(sensor_model="widened"), 4)
    again = simulate(sc.with_overrides(sensor_model="widened"), 4)
    np.testing.assert_array_equal(wide.imu_gyro, again.imu_gyro)
    assert not np.array_equal(base.imu_gyro, wide.imu_gyro)
    # the truth (motion) is the same: only the sensor errors changed
    np.testing.assert_array_equal(base.truth.stern_att, wide.truth.stern_att)
    assert sc.sensor_model == "datasheet"
    with pytest.raises(ValueError, match="sensor_model"):
        sc.with_overrides(sensor_model="bogus")
    with pytest.raises(ValueError, match="widened"):
        sc.with_overrides(imu_grade="ideal", sensor_model="widened")


def test_new_scenarios_exist_and_every_grade_has_a_widened_model():
    for name in ("ship-ss2", "ship-harbour", "ship-straight", "ship-turns", "ship-consumer-calm"):
        assert name in SCENARIOS
    assert set(WIDENED_GRADES) == {"adis16465", "adis16470", "consumer"}
    # harbour is calmer than sea state 2, which is calmer than 3
    assert get_scenario("ship-harbour").ship.roll_amp_rad < get_scenario("ship-ss2").ship.roll_amp_rad \
        < get_scenario("ship-ss3").ship.roll_amp_rad


def test_hull_vibration_reaches_the_imu_as_exact_increments():
    """ship-vibration against ship-ss5, same seed: the same ship (the truth's attitude), the IMU's
    true increments and its measured rates differ by the vibration alone, at the lines'
    frequencies and amplitudes."""
    import math
    import numpy as np
    from tools.sim.simulation import simulate

    quiet, vib = get_scenario("ship-ss5"), get_scenario("ship-vibration")
    quiet.duration_s = vib.duration_s = 4.0
    a, b = simulate(quiet, 3), simulate(vib, 3)
    assert np.array_equal(a.truth.stern_att, b.truth.stern_att)
    fs = vib.imu_rate_hz
    for got in (b.truth.imu_dtheta - a.truth.imu_dtheta) * fs, b.imu_gyro - a.imu_gyro:
        f = np.fft.rfftfreq(len(got), 1.0 / fs)
        for ax in range(3):
            spec = np.abs(np.fft.rfft(got[:, ax])) * 2 / len(got)
            for line in vib.hull_vibration:
                k = int(np.argmin(np.abs(f - line.freq_hz)))
                # the mean rate over a sample interval: the line's amplitude times sinc(f / fs)
                want = line.angle_rad * 2 * math.pi * line.freq_hz * np.sinc(line.freq_hz / fs)
                assert spec[k] == pytest.approx(want, rel=0.02)
