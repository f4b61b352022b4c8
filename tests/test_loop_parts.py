"""The firmware loop's parts on their own (no simulator): ship-time base, mode machine, status
flags, output scheduler, IMU gate, the engine's filter-period throttle, the estimate judge (grade
identification + integrity wiring + its memo), the calibration lifecycle."""
from __future__ import annotations

import math
import random

from firmware_py.alignment import AlignmentConfig, MasterMeasurement, TransferAlignment
from firmware_py.config import default_config
from firmware_py.frames import ImuSample, Mode, SternStatus
from firmware_py.grade_id import IDENTIFY_S
from firmware_py.imu_gate import GYRO_MAX, GYRO_STEP_MAX, ImuGate
from firmware_py.imu_model import imu_preset
from firmware_py.integrity import Channel
from firmware_py.judgement import EstimateJudge
from firmware_py.learned_calibration import WARM_SIGMA_SCALE, LearnedCalibration
from firmware_py.modes import ModeMachine
from firmware_py.output_schedule import OutputScheduler, next_on_grid
from firmware_py.ship_time import OFFSET_CREEP_US, ShipTimeBase, TimeVerdict
from firmware_py.status_flags import StatusFlags


# ------------------------------------------------------------------ ship time

def test_ship_time_learns_the_smallest_lag_then_creeps():
    tb = ShipTimeBase(max_future_us=50_000, relearn_after=3)
    assert not tb.valid and tb.now(123) == 123            # host clock until the IMU speaks
    assert tb.learn(1_000_500, 1_000_000) is TimeVerdict.OK and tb.offset_us == 500
    assert tb.learn(1_005_300, 1_005_000) is TimeVerdict.OK and tb.offset_us == 300   # smaller lag
    tb.learn(1_010_900, 1_010_000)                        # a late frame: creeps, does not jump
    assert tb.offset_us == 300 + OFFSET_CREEP_US
    assert tb.valid and tb.now(2_000_000) == 2_000_000 - tb.offset_us


def test_ship_time_rejects_the_future_and_relearns_after_a_run_of_it():
    tb = ShipTimeBase(max_future_us=50_000, relearn_after=3)
    tb.learn(1_000_000, 1_000_000)
    future = [tb.learn(1_000_000 + k, 2_000_000 + k) for k in range(4)]
    assert future[:3] == [TimeVerdict.FUTURE] * 3 and future[3] is TimeVerdict.RELEARNED
    assert tb.offset_us == -1_000_000
    tb.learn(1_000_010, 1_000_000)                        # one good sample resets the run
    assert tb.learn(1_000_000, 9_000_000) is TimeVerdict.FUTURE
    tb.follow(5_000_000, 1_000)
    assert tb.offset_us == 4_999_000


# ------------------------------------------------------------------ modes

def test_mode_machine_holds_before_aligned_and_remembers_coasting():
    log = []
    mm = ModeMachine(lambda t, text: log.append((t, text)), aligned_hold_us=2_000_000)
    assert mm.set(0, Mode.COARSE, "start") and not mm.set(1, Mode.COARSE, "again")
    mm.set(10, Mode.FINE, "first update")
    mm.check_aligned(1_000_000, True)
    mm.check_aligned(2_000_000, False)                    # a bad moment restarts the hold
    mm.check_aligned(2_500_000, True)
    mm.check_aligned(4_000_000, True)
    assert mm.mode is Mode.FINE
    mm.check_aligned(4_500_000, True)
    assert mm.mode is Mode.ALIGNED
    mm.set(5_000_000, Mode.COASTING, "master lost")
    assert mm.before_coast is Mode.ALIGNED and mm.coast_since == 5_000_000
    assert mm.coasted_longer_than(6_000_001, 1_000_000) and not mm.coasted_longer_than(5_500_000, 1_000_000)
    mm.master_back(5_600_000, sigma_good=True)
    assert mm.mode is Mode.ALIGNED
    mm.check_aligned(5_700_000, False)
    assert mm.mode is Mode.FINE
    assert log[0] == (0, "mode WAITING -> COARSE: start") and len(log) == 6


def test_mode_machine_back_from_coasting_without_good_sigma_is_fine():
    mm = ModeMachine(lambda t, text: None, aligned_hold_us=1)
    mm.set(0, Mode.ALIGNED, "x")
    mm.set(1, Mode.COASTING, "lost")
    mm.master_back(2, sigma_good=False)
    assert mm.mode is Mode.FINE and mm.aligned_since is None


# ------------------------------------------------------------------ status flags

