"""The firmware on a simulator it was not written against, through the integrator's path
(``shipatt import`` of CSV recordings, ``shipatt replay`` with the default configuration; the
recordings: tests/independent_case.py). What the receiver is promised holds there too: the
error stays inside the reported 3 sigma, and what is left of it once the gyro triad's turn
against the case (drawn per unit, invisible to every measurement) is taken out is small."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from firmware_py.imu_model import G0, ImuNoise
from independent_case import import_and_replay, record, scored

pytestmark = pytest.mark.slow
DURATION_S, CONVERGE_S = 120.0, 60.0


@pytest.mark.parametrize("grade, seed, rates", [
    ("adis16470", 1, {}), ("adis16470", 4, {}), ("adis16465", 3, {}),
    # the car recording's shape: IMU 100 Hz as angle/velocity increments, master 10 Hz
    ("adis16470", 2, {"imu_hz": 100.0, "master_hz": 10.0, "increments": True})])
def test_independent_recording_at_sea_is_covered_by_the_reported_sigma(tmp_path, grade, seed, rates):
    rec = record(tmp_path / f"{grade}_{seed}", seed, grade, DURATION_S, **rates)
    err, sig, valid = scored(rec, import_and_replay(rec), CONVERGE_S)
    assert valid > 0.95 and len(err) > 2500
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    assert np.all(inside >= 0.99), inside
    # the error is the case rotation plus a remainder the filter does resolve: smaller than the
    # sigma it reports, which also carries the rotation's consider term
    remainder = np.sqrt(np.mean((err - rec.case_rotation_deg) ** 2, axis=0))
    assert np.all(remainder < np.median(sig, axis=0)), (remainder, np.median(sig, axis=0))


# a calm harbour: the motion leaves the tilt and the accelerometer bias unseparated
HARBOUR = dict(roll_deg=0.5, pitch_deg=0.2, yaw_deg=0.1, heave_m=0.05, speed=0.0)


@pytest.mark.parametrize("seed", [1, 3])
def test_harbour_unit_with_the_real_recordings_biases_is_covered(tmp_path, seed):
    # the real ADIS16465-class recording had accelerometer turn-on biases of 3-7 mg, the
    # preset's prior is 2 mg: units drawn at 5 mg. Before the bias-tail consider term these two
    # were 18 % and 27 % inside 3 sigma on pitch, valid beyond it for 22 and 37 s (the pitch error
    # 0.36 deg against a reported 0.115 deg); the estimate itself is unchanged by the term
    imu = dataclasses.replace(ImuNoise.adis16465(), accel_bias_sigma=5e-3 * G0)
    rec = record(tmp_path / f"harbour_{seed}", seed, "adis16465", 180.0, imu=imu, **HARBOUR)
    err, sig, valid = scored(rec, import_and_replay(rec), CONVERGE_S)
    assert valid > 0.95 and len(err) > 10000
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    assert np.all(inside >= 0.99), inside
    # honest, not blanket: the reported pitch sigma stays near the 0.2 deg limit, not beyond 0.3
    assert np.median(sig[:, 1]) < 0.3


def test_a_vibrating_hull_keeps_the_units_grade_and_its_sigma(tmp_path):
    """Hull vibration at the unit (10 Hz at 5 mm/s, 25 Hz at 3 mm/s): the variance of second
    differences read it as the unit's noise and ran an ADIS16465 as the widest class, sigma 0.38
    deg for 0.05 of error (docs/consistency.md, phase 18). The unit keeps its grade and its sigma,
    and that sigma covers the error."""
    from independent_case import replay_in_process, scored_frames

    rec = record(tmp_path / "vib", 1, "adis16465", DURATION_S,
                 vibration=((10.0, 5e-3, 0.005), (25.0, 3e-3, 0.002)))
    frames, fw = replay_in_process(rec)
    assert fw.grade_id.grade == "adis16465" and fw.grade_id.rejected is None
    assert fw.ta.flex_level.scale == [1.0, 1.0, 1.0]      # vibration is not hull flexure
    # nor a time base that drifts: one clock, a steady bus, the master's age stays put
    assert not fw.master_age.beyond and abs(fw.master_age.drift_us) <= 100
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert valid > 0.95
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)
    assert np.all(np.median(sig, axis=0) < 0.1)         # the ADIS16465's sigma, not 0.38 deg


@pytest.mark.interpreted_only
def test_the_masters_own_error_is_in_the_stern_sigma(tmp_path, monkeypatch):
    """A master of a lower grade than a laser-gyro INS (a fibre-optic AHRS: it reports 0.03 deg
    roll/pitch and 0.1 deg heading) whose heading is 0.2 deg off, two of its own sigmas and
    constant over the run as an INS's Schuler error is. The stern copies that error: no stern
    measurement can see it. The filter weighs the master's sets as if their error were white and
    averages it away, so without the master's term (before phase 19) the unit said 0.043 deg of
    heading sigma and none of its heading was inside 3 sigma. With it the sigma covers the error
    and is never below the master's own."""
    from firmware_py import alignment
    from independent_case import replay_in_process, scored_frames

    rec = record(tmp_path / "m", 3, "adis16465", DURATION_S, master_error_deg=(0.0, 0.0, 0.2),
                 master_sigma_deg=(0.03, 0.1))
    frames, fw = replay_in_process(rec)
    # the master's constant error is not a hull bending: the flexure level stays configured
    assert fw.ta.flex_level.scale == [1.0, 1.0, 1.0]
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert valid > 0.95
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)
    assert np.all(sig[:, 2] >= 0.1) and np.all(sig[:, :2] >= 0.03)
    assert np.median(sig[:, 2]) < 0.13        # the master's 0.1 and the unit's own, no blanket

    monkeypatch.setattr(alignment, "master_error_variance", lambda att_sigma, heading_sigma: (0.0, 0.0))
    frames, _ = replay_in_process(rec)
    err0, sig0, _ = scored_frames(rec, frames, CONVERGE_S)
    assert np.array_equal(err0, err)          # the estimate is the same: only what it claims moves
    assert np.mean(np.abs(err0[:, 2]) <= 3.0 * sig0[:, 2]) < 0.5


