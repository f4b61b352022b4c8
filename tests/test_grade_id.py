"""IMU grade identification (firmware_py/grade_id.py, imu_grade = "adaptive"): the failure it
prevents is a model narrower than the hardware (a consumer part run with the ADIS16470 preset is
certain in the directions the motion does not observe) or wider than needed (a grade-free prior
costs an ADIS part 2-6x its error in calm water)."""
import math

import numpy as np
import pytest

from firmware_py.grade_id import IDENTIFY_S, GradeIdentifier, nearest_grade, noise_densities
from firmware_py.imu_model import IMU_GRADES, imu_preset

from tools.sim.harness import run_firmware, sim_frames


@pytest.mark.parametrize("grade", IMU_GRADES)
def test_white_noise_of_each_preset_is_identified_under_motion(grade):
    m = imu_preset(grade)
    rng = np.random.default_rng(7)
    fs, n = 200.0, int(200 * (IDENTIFY_S + 0.5))
    t = np.arange(n) / fs
    # a ship's roll (3 deg at 7 s) and heave on top of the noise: far below the band of the floor
    w = 0.052 * 2 * math.pi / 7.0 * np.cos(2 * math.pi * t / 7.0)
    gid = GradeIdentifier()
    for k in range(n):
        g = (w[k], 0.0, 0.01) + rng.normal(0.0, m.gyro_arw * math.sqrt(fs), 3)
        a = (0.5 * math.sin(t[k]), 0.0, 9.81) + rng.normal(0.0, m.accel_vrw * math.sqrt(fs), 3)
        gid.push(int(t[k] * 1e6), tuple(g), tuple(a))
    assert gid.ready and gid.grade == grade
    # one 2 s periodogram's median over its band: about 10 % per axis, 7 % over three (the
    # presets are 2.3-3x apart)
    assert gid.gyro_density == pytest.approx(m.gyro_arw, rel=0.2)
    assert gid.accel_density == pytest.approx(m.accel_vrw, rel=0.2)


def test_the_answer_is_always_a_preset_and_a_dead_sensor_is_the_widest_class():
    assert nearest_grade(1e-9, 1e-9) == "adis16465"
    assert nearest_grade(1.0, 1.0) == "consumer"
    assert nearest_grade(0.0, 1e-4) == "consumer" and nearest_grade(math.nan, 1e-4) == "consumer"


@pytest.mark.parametrize("grade", IMU_GRADES)
def test_firmware_identifies_the_simulated_unit_before_aligning(grade):
    run, frames = sim_frames("ship-ss3", duration=8.0, seed=4, imu_grade=grade, sensor_model="widened")
    fw, rx, _ = run_firmware(frames)
    assert fw.grade_id.grade == grade
    # the engine runs with that preset's model (noise, priors, consider magnitudes)
    assert fw.ta is not None and fw.ta.cfg.imu == imu_preset(grade)
    first = next(o for _, o in rx.outputs if o.att_valid)
    assert first.tov_us - frames[0].t_us >= IDENTIFY_S * 1e6


def _vibrating_unit(grade: str, fs: float, n: int, seed: int):
    """White noise of ``grade`` with a ship's roll and the scenario ship-vibration's hull lines on
    top (10 Hz at 5 mm/s and 0.005 deg, 25 Hz at 3 mm/s and 0.002 deg, tools/sim/scenarios.py),
    as the simulator makes them; (t s, gyro rad/s, accel m/s^2)."""
    from tools.sim.scenarios import get_scenario
    from tools.sim.sensors import vibration_increments

    m = imu_preset(grade)
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    gyro = rng.normal(0.0, m.gyro_arw * math.sqrt(fs), (n, 3))
    acc = rng.normal(0.0, m.accel_vrw * math.sqrt(fs), (n, 3)) + [0.0, 0.0, 9.81]
    gyro[:, 0] += 0.052 * 2 * math.pi / 7.0 * np.cos(2 * math.pi * t / 7.0)
    dth, dv = vibration_increments(np.r_[t[0] - 1.0 / fs, t], get_scenario("ship-vibration").hull_vibration, rng)
    return t, gyro + dth * fs, acc + dv * fs


def _second_difference_densities(gyro, acc, fs: float) -> tuple[float, float]:
    """(gyro, accel) density by the estimator before phase 18: the variance of each axis's second
    differences, median over axes: the reference the failures are shown against."""
    d2 = lambda x: np.median(np.sqrt(np.mean(np.diff(x, 2, axis=0) ** 2, axis=0) / (6.0 * fs)))
    return float(d2(gyro)), float(d2(acc))


@pytest.mark.parametrize("grade", ["adis16465", "adis16470"])
def test_hull_vibration_is_not_read_as_the_units_noise(grade):
    fs, n = 200.0, int(200 * (IDENTIFY_S + 0.5))
    t, gyro, acc = _vibrating_unit(grade, fs, n, 11)
    gid = GradeIdentifier()
    for k in range(n):
        gid.push(int(round(t[k] * 1e6)), tuple(gyro[k]), tuple(acc[k]))
    m = imu_preset(grade)
    assert gid.grade == grade
    assert gid.gyro_density == pytest.approx(m.gyro_arw, rel=0.2)
    assert gid.accel_density == pytest.approx(m.accel_vrw, rel=0.2)
    # the failure it prevents: the variance of second differences (the estimator before) reads
    # the vibration as noise, several times the unit's, and a noisier class
    old_gyro, old_acc = _second_difference_densities(gyro, acc, fs)
    assert old_acc > 5.0 * m.accel_vrw and nearest_grade(old_gyro, old_acc) != grade


def test_the_noise_floor_is_unbiased_for_white_noise_at_other_rates():
    rng = np.random.default_rng(5)
    for fs in (100.0, 200.0, 400.0):
        n = int(fs * IDENTIFY_S)
        ratios = [noise_densities(rng.normal(0.0, 1.0, (n, 6)), fs) * math.sqrt(fs) for _ in range(100)]
        assert float(np.mean(ratios)) == pytest.approx(1.0, abs=0.03), fs


@pytest.mark.parametrize("fs", [100.0, 200.0])
def test_the_imus_own_low_pass_is_not_read_as_a_quieter_unit(fs):
    """An IMU's digital low-pass at 0.2 of its rate (a second-order Butterworth, as a consumer
    part's DLPF or an ADIS part's Bartlett filter at a low output rate) takes out the top of the
    spectrum, where second differences look: they read an ADIS16470 as the quieter ADIS16465,
    whose sigma the unit's heading then left (docs/consistency.md, phase 18)."""
    from scipy.signal import butter, lfilter

    m = imu_preset("adis16470")
    rng = np.random.default_rng(21)
    n = int(fs * (IDENTIFY_S + 0.5))
    b, a = butter(2, 0.4)                          # corner at 0.2 of the sample rate
    gyro = lfilter(b, a, rng.normal(0.0, m.gyro_arw * math.sqrt(fs), (n, 3)), axis=0)
    acc = lfilter(b, a, rng.normal(0.0, m.accel_vrw * math.sqrt(fs), (n, 3)), axis=0) + [0.0, 0.0, 9.81]
    gid = GradeIdentifier()
    for k in range(n):
        gid.push(int(round(k * 1e6 / fs)), tuple(gyro[k]), tuple(acc[k]))
    assert gid.grade == "adis16470"
    # the filter's skirt reaches into the band's top: 0.92 of the density on average
    assert gid.gyro_density == pytest.approx(m.gyro_arw, rel=0.25)
    assert nearest_grade(*_second_difference_densities(gyro, acc, fs)) == "adis16465"
