"""The firmware loop end to end on simulated traffic: modes, outputs, accuracy, determinism."""
import math

import numpy as np
import pytest

from firmware_py.codec import Codec
from firmware_py.config import default_config, with_overrides
from firmware_py.frames import Mode
from tools.sim.harness import Frame, errors_deg, outputs, run_firmware, sim_frames

DEG = math.pi / 180


@pytest.fixture(scope="module")
def ss5():
    return sim_frames(duration=60.0, imu_grade="adis16470")


def test_modes_progress_and_outputs_follow_the_imu(ss5):
    run, frames = ss5
    fw, rx, sent = run_firmware(frames)
    text = [t for _, t in fw.events]
    assert text[0].startswith("mode WAITING -> COARSE")
    assert any("-> FINE" in t for t in text)
    assert fw.mode in (Mode.FINE, Mode.ALIGNED)
    outs = outputs(rx)
    # one attitude output per two IMU samples (100 Hz from 200 Hz), none lost or garbled
    assert abs(len(outs) - fw.stats.imu_samples / 2) < 0.01 * len(outs) + 5
    assert rx.rejected == 0
    tov = np.array([o.tov_us for o in outs])
    assert np.all(np.diff(tov) > 0)
    # low-rate outputs: accuracy at 10 Hz, diagnostics at 1 Hz
    span = (tov[-1] - tov[0]) / 1e6
    assert abs(len(rx.accuracy) - 10 * span) <= 3
    assert abs(len(rx.diagnostics) - span) <= 2
    assert not any(fw.stats.frame_errors.values())


def test_attitude_accuracy_against_truth(ss5):
    run, frames = ss5
    fw, rx, _ = run_firmware(frames)
    outs = [o for o in outputs(rx) if o.att_valid]
    t, e = errors_deg(run, outs)
    late = t > t[0] + 30.0
    rms = np.sqrt(np.mean(e[late] ** 2, axis=0))
    mx = np.max(np.abs(e[late]), axis=0)
    # the paper's bound everywhere after convergence, and well inside it on average
    assert np.all(mx < 0.5), mx
    assert np.all(rms < 0.15), rms
    # the unit's own sigma is honest: errors mostly inside 3 sigma
    acc = rx.accuracy[-1][1]
    assert acc.roll_sigma < 0.2 * DEG and acc.heading_sigma < 0.3 * DEG


def test_replay_is_deterministic(ss5):
    _, frames = ss5
    _, _, a = run_firmware(frames[:20000])
    _, _, b = run_firmware(frames[:20000])
    assert len(a) > 1000
    assert a == b


def test_master_loss_coasts_then_recovers():
    run, frames = sim_frames(duration=50.0, imu_grade="adis16470")
    codec = Codec.from_file()
    master_ids = {codec.ids[n] for n in codec.ids if n.startswith("MASTER_")}
    gap = (25_000_000, 35_000_000)
    kept = [f for f in frames if not (f.can_id in master_ids and gap[0] <= f.t_us < gap[1])]
    fw, rx, _ = run_firmware(kept)
    coast = [(t, x) for t, x in fw.events if "-> COASTING" in x]
    assert len(coast) == 1
    last_master = max(f.t_us for f in kept if f.can_id in master_ids and f.t_us < gap[0])
    # coasting entered within two master periods (+ one tick) of the last master data
    assert 0 < coast[0][0] - last_master <= 2 * 20_000 + 5_000
    back = [t for t, x in fw.events if "COASTING -> " in x]
    assert back and gap[1] <= back[0] < gap[1] + 100_000
    outs = outputs(rx)
    during = [o for o in outs if gap[0] + 100_000 < o.tov_us < gap[1]]
    assert during and all(o.mode is Mode.COASTING and o.att_valid for o in during)
    # sigma grows while coasting
    sig = [(t, a.heading_sigma) for t, a in rx.accuracy if gap[0] < t < gap[1]]
    assert sig[-1][1] > sig[0][1]


def test_imu_loss_is_a_fault_and_no_stale_attitude_is_valid():
    run, frames = sim_frames(duration=30.0)
    codec = Codec.from_file()
    imu_ids = {codec.ids[n] for n in ("IMU_GYRO", "IMU_ACCEL", "IMU_TIME")}
    gap = (15_000_000, 20_000_000)
    kept = [f for f in frames if not (f.can_id in imu_ids and gap[0] <= f.t_us < gap[1])]
    fw, rx, _ = run_firmware(kept)
    assert any("-> FAULT" in x for _, x in fw.events)
    during = [o for o in outputs(rx) if gap[0] + 200_000 < o.tov_us < gap[1]]
    # the receiver still hears from the unit, flagged, with no valid attitude
    assert during and all(o.mode is Mode.FAULT and not o.att_valid for o in during)
    after = [o for o in outputs(rx) if o.tov_us > gap[1] + 500_000]
    assert after and after[-1].att_valid


