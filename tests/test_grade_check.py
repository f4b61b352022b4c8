"""The grade check (firmware_py/grade_check.py): a unit whose turn-on errors the filter finds far
beyond the identified class is aligned again with the ``wide`` prior.

The failure it prevents: a quiet but uncalibrated part (an ADIS16465's noise, consumer turn-on
errors) is identified by its noise as an ADIS16465 and run with that class's priors; at sea its
heading and pitch were 0.35-0.44 deg off while it reported 0.04-0.06 deg, valid beyond 3 sigma
for the whole run (independent simulator, docs/consistency.md phase 15)."""
from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from firmware_py import grade_check
from firmware_py.alignment_config import AlignmentConfig
from firmware_py.error_model import StateLayout
from firmware_py.grade_check import (FALSE_ALARM, HOLD_US, OBSERVED, OUTLIER_SIGMA, GradeCheck,
                                     misalignment_evidence, turn_on_outlier)
from firmware_py.imu_model import G0, ImuNoise
from firmware_py.sensor_errors import SensorErrors

DEG = math.pi / 180.0


def engine(errors: SensorErrors, sd: float = 1e-9, imu: ImuNoise | None = None):
    """What turn_on_outlier reads of an engine: configuration, layout, learned values, P (the
    states the firmware's configuration estimates, firmware_py/config.py)."""
    cfg = AlignmentConfig(imu=imu or ImuNoise.adis16465(), estimate_accel_scale=True,
                          estimate_accel_rotation=True)
    layout = StateLayout.from_config(cfg)
    return SimpleNamespace(cfg=cfg, layout=layout, errors=errors,
                           kf=SimpleNamespace(P=np.eye(layout.n) * sd * sd))


def test_a_gyro_bias_far_beyond_the_class_is_the_outlier():
    imu = ImuNoise.adis16465()
    e = replace(SensorErrors(), gyro_bias=(0.0, -8.0 * imu.gyro_bias_sigma, 1.0 * imu.gyro_bias_sigma))
    r, name = turn_on_outlier(engine(e))
    assert r == pytest.approx(8.0) and name == "gyro_bias[1]"


def test_a_value_the_filter_is_not_sure_of_does_not_count():
    imu = ImuNoise.adis16465()
    e = replace(SensorErrors(), gyro_bias=(0.0, 8.0 * imu.gyro_bias_sigma, 0.0))
    # the filter's own sd is 3x the value: not significant
    assert turn_on_outlier(engine(e, sd=3.0 * 8.0 * imu.gyro_bias_sigma)) == (0.0, "")


def test_the_accelerometer_bias_is_judged_against_the_field_figure():
    # 12 mg on an ADIS16465 is 6 sigma of its 2 mg prior but 2.4 of the 5 mg real units have
    e = replace(SensorErrors(), accel_bias=(12e-3 * G0, 0.0, 0.0))
    r, name = turn_on_outlier(engine(e))
    assert r == pytest.approx(12.0 / 5.0) and name == "accel_bias[0]"
    no_field = replace(ImuNoise.adis16465(), accel_bias_field_sigma=0.0)
    assert turn_on_outlier(engine(e, imu=no_field))[0] == pytest.approx(6.0)


def test_the_installation_is_not_the_class():
    # a lever arm or a mounting far from the configured one is not a turn-on error
    e = replace(SensorErrors(), lever_arm=(30.0, 5.0, 2.0), delay=0.05)
    assert turn_on_outlier(engine(e)) == (0.0, "")


def test_the_outlier_must_hold():
    imu = ImuNoise.adis16465()
    far = engine(replace(SensorErrors(), gyro_bias=(0.0, 0.0, 1.5 * OUTLIER_SIGMA * imu.gyro_bias_sigma)))
    near = engine(SensorErrors())
    gc = GradeCheck()
    assert gc.step(0, far) is None
    assert gc.step(HOLD_US - 1, far) is None
    assert gc.step(HOLD_US, near) is None              # back inside: the hold starts again
    assert gc.step(HOLD_US + 1, far) is None
    why = gc.step(2 * HOLD_US + 1, far)
    assert why is not None and "gyro_bias[2]" in why