def test_event_flags_stay_set_for_the_hold_time_only():
    fl = StatusFlags(hold_us=1_000_000)
    steady = SternStatus.IMU_OK
    assert fl.word(0, steady) == steady
    fl.mark(SternStatus.FRAME_ERRORS, 100)
    fl.mark(SternStatus.FAULT, 500_000)
    assert fl.word(1_000_100, steady) == steady | SternStatus.FRAME_ERRORS | SternStatus.FAULT
    assert fl.word(1_000_101, steady) == steady | SternStatus.FAULT
    assert fl.recent(SternStatus.FAULT, 1_500_000) and not fl.recent(SternStatus.FAULT, 1_500_001)


# ------------------------------------------------------------------ output scheduler

def test_imu_driven_outputs_follow_the_grid_without_catch_up_bursts():
    sc = OutputScheduler(10_000, 100_000, 1_000_000)
    due = [t for t in range(3_000, 60_000, 5_000) if sc.imu_due(t)]
    assert due == [3_000, 13_000, 23_000, 33_000, 43_000, 53_000]
    assert not sc.imu_due(58_000) and sc.imu_due(500_000)     # a gap: one output, then the grid
    assert sc.next_output_tov == 510_000
    sc.restart()
    assert sc.imu_due(500_001)


def test_tick_fallback_and_low_rate_grids():
    sc = OutputScheduler(10_000, 100_000, 1_000_000)
    assert sc.fallback_due(0)
    sc.sent(0)
    assert not sc.fallback_due(29_999) and sc.fallback_due(30_000)
    assert sc.accuracy_due(5) and not sc.accuracy_due(99_999) and sc.accuracy_due(100_000)
    assert sc.diag_due(5) and sc.next_diag_us == 1_000_000 == next_on_grid(5, 1_000_000)


# ------------------------------------------------------------------ IMU gate

def _imu(g, a=(0.0, 0.0, 9.8), t=0):
    return ImuSample(t, g, a, 20.0, False, False, False, 0)


def test_imu_gate_rejects_range_and_jumps_but_not_a_real_shock():
    gate = ImuGate()
    ok = _imu((0.01, 0.0, 0.0))
    assert gate.plausible(ok, None)
    assert not gate.plausible(_imu((GYRO_MAX * 1.01, 0.0, 0.0)), ok)
    jump = _imu((0.01 + 2 * GYRO_STEP_MAX, 0.0, 0.0))
    assert not gate.plausible(jump, ok)              # one sample far from the last accepted one
    assert gate.plausible(_imu(jump.gyro), ok)       # but a second consistent one passes


# ------------------------------------------------------------------ filter-period throttle

def test_engine_throttle_offers_sets_at_the_filter_period():
    cfg = AlignmentConfig(update_period_s=0.1, master_period_s=0.02)
    ta = TransferAlignment(cfg)
    m0 = MasterMeasurement(1_000_000, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    ta.start(1_000_000, m0, 0.7, 0.1, 0.0)
    offered = []
    for k in range(1, 16):
        ta._due(1_000_000 + 20_000 * k)
        offered.append(ta.offered)
    # every fifth 50 Hz set is offered (a filter period less half a master period after the last)
    assert [k for k, o in enumerate(offered, 1) if o] == [5, 10, 15]


# ------------------------------------------------------------------ estimate judge

M0 = MasterMeasurement(1_000_000, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))


def _started(cfg: AlignmentConfig) -> TransferAlignment:
    ta = TransferAlignment(cfg)
    ta.start(1_000_000, M0, 0.7, 0.1, 0.0)
    return ta


def _config(imu_grade: str):
    cfg = default_config()
    cfg.alignment.imu_grade = imu_grade
    return cfg


def test_judge_holds_the_engine_back_until_the_grade_is_identified():
    judge = EstimateJudge(_config("adaptive"))
    m = imu_preset("consumer")
    fs, rng = 200.0, random.Random(3)
    gs, as_ = m.gyro_arw * math.sqrt(fs), m.accel_vrw * math.sqrt(fs)     # white noise of that density
    t = 0
    while not judge.may_start:
        assert t <= (IDENTIFY_S + 0.1) * 1e6, "never identified"
        judge.on_imu(t, [rng.gauss(0.0, gs) for _ in range(3)], [rng.gauss(0.0, as_) for _ in range(2)]
                     + [9.8 + rng.gauss(0.0, as_)])
        t += int(1e6 / fs)
    assert t >= IDENTIFY_S * 1e6 and judge.grade_id.grade == "consumer"
    assert judge.alignment_config().imu == imu_preset("consumer")
    judge.on_imu(t, (5.0, 5.0, 5.0), (50.0, 50.0, 50.0))              # decided: no longer fed
    assert judge.grade_id.grade == "consumer"
    fixed = EstimateJudge(_config("adis16465"))                       # a configured preset: no wait
    assert fixed.grade_id is None and fixed.may_start
    assert fixed.alignment_config().imu == imu_preset("adis16465")


