"""IMU grade identification (firmware_py/grade_id.py, imu_grade = "adaptive"): the failure it
prevents is a model narrower than the hardware (a consumer part run with the ADIS16470 preset is
certain in the directions the motion does not observe) or wider than needed (a grade-free prior
costs an ADIS part 2-6x its error in calm water)."""
import math

import numpy as np
import pytest

from firmware_py.grade_id import IDENTIFY_S, GradeIdentifier, nearest_grade
from firmware_py.imu_model import IMU_GRADES, imu_preset

from tools.sim.harness import run_firmware, sim_frames


@pytest.mark.parametrize("grade", IMU_GRADES)
def test_white_noise_of_each_preset_is_identified_under_motion(grade):
    m = imu_preset(grade)
    rng = np.random.default_rng(7)
    fs, n = 200.0, int(200 * (IDENTIFY_S + 0.5))
    t = np.arange(n) / fs
    # a ship's roll (3 deg at 7 s) and heave on top of the noise: second differences remove it
    w = 0.052 * 2 * math.pi / 7.0 * np.cos(2 * math.pi * t / 7.0)
    gid = GradeIdentifier()
    for k in range(n):
        g = (w[k], 0.0, 0.01) + rng.normal(0.0, m.gyro_arw * math.sqrt(fs), 3)
        a = (0.5 * math.sin(t[k]), 0.0, 9.81) + rng.normal(0.0, m.accel_vrw * math.sqrt(fs), 3)
        gid.push(int(t[k] * 1e6), tuple(g), tuple(a))
    assert gid.ready and gid.grade == grade
    assert gid.gyro_density == pytest.approx(m.gyro_arw, rel=0.1)
    assert gid.accel_density == pytest.approx(m.accel_vrw, rel=0.1)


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