def test_a_hull_flexing_three_times_the_configured_level_is_covered(tmp_path):
    """The hull's dynamic flexure between master and unit at 3x what the default model assumes
    (3/4.5/1.5 arcmin against 1.5): the unit keeps its grade and its sigma covers the error. This
    seed is the one whose heading suffers most from flexure (0.013/0.037/0.095/0.175 deg at
    0/1/3/6x over 180 s; 6x: the next test)."""
    from independent_case import replay_in_process, scored_frames

    rec = record(tmp_path / "flex", 2, "adis16465", DURATION_S, flexure_scale=3.0)
    frames, fw = replay_in_process(rec)
    assert fw.grade_id.grade == "adis16465" and fw.grade_id.rejected is None
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert valid > 0.95
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)
    assert np.all(np.median(sig, axis=0) < 0.1)         # covered by the ADIS16465's own sigma


def test_the_real_recordings_gyro_biases_are_not_taken_for_a_flexing_hull(tmp_path):
    """The car recording's shape and its gyro turn-on biases (~200 deg/h, 40 times the
    ADIS16465's prior) at the configured hull: the heading's flexure state sees the bias before
    the filter has it, and a flexure level that read that as bending would restart the alignment
    and widen the sigma for nothing. It stays at the configured level, and the sigma covers."""
    from independent_case import replay_in_process, scored_frames

    imu = dataclasses.replace(ImuNoise.adis16465(), gyro_bias_sigma=np.radians(200.0 / 3600.0))
    rec = record(tmp_path / "gb", 1, "adis16465", DURATION_S, imu=imu, imu_hz=100.0,
                 master_hz=10.0, increments=True)
    frames, fw = replay_in_process(rec)
    assert fw.ta.flex_level.scale == [1.0, 1.0, 1.0]
    assert not any("flexes" in e for _, e in fw.drain_events())
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert valid > 0.95
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)