def misaligned(k: float, imu: ImuNoise) -> SensorErrors:
    """Every misalignment element of the error model at ``k`` class sigmas, alternating in sign."""
    g, a, r = imu.gyro_misalign_sigma, imu.accel_misalign_sigma, imu.accel_rotation_sigma
    return replace(SensorErrors(), gyro_scale=(0.0, 0.0, 0.0, k * g, -k * g, k * g),
                   accel_scale=(0.0, 0.0, 0.0, -k * a, k * a, -k * a), accel_rotation=(k * r, -k * r, k * r))


def test_misalignments_all_three_times_the_class_reject_it_once_one_times_do_not():
    imu = ImuNoise.adis16470()
    q, n = misalignment_evidence(engine(misaligned(3.0, imu), imu=imu))
    assert n == 9 and q < 1e-12                 # chi-square 81 on 9 degrees of freedom
    q, n = misalignment_evidence(engine(misaligned(1.0, imu), imu=imu))
    assert n == 9 and q > 0.3                   # what a unit of the class looks like
    # no single element is an outlier: the per-estimate rule alone would keep the class
    assert turn_on_outlier(engine(misaligned(3.0, imu), imu=imu))[0] < OUTLIER_SIGMA


def test_misalignments_the_filter_has_not_learned_do_not_count():
    imu = ImuNoise.adis16470()
    e = misaligned(3.0, imu)
    # P still at 0.9 of the prior: the motion has not shown them; the estimate is the prior's noise
    unlearned = engine(e, imu=imu)
    unlearned.kf.P = np.diag(0.9 * np.array(_prior(unlearned)))
    assert misalignment_evidence(unlearned) == (1.0, 0)
    learned = engine(e, imu=imu)
    learned.kf.P = np.diag(0.5 * OBSERVED * np.array(_prior(learned)))
    q, n = misalignment_evidence(learned)
    assert n == 9 and q < FALSE_ALARM


def _prior(ta) -> list[float]:
    """The class's prior variance of every state of ``ta``'s layout where the grade check has one
    (1.0 elsewhere)."""
    var = [1.0] * ta.layout.n
    for _, _, i, v, _ in grade_check._plan(ta):
        var[i] = v
    return var


def test_the_misalignment_evidence_must_hold():
    imu = ImuNoise.adis16470()
    far, near = engine(misaligned(3.0, imu), imu=imu), engine(misaligned(1.0, imu), imu=imu)
    gc = GradeCheck()
    assert gc.step(0, far) is None
    assert gc.step(HOLD_US - 1, far) is None
    assert gc.step(HOLD_US, near) is None
    assert gc.step(HOLD_US + 1, far) is None
    why = gc.step(2 * HOLD_US + 1, far)
    assert why is not None and why.startswith("9 misalignment estimates beyond the class's figure")


@pytest.mark.slow
@pytest.mark.interpreted_only      # patches the module's threshold for the run without the check
def test_quiet_uncalibrated_unit_is_aligned_again_with_an_honest_sigma(tmp_path, monkeypatch):
    from independent_case import quiet_uncalibrated, record, replay_in_process, scored_frames

    rec = record(tmp_path / "quiet", 1, "consumer", 150.0, imu=quiet_uncalibrated("adis16465"))
    frames, fw = replay_in_process(rec)
    err, sig, valid = scored_frames(rec, frames, 60.0)
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    assert fw.grade_id.rejected == "adis16465" and fw.grade_id.grade == "wide"
    assert any("IMU grade adis16465 overruled: gyro_bias" in text for _, text in fw.events)
    assert valid > 0.9 and np.all(inside >= 0.99), inside

    # without the check (either of its rules): the ADIS16465's priors, the sigma a fifth of the error
    monkeypatch.setattr(grade_check, "OUTLIER_SIGMA", math.inf)
    monkeypatch.setattr(grade_check, "FALSE_ALARM", 0.0)
    frames, fw = replay_in_process(rec)
    err, sig, _ = scored_frames(rec, frames, 60.0)
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    assert fw.grade_id.grade == "adis16465" and fw.grade_id.rejected is None
    assert inside[2] < 0.5, inside        # heading: the case rotation, 0.45 deg against 0.04


