"""Robustness of the firmware loop: bad values, time faults, lost devices, faulty master, NaN."""
import math

import numpy as np
import pytest

from firmware_py.codec import Codec
from firmware_py.config import default_config
from firmware_py.frames import Mode, Reject, SternStatus
from firmware_py.loop import Firmware
from tools.sim.harness import (DEG, Frame, dropout_metrics, errors_deg, frames_of, imu_ids, master_ids,
                               outputs, patch_signal, raw_of, rms_after, run_firmware, simulate_run)

CODEC = Codec.from_file()
IDS = CODEC.ids


@pytest.fixture(scope="module")
def base():
    run = simulate_run(duration=40.0, seed=3, imu_grade="adis16470")
    return run, frames_of(run)


def _replace(frames, pick, fn, n=1):
    """Apply ``fn`` to the first ``n`` frames after 20 s that ``pick`` selects."""
    out, done = list(frames), 0
    for i, f in enumerate(out):
        if done < n and f.t_us > 20_000_000 and pick(f):
            out[i] = fn(f)
            done += 1
    assert done == n
    return out


def _all_finite(rx):
    return all(all(math.isfinite(v) for v in (o.roll, o.pitch, o.heading, *o.rate_body)) for o in outputs(rx))


# ------------------------------------------------------------------ out-of-range values
def test_heading_of_400_deg_is_a_range_rejection(base):
    run, frames = base
    raw = int(round(400.0 / 0.0005))
    bad = _replace(frames, lambda f: f.can_id == IDS["MASTER_HEADING"],
                   lambda f: patch_signal(CODEC, f, "HEADING", raw), n=5)
    fw, rx, _ = run_firmware(bad)
    assert fw.stats.frame_errors[Reject.RANGE] == 5
    assert fw.stats.frame_errors[Reject.INCOMPLETE] <= 5     # the set it belonged to is lost
    assert _all_finite(rx) and fw.stats.internal_errors == 0


@pytest.mark.parametrize("deg_s, expect", [(155.0, 1), (60.0, 1), (0.5, 0)])
def test_rate_beyond_range_or_a_jump_no_ship_makes_is_rejected(base, deg_s, expect):
    run, frames = base
    # a gyro value the wire can carry but the sensor cannot measure (155 deg/s), or a jump of
    # 60 deg/s within 5 ms; a 0.5 deg/s change is normal motion and must pass
    def f(fr):
        r = raw_of(CODEC, fr, "GYRO_Z") + int(round(deg_s / 0.005))
        return patch_signal(CODEC, fr, "GYRO_Z", max(-32768, min(32767, r)) if deg_s < 150 else int(155 / 0.005))
    bad = _replace(frames, lambda fr: fr.can_id == IDS["IMU_GYRO"], f)
    fw, rx, _ = run_firmware(bad)
    ref, _, _ = run_firmware(frames)
    assert fw.stats.frame_errors[Reject.RANGE] == expect
    assert fw.stats.imu_samples == ref.stats.imu_samples - expect


def test_imu_time_of_validity_in_the_future_or_past(base):
    run, frames = base
    bits = 24
    for shift_us in (+2_000_000, -3_000_000):
        bad = _replace(frames, lambda f: f.can_id == IDS["IMU_TIME"],
                       lambda f: patch_signal(CODEC, f, "IMU_TOV", (raw_of(CODEC, f, "IMU_TOV") + shift_us) % (1 << bits)))
        fw, rx, _ = run_firmware(bad)
        assert fw.stats.frame_errors[Reject.TIME] == 1, shift_us
        assert SternStatus.TIME_INVALID in min(outputs(rx), key=lambda o: abs(o.tov_us - 20.5e6)).status
        assert fw.stats.realignments == 0 and fw.mode in (Mode.FINE, Mode.ALIGNED)


def test_master_time_of_validity_in_the_future_or_far_past(base):
    run, frames = base
    for shift_us, reason in ((+1_000_000, Reject.TIME), (-5_000_000, Reject.STALE)):
        bad = _replace(frames, lambda f: f.can_id == IDS["MASTER_TIME"],
                       lambda f: patch_signal(CODEC, f, "MASTER_TOV", (raw_of(CODEC, f, "MASTER_TOV") + shift_us) % (1 << 32)),
                       n=3)
        fw, _, _ = run_firmware(bad)
        assert fw.stats.frame_errors[reason] == 3, reason