def test_wave_driven_bending_the_gyros_see_is_not_taken_for_a_flexing_hull(tmp_path):
    """Bending at the wave encounter period (6/9/3 arcmin about x/y/z, a quarter period behind
    the pitch/roll/yaw that drive it; not the Markov process the filter models, RMS 3-4x the
    configured level about x and y). The stern gyros sense it, so the flexure states need not hold
    it: the flexure level stays configured, no restart, and the sigma covers the error. (At
    9/13.5/4.5 arcmin, see the test below.)"""
    from independent_case import replay_in_process, scored_frames

    rec = record(tmp_path / "wave", 1, "adis16465", DURATION_S, flexure_wave_arcmin=(6.0, 9.0, 3.0))
    frames, fw = replay_in_process(rec)
    assert fw.ta.flex_level.scale == [1.0, 1.0, 1.0] and fw.ta.reanchors == 0
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert valid > 0.95
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)


def test_a_hull_flexing_six_times_the_configured_level_is_learned_not_hidden(tmp_path):
    """At 6x the configured flexure (6/9/3 arcmin against 1.5) the filter booked the bending on the
    mounting and reported 0.055 deg of heading sigma 0.18 deg off: 34 % of the heading inside
    3 sigma, ALIGNED on and off (docs/consistency.md, phase 19). The flexure states' own spread
    gives the hull away (phase 20): the unit learns its level, says so and restarts the filter on
    it, and its sigma covers the error. Without the learning (``adaptive_flexure = false``) the
    mounting's estimate-increment check still sees the filter dragged and widens the heading
    sigma (phase 21); without either the same recording fails as before."""
    from independent_case import replay_in_process, scored_frames

    rec = record(tmp_path / "flex6", 2, "adis16465", 180.0, flexure_scale=6.0)
    frames, fw = replay_in_process(rec)
    events = [e for _, e in fw.drain_events()]
    assert any(e.startswith("the hull flexes more than flexure_sigma_arcmin") for e in events), events
    fx, fy, fz = fw.ta.flex_level.sigma_factor()
    assert fx > 2.0 and fy > 3.0 and fz < 2.0       # the hull's x and y, not its 2x z
    assert fw.grade_id.grade == "adis16465"
    # the restarted run's mounting prior is what the bending can have pushed into it (3 of the
    # learned level's sigmas), not the installation's 1 deg
    assert fw.ta._mount_sigma < 0.5 * fw.ta.cfg.mounting_sigma
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert valid > 0.95
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)
    assert np.all(np.median(sig, axis=0) < 0.2)        # honest, not a blanket
    assert "flexure_level" in fw.ta.calibration()      # the next start begins at the hull's level

    config = rec.config.read_text()
    rec.config.write_text(config + "adaptive_flexure = false\n")
    frames, fw = replay_in_process(rec)
    assert fw.ta.flex_level.scale == [1.0, 1.0, 1.0]
    err1, sig1, _ = scored_frames(rec, frames, CONVERGE_S)
    assert np.mean(np.abs(err1[:, 2]) <= 3.0 * sig1[:, 2]) > 0.95     # 98.0 %

    rec.config.write_text(config + "adaptive_flexure = false\nincrement_check = false\n")
    frames, fw = replay_in_process(rec)
    err0, sig0, _ = scored_frames(rec, frames, CONVERGE_S)
    assert np.mean(np.abs(err0[:, 2]) <= 3.0 * sig0[:, 2]) < 0.5      # 33.8 %
    np.testing.assert_array_equal(err0, err1)       # the check changes the sigma, not the attitude
    assert np.median(sig1[:, 2]) > 1.2 * np.median(sig0[:, 2])


