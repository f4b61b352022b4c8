"""The loop's memo of the reported sigma and integrity verdict (issue 17) against the reference.

``Firmware._reported_sigma`` computes the sigma once per change of the engine or the integrity
monitor and shares it between the outputs and the accuracy frames; ``Firmware._verdict`` keeps
the integrity verdict between two filter steps for as long as the growing sigma cannot cross a
limit. The reference recomputes both at every call, as the loop did before. On seeded runs that
go through master gaps (COASTING and back), filter steps, ALIGNED transitions, a re-alignment
and the accuracy/diagnostic outputs, every frame the firmware sends must be the same, bit for bit.
"""
from __future__ import annotations

import math

import pytest

from sigma_reference import reported_sigma
from firmware_py.codec import Codec
from firmware_py.integrity import Channel, IntegrityState, channel_state
from firmware_py.loop import Firmware
from firmware_py.config import default_config, with_overrides
from tools.sim.harness import Frame, imu_ids, master_ids, run_firmware, simulate_run
from tools.sim.transport import inbound_frames

pytestmark = pytest.mark.interpreted_only     # patches Firmware's judgement methods


def _reference_sigma(self):
    return self.integrity.sigma(self.ta)


def _reference_verdict(self):
    return self.integrity.assess(self.integrity.sigma(self.ta))


@pytest.mark.parametrize("scenario, seed", [("ship-dropouts", 5), ("ship-ss5", 7)])
def test_memoized_judgement_sends_what_the_reference_sends(monkeypatch, scenario, seed):
    run = simulate_run(scenario, duration=40.0, seed=seed)
    frames = [Frame(t, c, d) for t, c, d in inbound_frames(run, Codec.from_file(), seed)]

    fw_fast, _, sent_fast = run_firmware(frames)
    calls = {"sigma": 0, "verdict": 0}

    def counting(name, reference):
        def ask(self):
            calls[name] += 1
            return reference(self)
        return ask

    monkeypatch.setattr(Firmware, "_reported_sigma", counting("sigma", _reference_sigma))
    monkeypatch.setattr(Firmware, "_verdict", counting("verdict", _reference_verdict))
    fw_ref, _, sent_ref = run_firmware(frames)

    assert fw_fast.stats.outputs > 1000 and fw_fast.stats.updates > 100   # the run did real work
    assert calls["verdict"] > fw_ref.stats.outputs     # the reference was really asked per tick and output
    assert calls["sigma"] > 0                           # ... and per accuracy frame
    assert len(sent_fast) == len(sent_ref)
    assert sent_fast == sent_ref
    assert fw_fast.stats == fw_ref.stats
    assert fw_fast.modes.mode is fw_ref.modes.mode


def _fresh_judgement(fw):
    """Sigma and verdict derived from the engine's P and the NIS window by the rules themselves:
    no per-step record, no shared state, no memo."""
    ta, m = fw.ta, fw.integrity
    mon, c = m.nis, m.cfg
    # the newest step's increment check: an input of the rules, as the NIS window is
    sig = reported_sigma(ta, mon.inflation(), m._p0_nabla, (m._increment, m._drag_var, mon.cfg.max_inflation))
    sr, sp, sh = sig
    consistent = mon.consistent()
    rp = channel_state(max(sr, sp), c.degraded_sigma_deg, c.invalid_sigma_deg, mon.too_large())
    hd = channel_state(sh, c.degraded_sigma_deg, c.invalid_sigma_deg, mon.too_large())
    tight = (sr < math.radians(c.aligned_rp_sigma_deg) and sp < math.radians(c.aligned_rp_sigma_deg)
             and sh < math.radians(c.aligned_heading_sigma_deg))
    return sig, IntegrityState(rp, hd, Channel.INVALID not in (rp, hd),
                               rp is Channel.GOOD and hd is Channel.GOOD and consistent and tight,
                               mon.full() and not consistent)


@pytest.mark.parametrize("scenario, seed", [("ship-dropouts", 5), ("ship-ss5", 7)])
def test_memoized_judgement_with_a_realignment_sends_what_the_reference_sends(monkeypatch, scenario, seed):
    frames = _frames(scenario, seed, 3.0)
    fw_fast, _, sent_fast = run_firmware(frames)
    monkeypatch.setattr(Firmware, "_reported_sigma", _reference_sigma)
    monkeypatch.setattr(Firmware, "_verdict", _reference_verdict)
    fw_ref, _, sent_ref = run_firmware(frames)
    assert fw_fast.stats.realignments == 1 and fw_fast.stats.imu_gaps >= 1
    assert sent_fast == sent_ref and fw_fast.stats == fw_ref.stats


