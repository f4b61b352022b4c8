"""The master's age on arrival (firmware_py/master_age.py): bow and stern time bases that part
are told apart from a bus that jitters, and the receiver sees it in the frames."""
from __future__ import annotations

import numpy as np
import pytest

from firmware_py import master_age
from firmware_py.master_age import MasterAgeMonitor

LIMIT_US = 5000
MASTER_PERIOD_US = 20_000     # 50 Hz


def _feed(mon: MasterAgeMonitor, seconds: float, age_us, seed: int = 1):
    """Master sets at 50 Hz for ``seconds``: ``age_us(t_us)`` plus a jittered bus latency (waits
    of 0-3 ms, never early). Yields (t_us, beyond) per set."""
    rng = np.random.default_rng(seed)
    for k in range(int(seconds * 1e6 / MASTER_PERIOD_US)):
        tov = 1_000_000 + k * MASTER_PERIOD_US
        wait = int(rng.exponential(400.0)) if rng.random() > 0.02 else int(rng.uniform(0, 3000))
        mon.on_master(tov + int(age_us(tov)) + wait, tov)
        yield tov, mon.beyond


def test_a_steady_bus_never_reads_as_a_drift_even_with_bad_stamps():
    """Latency jitter only ever adds, and the envelope is the bus's floor: over 10 minutes the
    drift stays within 0.1 ms. Two sets per window stamped 40 ms late (a master's glitch) do not
    move it either."""
    mon = MasterAgeMonitor(LIMIT_US)
    drifts = []
    for t, beyond in _feed(mon, 600.0, lambda t: 12_000):
        assert not beyond
        if t % 10_000_000 == 0:             # two glitched sets in every window
            for _ in range(2):
                mon.on_master(t + 12_000 - 40_000, t)
        drifts.append(mon.drift_us)
    d = np.array([x for x in drifts if x is not None])
    assert len(d) > 20000 and np.max(np.abs(d)) <= 100
    assert abs(mon.rate_ppm) < 1.0


def test_the_envelope_rank_is_what_stops_the_glitches(monkeypatch):
    """The same glitches with the plain minimum as the envelope: the drift jumps by 40 ms and the
    time base would be declared broken."""
    monkeypatch.setattr(master_age, "ENVELOPE_RANK", 0)
    mon = MasterAgeMonitor(LIMIT_US)
    seen = False
    for t, beyond in _feed(mon, 60.0, lambda t: 12_000):
        if t == 30_000_000:
            mon.on_master(t + 12_000 - 40_000, t)
        seen |= beyond
    assert seen


@pytest.mark.parametrize("ppm", [100.0, -30.0])
def test_a_clock_that_runs_fast_is_measured_and_flagged_once_past_the_limit(ppm):
    """A master clock ``ppm`` fast stamps its sets ever later: the age falls at that rate. It is
    flagged from the window after the drift passes 5 ms (within one 10 s window of it), and the
    rate is read to within 2 %."""
    mon = MasterAgeMonitor(LIMIT_US)
    first = None
    for t, beyond in _feed(mon, 400.0, lambda t: 12_000 - ppm * 1e-6 * t):
        if beyond and first is None:
            first = t
    crossing_us = 1_000_000 + LIMIT_US / (abs(ppm) * 1e-6) + master_age.WINDOW_US   # the reference window
    assert crossing_us <= first <= crossing_us + master_age.WINDOW_US + MASTER_PERIOD_US
    assert mon.rate_ppm == pytest.approx(-ppm, rel=0.02)
    assert mon.drift_us == pytest.approx(-ppm * 1e-6 * (400e6 - master_age.WINDOW_US), abs=0.05 * abs(ppm) * 400)


def test_reset_takes_a_new_reference():
    """After the ship-time base is learned again the old reference belongs to another offset."""
    mon = MasterAgeMonitor(LIMIT_US)
    list(_feed(mon, 120.0, lambda t: 12_000 + 1e-4 * t))
    assert mon.beyond
    mon.reset()
    assert not mon.beyond and mon.drift_us is None and mon.rate_ppm is None
    list(_feed(mon, 25.0, lambda t: 50_000))
    assert mon.drift_us is not None and abs(mon.drift_us) <= 100


@pytest.mark.slow
def test_a_master_clock_that_parts_from_the_ship_time_base_is_told_on_the_bus(tmp_path):
    """The independent simulator's master runs 100 ppm fast (a master that lost its GNSS time and
    holds it on a plain crystal) while its sets arrive on time. STATUS_TIME_INVALID is clear until
    the age has moved 5 ms (50 s of drift, the reference window first), set from then on, the
    event says what happened, and DIAG_FRAME_ERRORS_B.MASTER_AGE_DRIFT carries the walk. The
    attitude stays inside its 3 sigma."""
    from firmware_py.codec import Codec
    from firmware_py.frames import Diagnostics, SternOutput, SternStatus
    from independent_case import record, replay_in_process, scored_frames

    rec = record(tmp_path / "clk", 1, "adis16465", 100.0, master_clock_ppm=100.0)
    frames, fw = replay_in_process(rec)
    codec = Codec.from_file()
    flagged, diag = [], []
    for fr in frames:
        got = codec.decode(fr.can_id, fr.data, fr.t_us)
        if isinstance(got, SternOutput) and got.tov_us > 3_000_000:
            flagged.append((got.tov_us, SternStatus.TIME_INVALID in got.status))
        elif isinstance(got, Diagnostics):
            diag.append((fr.t_us, got.master_age_drift))
    f = np.array(flagged)
    assert not f[f[:, 0] < 55e6, 1].any()                 # 5 ms of walk is 50 s past the reference
    assert f[f[:, 0] > 72e6, 1].all()
    assert any("age on arrival drifts" in text for _, text in fw.events)
    t_end, drift_end = diag[-1]
    # the stamps' excess over the reference window: -100 ppm x (now - ~10 s), as of the last window
    assert drift_end == pytest.approx(-100e-6 * (t_end / 1e6 - 10.0), abs=1.5e-3)
    err, sig, valid = scored_frames(rec, frames, 60.0)
    assert valid > 0.95 and np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)
