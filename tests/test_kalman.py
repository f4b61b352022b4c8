import numpy as np
import pytest
from scipy.stats import chi2

from firmware_py import kalman

N = 6


def _toy(filter_name, r_true_scale=1.0, steps=400, seed=3, p0=1.0, outlier_at=None, **kw):
    """6 random-walk states measured directly: z = x + v, nominal R = 0.01 I."""
    rng = np.random.default_rng(seed)
    q, r0 = 1e-4, 1e-2
    f = kalman.make_filter(filter_name, np.zeros(N), np.eye(N) * p0, **kw)
    x = rng.normal(0, np.sqrt(p0), N)
    phi, qd, H, R = np.eye(N), np.eye(N) * q, np.eye(N), np.eye(N) * r0
    out = []
    for k in range(steps):
        x = x + rng.normal(0, np.sqrt(q), N)
        z = x + rng.normal(0, np.sqrt(r0 * r_true_scale), N)
        if outlier_at is not None and k == outlier_at:
            z = z + 5.0
        f.predict(phi, qd)
        info = f.update(z, H, R)
        err = x - f.x
        out.append((info, float(err @ np.linalg.solve(f.P, err)), f.P.copy()))
    return f, out


def test_kf_is_consistent_on_a_linear_model():
    runs = 50
    nees = [_toy("kf", seed=seed, steps=40)[1][-1][1] for seed in range(runs)]
    # final NEES of independent runs: mean inside the 99 % band of chi2(runs * 6) / runs
    lo, hi = chi2.ppf([0.005, 0.995], runs * N) / runs
    assert lo < np.mean(nees) < hi


def test_sage_husa_weight_sequence():
    f = kalman.SageHusaPaper(np.zeros(N), np.eye(N), b=0.96)
    ds = []
    for k in range(50):
        ds.append((1 - f.b) / (1 - f.b ** (k + 1)))
    assert ds[0] == pytest.approx(1.0)
    assert ds[1] == pytest.approx(0.04 / (1 - 0.96 ** 2))
    assert ds[-1] > 0.04 and abs(ds[-1] - 0.04) < 0.01 and all(a > b for a, b in zip(ds, ds[1:]))


def test_paper_literal_first_step_is_not_positive_definite_and_diverges():
    # literal eq. (10) at k=0 (d=1): R_1 = e e^T - H P H^T is rank-one minus positive definite
    g = kalman.SageHusaPaper(np.zeros(N), np.eye(N), b=0.98)
    g.predict(np.eye(N), np.eye(N) * 1e-4)
    g.update(np.full(N, 0.1), np.eye(N), np.eye(N) * 1e-2)
    assert np.min(np.linalg.eigvalsh(g.R)) < 0
    with np.errstate(all="ignore"):
        f, out = _toy("paper", r_true_scale=4.0, steps=300, p0=1e-3)
    assert not np.all(np.isfinite(f.R)) or np.min(np.linalg.eigvalsh(f.R)) < 0


def test_paper_with_late_start_estimates_R():
    f, out = _toy("paper", r_true_scale=4.0, steps=600, p0=1e-3, first_k=100)
    ratio = np.diag(f.R) / 1e-2
    assert np.all(np.abs(ratio - 4.0) < 1.6)     # tracks the true R (4x nominal)


@pytest.mark.parametrize("scale, expect", [(4.0, 4.0), (1e4, 100.0), (1e-4, 0.1)])
def test_robust_R_adapts_and_is_clamped(scale, expect):
    f, out = _toy("robust", r_true_scale=scale, steps=800, p0=1e-3)
    ratio = out[-1][0].r_ratio
    if expect in (100.0, 0.1):
        np.testing.assert_allclose(ratio, expect)
    else:
        assert np.all(np.abs(ratio - expect) < 1.5)
    for info, _, P in out:
        assert np.all(info.r_ratio >= 0.1 - 1e-12) and np.all(info.r_ratio <= 100 + 1e-9)
        assert kalman.is_positive_definite(P) and np.allclose(P, P.T)


def test_robust_never_uses_a_negative_variance_estimate():
    f = kalman.make_filter("robust", np.zeros(N), np.eye(N) * 1e6, prior_count=0.0)
    f.predict(np.eye(N), np.eye(N) * 1e-4)
    info = f.update(np.zeros(N), np.eye(N), np.eye(N) * 1e-2)   # e = 0, H P H^T huge
    np.testing.assert_allclose(info.r_ratio, 1.0)