def _judged(judge, ta):
    """(reported sigma, verdict), as the loop asks for them (STERN_ACCURACY, then the flags)."""
    return judge.sigma(ta), judge.verdict(ta)


def test_judge_memo_holds_until_the_estimate_or_the_monitor_changes():
    judge = EstimateJudge(_config("adis16465"))
    ta = _started(judge.alignment_config())
    judge.start(ta)
    sig, st = _judged(judge, ta)
    assert _judged(judge, ta)[1] is st                               # asked again: the memo
    assert sig == judge.integrity.sigma(ta) and st.roll_pitch is not Channel.NOT_REPORTED
    for k in range(1, 21):                                            # the engine runs on, unseen ...
        ta.on_imu(1_000_000 + 5_000 * k, (0.0, 0.0, 0.0), (0.0, 0.0, 9.8))
    assert _judged(judge, ta) == (sig, st)                           # ... until the loop says so
    judge.changed()
    assert _judged(judge, ta)[0] == judge.integrity.sigma(ta) != sig   # P grew over 0.1 s
    other = _started(judge.alignment_config())                        # a new engine: judged afresh
    assert _judged(judge, other)[0] == judge.integrity.sigma(other) != judge.integrity.sigma(ta)
    judge.start(other)
    assert _judged(judge, other)[0] == judge.integrity.sigma(other)

    class Step:                                                       # the UpdateResult fields read
        nis_vel = nis_att = 1e3
        flexure_mismatch = 1.0
        increment_factor = (1.0, 1.0, 1.0)
        drag_var = (0.0, 0.0, 0.0)
    st0 = _judged(judge, other)[1]
    for _ in range(judge.integrity.nis.cfg.window):
        judge.on_update(Step())                                       # every step drops the memo
    assert not st0.inconsistent and _judged(judge, other)[1].inconsistent
    assert judge.no_estimate().roll_pitch is Channel.INVALID and not judge.no_estimate().att_valid


# ------------------------------------------------------------------ calibration lifecycle

CAL = {"mounting": (0.01, -0.02, 0.5), "lever_arm": (0.3, -24.1, 1.2),
       "gyro_bias": (1e-4, -2e-4, 5e-5), "accel_bias": (0.01, -0.02, 0.003), "delay": 0.012,
       "gyro_scale": (1e-4, -2e-4, 3e-4, 1e-5, -1e-5, 2e-5)}


def test_calibration_cold_warm_and_a_stored_one_that_is_corrupt():
    cfg, log = AlignmentConfig(), []
    cold = LearnedCalibration(None, lambda t, text: log.append(text))
    assert not cold.warm_start and cold.learned is None and not log
    assert cold.engine(0, cfg).cfg == cfg
    warm = LearnedCalibration(CAL, lambda t, text: log.append(text))
    assert warm.warm_start and warm.learned == warm.start_from and log == ["warm start from stored calibration"]
    ta = warm.engine(0, cfg)                    # start values loaded, their priors narrowed
    assert ta.calibration()["lever_arm"] == CAL["lever_arm"]
    assert ta.cfg.mounting_sigma == cfg.mounting_sigma * WARM_SIGMA_SCALE
    assert ta.cfg.lever_arm_sigma == cfg.lever_arm_sigma * WARM_SIGMA_SCALE
    bad = LearnedCalibration({**CAL, "delay": 5.0}, lambda t, text: log.append(text))
    assert not bad.warm_start and bad.start_from is None and bad.learned is None
    assert log[-1].startswith("stored calibration ignored") and "delay" in log[-1]


def test_calibration_kept_on_restart_stored_only_when_converged():
    log = []
    lc = LearnedCalibration(CAL, lambda t, text: log.append((t, text)))
    ta = lc.engine(0, AlignmentConfig())
    ta.start(1_000_000, M0, 0.7, 0.1, 0.0)
    ta.errors = ta.errors.with_calibration({"lever_arm": (0.5, -23.0, 1.0)})     # "learned"
    lc.keep(ta)                                 # a restart: the next engine starts from it ...
    assert lc.start_from["lever_arm"] == (0.5, -23.0, 1.0)
    assert lc.engine(0, AlignmentConfig()).calibration()["lever_arm"] == (0.5, -23.0, 1.0)
    assert lc.learned["lever_arm"] == CAL["lever_arm"]      # ... but it is not stored unconverged
    lc.converged(ta)
    assert lc.learned["lever_arm"] == (0.5, -23.0, 1.0)
    lc.start_from = {"lever_arm": (0.0, 0.0, 1e6)}          # values that do not load: a cold start
    assert lc.engine(7, AlignmentConfig()).cfg == AlignmentConfig()
    assert log[-1][0] == 7 and log[-1][1].startswith("calibration not usable")