@pytest.mark.interpreted_only      # runs the flexure level without its horizontal-bending bound
def test_short_seas_with_wave_bending_do_not_free_the_heading(tmp_path, monkeypatch):
    """Short seas (roll 8 deg at 5 s, pitch at 4 s) with 6/9/3 arcmin of wave bending a quarter
    period behind. The Sage-Husa R takes the x/y bending on the attitude channels, so the x/y
    flexure levels stay put, while the z flexure state takes the stern heading's wander: learned
    on that evidence alone, the z level climbed to 7.8x and the heading wandered +-0.3 deg at a
    reported 0.06 (77.9 % inside 3 sigma; docs/consistency.md phase 24). The z level is held to
    the x/y ones (firmware_py/flexure_level.py)."""
    from firmware_py import flexure_level
    from independent_case import replay_in_process, scored_frames

    rec = record(tmp_path / "short", 2, "adis16465", 180.0, roll_deg=8.0,
                 flexure_wave_arcmin=(6.0, 9.0, 3.0), motion_periods_s=(5.0, 4.0))
    frames, fw = replay_in_process(rec)
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert valid > 0.95
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)       # 100 % each
    assert np.sqrt(np.mean(err[:, 2] ** 2)) < 0.1                           # 0.030 deg
    assert fw.ta.flex_level.scale == [1.0, 1.0, 1.0] and fw.ta.reanchors == 0

    monkeypatch.setattr(flexure_level.FlexureLevel, "_bound_horizontal", lambda self: False)
    frames, fw = replay_in_process(rec)
    err0, sig0, _ = scored_frames(rec, frames, CONVERGE_S)
    assert fw.ta.flex_level.sigma_factor()[2] > 4.0 and fw.ta.reanchors >= 1
    assert np.mean(np.abs(err0[:, 2]) <= 3.0 * sig0[:, 2]) < 0.9            # 77.9 %


@pytest.mark.interpreted_only      # runs the flexure level without its horizontal-bending bound too
def test_strong_wave_bending_drags_the_mounting_and_the_heading_sigma_says_so(tmp_path, monkeypatch):
    """Wave-driven bending of 9/13.5/4.5 arcmin a quarter period behind the motion. Learned on
    the z flexure's evidence alone, the level rose and the restarted filter re-converged under
    the bending, the heading dragged 1-1.7 deg off at sigma 0.12-0.25 deg (77 % inside 3 sigma,
    docs/consistency.md phase 20). Since the z level is held to the x/y ones (phase 24) nothing
    restarts and the heading stays near 0.1 deg. Without that bound the old restart comes back,
    and the mounting's heading estimate moves many times further than its variance allows: the
    increment check widens the heading sigma (phase 21), the mean of the window statistic
    steadily, and the distance the mounting was dragged beyond its variance is added to its
    variance, so the restart's drag is covered as it happens."""
    from firmware_py import alignment, flexure_level
    from independent_case import replay_in_process, scored_frames

    rec = record(tmp_path / "wave9", 1, "adis16465", 180.0, flexure_wave_arcmin=(9.0, 13.5, 4.5))
    frames, fw = replay_in_process(rec)
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)      # 100 % each
    assert fw.ta.reanchors == 0 and np.sqrt(np.mean(err[:, 2] ** 2)) < 0.15   # 0.075 deg

    monkeypatch.setattr(flexure_level.FlexureLevel, "_bound_horizontal", lambda self: False)
    frames, fw = replay_in_process(rec)
    assert fw.ta.reanchors >= 1
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)      # heading 99.5 %

    # the check's own counterfactual: the restart taking the outputs over at once, as before the
    # handover (phase 28), and no check
    monkeypatch.setattr(alignment, "HANDOVER_US", 0)
    rec.config.write_text(rec.config.read_text() + "increment_check = false\n")
    frames, fw = replay_in_process(rec)
    err0, sig0, _ = scored_frames(rec, frames, CONVERGE_S)
    assert np.mean(np.abs(err0[:, 2]) <= 3.0 * sig0[:, 2]) < 0.85     # 78 %


