"""The temperature-driven bias model (firmware_py/thermal.py, docs/consistency.md phase 6).

The failure it prevents: the case warms 20 K at sea (ship-thermal: sun on the radome) and the
bias follows by the unit's tempco, far beyond its in-run instability. A bias model that ignores
IMU_TEMP lets the drift into the attitude while its sigma stays small: ADIS16465 data, heading
outside 3 sigma for most of the scored time while the output says valid."""
import math

import numpy as np
import pytest

import firmware_py.thermal as thermal
from bench.accuracy import run_consistency_job
from firmware_py.thermal import BAND_K, TemperatureTrack
from tools.sim.scenarios import get_scenario
from tools.sim.sensors import get_widened_grade, warmup_temperature
from tools.sim.simulation import simulate

CASE = ("ship-thermal", "adis16465", 0, 120.0, 40.0, ("default",), "widened")


def _feed(track, temps):
    total = 0.0
    for t in temps:
        track.observe(t)
        total += track.take()
    return total


def test_jitter_inside_the_band_never_counts():
    rng = np.random.default_rng(1)
    track = TemperatureTrack()
    # quantized reading noise around a steady 31 degC, peak to peak below twice the band
    temps = np.round((31.0 + rng.uniform(-0.9, 0.9, 5000) * BAND_K) / 0.0625) * 0.0625
    assert _feed(track, temps) == 0.0


def test_a_monotone_change_adds_the_square_of_the_change():
    # 2 S |dT| summed over a ramp is S^2: the variance of k dT for a tempco of unit sigma
    track = TemperatureTrack()
    total = _feed(track, np.linspace(20.0, 32.0, 2001))
    moved = 12.0 - BAND_K                       # the band is never counted
    assert total == pytest.approx(moved * moved, rel=0.01)


def test_back_and_forth_is_counted_conservatively():
    track = TemperatureTrack()
    up_down = np.r_[np.linspace(20.0, 26.0, 500), np.linspace(26.0, 20.0, 500)]
    total = _feed(track, np.tile(up_down, 3))
    span = 6.0 - BAND_K
    assert total >= span * span                 # the bias never moves more than k x the span


def test_implausible_readings_are_ignored_and_a_restart_counts_from_now():
    track = TemperatureTrack()
    for bad in (math.nan, math.inf, -200.0, 400.0):
        track.observe(bad)
    assert track.ref is None
    _feed(track, np.linspace(20.0, 30.0, 100))
    track.restart()
    # the span counts from the restart: a 2 K change after it weighs 2 K, not 12 K
    total = _feed(track, np.linspace(30.0, 32.0, 100))
    assert total == pytest.approx(2.0 ** 2, rel=0.05)


def test_the_widened_simulator_reports_the_temperature_its_bias_follows():
    sc = get_scenario("ship-thermal").with_overrides(duration_s=120.0)
    run = simulate(sc, 0)
    t_s = (run.imu_t_us * 1e-6)
    w = get_widened_grade(sc.imu_grade)
    step = sc.thermal_step
    expected = (sc.imu_temp_c + warmup_temperature(t_s, w)
                + step.k * (1.0 - np.exp(-np.maximum(t_s - step.at_s, 0.0) / step.tau_s)))
    np.testing.assert_allclose(run.imu_temp_c, expected, atol=1e-9)
    assert run.imu_temp_c[-1] - run.imu_temp_c[0] > 15.0
    # the datasheet model has no temperature dependence and says so
    flat = simulate(get_scenario("ship-ss5").with_overrides(duration_s=5.0), 0)
    assert np.all(flat.imu_temp_c == 25.0)
    with pytest.raises(ValueError, match="thermal_step needs"):
        get_scenario("ship-thermal").with_overrides(sensor_model="datasheet")


def test_default_follows_the_measured_temperature_and_stays_honest():
    [res] = run_consistency_job(CASE)
    assert res.valid_frac > 0.99
    for a in res.axes:
        assert a.inside_3sigma >= 0.99 and a.longest_bad_s <= 1.0
    assert res.axes[2].rms_deg < 0.05


@pytest.mark.interpreted_only
def test_ignoring_the_temperature_is_over_confident(monkeypatch):
    monkeypatch.setattr(thermal.TemperatureTrack, "observe", lambda self, temp_c: None)
    name, grade, seed, dur, conv, _, model = CASE
    default, fixed = run_consistency_job((name, grade, seed, dur, conv,
                                          ("default", "fixed-flexure"), model))
    # alone (the hull's flexure level fixed at the configured one), the drift goes into heading
    # at a sigma that stays small
    assert fixed.valid_frac > 0.99
    assert fixed.axes[2].inside_3sigma < 0.5 and fixed.axes[2].longest_bad_s > 30.0
    # the learned flexure level (phase 20) sees part of the unmodelled drift in the heading's
    # flexure state and widens the sigma, but not enough: the temperature model is still needed
    assert default.axes[2].inside_3sigma < 0.99 and default.axes[2].longest_bad_s > 1.0