def test_robust_gates_an_outlier_and_counts_it():
    f, out = _toy("robust", steps=100, p0=1e-3, outlier_at=70)
    info = out[70][0]
    assert info.accepted == (False, False) and f.rejected == 2
    # the rejected update did not move the state: the error stays small right after it
    assert out[70][1] < chi2.ppf(0.9999, N)
    f2, out2 = _toy("kf", steps=100, p0=1e-3, outlier_at=70)
    assert out2[70][1] > 100 * out[70][1]


def test_joseph_form_keeps_P_symmetric_positive_definite_with_tiny_R():
    f = kalman.make_filter("kf", np.zeros(N), np.eye(N) * 1e8)
    for _ in range(50):
        f.predict(np.eye(N), np.eye(N) * 1e-12)
        f.update(np.zeros(N), np.eye(N), np.eye(N) * 1e-12)
    assert kalman.is_positive_definite(f.P) and np.array_equal(f.P, f.P.T)


def test_unknown_filter_name():
    with pytest.raises(ValueError, match="unknown filter"):
        kalman.make_filter("ukf", np.zeros(N), np.eye(N))


def _ratio_reference(e, S, HPH, r_use, r0, ratio, d, clip, lo, hi):
    """The robust filter's R adaptation as array expressions (what kalman._adapt_ratio mirrors)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        e2 = np.minimum(e * e, clip * S.diagonal())
        est = (1.0 - d) * r_use + d * (e2 - HPH.diagonal())
        return np.clip(np.where(est > 0.0, est / r0, ratio), lo, hi)


def test_float_ratio_adaptation_is_bit_identical_to_the_array_expressions():
    rng = np.random.default_rng(11)
    cases = []
    for _ in range(300):
        e = rng.normal(0, rng.choice([1e-3, 1.0, 30.0]), N)
        A = rng.normal(0, 1, (N, N))
        HPH = A @ A.T * rng.choice([1e-6, 1e-2, 1.0])
        r0 = rng.uniform(1e-6, 1e-1, N)
        ratio = rng.uniform(0.05, 150.0, N)
        cases.append((e, HPH, r0, ratio))
    e, HPH, r0, ratio = cases[0]
    # the edges: NaN innovation / S entry, a zero and a negative-zero nominal R (inf, no exception)
    e_nan = e.copy(); e_nan[1] = np.nan
    H_nan = HPH.copy(); H_nan[4, 4] = np.nan
    r0_zero = r0.copy(); r0_zero[2] = 0.0; r0_zero[3] = -0.0
    cases += [(e_nan, HPH, r0, ratio), (e, H_nan, r0, ratio), (e, HPH, r0_zero, ratio)]
    for e, HPH, r0, ratio in cases:
        r_use = r0 * ratio
        S = HPH + np.diag(r_use)
        for d in (1.0, 0.3, 0.02):
            got = kalman._adapt_ratio(e.tolist(), S.tolist(), HPH.diagonal().tolist(), r_use.tolist(),
                                      r0.tolist(), ratio.tolist(), d, 16.0, 0.1, 100.0)
            want = _ratio_reference(e, S, HPH, r_use, r0, ratio, d, 16.0, 0.1, 100.0)
            np.testing.assert_array_equal(np.array(got), want)      # NaN == NaN here
            assert np.array(got).tobytes() == want.tobytes()        # bit for bit, signs of zero too


def test_group_nis_matches_the_per_group_solve():
    rng = np.random.default_rng(5)
    for _ in range(100):
        A = rng.normal(0, 1, (N, N))
        S = A @ A.T + np.eye(N) * 0.1
        e = rng.normal(0, 1, N)
        got = kalman._group_nis(e, S)
        want = [float(e[g] @ np.linalg.solve(S[g, g], e[g])) for g in kalman.GROUPS]
        assert got == pytest.approx(want, rel=1e-9)
        assert got == tuple(kalman._nis(e[g], S[g, g]) for g in kalman.GROUPS)


def test_direct_lapack_calls_fail_as_numpy_does():
    with pytest.raises(np.linalg.LinAlgError):
        kalman._solve(np.zeros((3, 3)), np.ones((3, 2)))
    assert not kalman.is_positive_definite(np.diag([1.0, -1.0, 2.0]))
    assert kalman.is_positive_definite(np.eye(4) * 2.0)
    a = np.array([[4.0, 1.0], [1.0, 3.0]])
    b = np.array([[1.0, 2.0, 3.0], [0.5, -1.0, 0.0]])
    assert kalman._solve(a, b).tobytes() == np.linalg.solve(a, b).tobytes()
    assert kalman._cholesky(a).tobytes() == np.linalg.cholesky(a).tobytes()