@pytest.mark.slow
@pytest.mark.interpreted_only      # patches the module's threshold for the run without the check
def test_quiet_uncalibrated_unit_with_an_adis16470s_noise_is_caught_by_its_misalignments(tmp_path, monkeypatch):
    """The same part with an ADIS16470's noise: no single turn-on estimate is beyond the class,
    all its misalignments together are (docs/consistency.md, phase 17)."""
    from independent_case import quiet_uncalibrated, record, replay_in_process, scored_frames

    rec = record(tmp_path / "quiet", 1, "consumer", 150.0, imu=quiet_uncalibrated("adis16470"))
    frames, fw = replay_in_process(rec)
    err, sig, valid = scored_frames(rec, frames, 75.0)
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    assert fw.grade_id.rejected == "adis16470" and fw.grade_id.grade == "wide"
    assert any("IMU grade adis16470 overruled: " in text and "misalignment estimates" in text
               for _, text in fw.events)
    assert valid > 0.9 and np.all(inside >= 0.99), inside

    # without the misalignment evidence: an ADIS16470 to the end, heading beyond 3 sigma
    monkeypatch.setattr(grade_check, "FALSE_ALARM", 0.0)
    frames, fw = replay_in_process(rec)
    err, sig, _ = scored_frames(rec, frames, 75.0)
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    assert fw.grade_id.grade == "adis16470" and fw.grade_id.rejected is None
    assert inside[2] < 0.5, inside        # the case rotation, 0.43 deg against 0.08


def test_the_misalignment_evidence_counts_only_while_the_filter_agrees_with_the_master():
    # an upset sends every misalignment estimate off at once: steps the gate refused, or with the
    # attitude far from the master's, restart its hold (the single-estimate rule stays on)
    imu = ImuNoise.adis16470()
    far = engine(misaligned(3.0, imu), imu=imu)
    gc = GradeCheck()
    assert gc.step(0, far) is None
    assert gc.step(HOLD_US - 1, far, agrees=False) is None
    assert gc.step(HOLD_US, far) is None                # the hold started again at HOLD_US
    assert gc.step(2 * HOLD_US - 1, far) is None
    assert gc.step(2 * HOLD_US, far) is not None
    gc, bias = GradeCheck(), engine(replace(SensorErrors(), gyro_bias=(0.0, 0.0, 9.0 * imu.gyro_bias_sigma)), imu=imu)
    assert gc.step(0, bias, agrees=False) is None
    assert gc.step(HOLD_US, bias, agrees=False) is not None


