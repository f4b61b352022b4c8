"""The loop's memo of the reported sigma and integrity verdict (issue 17) against the reference.

``Firmware._judgement`` computes sigma + verdict once per change of the engine or the integrity
monitor and shares it between the tick's ALIGNED check, the outputs and the accuracy frames. The
reference recomputes both at every call, as the loop did before. On seeded runs that go through
master gaps (COASTING and back), filter steps, ALIGNED transitions and the accuracy/diagnostic
outputs, every frame the firmware sends must be the same, bit for bit.
"""
from __future__ import annotations

import math

import pytest

from firmware_py import consistency
from firmware_py.codec import Codec
from firmware_py.integrity import Channel, IntegrityState, channel_state
from firmware_py.loop import Firmware
from tools.sim.harness import Frame, imu_ids, run_firmware, simulate_run
from tools.sim.transport import inbound_frames


def _reference_judgement(self):
    sig = self.integrity.sigma(self.ta)
    return sig, self.integrity.assess(sig)


@pytest.mark.parametrize("scenario, seed", [("ship-dropouts", 5), ("ship-ss5", 7)])
def test_memoized_judgement_sends_what_the_reference_sends(monkeypatch, scenario, seed):
    run = simulate_run(scenario, duration=40.0, seed=seed)
    frames = [Frame(t, c, d) for t, c, d in inbound_frames(run, Codec.from_file(), seed)]

    fw_fast, _, sent_fast = run_firmware(frames)
    calls = {"n": 0}

    def counting_reference(self):
        calls["n"] += 1
        return _reference_judgement(self)

    monkeypatch.setattr(Firmware, "_judgement", counting_reference)
    fw_ref, _, sent_ref = run_firmware(frames)

    assert fw_fast.stats.outputs > 1000 and fw_fast.stats.updates > 100   # the run did real work
    assert calls["n"] > fw_ref.stats.outputs        # the reference was really asked per tick and output
    assert len(sent_fast) == len(sent_ref)
    assert sent_fast == sent_ref
    assert fw_fast.stats == fw_ref.stats
    assert fw_fast.modes.mode is fw_ref.modes.mode


def _fresh_judgement(fw):
    """Sigma and verdict derived from the engine's P and the NIS window by the rules themselves:
    no per-step record, no shared state, no memo."""
    ta, m = fw.ta, fw.integrity
    mon, imu, c = m.nis, ta.cfg.imu, m.cfg
    n0 = ta.layout.nabla.start
    P = ta.kf.P
    tilt = consistency.consider_tilt_variance((float(P[n0, n0]), float(P[n0 + 1, n0 + 1])), m._p0_nabla,
                                              imu.accel_misalign_sigma)
    sig = consistency.honest_sigma(ta.attitude_sigma(), mon.inflation(), tilt,
                                   consistency.case_rotation_variance(imu.gyro_misalign_sigma))
    sr, sp, sh = sig
    consistent = mon.consistent()
    rp = channel_state(max(sr, sp), c.degraded_sigma_deg, c.invalid_sigma_deg, mon.too_large())
    hd = channel_state(sh, c.degraded_sigma_deg, c.invalid_sigma_deg, mon.too_large())
    tight = (sr < math.radians(c.aligned_rp_sigma_deg) and sp < math.radians(c.aligned_rp_sigma_deg)
             and sh < math.radians(c.aligned_heading_sigma_deg))
    return sig, IntegrityState(rp, hd, Channel.INVALID not in (rp, hd),
                               rp is Channel.GOOD and hd is Channel.GOOD and consistent and tight,
                               mon.full() and not consistent)


@pytest.mark.parametrize("scenario, seed, imu_gap_s", [("ship-dropouts", 5, None), ("ship-ss5", 7, 3.0)])
def test_every_judgement_equals_the_one_derived_afresh(monkeypatch, scenario, seed, imu_gap_s):
    # at every call (tick, output, accuracy frame, master back after a gap): the memo, the per-step
    # record and the shared verdicts give exactly what the rules give from P and the NIS window now
    run = simulate_run(scenario, duration=40.0, seed=seed)
    frames = [Frame(t, c, d) for t, c, d in inbound_frames(run, Codec.from_file(), seed)]
    if imu_gap_s is not None:       # a 3 s IMU gap at 20 s: the engine is dropped and aligns again
        imu = imu_ids(Codec.from_file())
        frames = [f for f in frames if not (f.can_id in imu and 20e6 <= f.t_us < 20e6 + imu_gap_s * 1e6)]
    memoized = Firmware._judgement
    seen = {"calls": 0, "distinct": set()}

    def checked(self):
        got = memoized(self)
        assert got == _fresh_judgement(self), (self.stats.imu_samples, self.mode)
        seen["calls"] += 1
        seen["distinct"].add(got[0])
        return got

    monkeypatch.setattr(Firmware, "_judgement", checked)
    fw, _, _ = run_firmware(frames)
    assert seen["calls"] > fw.stats.outputs and len(seen["distinct"]) > 1000     # asked, and sigma moved
    if imu_gap_s is None:
        assert fw.stats.coasting_entries >= 1
    else:
        assert fw.stats.realignments == 1 and fw.stats.imu_gaps == 1