@pytest.mark.interpreted_only      # patches the handover time (a module constant of a compiled module)
def test_a_restart_on_a_learned_flexure_level_takes_the_outputs_over_only_once_converged(tmp_path, monkeypatch):
    """Short seas, a hull at 3x the configured flexure with 3/4.5/1.5 arcmin of wave bending on
    top, the unit 1/-0.8/2 deg off its configured axes, a 12 Hz hull line: the level is learned
    and the filter restarts on it. A filter (re)started under that bending converges
    dishonestly for its first seconds (the heading mounting dragged 0.3 deg in 2 s at a sigma of
    0.1 deg); the restart taking the outputs over at once left the heading 95.6 % inside 3 sigma.
    The restarted engine now runs beside the old one, which stays honest on its widened sigma,
    and takes over after alignment.HANDOVER_US (docs/consistency.md, phase 28)."""
    from firmware_py import alignment
    from independent_case import replay_in_process, scored_frames

    rec = record(tmp_path / "combo", 2, "adis16465", 180.0, roll_deg=8.0, motion_periods_s=(5.0, 4.0),
                 flexure_scale=3.0, flexure_wave_arcmin=(3.0, 4.5, 1.5), mounting_deg=(1.0, -0.8, 2.0),
                 vibration=((12.0, 0.002, 0.01),))
    frames, fw = replay_in_process(rec)
    events = [(t, e) for t, e in fw.drain_events() if "the hull flexes more" in e]
    begun = [t for t, e in events if "takes over in 20 s" in e]
    taken = [t for t, e in events if "filter restarted from the learned mounting" in e]
    assert begun and taken and taken[0] - begun[0] == pytest.approx(20e6, abs=0.2e6)   # told twice
    assert fw.ta.reanchors >= 2          # the mounting's re-anchor, then the level's
    err, sig, valid = scored_frames(rec, frames, CONVERGE_S)
    assert valid > 0.95
    assert np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)       # 100 % each
    assert np.sqrt(np.mean(err[:, 2] ** 2)) < 0.08                          # 0.035 deg

    monkeypatch.setattr(alignment, "HANDOVER_US", 0)        # the restart takes over at once
    frames, fw = replay_in_process(rec)
    err0, sig0, _ = scored_frames(rec, frames, CONVERGE_S)
    assert np.mean(np.abs(err0[:, 2]) <= 3.0 * sig0[:, 2]) < 0.98           # 95.6 %
    assert np.sqrt(np.mean(err0[:, 2] ** 2)) > 0.1                           # 0.125 deg


@pytest.mark.parametrize("case", ["calm", "harbour"])
def test_the_increment_check_is_quiet_on_a_hull_the_model_describes(tmp_path, monkeypatch, case):
    """At the configured hull the mounting moves as its variance allows: after the first
    seconds of a start the check never multiplies a sigma, and what it adds is below a tenth of
    the reported sigma (in quadrature: < 0.5 %), on ADIS16465 and consumer parts alike."""
    from firmware_py.integrity import AttitudeIntegrity
    from independent_case import replay_in_process, scored_frames

    seen = []
    on_update = AttitudeIntegrity.on_update

    def spy(self, result):
        seen.append((result.t_us, max(result.increment_factor), max(result.drag_var)))
        on_update(self, result)
    monkeypatch.setattr(AttitudeIntegrity, "on_update", spy)
    kw = {} if case == "calm" else dict(roll_deg=0.5, pitch_deg=0.2, yaw_deg=0.1, heave_m=0.05, speed=0.0)
    for grade in ("adis16465", "consumer"):
        seen.clear()
        rec = record(tmp_path / f"{case}-{grade}", 3, grade, 120.0, **kw)
        frames, _ = replay_in_process(rec)
        t0 = seen[0][0]
        late = [(f, d) for t, f, d in seen if t - t0 > 20e6]
        _, sig, _ = scored_frames(rec, frames, 20.0)
        tenth = (0.1 * np.radians(np.median(sig, axis=0).min())) ** 2
        assert late and all(f == 1.0 and d < tenth for f, d in late), (grade, max(late), tenth)


