"""The mounting's estimate-increment check (firmware_py/increment_check.py): quiet while the
estimate moves as its variance allows, the sigma of the right channel widened when an error the
model leaves out drags it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py.alignment_types import NO_WIDENING
from firmware_py.increment_check import BOUND, DRAG_GATE, FADE_WINDOWS, WINDOW_S, IncrementCheck

DT = 0.1        # a 10 Hz master


def _estimate_constant(check: IncrementCheck, rng, steps: int, truth, r_var: float = 1e-6,
                       p0: float = 1e-4, q: float = 0.0) -> list:
    """A scalar Kalman filter per body axis estimating the mounting from direct measurements
    z = truth(t) + noise, feeding the check its corrections and variance drops, as the engine
    does. ``truth(t)`` -> 3 values; ``q``: the filter's random-walk variance per step. Returns
    the factors after each step."""
    x = np.zeros(3)
    P = np.full(3, p0)
    out = []
    for k in range(steps):
        P = P + q
        z = np.asarray(truth(k * DT)) + rng.normal(0.0, math.sqrt(r_var), 3)
        K = P / (P + r_var)
        dx = K * (z - x)
        p_after = (1.0 - K) * P
        check.observe(dx.tolist(), P.tolist(), p_after.tolist(), DT)
        x, P = x + dx, p_after
        out.append(check.factor_rph)
    return out


def test_a_constant_the_model_describes_is_not_widened():
    """Under the model the window statistic is chi-square(1): its fading mean stays near 1 and
    above BOUND only as rarely as chi-square says (P(chi2(5)/5 > 3) ~ 1 %)."""
    rng = np.random.default_rng(3)
    truth = rng.normal(0.0, 1e-2, 3)                 # drawn from the prior: the model holds
    check = IncrementCheck()
    # the mounting's random walk keeps the variance drops alive for the whole run, as in the
    # engine (a converged P that stops dropping would leave nothing to test)
    f = _estimate_constant(check, rng, 20000, lambda t: truth, q=1e-9)
    widened = np.mean([max(x) > 1.0 for x in f[200:]])
    assert widened < 0.03
    assert f[-1] is NO_WIDENING or max(f[-1]) <= math.sqrt(10.0 / BOUND)


def test_a_drag_on_one_axis_widens_that_channel_only():
    """A bending the model does not have (a wave-period sinusoid on the body z axis, far larger
    than the variance the filter keeps) drags the heading mounting: the heading sigma is
    widened, roll and pitch are not. Body x is pitch, y roll, z heading."""
    rng = np.random.default_rng(4)
    check = IncrementCheck()
    amp = 3e-3
    f = _estimate_constant(check, rng, 1200, lambda t: (0.0, 0.0, amp * math.sin(2 * math.pi * t / 8.0)),
                           q=1e-10)
    late = np.array(f[600:])
    assert np.median(late[:, 2]) > 1.5                          # heading widened
    assert np.all(late[:, 0] == 1.0) and np.all(late[:, 1] == 1.0)

    check = IncrementCheck()
    f = _estimate_constant(check, rng, 1200, lambda t: (amp * math.sin(2 * math.pi * t / 8.0), 0.0, 0.0),
                           q=1e-10)
    late = np.array(f[600:])
    assert np.median(late[:, 1]) > 1.5 and np.all(late[:, 0] == 1.0) and np.all(late[:, 2] == 1.0)


def test_the_factor_is_the_root_of_the_mean_over_the_bound():
    check = IncrementCheck()
    # one window: the corrections sum to 0.03 against a variance drop of 1e-4: statistic 9,
    # a start's running mean counts it in full -> factor sqrt(9 / BOUND) on pitch (body x)
    steps = int(round(WINDOW_S / DT))
    for _ in range(steps):
        check.observe((0.03 / steps, 0.0, 0.0), (1e-4 / steps, 1.0, 1.0), (0.0, 1.0, 1.0), DT)
    assert check.mean()[0] == pytest.approx(9.0)
    assert check.factor_rph == pytest.approx((1.0, math.sqrt(9.0 / BOUND), 1.0))
    # a window with no variance drop (every update gated out) carries no information: skipped
    for _ in range(steps):
        check.observe((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0), DT)
    assert check.mean()[0] == pytest.approx(9.0)
    # quiet windows fade it: after FADE_WINDOWS more, the mean is a running one, then a fading one
    for _ in range(int(FADE_WINDOWS) * 4 * steps):
        check.observe((0.0, 0.0, 0.0), (1e-4 / steps,) * 3, (0.0,) * 3, DT)
    assert check.mean()[0] < BOUND and check.factor_rph is NO_WIDENING
    check.observe((1.0, 0.0, 0.0), (1e-8, 0.0, 0.0), (0.0, 0.0, 0.0), WINDOW_S)
    assert max(check.factor_rph) > 1.0
    check.reset()
    assert check.factor_rph is NO_WIDENING and check.mean() == (0.0, 0.0, 0.0)


def test_the_engine_runs_the_check_only_where_it_applies():
    from firmware_py.alignment import AlignmentConfig, TransferAlignment

    assert TransferAlignment(AlignmentConfig()).increments is not None
    assert TransferAlignment(AlignmentConfig(increment_check=False)).increments is None
    assert TransferAlignment(AlignmentConfig(filter="paper")).increments is None     # paper stays literal


def test_the_widened_sigma_reaches_the_channel_it_names():
    """AttitudeIntegrity applies the step's factors per channel where they exceed the NIS
    inflation, and the budget shows them."""
    from firmware_py import consistency

    s = (1e-3, 1e-3, 1e-3)
    base = consistency.honest_sigma(s, 1.5, 0.0)
    wid = consistency.honest_sigma(s, 1.5, 0.0, widen=(1.0, 1.2, 3.0))
    assert wid[0] == pytest.approx(base[0]) and wid[1] == pytest.approx(base[1])   # inflation larger
    assert wid[2] == pytest.approx(2.0 * base[2])


def test_a_fast_large_drag_adds_its_own_size_to_the_variance():
    """A drag far beyond the variance in a few windows (a restart under wave-driven bending: the
    heading mounting 1.1 deg in 6 s at a sigma of 0.1 deg) is added as the displacement beyond
    what the variance allowed; a factor on a small sigma could not cover it."""
    check = IncrementCheck()
    steps = int(round(WINDOW_S / DT))
    move, drop = 0.006, 1e-6            # 0.006 rad per window against a variance drop of 1e-6
    for _ in range(3 * steps):
        check.observe((0.0, 0.0, move / steps), (drop / steps,) * 3, (0.0,) * 3, DT)
    excess = move * move - DRAG_GATE * drop
    k = 1.0 - 1.0 / FADE_WINDOWS
    assert check.drag()[2] == pytest.approx(excess * (1 + k + k * k))
    assert check.drag_var_rph == pytest.approx((0.0, 0.0, excess * (1 + k + k * k)))
    # reported: the scaled sigma with the drag's variance added, heading only
    from firmware_py import consistency
    s = (1e-3, 1e-3, 1e-3)
    got = consistency.honest_sigma(s, 1.0, 0.0, widen=check.factor_rph, drag_var=check.drag_var_rph)
    f = check.factor_rph[2]
    assert got[0] == pytest.approx(1e-3) and got[2] == pytest.approx(math.sqrt((f * 1e-3) ** 2 + check.drag()[2]))
    assert 3.0 * got[2] > 3 * move and got[2] > 5.0 * got[0]     # 3 sigma covers the whole drag