def _frames(scenario, seed, imu_gap_s, master_gap_s=None):
    """The run's inbound frames; ``imu_gap_s``: an IMU gap at 20 s (the engine is dropped and
    aligns again); ``master_gap_s``: a master gap at 30 s (the sigma grows with no step)."""
    run = simulate_run(scenario, duration=40.0 if master_gap_s is None else 60.0, seed=seed)
    frames = [Frame(t, c, d) for t, c, d in inbound_frames(run, Codec.from_file(), seed)]
    for ids, t0, gap in ((imu_ids(Codec.from_file()), 20e6, imu_gap_s),
                         (master_ids(Codec.from_file()), 30e6, master_gap_s)):
        if gap is not None:
            frames = [f for f in frames if not (f.can_id in ids and t0 <= f.t_us < t0 + gap * 1e6)]
    return frames


# limits the growing sigma of ship-ss5 (seed 7) crosses within a 20 s master gap at 30 s (pitch
# ~0.101 -> 0.109 deg, heading ~0.080 -> 0.090 deg; before the gap pitch stays below 0.102 and
# heading below 0.081): tight -> not, GOOD -> DEGRADED -> INVALID
CROSSED_LIMITS = dict(degraded_sigma_deg=0.104, max_attitude_sigma_deg=0.1075, aligned_heading_sigma_deg=0.084,
                      aligned_roll_pitch_sigma_deg=0.2)


@pytest.mark.parametrize("scenario, seed, imu_gap_s, master_gap_s", [
    ("ship-dropouts", 5, None, None), ("ship-ss5", 7, 3.0, None), ("ship-ss5", 7, None, 20.0)])
def test_every_judgement_equals_the_one_derived_afresh(monkeypatch, scenario, seed, imu_gap_s, master_gap_s):
    # at every call (tick, output, accuracy frame, master back after a gap): the memos, the per-step
    # record and the shared verdicts give exactly what the rules give from P and the NIS window now;
    # with the master gap, the limits are where the growing sigma crosses them between two steps
    frames = _frames(scenario, seed, imu_gap_s, master_gap_s)
    cfg = with_overrides(default_config(), "thresholds", **CROSSED_LIMITS) if master_gap_s else None
    memo_sigma, memo_verdict = Firmware._reported_sigma, Firmware._verdict
    seen = {"wrong": [], "calls": 0, "kept": 0, "distinct": set(), "crossed": 0, "last": None}

    def checked_sigma(self):
        got = memo_sigma(self)
        if got != _fresh_judgement(self)[0]:     # noted, not raised: the loop catches what raises
            seen["wrong"].append(("sigma", self.stats.imu_samples, self.mode))
        seen["distinct"].add(got)
        return got

    def checked_verdict(self):
        before = self.judge._verdict
        got = memo_verdict(self)
        if got != _fresh_judgement(self)[1]:
            seen["wrong"].append(("verdict", self.stats.imu_samples, self.mode))
        seen["calls"] += 1
        seen["kept"] += self.judge._verdict is before          # kept, not judged afresh
        key = (self.ta, self.stats.updates, got)
        seen["crossed"] += seen["last"] is not None and seen["last"][:2] == key[:2] and seen["last"][2] != got
        seen["last"] = key
        return got

    monkeypatch.setattr(Firmware, "_reported_sigma", checked_sigma)
    monkeypatch.setattr(Firmware, "_verdict", checked_verdict)
    fw, _, _ = run_firmware(frames, cfg)
    assert seen["wrong"] == [] and fw.stats.internal_errors == 0
    assert seen["calls"] > fw.stats.outputs and len(seen["distinct"]) > 100     # asked, and sigma moved
    assert seen["kept"] > seen["calls"] // 2                                    # the memo did hold
    if master_gap_s is not None:        # the verdict changed between two steps (3 limits crossed)
        assert seen["crossed"] >= 3 and fw.stats.coasting_entries >= 1
    elif imu_gap_s is None:
        assert fw.stats.coasting_entries >= 1
    else:
        assert fw.stats.realignments == 1 and fw.stats.imu_gaps == 1
