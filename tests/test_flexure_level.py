"""The hull's flexure level learned from the flexure states (firmware_py/flexure_level.py).

The rule is covariance matching on a stationary state: the estimate's spread plus what is left
of its variance is the model's variance when the model is right. These tests feed it sequences
with a known answer; tests/test_independent_sim.py runs it inside the firmware on a hull that
flexes six times the configured level."""
from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py import flexure_level as fl
from firmware_py.alignment import AlignmentConfig, TransferAlignment
from firmware_py.error_model import ErrorModel, ModelParams, StateLayout

SIGMA = math.radians(1.5 / 60.0)
DT = 0.1


def _estimates(true_sigma: float, seconds: float, seed: int, p_frac: float = 0.3):
    """Flexure estimates as a filter tracking a hull of ``true_sigma`` gives them: a correlated
    (8 s) zero-mean sequence whose spread plus the remaining variance is the hull's variance."""
    rng = np.random.default_rng(seed)
    a = math.exp(-DT / 8.0)
    n = int(seconds / DT)
    sd = true_sigma * math.sqrt(1.0 - p_frac)
    x = np.zeros((n, 3))
    for k in range(1, n):
        x[k] = a * x[k - 1] + rng.normal(0.0, sd * math.sqrt(1.0 - a * a), 3)
    return x, [p_frac * true_sigma ** 2] * 3


@pytest.mark.parametrize("seed", range(6))
def test_a_hull_as_configured_never_moves_the_level(seed):
    lvl = fl.FlexureLevel(SIGMA)
    x, p = _estimates(SIGMA, 1800.0, seed)
    assert not any(lvl.observe(xi.tolist(), p, DT) for xi in x)
    assert lvl.scale == [1.0, 1.0, 1.0]
    assert lvl.mismatch((1.0, 1.0, 1.0)) < fl.RISE_RATIO


def test_a_hull_bending_six_times_more_is_learned_and_restarts_the_run():
    lvl = fl.FlexureLevel(SIGMA)
    start = tuple(lvl.scale)
    x, p = _estimates(6.0 * SIGMA, 300.0, 1)
    due_at = None
    for k, xi in enumerate(x):
        lvl.observe(xi.tolist(), p, DT)
        if due_at is None and lvl.restart_due(start):
            due_at = k * DT
    f = lvl.sigma_factor()
    assert all(4.0 < v < 7.5 for v in f), f          # the hull's 6x, per axis, from the spread
    assert due_at is not None and due_at < 90.0       # 2x in sigma: the run's model is wrong
    assert lvl.mismatch(start) > fl.RISE_RATIO        # against the level that run started with
    assert lvl.mismatch(tuple(lvl.scale)) < fl.RISE_RATIO   # the learned level explains it


def test_the_horizontal_bending_level_never_exceeds_the_vertical_and_torsion_ones():
    """A z flexure spread with no x/y one is the stern heading's wander, not bending (phase 24):
    the z level stays at the larger of the x and y levels, while the spread still counts as
    evidence against the run's model (:meth:`mismatch`, the integrity part's widening)."""
    lvl = fl.FlexureLevel(SIGMA)
    x1, p1 = _estimates(SIGMA, 300.0, 5)
    x6, p6 = _estimates(6.0 * SIGMA, 300.0, 6)
    x = np.column_stack([x1[:, 0], x1[:, 1], x6[:, 2]])
    p = [p1[0], p1[1], p6[2]]
    for xi in x:
        lvl.observe(xi.tolist(), p, DT)
    assert lvl.scale == [1.0, 1.0, 1.0]
    assert lvl.mismatch((1.0, 1.0, 1.0)) > 10.0       # the z spread, 6x in sigma, still reported

    lvl = fl.FlexureLevel(SIGMA)                    # torsion at 6x: z may follow it, never pass it
    x = np.column_stack([x1[:, 0], x6[:, 1], x6[:, 2]])
    for xi in x:
        lvl.observe(xi.tolist(), [p1[0], p6[1], p6[2]], DT)
        assert lvl.scale[2] <= max(lvl.scale[0], lvl.scale[1])
    fx, fy, fz = lvl.sigma_factor()
    assert fx == 1.0 and fy > 4.0 and fz > 4.0

    lvl.preset((1.0, 2.0, 5.0))                     # a stored level is held to the same bound
    assert lvl.sigma_factor() == pytest.approx((1.0, 2.0, 2.0))
    assert lvl.mismatch(tuple(lvl.scale)) == pytest.approx(1.0)     # and its evidence with it


def test_the_level_follows_the_sea_down_slowly_and_stays_within_its_bounds():
    lvl = fl.FlexureLevel(SIGMA)
    for xi in _estimates(40.0 * SIGMA, 300.0, 2)[0]:      # beyond the ceiling
        lvl.observe(xi.tolist(), [0.0] * 3, DT)
    assert max(lvl.sigma_factor()) == pytest.approx(fl.LEVEL_CEILING)
    high = lvl.sigma_factor()
    x, p = _estimates(SIGMA, 300.0, 3)
    for xi in x:
        lvl.observe(xi.tolist(), p, DT)
    mid = lvl.sigma_factor()
    assert all(1.0 < m < h for m, h in zip(mid, high))     # down, twenty times slower than up
    x, p = _estimates(SIGMA, 3600.0, 4)
    for xi in x:
        lvl.observe(xi.tolist(), p, DT)
    assert lvl.scale == [1.0, 1.0, 1.0]                      # never below the configured level


