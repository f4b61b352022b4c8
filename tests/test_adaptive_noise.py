"""Grade-free prior (firmware_py/adaptive_noise.py, imu_grade = "wide")."""
from firmware_py.adaptive_noise import wide_prior
from firmware_py.alignment import ImuNoise


def test_wide_prior_takes_noise_from_the_mid_class_and_uncertainty_from_the_widest():
    mid, wide = ImuNoise.adis16470(), ImuNoise.consumer()
    p = wide_prior(mid, wide)
    assert p.gyro_arw == mid.gyro_arw and p.accel_vrw == mid.accel_vrw
    assert p.accel_bias_sigma == wide.accel_bias_sigma and p.accel_misalign_sigma == wide.accel_misalign_sigma
    # the failure it prevents: a consumer part's 10-15 mg turn-on bias outside a 5 mg prior
    assert 15e-3 * 9.80665 < 3 * p.accel_bias_sigma
    assert not 20e-3 * 9.80665 < 3 * mid.accel_bias_sigma
