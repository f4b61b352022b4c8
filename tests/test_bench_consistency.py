"""The consistency bench's metrics (bench/accuracy.py): 3-sigma fraction, NEES and the longest time
an output was claimed good while its error exceeded 3 sigma, on synthetic series with known answers."""
import math

import numpy as np
import pytest

from bench.accuracy import consistency_metrics, run_consistency_job


def _series(n=1000, dt=0.01):
    return np.arange(n) * dt


def test_consistent_gaussian_errors_score_as_consistent():
    rng = np.random.default_rng(1)
    t = _series(20000)
    sig = np.full((len(t), 3), 0.01)
    err = rng.standard_normal((len(t), 3)) * sig
    ok = np.ones(len(t), bool)
    axes, nees3, vf, af = consistency_metrics(t, err, sig, ok, ok, converge_s=10.0)
    for a in axes:
        assert a.inside_3sigma == pytest.approx(0.997, abs=0.002)
        assert a.nees == pytest.approx(1.0, rel=0.05)
        assert a.rms_deg == pytest.approx(math.degrees(0.01), rel=0.05)
    assert nees3 == pytest.approx(3.0, rel=0.05)
    assert vf == 1.0 and af == 1.0


def test_overconfident_sigma_and_the_longest_claimed_bad_stretch():
    t = _series(1000)                      # 10 s at 100 Hz
    sig = np.full((1000, 3), 0.01)
    err = np.zeros((1000, 3))
    err[500:700, 0] = 0.05                 # roll 5 sigma off for 2 s
    valid = np.ones(1000, bool)
    aligned = np.zeros(1000, bool)
    axes, *_ = consistency_metrics(t, err, sig, valid, aligned, converge_s=1.0)
    assert axes[0].longest_bad_s == pytest.approx(2.0, abs=0.011)
    assert axes[0].inside_3sigma == pytest.approx(1 - 200 / 900, abs=1e-3)
    assert axes[1].longest_bad_s == 0.0
    # the same error while the unit says invalid and not ALIGNED is not a false claim
    valid[500:700] = False
    axes, *_ = consistency_metrics(t, err, sig, valid, aligned, converge_s=1.0)
    assert axes[0].longest_bad_s == 0.0 and axes[0].inside_3sigma == 1.0
    # ...but ALIGNED alone is a claim
    aligned[600:650] = True
    axes, *_ = consistency_metrics(t, err, sig, valid, aligned, converge_s=1.0)
    assert axes[0].longest_bad_s == pytest.approx(0.5, abs=0.011)


def test_one_job_scores_every_configuration_on_the_same_run():
    rs = run_consistency_job(("ship-ss5", "adis16470", 1, 30.0, 10.0,
                              ("v1.0", "preset:adis16470", "preset:consumer"), "widened"))
    assert [r.config for r in rs] == ["v1.0", "preset:adis16470", "preset:consumer"]
    # the same preset with and without the honest sigma: the same estimates (it changes only
    # what is reported), a larger reported sigma (smaller NEES)
    assert [a.rms_deg for a in rs[0].axes] == [a.rms_deg for a in rs[1].axes]
    assert all(b.nees < a.nees for a, b in zip(rs[0].axes, rs[1].axes))
    assert rs[1].axes != rs[2].axes
    assert all(math.isfinite(a.rms_deg) for a in rs[0].axes)


def test_vs_best_compares_with_usable_presets_only():
    from bench.accuracy import AxisConsistency, ConsistencyResult, ConsistencySpec, consistency_table

    def res(config, rms, inside=1.0, bad=0.0, valid=1.0):
        return ConsistencyResult("ship-ss5", "adis16470", 1, config,
                                 [AxisConsistency(rms, inside, 1.0, bad)] * 3, 3.0, valid, 0.0)
    spec = ConsistencySpec(scenarios=("ship-ss5",), grades=("adis16470",), seeds=(1,),
                           configs=("default", "preset:adis16465", "preset:adis16470", "preset:consumer"))
    results = [res("default", 0.05), res("preset:adis16470", 0.05),
               res("preset:adis16465", 0.01, inside=0.9, bad=40.0),    # lower RMS, dishonest
               res("preset:consumer", 0.02, valid=0.01)]               # lower RMS, never valid
    row = {r["config"]: r for r in consistency_table(spec, results)}["default"]
    assert row["vsbest_roll"] == pytest.approx(1.0)
    results[3] = res("preset:consumer", 0.04)                           # usable and better
    row = {r["config"]: r for r in consistency_table(spec, results)}["default"]
    assert row["vsbest_roll"] == pytest.approx(1.25)