def test_duplicated_and_reordered_imu_samples(base):
    run, frames = base
    imu = imu_ids(CODEC)
    k = next(i for i, f in enumerate(frames) if f.t_us > 20e6 and f.can_id == IDS["IMU_GYRO"])
    set_a = [i for i in range(k, k + 12) if frames[i].can_id in imu][:3]
    set_b = [i for i in range(set_a[-1] + 1, set_a[-1] + 12) if frames[i].can_id in imu][:3]
    # duplicated: the whole set again, 2 ms later
    dup = list(frames)
    for i in set_a:
        dup.append(Frame(frames[i].t_us + 2000, frames[i].can_id, frames[i].data))
    dup.sort(key=lambda f: f.t_us)
    fw, rx, _ = run_firmware(dup)
    assert fw.stats.frame_errors[Reject.COUNTER] == 3
    # reordered: set B arrives before set A
    reo = list(frames)
    ta, tb = frames[set_a[0]].t_us, frames[set_b[0]].t_us
    for i in set_a:
        reo[i] = Frame(frames[i].t_us + (tb - ta) + 10, frames[i].can_id, frames[i].data)
    for i in set_b:
        reo[i] = Frame(frames[i].t_us - (tb - ta) - 10, frames[i].can_id, frames[i].data)
    reo.sort(key=lambda f: f.t_us)
    fw2, rx2, _ = run_firmware(reo)
    ref, rref, _ = run_firmware(frames)
    assert fw2.stats.frame_errors[Reject.TIME] == 1          # the older sample, arriving late
    assert fw2.stats.imu_samples == ref.stats.imu_samples - 1
    assert np.allclose(rms_after(run, rx2, 25), rms_after(run, rref, 25), rtol=0.05)


def test_counter_and_time_of_validity_wrap(base):
    # the master's 32-bit TOV wraps 20 s into the run (the IMU's 24-bit TOV every 16.8 s, the
    # alive counters every 16 frames): nothing is rejected and accuracy is unchanged
    run, frames = base
    epoch = (1 << 32) - 20_000_000
    fw, rx, _ = run_firmware(frames_of(run, epoch_us=epoch))
    assert not any(fw.stats.frame_errors.values())
    ref, rref, _ = run_firmware(frames)
    assert fw.stats.imu_samples == ref.stats.imu_samples and fw.stats.master_sets == ref.stats.master_sets
    assert fw.mode in (Mode.FINE, Mode.ALIGNED)


@pytest.mark.parametrize("jump_s", [+5.0, -5.0])
def test_ship_time_jumps(base, jump_s):
    # the ship's time base (IMU and master) jumps at 20 s (a GNSS time correction): a second of
    # samples is rejected as TIME, then the unit follows the new time base and re-aligns
    run, frames = base
    j = int(jump_s * 1e6)
    jumped = []
    for f in frames:
        if f.t_us > 20e6 and f.can_id in (IDS["IMU_TIME"], IDS["MASTER_TIME"]):
            sig, bits = ("IMU_TOV", 24) if f.can_id == IDS["IMU_TIME"] else ("MASTER_TOV", 32)
            f = patch_signal(CODEC, f, sig, (raw_of(CODEC, f, sig) + j) % (1 << bits))
        jumped.append(f)
    fw, rx, _ = run_firmware(jumped)
    assert fw.stats.internal_errors == 0 and _all_finite(rx)
    assert 150 <= fw.stats.frame_errors[Reject.TIME] <= 450      # ~1 s of IMU samples (+ master sets)
    assert any("time base jumped" in x or "IMU gap" in x for _, x in fw.events)
    late = [o for o in outputs(rx) if o.tov_us > 30e6 + (j if j > 0 else 0)]
    assert late and late[-1].att_valid and late[-1].mode in (Mode.FINE, Mode.ALIGNED)


