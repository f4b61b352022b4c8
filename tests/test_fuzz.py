"""100,000 hostile frames interleaved with a valid 120 s sea-state-5 scenario.

The accuracy comparison uses 120 s because over a shorter window the RMS error of a single run is
dominated by which master sets the 10 Hz filter happens to use: dropping a random 1 % of the
master frames (harmless) moves the 30..60 s pitch RMS by +-40 %, more than the hostile traffic.

Hostile kinds (equal shares, see ``tools.sim.harness.hostile_mix``): random ids (ours and others) with
every DLC 0..8 and random payloads; valid frames with another DLC; single bit flips; bursts of
2..8 bits; exact replays of frames 1..10 s old; valid payloads protected with another data ID.
"""
import collections
import math

import numpy as np
import pytest

from firmware_py.codec import Codec
from firmware_py.config import default_config
from firmware_py.frames import Reject
from firmware_py.loop import Firmware
from tools.sim.harness import (KINDS, CheckingFirmware, checked_frames, hostile_mix, outputs, rms_after,
                               run_firmware, sim_frames)

N_HOSTILE = 100_000
# ~10 s for the whole module (one shared fixture); the proxy taps the replay guard
pytestmark = [pytest.mark.slow, pytest.mark.interpreted_only]


@pytest.fixture(scope="module")
def fuzz():
    run, frames = sim_frames(duration=120.0, imu_grade="adis16470")
    merged, hostile = hostile_mix(frames, N_HOSTILE, seed=11, codec=Codec.from_file())
    clean_fw, clean_rx, _ = run_firmware(frames)
    fw = Firmware(default_config(), Codec.from_file())
    proxy = CheckingFirmware(fw, hostile)
    _, rx, sent = run_firmware(checked_frames(merged, proxy), wrap=lambda f: proxy, fw=fw)
    return run, frames, hostile, proxy, fw, rx, sent, clean_fw, clean_rx


def test_mix_covers_every_kind_and_dlc(fuzz):
    _, _, hostile, *_ = fuzz
    assert len(hostile) >= N_HOSTILE - N_HOSTILE // len(KINDS) // 10   # wrong_data_id skips outbound refs
    kinds = collections.Counter(h.kind for h in hostile)
    assert set(kinds) == set(KINDS) and min(kinds.values()) > 15_000
    assert {len(h.frame.data) for h in hostile} == set(range(9))


def test_no_exception_and_every_hostile_frame_counted_by_reason(fuzz):
    _, _, hostile, proxy, fw, *_ = fuzz
    assert fw.stats.internal_errors == 0
    # every hostile frame whose fate is determined by its content was counted, once, under its reason
    determined = [h for h in hostile if h.expect is not None]
    assert len(determined) > 0.9 * len(hostile)
    assert proxy.checked == len(determined)
    assert proxy.mismatches == []
    by_reason = collections.Counter(h.expect for h in determined)
    for reason, n in by_reason.items():
        assert fw.stats.frame_errors[reason] >= n, reason
    assert sum(fw.stats.frame_errors.values()) >= len(determined)


def test_diagnostics_frames_carry_the_counts(fuzz):
    _, _, hostile, _, fw, rx, *_ = fuzz
    # the receiver's view: cumulative counts modulo 1024, summed as differences between frames
    diags = rx.diagnostics
    totals = {r: 0 for r in Reject}
    prev = {r: 0 for r in Reject}
    for _, d in diags:
        for r in Reject:
            totals[r] += (d.frame_errors[r] - prev[r]) % 1024
            prev[r] = d.frame_errors[r]
    t_last = diags[-1][0]
    # only hostile frames produce these two reasons, and their reason is known per frame
    for r in (Reject.UNKNOWN_ID, Reject.DLC):
        n = sum(1 for h in hostile if h.expect is r and h.frame.t_us < t_last)
        assert totals[r] == n, (r, totals[r], n)
        assert totals[r] <= fw.stats.frame_errors[r]
    assert len(diags) >= 115


def test_attitude_within_10_percent_of_the_clean_run(fuzz):
    run, _, _, _, fw, rx, sent, clean_fw, clean_rx = fuzz
    outs = outputs(rx)
    assert len(outs) >= 0.99 * len(outputs(clean_rx))
    for o in outs:
        assert all(math.isfinite(v) for v in (o.roll, o.pitch, o.heading, *o.rate_body))
    clean = rms_after(run, clean_rx, 30.0)
    hostile = rms_after(run, rx, 30.0)
    ratio = np.linalg.norm(hostile) / np.linalg.norm(clean)
    assert ratio < 1.10, (clean, hostile)
    assert np.all(hostile < 0.15)
    # the valid data was not lost: almost every IMU sample was used
    assert fw.stats.imu_samples >= 0.995 * clean_fw.stats.imu_samples