@pytest.mark.interpreted_only      # runs the integrity judgement without its case-rotation term too
def test_a_turn_lays_bare_the_triads_turn_and_the_sigma_still_covers_it(tmp_path, monkeypatch):
    """A 90 deg course change (80-140 s, 2.4 deg/s at its peak), ADIS16465 seed 12. Turned, the
    accelerometer biases separate from the tilt: the roll/pitch sigma falls by a third (0.062 ->
    0.042 deg) while the pitch error grows to 0.09 deg, the gyro triad's turn against the case
    that no measurement sees (+0.08 deg about x for this unit). Only the consider term for that
    turn (firmware_py/consistency.case_rotation_variance) is left to cover it once the tilt's
    consider term has shrunk with the bias variance: without it, 31.8 % of the pitch outputs are
    inside 3 sigma; on the straight course the same unit is 100 % inside either way
    (docs/consistency.md, phase 25)."""
    import types

    from firmware_py import consistency, integrity
    from independent_case import replay_in_process, series

    rec = record(tmp_path / "turn", 12, "adis16465", 180.0, turn=(90.0, 80.0, 60.0))

    def run():
        tov, e, sig, valid = series(rec, replay_in_process(rec)[0])
        use = valid & (tov > CONVERGE_S)
        inside = np.mean(np.abs(e[use]) <= 3.0 * sig[use], axis=0)
        return inside, sig[(tov > 70.0) & (tov < 80.0)].mean(axis=0), sig[tov > 150.0].mean(axis=0), e[tov > 150.0]

    inside, before, after, e_after = run()
    assert np.all(inside >= 0.99)                                       # 100 % each
    assert np.all(after[:2] < 0.8 * before[:2])                         # 0.042 against 0.062
    assert np.mean(np.abs(e_after[:, 1])) > 1.5 * after[1]              # 0.090 deg at 0.042

    monkeypatch.setattr(integrity, "consistency", types.SimpleNamespace(
        **{**vars(consistency), "case_rotation_variance": lambda sigma: 0.0}))
    inside0, _, _, _ = run()
    assert inside0[1] < 0.5                                             # 31.8 %


@pytest.mark.interpreted_only      # runs the strapdown without its bridge over lost samples too
def test_half_a_second_of_lost_imu_samples_is_bridged_not_taken_as_one_sample(tmp_path, monkeypatch):
    """0.5 s of IMU samples lost at 90 s (ADIS16465 seed 2, roll 5 deg at 9 s). The first sample
    after the gap is the mean over its own 5 ms only; integrated over the whole 0.5 s it turns the
    stern by about half the angular acceleration times the gap squared, and the filter then
    spends a minute taking that back: pitch up to 0.27 deg off (RMS after the gap 0.095/0.085/
    0.028 deg against 0.032/0.011/0.038 before it). Bridged by the mean of the samples on either
    side (firmware_py/alignment.LOST_SAMPLES_RATIO), the error after the gap stays at its level
    before it (at most 0.05 deg; docs/consistency.md, phase 25)."""
    from firmware_py import alignment
    from independent_case import replay_in_process, series

    rec = record(tmp_path / "gap", 2, "adis16465", 150.0, imu_gap_s=(90.0, 90.5))

    def after_the_gap():
        tov, e, sig, valid = series(rec, replay_in_process(rec)[0])
        a = valid & (tov > 91.0)
        assert np.all(np.mean(np.abs(e[a]) <= 3.0 * sig[a], axis=0) >= 0.99)
        return np.abs(e[a]).max(axis=0)

    assert np.all(after_the_gap() < 0.1)                                # 0.050/0.023/0.053
    monkeypatch.setattr(alignment, "LOST_SAMPLES_RATIO", float("inf"))
    assert after_the_gap()[1] > 0.2                                     # 0.27 deg