def test_while_the_hull_bends_beyond_the_model_only_the_biases_are_evidence():
    # a hull bending beyond the running model (the flexure mismatch above its bound) drives the
    # estimates whose signal is the motion's rates: one scale factor beyond the class is then the
    # bending's doing (docs/consistency.md, phase 27); a bias is not
    imu = ImuNoise.adis16465()
    scale = engine(replace(SensorErrors(), gyro_scale=(7.0 * imu.gyro_scale_sigma, 0.0, 0.0, 0.0, 0.0, 0.0)))
    gc = GradeCheck()
    for t in range(0, 3 * HOLD_US, HOLD_US // 2):
        assert gc.step(t, scale, bending=True) is None
    assert gc.step(3 * HOLD_US, scale) is None          # the hold starts when the bending ends
    why = gc.step(4 * HOLD_US, scale)
    assert why is not None and "gyro_scale[0]" in why
    gc, bias = GradeCheck(), engine(replace(SensorErrors(), gyro_bias=(0.0, 9.0 * imu.gyro_bias_sigma, 0.0)))
    assert gc.step(0, bias, bending=True) is None
    why = gc.step(HOLD_US, bias, bending=True)
    assert why is not None and "gyro_bias[1]" in why
    # every misalignment beyond the class together is a part beyond it, bending or not
    imu = ImuNoise.adis16470()
    far, gc = engine(misaligned(3.0, imu), imu=imu), GradeCheck()
    assert gc.step(0, far, bending=True) is None
    why = gc.step(HOLD_US, far, bending=True)
    assert why is not None and why.startswith("9 misalignment estimates beyond the class's figure")


@pytest.mark.slow
@pytest.mark.interpreted_only      # patches the module's list of evidence for the run with g-sensitivity
def test_wave_bending_does_not_overrule_a_genuine_unit_through_its_g_sensitivity(tmp_path, monkeypatch):
    """A genuine ADIS16470 on a hull bending with the waves, a quarter period behind the roll
    (9/13.5/4.5 arcmin): the g-sensitivity states take the bending (their only signal is the
    sideways specific force at the roll period) and are no evidence about the class
    (docs/consistency.md, phase 23)."""
    from independent_case import record, replay_in_process, scored_frames

    rec = record(tmp_path / "wave", 3, "adis16470", 170.0, flexure_wave_arcmin=(9.0, 13.5, 4.5))
    frames, fw = replay_in_process(rec)
    err, sig, valid = scored_frames(rec, frames, 60.0)
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    assert fw.grade_id.grade == "adis16470" and fw.grade_id.rejected is None
    assert valid > 0.9 and np.all(inside >= 0.99), inside
    assert rms[2] < 0.1, rms

    # with the g-sensitivity counted: overruled at ~140 s, the wide prior's heading several times worse
    monkeypatch.setattr(grade_check, "_IMU_BLOCKS", grade_check._IMU_BLOCKS + tuple(
        b for b in grade_check.BLOCKS if b.param == "gyro_gsens"))
    frames, fw = replay_in_process(rec)
    err, sig, _ = scored_frames(rec, frames, 60.0)
    assert fw.grade_id.rejected == "adis16470"
    assert any("overruled: gyro_gsens" in text for _, text in fw.events)
    assert np.sqrt(np.mean(err[:, 2] ** 2)) > 3 * rms[2]


@pytest.mark.slow
@pytest.mark.interpreted_only      # patches the module's list of rate-borne evidence for the run without it
def test_a_hull_bending_far_beyond_the_model_does_not_overrule_a_genuine_unit(tmp_path, monkeypatch):
    """A genuine ADIS16465 on a hull bending at the wave periods 8x the configured level
    (12/18/6 arcmin): the x gyro scale takes the bending, and before phase 27 it reached 6.1 class
    sigmas at 152 s and overruled the grade; the wide prior's alignment ended 97.9 % inside
    3 sigma on the heading (docs/consistency.md, phase 27)."""
    from independent_case import record, replay_in_process, scored_frames

    rec = record(tmp_path / "wave", 1, "adis16465", 156.0, flexure_wave_arcmin=(12.0, 18.0, 6.0))
    frames, fw = replay_in_process(rec)
    err, sig, valid = scored_frames(rec, frames, 60.0)
    assert fw.grade_id.grade == "adis16465" and fw.grade_id.rejected is None
    assert valid > 0.9 and np.all(np.mean(np.abs(err) <= 3.0 * sig, axis=0) >= 0.99)

    # with the scale factors counted while the hull bends: overruled by the x gyro scale
    monkeypatch.setattr(grade_check, "RATE_BORNE_PARAMS", ())
    frames, fw = replay_in_process(rec)
    assert fw.grade_id.rejected == "adis16465"
    assert any("overruled: gyro_scale[0]" in text for _, text in fw.events)