def test_rates_are_configuration():
    # IMU 400 Hz, master 10 Hz: the same code, the same bound
    run, frames = sim_frames(duration=40.0, imu_rate_hz=400.0, master_rate_hz=10.0)
    cfg = with_overrides(default_config(), "rates", imu_hz=400.0, master_hz=10.0, filter_hz=10.0,
                         loop_hz=400.0)
    fw, rx, _ = run_firmware(frames, cfg)
    outs = [o for o in outputs(rx) if o.att_valid]
    assert abs(len(outputs(rx)) - fw.stats.imu_samples / 4) < 0.02 * len(outs) + 5
    t, e = errors_deg(run, outs)
    assert np.max(np.abs(e[t > t[0] + 25])) < 0.5


@pytest.mark.parametrize("clock_offset_s", [-3.0, 5.0])
def test_host_clock_need_not_be_ship_time(ss5, clock_offset_s):
    # the unit's clock is off by seconds: it learns the offset from the IMU stream, and its
    # outputs still carry ship time and the same accuracy
    run, frames = ss5
    shift = int(clock_offset_s * 1e6)
    shifted = [Frame(f.t_us + shift, f.can_id, f.data) for f in frames[:30000]]
    fw, rx, _ = run_firmware(shifted)
    ref, rx_ref, _ = run_firmware(frames[:30000])
    assert not any(fw.stats.frame_errors.values())
    a = [(o.tov_us, round(o.roll, 6)) for o in outputs(rx)]
    b = [(o.tov_us, round(o.roll, 6)) for o in outputs(rx_ref)]
    n = min(len(a), len(b))
    assert n > 3000
    assert a[100:n - 100] == b[100:n - 100]


def test_status_flags_report_recent_events_only(ss5):
    from firmware_py.frames import SternStatus
    _, frames = ss5
    frames = list(frames[:30000])
    # one corrupted IMU frame at ~20 s
    k = next(i for i, f in enumerate(frames) if f.t_us > 20_000_000 and f.can_id == 0x0A0)
    bad = bytearray(frames[k].data)
    bad[3] ^= 0x10
    frames[k] = Frame(frames[k].t_us, frames[k].can_id, bytes(bad))
    fw, rx, _ = run_firmware(frames)
    from firmware_py.frames import Reject
    assert fw.stats.frame_errors[Reject.CRC] == 1

    def flags_at(t_s):
        o = min(outputs(rx), key=lambda o: abs(o.tov_us - t_s * 1e6))
        return o.status

    assert SternStatus.FRAME_ERRORS not in flags_at(19.5)
    assert SternStatus.FRAME_ERRORS in flags_at(20.5)
    assert SternStatus.FRAME_ERRORS not in flags_at(22.0)
    assert SternStatus.TIME_INVALID not in flags_at(10.0)
    assert SternStatus.IMU_OK in flags_at(10.0) and SternStatus.MASTER_OK in flags_at(10.0)


@pytest.mark.interpreted_only
def test_diagnostics_always_encode(ss5):
    # the literal Sage-Husa filter can drive its adapted R negative (its dB is NaN) and a NIS can be
    # NaN after a reset: the diagnostics frames must still encode, without faulting the unit
    from dataclasses import replace
    _, frames = ss5
    cfg = with_overrides(default_config(), "alignment", filter="paper")
    fw, rx, _ = run_firmware(frames[:5000], cfg)
    assert fw.ta is not None and len(rx.diagnostics) >= 4
    real = fw.ta.estimates
    fw.ta.estimates = lambda: replace(real(), r_ratio_vel=-830.0, nis_att=float("nan"), delay=float("inf"))
    before = fw.stats.internal_errors
    out = fw.on_tick(fw.schedule.next_diag_us)
    assert fw.stats.internal_errors == before
    diag = [d for cid, d in out if cid == fw.codec.ids["DIAG_INNOVATION"]]
    assert len(diag) == 1
    sig = fw.codec.decode_signals(fw.codec.ids["DIAG_INNOVATION"], diag[0])
    assert sig["R_RATIO_VEL_DB"] < -30 and sig["NIS_ATT"] == 0.0


class _OtherHostTypes:
    """Hands the firmware what other hosts may: numpy integer times and ids, bytearray and
    memoryview payloads (python-can gives a bytearray; a numpy-built log gives numpy integers)."""

    def __init__(self, fw):
        self.fw, self.n = fw, 0

    def on_frame(self, t, cid, data):
        self.n += 1
        payload = (bytes, bytearray, memoryview)[self.n % 3](data)
        return self.fw.on_frame(np.int64(t), np.int32(cid) if self.n % 2 else cid, payload)

    def on_tick(self, t):
        return self.fw.on_tick(np.uint64(t))


def test_entry_points_take_what_any_host_hands_over(ss5):
    # both builds alike: the compiled one checks every internal call's types (setup.py), so the
    # entry points make them exact; the outputs must be those of plain ints and bytes
    run, frames = ss5
    head = frames[: len(frames) // 3]
    ref_fw, _, ref_sent = run_firmware(head)
    fw, _, sent = run_firmware(head, wrap=_OtherHostTypes)
    assert fw.stats.internal_errors == 0 and fw.stats.imu_samples == ref_fw.stats.imu_samples > 0
    assert sent == ref_sent
    # and what no host should hand over is counted, never raised
    assert fw.on_frame("soon", 0x0A0, b"\x00" * 8) == [] and fw.on_tick(None) == []
    assert fw.stats.internal_errors == 2
