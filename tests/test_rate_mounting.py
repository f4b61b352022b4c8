"""The mounting from the angular rates (firmware_py/rate_mounting.py): a unit installed far off its
configured axes aligns again from the rotation that maps its gyro rates onto the master's.

The failure it prevents: a unit bolted 90 deg off in heading. The small-angle filter and
re-anchoring cannot bring it back, and each new alignment was reported valid for its first ~0.3 s
with the heading 90 deg off at a sigma of 1 deg (independent simulator; docs/consistency.md,
phase 16)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_py import rate_mounting
from firmware_py.attitude import euler_to_dcm
from firmware_py.quat import euler2q, q2dcm
from firmware_py.rate_mounting import GROSS_RAD, WINDOW_US, RateMounting

DEG = math.pi / 180.0


def ship_rates(n: int, dt: float, rng, axes=(0, 1, 2)):
    """Stern-body rates of a rolling, pitching, yawing hull (rad/s), (n, 3)."""
    t = np.arange(n) * dt
    w = np.zeros((n, 3))
    for ax, amp, period in zip(axes, (4.0, 1.6, 0.8), (8.0, 6.0, 11.0)):
        w[:, ax] = amp * DEG * 2 * math.pi / period * np.cos(2 * math.pi * t / period + ax)
    return w


def feed(rm: RateMounting, c_ms, w_stern, rng, bias=(0.2, -0.1, 0.15), noise=0.01):
    dt_us = 20_000
    for k, w in enumerate(w_stern):
        gyro = w + np.array(bias) * DEG + rng.normal(0.0, noise * DEG, 3)
        rm.add(k * dt_us, c_ms @ w, gyro)


@pytest.mark.parametrize("mounting_deg", [(0, 0, 90), (0, 0, 180), (10, -5, -135), (2, 1, 3)])
def test_the_rotation_between_the_two_rate_sets_is_the_mounting(mounting_deg):
    rng = np.random.default_rng(1)
    c_ms = euler_to_dcm(*(a * DEG for a in mounting_deg))
    rm = RateMounting()
    feed(rm, c_ms, ship_rates(int(WINDOW_US / 20_000) + 1, 0.02, rng), rng)
    assert rm.done and rm.q_ms is not None
    err = c_ms.T @ q2dcm(rm.q_ms)
    angle = math.acos(max(-1.0, min(1.0, (np.trace(err) - 1.0) / 2.0)))
    assert angle < 0.2 * DEG                  # the gyro bias is taken out with the means
    gross = rm.gross_offset(euler2q(0.0, 0.0, 0.0))
    if max(abs(a) for a in mounting_deg) * DEG > GROSS_RAD:
        assert gross is not None and gross > GROSS_RAD
    else:
        assert gross is None                   # re-anchoring's domain: left to it


def test_one_direction_of_motion_decides_nothing():
    rng = np.random.default_rng(2)
    rm = RateMounting()
    feed(rm, euler_to_dcm(0.0, 0.0, 90 * DEG), ship_rates(600, 0.02, rng, axes=(0,)), rng, noise=0.0)
    assert not rm.done and rm.q_ms is None and rm.spread < rate_mounting.MIN_SPREAD
    assert rm.gross_offset(euler2q(0.0, 0.0, 0.0)) is None


def test_a_flat_calm_decides_nothing_and_a_later_window_does():
    # rates in the gyro noise alone: the best rotation of two noise sets is a random one
    rng = np.random.default_rng(3)
    c_ms = euler_to_dcm(0.0, 0.0, 90 * DEG)
    rm = RateMounting()
    n = int(WINDOW_US / 20_000) + 1
    feed(rm, c_ms, 0.001 * ship_rates(n, 0.02, rng), rng, noise=0.05)
    assert not rm.done and rm.q_ms is None and rm.explained < rate_mounting.MIN_EXPLAINED
    # the sea gets up: the next window decides
    for k, w in enumerate(ship_rates(n, 0.02, rng)):
        rm.add((n + k) * 20_000, c_ms @ w, w + rng.normal(0.0, 0.01 * DEG, 3))
    assert rm.done and rm.gross_offset(euler2q(0.0, 0.0, 0.0)) == pytest.approx(90 * DEG, abs=0.01)


@pytest.mark.slow
@pytest.mark.interpreted_only      # patches the module's threshold for the run without the check
def test_unit_installed_90_deg_off_aligns_from_the_rates(tmp_path, monkeypatch):
    from independent_case import record, replay_in_process, scored_frames

    rec = record(tmp_path / "m90", 1, "adis16470", 120.0, mounting_deg=(0.0, 0.0, 90.0))
    frames, fw = replay_in_process(rec)
    err, sig, valid = scored_frames(rec, frames, 30.0)
    assert any("mounting from the angular rates 90 deg" in text for _, text in fw.events)
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    assert valid > 0.9 and np.all(inside >= 0.99), inside

    # without it: restart after restart, the heading 90 deg off in the outputs flagged valid
    monkeypatch.setattr(rate_mounting, "GROSS_RAD", math.inf)
    frames, fw = replay_in_process(rec)
    err, sig, valid = scored_frames(rec, frames, 30.0)
    assert valid < 0.2 and len(err) > 0 and np.max(np.abs(err[:, 2])) > 45.0


def test_a_gross_answer_before_any_engine_runs_is_judged_against_the_configured_mounting():
    # the rate window can close while no engine runs (waiting for a master set after a restart):
    # the answer is then compared with the configured mounting, and the next engine starts from it
    from firmware_py.codec import Codec
    from firmware_py.config import default_config
    from firmware_py.frames import ImuSample, MasterNav
    from firmware_py.loop import Firmware

    fw = Firmware(default_config(), Codec.from_file())
    assert fw.ta is None
    q90 = euler2q(0.0, 0.0, 90 * DEG)
    fw.rate_mounting.done, fw.rate_mounting.q_ms = True, q90
    fw._last_imu = ImuSample(tov_us=1_000_000, gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 9.8))
    m = MasterNav(tov_us=1_000_000, vel_enu=(0.0, 0.0, 0.0), roll=0.0, pitch=0.0, heading=0.0,
                  rate_body=(0.0, 0.0, 0.0))
    assert fw._rate_mounting(1_000_000, m)
    assert fw._start_q_ms == q90
    assert any("mounting from the angular rates 90 deg" in text for _, text in fw.events)