# ------------------------------------------------------------------ lost devices
@pytest.mark.parametrize("gap_s", [1.0, 10.0, pytest.param(60.0, marks=pytest.mark.slow)])
def test_master_dropout_coasts_honestly_and_reconverges(gap_s):
    run = simulate_run(duration=60.0 + gap_s + 20.0, seed=3, imu_grade="adis16470")
    frames = frames_of(run)
    mids = master_ids(CODEC)
    g = (50.0, 50.0 + gap_s)
    kept = [f for f in frames if not (f.can_id in mids and g[0] * 1e6 <= f.t_us < g[1] * 1e6)]
    fw, rx, _ = run_firmware(kept)
    m = dropout_metrics(run, fw, rx, g)
    last = max(f.t_us for f in kept if f.can_id in mids and f.t_us < g[0] * 1e6)
    # COASTING within two master periods (+ one 5 ms tick) of the last master set
    assert 0 < m["coast_at_us"] - last <= 2 * 20_000 + 5_000
    during = [o for o in outputs(rx) if g[0] + 0.1 < o.tov_us / 1e6 < g[1]]
    assert during and all(o.mode is Mode.COASTING and o.att_valid and SternStatus.COASTING in o.status
                          for o in during)
    # sigma grows and is honest about the gap: the error grown while coasting is within 3 sigma
    # (the error already there before the gap is the filter's consistency, tested elsewhere)
    sig = [a.heading_sigma for t, a in rx.accuracy if g[0] * 1e6 < t < g[1] * 1e6]
    assert sig[-1] > sig[0]
    assert np.all(m["growth_deg"] < 3 * m["sigma_end_deg"]), m
    assert np.all(m["err_end_deg"] < 0.5)
    assert m["reconverge_s"] < 10.0, m
    assert any("COASTING -> " in x for t, x in fw.events if t >= g[1] * 1e6)


def test_dead_imu_is_a_fault_without_valid_attitude(base):
    run, frames = base
    imu = imu_ids(CODEC)
    kept = [f for f in frames if not (f.can_id in imu and f.t_us >= 20e6)]
    fw, rx, _ = run_firmware(kept)
    assert fw.mode is Mode.FAULT
    after = [o for o in outputs(rx) if o.tov_us > 20.1e6]
    # the receiver keeps hearing from the unit (tick-driven outputs), flagged, never valid
    assert len(after) > 100
    assert all(not o.att_valid and o.mode is Mode.FAULT and SternStatus.FAULT in o.status
               and SternStatus.IMU_OK not in o.status for o in after)


@pytest.mark.parametrize("gap_s, realign", [(0.2, False), (3.0, True)])
def test_imu_gaps(base, gap_s, realign):
    run, frames = base
    imu = imu_ids(CODEC)
    g = (20e6, 20e6 + gap_s * 1e6)
    kept = [f for f in frames if not (f.can_id in imu and g[0] <= f.t_us < g[1])]
    fw, rx, _ = run_firmware(kept)
    assert any("-> FAULT" in x for _, x in fw.events)
    assert fw.stats.imu_gaps == 1 and fw.stats.realignments == int(realign)
    stale = [o for o in outputs(rx) if g[0] + 60_000 < o.tov_us < g[1]]
    assert stale and not any(o.att_valid for o in stale)
    after = [o for o in outputs(rx) if o.tov_us > g[1] + 5e6]
    assert after[-1].att_valid
    t, e = errors_deg(run, [o for o in after if o.att_valid])
    assert np.max(np.abs(e)) < 0.5


# ------------------------------------------------------------------ faulty master
def _master_fault(kind):
    run = simulate_run(duration=90.0, seed=3, imu_grade="adis16470")
    p = run.scenario.master
    t = run.master_tov_us / 1e6
    w = (t >= 50) & (t < 80)
    rng = np.random.default_rng(1)
    if kind == "burst":   # 10x the master's noise for 30 s
        run.master_att[w] += rng.standard_normal((int(w.sum()), 3)) * 9 * np.array(
            [p.att_noise_rad, p.att_noise_rad, p.heading_noise_rad])
        run.master_vel[w] += rng.standard_normal((int(w.sum()), 3)) * 9 * p.vel_noise_mps
    else:                 # the master's heading steps by 1 deg and stays wrong
        run.master_att[t >= 50, 2] += 1.0 * DEG
    return run, run_firmware(frames_of(run))


