"""Innovation-consistency monitor and honest sigma (firmware_py/consistency.py): each mechanism on
synthetic inputs where the plain filter's sigma would be wrong."""
import math

import numpy as np
import pytest

from firmware_py.consistency import (NisMonitor, NisMonitorConfig, consider_tilt_variance,
                                     honest_sigma, master_error_variance)


def _feed(mon, rng, scale, n):
    for _ in range(n):
        e = rng.standard_normal((2, 3)) * scale      # innovations in units of the predicted sigma
        mon.update(tuple(float(v @ v) for v in e))


def test_consistent_innovations_pass_and_leave_sigma_alone():
    rng = np.random.default_rng(1)
    mon = NisMonitor()
    assert not mon.consistent()                     # no verdict before the window is full
    hits = 0
    for _ in range(200):
        _feed(mon, rng, 1.0, 1)
        hits += mon.full() and mon.consistent()
    assert hits > 0.95 * (200 - mon.cfg.window)     # 99 % two-sided region
    assert mon.inflation() < 1.3


def test_innovations_three_times_too_large_are_caught_and_inflate_sigma():
    # the failure it prevents: a filter whose model is wrong keeps reporting its small P
    rng = np.random.default_rng(2)
    mon = NisMonitor()
    _feed(mon, rng, 3.0, 60)
    assert not mon.consistent() and mon.too_large()
    assert mon.inflation() == pytest.approx(3.0, rel=0.15)
    # the inflation is bounded: a burst cannot make the sigma meaningless
    _feed(mon, rng, 1e3, 60)
    assert mon.inflation() == mon.cfg.max_inflation
    # and it recovers once the innovations agree with the model again
    _feed(mon, rng, 1.0, 60)
    assert mon.consistent() and mon.inflation() < 1.3


def test_too_small_innovations_are_inconsistent_but_do_not_shrink_sigma():
    rng = np.random.default_rng(3)
    mon = NisMonitor()
    _feed(mon, rng, 0.3, 60)
    assert not mon.consistent() and not mon.too_large()
    assert mon.inflation() == 1.0


def test_non_finite_nis_is_ignored_and_bad_config_is_refused():
    mon = NisMonitor(NisMonitorConfig(window=2))
    mon.update((float("nan"), 3.0))
    assert math.isnan(mon.ratio(0)) and mon.ratio(1) == pytest.approx(1.0)
    for bad in (dict(window=1), dict(prob=1.0), dict(max_inflation=0.5)):
        with pytest.raises(ValueError):
            NisMonitorConfig(**bad)


def test_consider_term_stays_while_motion_leaves_the_bias_unobserved():
    u = math.radians(0.3)
    # calm water: the bias variance is still its prior -> the whole unmodelled error stays in tilt
    assert consider_tilt_variance((1e-4, 1e-4), (1e-4, 1e-4), u) == pytest.approx(u * u)
    # rich motion observed the bias down to 1 % of its prior -> 1 % of the unmodelled variance
    assert consider_tilt_variance((1e-6, 1e-6), (1e-4, 1e-4), u) == pytest.approx(0.01 * u * u)
    # the least observed horizontal axis decides
    assert consider_tilt_variance((1e-6, 1e-4), (1e-4, 1e-4), u) == pytest.approx(u * u)


def test_honest_sigma_calm_sea_consumer_case():
    # issue 13's field case in numbers: the filter says 0.05 deg while 0.3 deg of misalignment is
    # unmodelled; the reported sigma must cover it (3 sigma > 0.3 deg)
    f = math.radians(0.05)
    cv = consider_tilt_variance((1e-4, 1e-4), (1e-4, 1e-4), math.radians(0.3))
    r, p, h = honest_sigma((f, f, f), 1.0, cv, math.radians(0.1) ** 2)
    assert 3 * math.degrees(r) > 0.3 and 3 * math.degrees(p) > 0.3
    assert math.degrees(h) == pytest.approx(math.hypot(0.05, 0.1), rel=1e-9)   # no tilt term
    assert honest_sigma((f, f, f), 2.0, 0.0) == pytest.approx((2 * f, 2 * f, 2 * f))


def test_the_reported_sigma_is_never_below_the_masters():
    # a filter that has averaged a 0.1 deg master heading down to 0.02 deg: the stern copies the
    # master's (slow) error, so the reported heading is at least the master's own sigma, on the
    # channel it belongs to (roll/pitch take the master's roll/pitch sigma, heading its heading)
    f = math.radians(0.02)
    mv = master_error_variance(math.radians(0.03), math.radians(0.1))
    r, p, h = honest_sigma((f, f, f), 1.0, 0.0, 0.0, (0.0, 0.0, 0.0), mv)
    assert math.degrees(r) == pytest.approx(math.hypot(0.02, 0.03), rel=1e-9)
    assert math.degrees(p) == pytest.approx(math.hypot(0.02, 0.03), rel=1e-9)
    assert math.degrees(h) == pytest.approx(math.hypot(0.02, 0.1), rel=1e-9)
    assert math.degrees(h) >= 0.1
    # the NIS inflation scales it with the rest; no master term, no change
    assert honest_sigma((f, f, f), 2.0, 0.0, 0.0, (0.0, 0.0, 0.0), mv)[2] == pytest.approx(2 * h)
    assert honest_sigma((f, f, f), 1.0, 0.0) == pytest.approx((f, f, f))


