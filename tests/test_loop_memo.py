"""The loop's memo of the reported sigma and integrity verdict (issue 17) against the reference.

``Firmware._judgement`` computes sigma + verdict once per change of the engine or the integrity
monitor and shares it between the tick's ALIGNED check, the outputs and the accuracy frames. The
reference recomputes both at every call, as the loop did before. On seeded runs that go through
master gaps (COASTING and back), filter steps, ALIGNED transitions and the accuracy/diagnostic
outputs, every frame the firmware sends must be the same, bit for bit.
"""
from __future__ import annotations

import pytest

from firmware_py.codec import Codec
from firmware_py.loop import Firmware
from tools.sim.harness import Frame, run_firmware, simulate_run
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
