"""The master's age on arrival (firmware_py/master_age.py): bow and stern time bases that part
are told apart from a bus that jitters, and the receiver sees it in the frames."""
from __future__ import annotations

import numpy as np
import pytest

from firmware_py import master_age
from firmware_py.master_age import MasterAgeMonitor

LIMIT_US = 5000
MASTER_PERIOD_US = 20_000     # 50 Hz
IMU_PERIOD_US = 5_000         # 200 Hz


def _feed(mon: MasterAgeMonitor, seconds: float, age_us, seed: int = 1, host_ppm: float = 0.0,
          early_imu_at_us: int | None = None):
    """Master sets at 50 Hz and IMU samples at 200 Hz for ``seconds``, on the host clock (``host_ppm``
    fast, 7 s ahead): the master's sets ``age_us(t_us)`` after their times plus a jittered bus
    latency (waits of 0-3 ms, never early), the IMU's 300 us plus waits of its own; one IMU sample
    ``early_imu_at_us`` arrives 5 ms early (a reordered set). Yields (t_us, beyond) per master set."""
    rng = np.random.default_rng(seed)
    host = lambda t: int(7_000_000 + t * (1.0 + host_ppm * 1e-6))
    for k in range(int(seconds * 1e6 / IMU_PERIOD_US)):
        t = 1_000_000 + k * IMU_PERIOD_US
        early = 5000 if t == early_imu_at_us else 0
        mon.on_imu(host(t + 300 + int(rng.exponential(50.0)) - early), t)
        if k % (MASTER_PERIOD_US // IMU_PERIOD_US) == 0:
            wait = int(rng.exponential(400.0)) if rng.random() > 0.02 else int(rng.uniform(0, 3000))
            mon.on_master(host(t + int(age_us(t)) + wait), t)
            yield t, mon.beyond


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
                mon.on_master(7_000_000 + t + 12_000 - 40_000, t)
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
            mon.on_master(7_000_000 + t + 12_000 - 40_000, t)
        seen |= beyond
    assert seen


def test_neither_an_early_imu_set_nor_the_host_clock_reads_as_a_walk():
    """One IMU set 5 ms early moves the ship-time base (its smallest lag) for 25 s; the master's
    age on ship time would walk by up to 5 ms. Against the IMU's own lag envelope it does not, and
    a host clock 50 ppm off the ship's time base cancels out too."""
    mon = MasterAgeMonitor(LIMIT_US)
    d = []
    for _, beyond in _feed(mon, 120.0, lambda t: 12_000, host_ppm=50.0, early_imu_at_us=30_000_000):
        assert not beyond
        d.append(mon.drift_us)
    assert np.max(np.abs([x for x in d if x is not None])) <= 100      # measured 38 us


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
def test_a_master_clock_that_parts_from_the_ship_time_base_is_told_and_followed(tmp_path, monkeypatch):
    """The independent simulator's master runs 300 ppm fast (a master that lost its GNSS time and
    holds it on a poor crystal) while its sets arrive on time: 45 ms of walk in 150 s.
    STATUS_TIME_INVALID is clear until the age has moved 5 ms (17 s past the 10 s reference
    window), set from one window later on, the event says what happened, and
    DIAG_FRAME_ERRORS_B.MASTER_AGE_DRIFT carries the walk. The filter follows the walk through its
    delay state: the sigma is the one this unit reports with the clocks together (0.058/0.059/0.053
    deg) and covers the error. Without the walk given to the delay state the constant delay cannot
    follow, the innovations disagree and the heading sigma doubles (0.111 deg), the pitch error
    with it (0.064 against 0.036 deg)."""
    from firmware_py import alignment
    from firmware_py.codec import Codec
    from firmware_py.frames import Diagnostics, SternOutput, SternStatus
    from independent_case import record, replay_in_process, scored_frames

    rec = record(tmp_path / "clk", 1, "adis16465", 150.0, master_clock_ppm=300.0)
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
    assert not f[f[:, 0] < 25e6, 1].any()                 # 5 ms of walk is 17 s past the reference
    assert f[f[:, 0] > 40e6, 1].all()
    assert any("age on arrival drifts" in text for _, text in fw.events)
    t_end, drift_end = diag[-1]
    # the stamps' excess over the reference window: -300 ppm x (now - ~10 s), as of the last window
    assert drift_end == pytest.approx(-300e-6 * (t_end / 1e6 - 10.0), abs=4e-3)
    err, sig, valid = scored_frames(rec, frames, 60.0)
    assert valid > 0.95 and np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)
    assert np.all(np.median(sig, axis=0) < 0.065)
    assert np.sqrt(np.mean(err[:, 1] ** 2)) < 0.045

    monkeypatch.setattr(alignment.TransferAlignment, "follow_master_timing", lambda self, walk_s: None)
    frames, _ = replay_in_process(rec)
    err0, sig0, _ = scored_frames(rec, frames, 60.0)
    assert np.median(sig0[:, 2]) > 0.09 and np.sqrt(np.mean(err0[:, 1] ** 2)) > 0.055


def test_the_delay_state_is_freed_by_the_walk_in_steps_and_never_by_the_bus():
    """follow_master_timing adds each move of at least TIMING_STEP_S, squared, to the delay's
    variance, from the walk at the filter's start; moves under it (the bus) change nothing, nor
    does a walk beyond the master age the loop accepts (a time base that jumped)."""
    from firmware_py.alignment import TIMING_STEP_S, TransferAlignment
    from firmware_py.alignment_config import AlignmentConfig

    ta = TransferAlignment(AlignmentConfig())
    ta.follow_master_timing(0.002)            # not started: nothing to free
    ta.kf = type("KF", (), {})()
    ta.kf.P = np.eye(ta.layout.n) * 1e-6
    ta._timing_base = None
    i = ta.layout.delay.start
    ta.follow_master_timing(0.002)            # the walk at the start is the prior's
    ta.follow_master_timing(0.002 + 0.4 * TIMING_STEP_S)
    assert ta.kf.P[i, i] == 1e-6
    ta.follow_master_timing(0.002 + 3 * TIMING_STEP_S)
    assert ta.kf.P[i, i] == pytest.approx(1e-6 + (3 * TIMING_STEP_S) ** 2)
    others = np.delete(np.diag(ta.kf.P), i)
    assert np.all(others == 1e-6)
    before = ta.kf.P[i, i]
    ta.follow_master_timing(5.0)              # a time base that jumped 5 s: relearned, not followed
    assert ta.kf.P[i, i] == before