def test_case_rotation_variance_is_the_antisymmetric_part_of_a_full_misalignment_matrix():
    # a triad's full misalignment matrix with independent off-diagonal elements of 1-sigma m: the
    # rotation of its axes against the case (its antisymmetric part) per axis, over many units
    import numpy as np
    from firmware_py.consistency import case_rotation_variance
    m = math.radians(0.3)
    rng = np.random.default_rng(13)
    off = rng.standard_normal((20000, 3, 3)) * m
    anti = 0.5 * (off - np.swapaxes(off, 1, 2))
    angles = np.stack([anti[:, 2, 1], anti[:, 0, 2], anti[:, 1, 0]], axis=1)
    assert np.var(angles, axis=0) == pytest.approx([case_rotation_variance(m)] * 3, rel=0.05)


def _linear_case(rng, excess):
    """A 6-state linear-Gaussian problem (attitude error phi, accelerometer bias nabla) whose
    measurements mix them as calm water does (velocity sees tilt + bias / g, attitude matching
    sees phi): the posterior P of a filter with prior P0, and the true error covariance when the
    true biases are drawn with ``excess`` more variance than P0 says (the consider covariance)."""
    g = 9.8
    p0 = np.diag([1e-6] * 3 + [(2e-3 * g) ** 2] * 3)
    H = np.hstack([np.eye(3), np.eye(3) / g])             # nearly all of the bias lands on the tilt
    H = np.vstack([H, np.hstack([np.eye(3), 0.3 * rng.normal(size=(3, 3)) / g])])
    R = np.diag([1e-7] * 3 + [1e-6] * 3)
    P = np.linalg.inv(np.linalg.inv(p0) + H.T @ np.linalg.inv(R) @ H)
    gain = P @ H.T @ np.linalg.inv(R)                     # x_hat = gain z (prior mean 0)
    n = 40000
    p_true = p0 + np.diag([0.0] * 3 + [excess] * 3)
    x = rng.multivariate_normal(np.zeros(6), p_true, n)
    z = x @ H.T + rng.multivariate_normal(np.zeros(6), R, n)
    err = z @ gain.T - x
    return P, p0, np.cov(err.T)


def test_bias_tail_consider_is_the_error_of_a_prior_too_narrow():
    # the formula against a Monte Carlo of the linear filter it describes: the attitude-error
    # variance with biases drawn 2.5x wider than the prior is P_phi + the consider term
    from firmware_py.consistency import consider_bias_tail_variance
    rng = np.random.default_rng(13)
    prior = (2e-3 * 9.8) ** 2
    excess = (2.5 ** 2 - 1.0) * prior
    P, p0, emp = _linear_case(rng, excess)
    tail = consider_bias_tail_variance(P[0:3, 3:6].tolist(), tuple(np.diag(p0)[3:]), prior, excess,
                                       np.eye(3).tolist())
    predicted = np.diag(P)[:3] + np.array(tail)
    assert np.allclose(np.diag(emp)[:3], predicted, rtol=0.05), (np.diag(emp)[:3], predicted)
    # here the bias reaches the tilt: the filter's own variance alone is far too small
    assert np.all(np.diag(emp)[:3] > 1.4 * np.diag(P)[:3])


def test_bias_tail_consider_scales_with_a_narrower_start_and_vanishes_without_excess():
    from firmware_py.consistency import consider_bias_tail_variance
    p = [[1e-3, 0.0, 0.0], [0.0, 2e-3, 0.0], [0.0, 0.0, 0.0]]
    J = np.eye(3).tolist()
    full = consider_bias_tail_variance(p, (0.04, 0.04, 0.04), 0.04, 0.1, J)
    assert full == pytest.approx((1e-6 * 0.1 / 0.04 ** 2, 4e-6 * 0.1 / 0.04 ** 2, 0.0))
    # a warm start from a learned bias (P0 a quarter of the turn-on prior): the excess is the
    # turn-on excess scaled by the same quarter, so S dP S^T is 4 x (1/4) x ... = 4x per element^2
    warm = consider_bias_tail_variance(p, (0.01, 0.01, 0.01), 0.04, 0.1, J)
    assert warm == pytest.approx(tuple(4.0 * v for v in full))
    assert consider_bias_tail_variance(p, (0.04,) * 3, 0.04, 0.0, J) == (0.0, 0.0, 0.0)
    # the Euler projection: J mixes the rows (roll = phi_y here)
    swap = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    assert consider_bias_tail_variance(p, (0.04,) * 3, 0.04, 0.1, swap) == pytest.approx((full[1], full[0], 0.0))
