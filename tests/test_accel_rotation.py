"""The accelerometer triad's rotation against the gyro triad (state block ``arot``).

Its failure without the block: the velocity matching cannot tell the rotation from a tilt
(``F[dv, arot] u = F[dv, phi] (-C_nb u)``, tests/test_error_model.py), so a filter that does not
model it sets the tilt by the accelerometers and claims it knows it. On a road vehicle whose
manoeuvres then move the estimate (paper-vehicle-2, ADIS16465 data, widened sensor model, seed 5:
the accelerometer triad 0.17 deg from the gyro triad about the pitch axis, a 2.4-sigma draw) the
pitch error went to 0.2 deg against a 0.065 deg sigma, flagged valid beyond 3 sigma for 5 s.

Since the bias-tail consider term (docs/consistency.md, phase 13) the reported sigma widens along
the tilt-bias direction the rotation moves, so without the block the sigma now covers the error
(100 % inside 3 sigma with the simulator's wider ADIS16465 biases), at about three times the
NEES; the block is what keeps the error itself small.
"""
from __future__ import annotations

import math

import pytest

from block_case import widened_case, with_and_without
from firmware_py.consistency import case_rotation_variance
from firmware_py.imu_model import ImuNoise

SEED, DURATION_S, CONVERGE_S = 5, 90.0, 30.0
PITCH = 1


def test_prior_is_the_two_triads_rotations():
    # each triad's misalignment figure is the 1-sigma of every off-diagonal element: its rotation
    # has variance m^2 / 2 per axis (tests/test_consistency.py checks that by Monte Carlo), and
    # the relative rotation the sum of both triads'
    for imu in (ImuNoise.adis16465(), ImuNoise.adis16470(), ImuNoise.consumer()):
        expect = math.sqrt(0.5 * imu.gyro_misalign_sigma ** 2 + 0.5 * imu.accel_misalign_sigma ** 2)
        assert imu.accel_rotation_sigma == pytest.approx(expect)
        assert imu.accel_rotation_sigma ** 2 == pytest.approx(
            case_rotation_variance(imu.gyro_misalign_sigma) + case_rotation_variance(imu.accel_misalign_sigma))


@pytest.fixture(scope="module")
def vehicle_run():
    return widened_case("paper-vehicle-2", "adis16465", SEED, DURATION_S)


def test_default_models_the_rotation_and_stays_honest(vehicle_run):
    on, off = with_and_without(vehicle_run, "estimate_accel_rotation", PITCH, CONVERGE_S)
    # without the block: a larger error the sigma must absorb (NEES 2.28 against 0.81 measured;
    # before the bias-tail consider term it was valid beyond 3 sigma for 5.1 s; 1.60 since the
    # mounting's increment check widens the sigma of the filter that lacks the block, phase 21)
    assert off.nees > 1.5 * on.nees
    # with it: inside 3 sigma, never valid beyond it for more than the 1 s target
    assert on.inside_3sigma >= 0.99 and on.longest_bad_s <= 1.0
    assert on.rms_deg < 0.85 * off.rms_deg