def test_the_scale_multiplies_each_axis_flexure_noise_and_nothing_else():
    L = StateLayout.from_config(AlignmentConfig())
    model = ErrorModel(L, ModelParams(1e-4, 1e-3, 1e-5, 3600.0, 1e-4, 3600.0, SIGMA, 2.146 / 8.0))
    F = model.F0.copy()
    phi0, qd0 = (a.copy() for a in model.discretize(F, 0.1))
    model.set_flexure_scale((4.0, 9.0, 1.0))
    phi1, qd1 = model.discretize(F, 0.1)
    assert np.array_equal(phi0, phi1)
    k = np.ones(L.n)
    for j, s in enumerate((4.0, 9.0, 1.0)):
        k[L.flex.start + j] = k[L.flex_rate.start + j] = math.sqrt(s)
    assert np.allclose(qd1, qd0 * np.outer(k, k), rtol=1e-12, atol=0.0)


def test_switched_off_or_on_a_filter_without_the_robust_engine_the_level_is_not_learned():
    assert TransferAlignment(AlignmentConfig())._adapt_flex
    assert not TransferAlignment(AlignmentConfig(adaptive_flexure=False))._adapt_flex
    assert not TransferAlignment(AlignmentConfig(filter="paper"))._adapt_flex
    assert not TransferAlignment(AlignmentConfig(estimate_flexure=False))._adapt_flex


def test_a_learned_level_is_stored_and_the_next_start_begins_at_it():
    from firmware_py import calibration as cal

    ta = TransferAlignment(AlignmentConfig())
    assert "flexure_level" not in ta.calibration()        # the configured hull: v1 files unchanged
    ta.flex_level.preset((3.0, 6.0, 1.0))
    stored = cal.from_bytes(cal.to_bytes(ta.calibration()))[0]
    assert stored["flexure_level"] == pytest.approx((3.0, 6.0, 1.0))

    nxt = TransferAlignment(AlignmentConfig())
    nxt.load_calibration(stored)
    assert nxt.flex_level.scale == pytest.approx([9.0, 36.0, 1.0])
    L = nxt.layout
    qd = nxt.model.discretize(nxt.model.F0.copy(), 0.1)[1]
    ref = TransferAlignment(AlignmentConfig()).model.discretize(nxt.model.F0.copy(), 0.1)[1]
    i = L.flex.start + 1
    assert qd[i, i] == pytest.approx(36.0 * ref[i, i])
    # a unit told to keep the configured level does not take one from the file
    fixed = TransferAlignment(AlignmentConfig(adaptive_flexure=False))
    fixed.load_calibration(stored)
    assert fixed.flex_level.scale == [1.0, 1.0, 1.0]
    with pytest.raises(cal.CalibrationError, match="flexure_level"):
        cal.validate({**stored, "flexure_level": (1.0, 11.0, 1.0)})


def test_a_restart_on_the_learned_level_runs_beside_the_filter_it_replaces(monkeypatch):
    """Make before break (docs/consistency.md, phase 28): when the learned level calls for a
    restart, the restarted filter is a new engine fed every sample and set, while the running
    engine goes on exactly as it would have without the restart (its outputs are the ones the
    receiver gets until the handover); after alignment.HANDOVER_US it is ready to be swapped in,
    one re-anchor further, on the learned level."""
    from firmware_py import alignment
    from nav_scenario import Scenario, run

    sc = Scenario(duration=5.0 + alignment.HANDOVER_US / 1e6 + 2.0, seed=3)
    plain = run(sc)
    calls = []

    def due(self, start_scale):          # the level calls for a restart once, at about 5 s
        calls.append(1)
        return len(calls) == 50
    monkeypatch.setattr(fl.FlexureLevel, "restart_due", due)
    log = run(sc)
    ta, twin = log.ta, plain.ta
    s = ta.successor
    assert s is not None and s is not ta and s.kf is not ta.kf and s.nav is not ta.nav
    assert ta.handover_ready                                  # more than HANDOVER_US fed since
    assert s.reanchors == ta.reanchors + 1 and s.reanchor_reason.startswith("the hull flexes")
    assert s._t_imu == ta._t_imu                              # fed the same samples ...
    assert abs(s._last_tov - ta._last_tov) < ta._period_us     # ... and sets, on its own step grid
    assert s.flex_level is not ta.flex_level
    # the running engine is the one it would have been: outputs identical to the twin's
    assert ta.attitude_at(ta._t_imu) == twin.attitude_at(twin._t_imu)
    assert ta.attitude_sigma() == twin.attitude_sigma()
    assert np.array_equal(log.euler_err, plain.euler_err)
    # the successor is a filter of its own, started again from the learned mounting
    assert s.attitude_sigma() != ta.attitude_sigma()
    assert ta.take_successor() is s and ta.successor is None and not ta.handover_ready
