"""Golden replay hashes: every named scenario (seed 1, 120 s, default configuration) simulated and
replayed through the console script; the firmware's output log must be byte-identical to the
recorded one.

Why: refactors (state blocks, module splits, speed work) must not change a single output bit. A
deliberate numerical change re-baselines once, in its own commit that says why:

    SHIPATT_REBASELINE=1 python -m pytest tests/test_golden_replay.py

which rewrites tests/data/golden_replay.json (and fails nothing).
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tools.sim.scenarios import SCENARIOS

GOLDEN = Path(__file__).parent / "data" / "golden_replay.json"
SEED, DURATION_S = 1, 120
REBASELINE = os.environ.get("SHIPATT_REBASELINE") == "1"


def _shipatt(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "tools.cli", *args], check=True, capture_output=True, text=True)


def _replay_hash(scenario: str, tmp: Path) -> str:
    sim_dir = tmp / scenario
    _shipatt("sim", scenario, "--seed", str(SEED), "--duration", str(DURATION_S), "-o", str(sim_dir), "--no-csv")
    out = tmp / f"{scenario}_out.log"
    _shipatt("replay", str(sim_dir / "bus.log"), "-o", str(out))
    return hashlib.sha256(out.read_bytes()).hexdigest()


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_replay_output_is_byte_identical(scenario: str, tmp_path: Path) -> None:
    got = _replay_hash(scenario, tmp_path)
    golden = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
    if REBASELINE:
        golden[scenario] = got
        GOLDEN.write_text(json.dumps(dict(sorted(golden.items())), indent=2) + "\n")
        return
    assert scenario in golden, f"no golden hash for {scenario}; rebaseline (see module docstring)"
    assert got == golden[scenario], (
        f"{scenario}: replay output changed (sha256 {got[:12]} != {golden[scenario][:12]}); "
        "if deliberate, rebaseline in its own commit and say why")