@pytest.mark.parametrize("kind", ["burst", "step"])
def test_faulty_master_is_rejected_or_deweighted_and_flagged(kind):
    run, (fw, rx, _) = _master_fault(kind)
    diag = {round(t / 1e6): d for t, d in rx.diagnostics}
    before, during = diag[49], diag[79]
    assert during.rejected_updates - before.rejected_updates >= 10
    if kind == "burst":
        assert during.r_ratio_att > 10 * before.r_ratio_att     # de-weighted (adaptive R)
    else:
        assert during.rejected_updates - before.rejected_updates >= 250   # every attitude update
    flagged = [o for o in outputs(rx) if 50.5e6 < o.tov_us < 53e6]
    assert all(SternStatus.UPDATE_REJECTED in o.status for o in flagged)
    outs = [o for o in outputs(rx) if o.att_valid and o.tov_us > 50e6]
    _, e = errors_deg(run, outs)
    assert np.max(np.abs(e)) < 0.25      # the stern attitude does not follow the faulty master


# ------------------------------------------------------------------ numerical safety
class _Poison:
    """Proxy: puts a NaN into the state (or an inf into P) once, at 20 s, and checks P after every
    filter step. (A negative variance injected on the diagonal is not a useful case: the next
    update mostly replaces it, and the step check then finds P positive definite.)"""

    def __init__(self, fw, what):
        self.fw, self.what, self.done = fw, what, False
        self.pd_checks = 0

    def on_frame(self, t, cid, data):
        fw = self.fw
        if not self.done and t > 20e6 and fw.ta is not None:
            self.done = True
            if self.what == "nan":
                fw.ta.kf.x[0] = math.nan
            else:
                fw.ta.kf.P[3, 3] = math.inf
        n = fw.stats.updates
        out = fw.on_frame(t, cid, data)
        if fw.stats.updates != n and fw.ta is not None:
            P = fw.ta.kf.P     # after every filter step: symmetric positive definite
            assert np.array_equal(P, P.T) or np.allclose(P, P.T, rtol=0, atol=1e-15 * np.max(np.abs(P)))
            np.linalg.cholesky(P)
            self.pd_checks += 1
        return out

    def on_tick(self, t):
        return self.fw.on_tick(t)


@pytest.mark.filterwarnings("ignore:invalid value encountered")
@pytest.mark.parametrize("what", ["nan", "inf_P"])
def test_nan_or_broken_covariance_resets_safely_and_is_flagged(base, what):
    run, frames = base
    fw = Firmware(default_config(), Codec.from_file())
    proxy = _Poison(fw, what)
    _, rx, _ = run_firmware(frames, fw=fw, wrap=lambda f: proxy)
    assert proxy.done and proxy.pd_checks > 150
    assert fw.stats.resets == 1 and fw.stats.internal_errors == 0
    assert any("filter reset" in x for _, x in fw.events)
    assert _all_finite(rx)
    t_reset = next(t for t, x in fw.events if "filter reset" in x)
    just_after = [o for o in outputs(rx) if t_reset < o.tov_us < t_reset + 0.9e6]
    assert just_after and all(SternStatus.FAULT in o.status and not o.att_valid for o in just_after)
    late = [o for o in outputs(rx) if o.tov_us > t_reset + 10e6]
    assert late[-1].att_valid
    _, e = errors_deg(run, [o for o in late if o.att_valid])
    assert np.max(np.abs(e)) < 0.5


def test_a_stern_solution_far_from_the_master_is_realigned(base):
    # the stern attitude is knocked 30 deg off at 15 s (an upset no filter step can explain): the
    # gate rejects the attitude updates, and after 10 s of that the unit aligns on the master again
    run, frames = base
    from firmware_py.strapdown import qmul, qnormalize, rv2q
    fw = Firmware(default_config(), Codec.from_file())

    class Upset:
        done = False

        def on_frame(self, t, cid, data):
            if not self.done and t > 15e6 and fw.ta is not None:
                self.done = True
                fw.ta.nav.q = qnormalize(qmul(rv2q(0.0, 0.0, 30 * DEG), fw.ta.nav.q))
            return fw.on_frame(t, cid, data)

        def on_tick(self, t):
            return fw.on_tick(t)

    _, rx, _ = run_firmware(frames, fw=fw, wrap=lambda f: Upset())
    ev = [(t, x) for t, x in fw.events if "from the master for 10 s" in x]
    assert len(ev) == 1 and 25e6 <= ev[0][0] <= 27e6
    assert fw.stats.realignments == 1
    late = [o for o in outputs(rx) if o.tov_us > 32e6 and o.att_valid]
    _, e = errors_deg(run, late)
    assert late and np.max(np.abs(e)) < 0.5
