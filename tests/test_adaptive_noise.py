"""Grade-free prior and bounded Q scaling (firmware_py/adaptive_noise.py)."""
import numpy as np
import pytest

from firmware_py.adaptive_noise import QScale, QScaleConfig, wide_prior
from firmware_py.alignment import ImuNoise


def test_wide_prior_takes_noise_from_the_mid_class_and_uncertainty_from_the_widest():
    mid, wide = ImuNoise.adis16470(), ImuNoise.consumer()
    p = wide_prior(mid, wide)
    assert p.gyro_arw == mid.gyro_arw and p.accel_vrw == mid.accel_vrw
    assert p.accel_bias_sigma == wide.accel_bias_sigma and p.accel_misalign_sigma == wide.accel_misalign_sigma
    # the failure it prevents: a consumer part's 10-15 mg turn-on bias outside a 5 mg prior
    assert 15e-3 * 9.80665 < 3 * p.accel_bias_sigma
    assert not 20e-3 * 9.80665 < 3 * mid.accel_bias_sigma


def _run(true_lam, n=400, seed=1, cfg=None):
    rng = np.random.default_rng(seed)
    q = QScale(cfg)
    s0, sq, r = 2.0, 1.0, 3.0          # per-step traces of the three parts of the innovation covariance
    for _ in range(n):
        var = (s0 + true_lam * sq + r) / 6.0
        e = rng.standard_normal(6) * np.sqrt(var)
        q.update(e, s0, sq, r)
    return q.lam


def test_covariance_matching_recovers_the_process_noise_scale():
    # the failure it prevents: a preset whose Q is 8x too small (a worse IMU than configured)
    assert _run(8.0) == pytest.approx(8.0, rel=0.35)
    assert _run(1.0) == pytest.approx(1.0, abs=0.8)


def test_the_scale_is_bounded_both_ways():
    cfg = QScaleConfig(lam_min=0.5, lam_max=20.0)
    assert _run(1e4, cfg=cfg) == 20.0          # outliers cannot make Q unbounded
    assert _run(0.0, cfg=cfg) >= 0.5            # a quiet spell cannot zero it
    q = QScale()
    assert q.update(np.full(6, np.nan), 1.0, 1.0, 1.0) == 1.0      # garbage ignored
    with pytest.raises(ValueError):
        QScaleConfig(lam_min=2.0)
