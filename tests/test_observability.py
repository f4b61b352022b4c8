"""Protocol v1.1 DIAG_SIGMA (sigmas of the estimates, observability) and the report's Observability
section, on seeded simulator runs with the default configuration."""
from __future__ import annotations

import json
import math

import cantools
import numpy as np
import pytest

from dbc import path as dbc_path
from firmware_py.codec import SETS, Codec
from firmware_py.observability import prior_variance
from tools import report

DURATION_S = 60.0
CONVERGE_S = 30.0
SIGMA_IDS = range(0x708, 0x70D)


def _trial(tmp_path_factory, scenario: str, seed: int):
    from tools.configtool import load
    from tools.replay import replay_file
    from tools.sim.scenarios import get_scenario
    from tools.sim.simulation import simulate
    from tools.sim.writers import write_outputs

    d = tmp_path_factory.mktemp(scenario)
    run = simulate(get_scenario(scenario).with_overrides(duration_s=DURATION_S), seed=seed)
    write_outputs(run, d, Codec.from_file(), csv=False)
    replay_file(str(d / "bus.log"), str(d / "out.log"), load(None), progress=False)
    return d


@pytest.fixture(scope="module")
def harbour(tmp_path_factory):
    return _trial(tmp_path_factory, "ship-harbour", seed=2)


@pytest.fixture(scope="module")
def ss5(tmp_path_factory):
    return _trial(tmp_path_factory, "ship-ss5", seed=3)


def _report(d, tmp_path, log="out.log", plots=False) -> dict:
    return report.make_report(str(d / log), str(tmp_path / "rep"), truth=str(d / "truth.npz"),
                              converge_s=CONVERGE_S, progress=False, make_plots=plots)


def _decoded(path) -> dict[str, list[dict]]:
    """Every DIAG_SIGMA frame of a candump -L log decoded by cantools (independent of the codec)."""
    db = cantools.database.load_file(dbc_path(), strict=True)
    out: dict[str, list[dict]] = {}
    for line in open(path):
        _, _, frame = line.split()
        cid, data = frame.split("#")
        if int(cid, 16) in SIGMA_IDS:
            m = db.get_message_by_frame_id(int(cid, 16))
            out.setdefault(m.name, []).append(m.decode(bytes.fromhex(data)))
    return out


def test_diag_sigma_frames_decode_with_cantools_and_sigma_shrinks_where_observed(ss5):
    frames = _decoded(ss5 / "out.log")
    assert set(frames) == set(SETS["DIAG_SIGMA"])
    n = {len(v) for v in frames.values()}
    assert len(n) == 1 and n.pop() >= DURATION_S - 2          # one set per second, every frame
    sig = {name: np.array([[v for k, v in f.items() if not k.startswith("E2E")] for f in fs])
           for name, fs in frames.items()}
    for name in ("DIAG_GYRO_BIAS_SIGMA", "DIAG_ACCEL_BIAS_SIGMA", "DIAG_LEVER_ARM_SIGMA", "DIAG_MOUNTING_SIGMA"):
        s = sig[name]
        assert np.all(s > 0), name
        # sea state 5 observes every one of these blocks: the end is well below the first second
        assert np.all(s[-1] < 0.5 * s[3]), (name, s[3], s[-1])
    acc = sig["DIAG_ACCEL_BIAS_SIGMA"]
    prior_mg = 5.0          # the mid grade's turn-on accelerometer bias sigma (adis16470 preset)
    assert np.all(acc[-1, :2] / 9.80665e-3 < 0.3 * prior_mg)
    left = sig["DIAG_OBSERVABILITY"]            # percent
    assert np.all((left >= 0) & (left <= 100.05))
    assert np.all(left[-1] < 10.0) and np.all(left[3] > left[-1])


def test_calm_harbour_is_too_calm_for_the_tilt_and_sea_state_5_is_not(harbour, ss5, tmp_path):
    calm = _report(harbour, tmp_path / "calm")["observability"]
    sea = _report(ss5, tmp_path / "sea")["observability"]
    assert calm["available"] and sea["available"]
    assert calm["too_calm"] == ["tilt_vs_accel_bias"]
    assert sea["too_calm"] == []
    tilt_calm, tilt_sea = calm["pairs"]["tilt_vs_accel_bias"], sea["pairs"]["tilt_vs_accel_bias"]
    assert tilt_calm["final_left"] > 2 * report.TOO_CALM_LEFT       # not a marginal call either way
    assert tilt_sea["final_left"] < 0.5 * report.TOO_CALM_LEFT
    assert tilt_calm["separated_from_s"] is None and tilt_sea["separated_from_s"] < CONVERGE_S
    assert tilt_calm["verdict"].startswith("Too calm") and "bounded only by the prior" in tilt_calm["verdict"]
    # the attitude match measures heading directly: gyro bias z is separated in both
    for o in (calm, sea):
        assert not o["pairs"]["heading_vs_gyro_bias"]["too_calm"]
    md = (tmp_path / "calm" / "rep" / "summary.md").read_text()
    assert "## Observability" in md and "Too calm" in md
    js = json.loads((tmp_path / "calm" / "rep" / "summary.json").read_text())
    assert js["observability"]["too_calm"] == ["tilt_vs_accel_bias"]
    # the sigma of each final estimate is in the summary, and the truth within 4 sigma of it
    est = js["estimates"]
    for key in ("gyro_bias", "accel_bias", "lever_arm", "mounting"):
        e = est[key]
        assert all(s > 0 for s in e["sigma"])
        assert all(abs(x) < 4 * s for x, s in zip(e["error"], e["sigma"])), (key, e)


def test_a_log_without_diag_sigma_still_reports(harbour, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    with open(harbour / "out.log") as src, open(old / "out.log", "w") as dst:
        for line in src:
            if int(line.split()[2].split("#")[0], 16) not in SIGMA_IDS:
                dst.write(line)
    (old / "truth.npz").write_bytes((harbour / "truth.npz").read_bytes())
    s = _report(old, tmp_path, plots=True)
    assert s["observability"]["available"] is False
    assert "not available" in s["observability"]["reason"]
    assert "DIAG_SIGMA" not in s["frames"]["outbound"]["sets"]
    assert s["frames"]["outbound"]["sets"]["DIAG"]["incomplete"] == 0     # v1.0 DIAG sets still complete
    assert all("sigma" not in e for e in s["estimates"].values())
    md = (tmp_path / "rep" / "summary.md").read_text()
    assert "## Observability" in md and "Not available" in md
    assert "estimates.png" in s["plots"]


def test_prior_variance_matches_the_differential_equation():
    p0 = np.array([4.0, 4.0, 1.0, 2.0])
    f = np.array([-1 / 3600.0, -1 / 100.0, 0.0, 0.0])
    q = np.array([2 * 0.1 ** 2 / 3600.0, 2 * 0.5 ** 2 / 100.0, 0.0, 0.01])
    p, dt = p0.copy(), 0.01
    for _ in range(int(200 / dt)):          # p' = 2 f p + q, forward Euler
        p = p + dt * (2 * f * p + q)
    assert prior_variance(p0, f, q, 200.0) == pytest.approx(p, rel=1e-3)
    # without measurements nothing is separated: P / P_prior stays 1 even as a Markov P0 relaxes
    assert prior_variance(p0, f, q, 0.0) == pytest.approx(p0)
    assert prior_variance(p0[:1], f[:1], q[:1], 1e6)[0] == pytest.approx(0.1 ** 2, rel=1e-6)
    assert math.isclose(prior_variance(p0[2:3], f[2:3], q[2:3], 50.0)[0], 1.0)
