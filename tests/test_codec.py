"""Codec: generated packers/unpackers agree with cantools, typed round trips, ranges, set assembly, TOVs."""
import math
import random

import pytest

from firmware_py import e2e
from firmware_py.codec import (E2E_SIGNALS, INBOUND_SETS, OUTBOUND_SETS, SCHEMA, SETS, Codec, Rejection,
                               load_database)
from firmware_py.frames import (Diagnostics, ImuSample, Integrity, MasterMode, MasterNav, MasterPosition, Mode,
                                Reject, SternAccuracy, SternOutput, SternStatus)

DEG = math.pi / 180.0
PAYLOAD_MASK = (1 << 64) - 1


@pytest.fixture(scope="module")
def db():
    return load_database()


@pytest.fixture
def codec(db):
    return Codec(db)


def feed(codec, frames):
    """Decode frames in order; return every non-None result."""
    out = []
    for can_id, data in frames:
        r = codec.decode(can_id, data)
        if r is not None:
            out.append(r)
    return out


def one(codec, frames):
    res = feed(codec, frames)
    assert len(res) == 1, res
    return res[0]


def data_signals(codec, name):
    return [codec.layouts[name][s] for s in SCHEMA[name]]


def si_value(layout, phys):
    if layout.kind in ("bool", "int"):
        return int(round(phys))
    return phys * layout.si_factor


# --------------------------------------------------------------------------- generated code vs cantools

def test_physical_unpackers_agree_with_cantools_on_random_frames(codec):
    rng = random.Random(10)
    for name, msg in codec.messages.items():
        can_id = codec.ids[name]
        for _ in range(300):
            data = rng.getrandbits(64).to_bytes(8, "little")
            ours = codec.decode_signals(can_id, data)
            ref = msg.decode(data, decode_choices=False, scaling=True)
            assert ours.keys() == ref.keys()
            for k in ref:
                assert ours[k] == pytest.approx(ref[k], rel=1e-12, abs=1e-12), (name, k)


def test_typed_unpackers_agree_with_cantools_on_random_frames(codec):
    rng = random.Random(11)
    for name, msg in codec.messages.items():
        rx = codec._rx[codec.ids[name]]
        layouts = data_signals(codec, name)
        for _ in range(300):
            data = rng.getrandbits(64).to_bytes(8, "little")
            ref = msg.decode(data, decode_choices=False, scaling=True)
            vals = rx.unpack(int.from_bytes(data, "little"))
            in_range = all(s.minimum - 1e-9 <= ref[s.name] <= s.maximum + 1e-9 for s in layouts)
            assert (vals is not None) == in_range, name
            if vals is not None:
                for s, v in zip(layouts, vals):
                    assert v == pytest.approx(si_value(s, ref[s.name]), rel=1e-12, abs=1e-15), (name, s.name)


def test_packers_agree_with_cantools_on_random_values(codec):
    rng = random.Random(12)
    for name, msg in codec.messages.items():
        tx = codec._tx[name]
        layouts = data_signals(codec, name)
        for _ in range(200):
            phys = {}
            for s in layouts:
                raw = rng.randint(s.raw_min, s.raw_max)
                phys[s.name] = raw * s.scale + s.offset
            ours = tx.pack(*(si_value(s, phys[s.name]) for s in layouts))
            ref = msg.encode({**phys, "E2E_CRC": 0, "E2E_COUNTER": 0}, scaling=True, strict=True)
            assert ours == int.from_bytes(ref, "little"), name


# --------------------------------------------------------------------------- every signal at its ends

def test_every_signal_round_trips_at_range_ends_and_one_lsb(db):
    for name in SCHEMA:
        for target in SCHEMA[name]:
            codec = Codec(db)
            s = codec.layouts[name][target]
            points = {s.minimum, s.maximum, s.scale}
            if s.minimum < 0:
                points.add(-s.scale)
            for k, phys in enumerate(sorted(points)):
                can_id, data = codec.encode_signals(name, {target: phys}, counter=k)
                # through cantools
                assert codec.messages[name].decode(data, decode_choices=False)[target] == pytest.approx(phys, abs=s.scale * 1e-6)
                # through our generic decoder
                assert codec.decode_signals(can_id, data)[target] == pytest.approx(phys, abs=s.scale * 1e-6)
                # through the typed packer: same bits
                layouts = data_signals(codec, name)
                args = [si_value(x, phys if x.name == target else 0.0) for x in layouts]
                assert codec._tx[name].pack(*args) == int.from_bytes(data, "little") & ~0xFFF & PAYLOAD_MASK
                # the full receive path accepts it (range, E2E); one frame alone, no set context
                codec.reset_rx()
                res = codec.decode(can_id, data)
                assert not isinstance(res, Rejection), (name, target, phys, res)
                vals = codec._rx[can_id].unpack(int.from_bytes(data, "little"))
                got = vals[SCHEMA[name].index(target)]
                assert got == pytest.approx(si_value(s, phys), rel=1e-12, abs=1e-15)


def test_out_of_range_values_are_rejected(codec):
    cases = [("STERN_ATTITUDE", "HEADING", 360.0), ("STERN_ATTITUDE", "PITCH", 90.005),
             ("STERN_ATTITUDE", "ROLL", -180.005), ("MASTER_ATT", "PITCH", -90.0005),
             ("MASTER_HEADING", "HEADING", 360.0), ("STERN_TIME", "MODE", 6),
             ("MASTER_TIME", "MASTER_MODE", 4), ("MASTER_POS_LAT", "LATITUDE", 90.0000001),
             ("MASTER_POS_LON", "LONGITUDE", -180.0000001)]
    for k, (name, sig, phys) in enumerate(cases):
        can_id, data = codec.encode_signals(name, {sig: phys}, counter=k)
        res = codec.decode(can_id, data)
        assert isinstance(res, Rejection) and res.reason is Reject.RANGE, (name, sig, res)
        assert sig in res.detail


def test_value_tables_decode(codec):
    can_id, data = codec.encode_signals("STERN_TIME", {"MODE": 3, "STATUS_FAULT": 1}, counter=0)
    named = codec.decode_signals(can_id, data, choices=True)
    assert named["MODE"] == "ALIGNED" and named["STATUS_FAULT"] == "SET" and named["STATUS_ALIGNED"] == "CLEAR"
    assert str(codec.messages["STERN_TIME"].decode(data)["MODE"]) == "ALIGNED"
    for mode in Mode:
        o = SternOutput(1000, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), mode, SternStatus(0), True)
        assert one(codec, codec.encode_output(o)).mode is mode
    for mm in MasterMode:
        m = MasterNav(2000, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), mode=mm)
        assert one(codec, codec.encode_master(m)).mode is mm


# --------------------------------------------------------------------------- typed round trips

def close(a, b, lsb):
    if isinstance(a, tuple):
        return all(close(x, y, lsb) for x, y in zip(a, b))
    return abs(a - b) <= lsb / 2 + 1e-12


def test_imu_round_trip_random_and_extremes(db):
    codec = Codec(db)
    rng = random.Random(20)
    lsb_g, lsb_a = 0.005 * DEG, 0.0002
    samples = [ImuSample(1000 + 5000 * k, tuple(rng.uniform(-150, 150) * DEG for _ in range(3)),
                         tuple(rng.uniform(-8, 8) * 9.80665 for _ in range(3)), rng.uniform(-40, 85),
                         bool(k & 1), bool(k & 2), bool(k & 4), k % 32) for k in range(50)]
    samples.append(ImuSample(300000, (-163.84 * DEG, 163.835 * DEG, lsb_g), (-104.8576, 104.8574, lsb_a),
                             -128.0, True, True, True, 31))
    for s in samples:
        got = one(codec, codec.encode_imu(s))
        assert got.tov_us == s.tov_us and got.sample_count == s.sample_count
        assert (got.gyro_sat, got.accel_sat, got.fault) == (s.gyro_sat, s.accel_sat, s.fault)
        assert close(got.gyro, s.gyro, lsb_g) and close(got.accel, s.accel, lsb_a)
        assert close(got.temp_c, s.temp_c, 0.0625)


def test_master_and_position_round_trip(codec):
    rng = random.Random(21)
    for k in range(50):
        m = MasterNav(10_000_000 + 20_000 * k, tuple(rng.uniform(-60, 60) for _ in range(3)),
                      rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi / 2, math.pi / 2),
                      rng.uniform(0, 2 * math.pi - 1e-6), tuple(rng.uniform(-2, 2) for _ in range(3)),
                      MasterMode(k % 4), bool(k & 1), bool(k & 2), bool(k & 4), bool(k & 8),
                      rng.uniform(0, 0.25) * DEG, rng.uniform(0, 0.25) * DEG, rng.uniform(0, 0.5))
        got = one(codec, codec.encode_master(m))
        assert got.tov_us == m.tov_us and got.mode is m.mode
        assert (got.att_valid, got.vel_valid, got.rate_valid, got.pos_valid) == \
            (m.att_valid, m.vel_valid, m.rate_valid, m.pos_valid)
        assert close(got.vel_enu, m.vel_enu, 0.001)
        assert close((got.roll, got.pitch, got.heading), (m.roll, m.pitch, m.heading), 0.0005 * DEG)
        assert close(got.rate_body, m.rate_body, 0.005 * DEG)
        assert close((got.roll_pitch_sigma, got.heading_sigma), (m.roll_pitch_sigma, m.heading_sigma), 0.001 * DEG)
        assert close(got.vel_sigma, m.vel_sigma, 0.002)
        p = MasterPosition(rng.uniform(-math.pi / 2, math.pi / 2), rng.uniform(-math.pi, math.pi),
                           rng.uniform(-100, 5000), rng.uniform(0, 25))
        gp = one(codec, codec.encode_position(p))
        assert close((gp.lat, gp.lon), (p.lat, p.lon), 1e-7 * DEG)
        assert close(gp.height, p.height, 0.01) and close(gp.pos_sigma, p.pos_sigma, 0.1)


def test_stern_output_accuracy_round_trip(codec):
    rng = random.Random(22)
    for k in range(40):
        status = SternStatus(rng.getrandbits(len(SternStatus)))
        o = SternOutput(5_000_000 + 10_000 * k, rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi / 2, math.pi / 2),
                        rng.uniform(0, 2 * math.pi - 1e-6), tuple(rng.uniform(-2, 2) for _ in range(3)),
                        Mode(k % 6), status, bool(k & 1), Integrity(k % 4), Integrity((k // 4) % 4))
        got = one(codec, codec.encode_output(o))
        assert got.tov_us == o.tov_us and got.mode is o.mode and got.status == status
        assert got.rp_integrity is o.rp_integrity and got.heading_integrity is o.heading_integrity
        assert got.att_valid == o.att_valid
        assert close((got.roll, got.pitch, got.heading), (o.roll, o.pitch, o.heading), 0.005 * DEG)
        assert close(got.rate_body, o.rate_body, 0.005 * DEG)
        a = SternAccuracy(*(rng.uniform(0, 5) * DEG for _ in range(3)))
        ga = one(codec, codec.encode_accuracy(a))
        assert close((ga.roll_sigma, ga.pitch_sigma, ga.heading_sigma),
                     (a.roll_sigma, a.pitch_sigma, a.heading_sigma), 0.0001 * DEG)


def test_diagnostics_round_trip(codec):
    errors = {r: 100 + r.value for r in Reject}
    d = Diagnostics(gyro_bias=(10 * DEG / 3600, -200 * DEG / 3600, 0.05 * DEG / 3600), accel_bias=(0.01, -0.02, 0.3),
                    lever_arm=(1.5, -24.0, 3.2), mounting=(0.5 * DEG, -1.0 * DEG, 2.0 * DEG),
                    nis_vel=2.9, nis_att=3.3, r_ratio_vel=2.0, r_ratio_att=0.5, rejected_updates=4100,
                    overruns=3, late_ticks=5000, loop_load=0.42, max_tick_time=0.0031, time_delay=-0.0125,
                    frame_errors=errors, lost_frames=1030)
    got = one(codec, codec.encode_diagnostics(d))
    assert close(got.gyro_bias, d.gyro_bias, 0.1 * DEG / 3600)
    assert close(got.accel_bias, d.accel_bias, 2e-5)
    assert close(got.lever_arm, d.lever_arm, 0.002)
    assert close(got.mounting, d.mounting, 0.001 * DEG)
    assert close((got.nis_vel, got.nis_att), (d.nis_vel, d.nis_att), 0.01)
    # 0.25 dB steps: ratio within 10^(0.125/10) - 1 = 2.9 %
    assert got.r_ratio_vel == pytest.approx(2.0, rel=0.03) and got.r_ratio_att == pytest.approx(0.5, rel=0.03)
    assert (got.rejected_updates, got.overruns, got.late_ticks) == (4100 % 4096, 3, 5000 % 4096)
    assert close(got.loop_load, 0.42, 0.005) and close(got.max_tick_time, 0.0031, 1e-4)
    assert close(got.time_delay, -0.0125, 5e-5)
    assert got.frame_errors == {r: n % 1024 for r, n in errors.items()}
    assert got.lost_frames == 1030 % 1024


def test_encoder_saturates_sigmas_and_wraps_heading(codec):
    o = SternOutput(0, 0.0, 0.0, 2 * math.pi - 1e-9, (3.0, -3.0, 0.0), Mode.FINE, SternStatus.ALIGNED, True)
    got = one(codec, codec.encode_output(o))
    assert got.heading == 0.0                                   # 359.9999999 deg rounds to 360 -> 0
    assert got.rate_body[0] == pytest.approx(163.835 * DEG) and got.rate_body[1] == pytest.approx(-163.84 * DEG)
    ga = one(codec, codec.encode_accuracy(SternAccuracy(math.pi, 0.0, 1e9)))
    assert ga.roll_sigma == pytest.approx(6.5535 * DEG) and ga.heading_sigma == pytest.approx(6.5535 * DEG)
    m = MasterNav(0, (0.0, 0.0, 0.0), 0.0, 0.0, -1e-9, (0.0, 0.0, 0.0), roll_pitch_sigma=1.0, vel_sigma=9.0)
    gm = one(codec, codec.encode_master(m))
    assert gm.heading == 0.0 and gm.roll_pitch_sigma == pytest.approx(0.255 * DEG) and gm.vel_sigma == pytest.approx(0.51)
    d = one(codec, codec.encode_diagnostics(Diagnostics(r_ratio_vel=0.0, r_ratio_att=1e9, nis_vel=1e6)))
    assert d.r_ratio_vel == pytest.approx(10 ** (-3.2)) and d.r_ratio_att == pytest.approx(10 ** 3.175)
    assert d.nis_vel == pytest.approx(40.95)
    with pytest.raises(ValueError):
        codec.encode_accuracy(SternAccuracy(math.nan, 0.0, 0.0))


# --------------------------------------------------------------------------- sets, counters, rejections

def test_set_frames_carry_one_counter_in_lockstep(codec):
    m = MasterNav(0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    for k in range(40):
        frames = codec.encode_master(m)
        assert [i for i, _ in frames] == [codec.ids[n] for n in SETS["MASTER"]]
        assert {d[1] & 0x0F for _, d in frames} == {k % 16}
        assert all(e2e.check(d, codec.data_id_base[n]) for (_, d), n in zip(frames, SETS["MASTER"]))


def test_set_assembles_in_any_frame_order(db):
    tx, rx = Codec(db), Codec(db)
    s = ImuSample(777, (0.01, 0.02, 0.03), (0.1, 0.2, 9.8))
    frames = tx.encode_imu(s)
    res = feed(rx, [frames[2], frames[0], frames[1]])
    assert len(res) == 1 and isinstance(res[0], ImuSample) and res[0].tov_us == 777


def test_lost_frame_makes_one_incomplete_set(db):
    tx, rx = Codec(db), Codec(db)
    m = MasterNav(0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    sets = [tx.encode_master(MasterNav(20_000 * k, *[getattr(m, f) for f in ("vel_enu", "roll", "pitch", "heading", "rate_body")]))
            for k in range(4)]
    del sets[1][3]                                       # MASTER_HEADING of set 1 lost on the bus
    results = feed(rx, [f for s in sets for f in s])
    kinds = [r.reason if isinstance(r, Rejection) else type(r) for r in results]
    assert kinds == [MasterNav, Reject.INCOMPLETE, MasterNav, MasterNav]
    assert [r.tov_us for r in results if isinstance(r, MasterNav)] == [0, 40_000, 60_000]
    assert rx.stats.lost_frames["MASTER_HEADING"] == 1 and rx.stats.lost_total == 1


def test_mixed_set_is_rejected_not_assembled(db):
    tx, rx = Codec(db), Codec(db)
    a = tx.encode_position(MasterPosition(0.1, 0.2, 10.0))
    b = tx.encode_position(MasterPosition(0.3, 0.4, 20.0))
    # LAT of epoch a, then LON of epoch b: must not combine into one position
    res = feed(rx, [a[0], b[1], b[0]])
    assert [type(r) for r in res] == [Rejection, MasterPosition]
    assert res[0].reason is Reject.INCOMPLETE
    assert res[1].lat == pytest.approx(0.3) and res[1].lon == pytest.approx(0.4)


def test_unknown_id_and_dlc(codec):
    res = codec.decode(0x123, bytes(8))
    assert isinstance(res, Rejection) and res.reason is Reject.UNKNOWN_ID and res.can_id == 0x123
    can_id, data = codec.encode_accuracy(SternAccuracy(0.0, 0.0, 0.0))[0]
    for bad in (data[:7], data + b"\0", b""):
        res = codec.decode(can_id, bad)
        assert isinstance(res, Rejection) and res.reason is Reject.DLC


def test_reset_rx_forgets_counters_and_partial_sets(db):
    tx = Codec(db)
    first = tx.encode_imu(ImuSample(5, (0.0,) * 3, (0.0,) * 3))
    second = tx.encode_imu(ImuSample(5005, (0.0,) * 3, (0.0,) * 3))
    keep = Codec(db)
    assert feed(keep, first[:2]) == []
    res = feed(keep, second)
    assert [type(r) for r in res] == [Rejection, ImuSample] and res[0].reason is Reject.INCOMPLETE
    fresh = Codec(db)
    assert feed(fresh, first[:2]) == []
    fresh.reset_rx()
    assert [r.tov_us for r in feed(fresh, second)] == [5005]     # the partial set is gone, silently
    fresh.reset_rx()
    assert [r.tov_us for r in feed(fresh, second)] == [5005]     # counters forgotten: not a repeat


# --------------------------------------------------------------------------- times of validity

def test_imu_tov_unwraps_across_24_bit_wrap(db):
    tx, rx = Codec(db), Codec(db)
    start = 5 * (1 << 24) - 20_000                      # 5th wrap of the 24-bit wire time
    rx.time_ref_us = start - 3_000                      # the caller's clock, slightly behind
    tovs = [start + 5_000 * k for k in range(10)]
    got = [one(rx, tx.encode_imu(ImuSample(t, (0.0,) * 3, (0.0,) * 3))).tov_us for t in tovs]
    assert got == tovs
    assert rx.time_ref_us == tovs[-1]


def test_master_tov_unwraps_across_32_bit_wrap_and_shares_reference(db):
    tx, rx = Codec(db), Codec(db)
    t0 = (1 << 32) - 30_000                             # about 71.6 min of ship time
    rx.time_ref_us = t0
    tovs = [t0 + 20_000 * k for k in range(5)]
    base = MasterNav(0, (0.0,) * 3, 0.0, 0.0, 0.0, (0.0,) * 3)
    got = []
    for t in tovs:
        base.tov_us = t
        got.append(one(rx, tx.encode_master(base)).tov_us)
    assert got == tovs
    # the IMU (24-bit) is unwrapped against the same shared reference
    imu_t = tovs[-1] + 2_500
    assert one(rx, tx.encode_imu(ImuSample(imu_t, (0.0,) * 3, (0.0,) * 3))).tov_us == imu_t


def test_stern_tov_with_caller_reference_hours_into_the_day(db):
    tx, rx = Codec(db), Codec(db)
    t = 13 * 3600 * 1_000_000 + 123_456                # 13 h: wire value is t mod 2^32
    rx.time_ref_us = t - 1_000_000
    o = SternOutput(t, 0.0, 0.0, 0.0, (0.0,) * 3, Mode.ALIGNED, SternStatus.ALIGNED, True)
    assert one(rx, tx.encode_output(o)).tov_us == t


# --------------------------------------------------------------------------- ids

def test_ids_and_overrides(db):
    c = Codec(db)
    assert set(c.inbound_ids()) == {c.ids[n] for s in INBOUND_SETS for n in SETS[s]}
    assert set(c.outbound_ids()) == {c.ids[n] for s in OUTBOUND_SETS for n in SETS[s]}
    assert not set(c.inbound_ids()) & set(c.outbound_ids())
    moved = Codec(db, id_overrides={"STERN_ATTITUDE": 0x300})
    assert moved.ids["STERN_ATTITUDE"] == 0x300 and 0x300 in moved.outbound_ids()
    frames = moved.encode_output(SternOutput(0, 0.1, 0.0, 0.0, (0.0,) * 3, Mode.FINE, SternStatus(0), True))
    assert frames[0][0] == 0x300
    assert isinstance(one(Codec(db, id_overrides={"STERN_ATTITUDE": 0x300}), frames), SternOutput)
    with pytest.raises(ValueError):
        Codec(db, id_overrides={"NO_SUCH": 1})
    with pytest.raises(ValueError):
        Codec(db, id_overrides={"STERN_ATTITUDE": c.ids["IMU_GYRO"]})
    with pytest.raises(ValueError):
        Codec(db, id_overrides={"STERN_ATTITUDE": 0x800})


def test_e2e_signals_are_not_data(codec):
    for name in SCHEMA:
        assert not set(SCHEMA[name]) & set(E2E_SIGNALS)
        assert set(SCHEMA[name]) | set(E2E_SIGNALS) == {s.name for s in codec.messages[name].signals}


V11_SIGNALS = ("STATUS_INCONSISTENT", "RP_INTEGRITY", "HEADING_INTEGRITY")


def test_protocol_v1_1_and_v1_0_read_each_other(tmp_path):
    """v1.1 bits were reserved (0) in v1.0: a v1.0 frame reads as "not reported" in v1.1, and the
    v1.0 DBC (the three signals removed) decodes a v1.1 frame to the same v1.0 signals."""
    from dbc import path as dbc_path
    text = open(dbc_path()).read()
    v10 = tmp_path / "shipatt_v1_0.dbc"
    v10.write_text("\n".join(l for l in text.splitlines() if not any(n in l for n in V11_SIGNALS)) + "\n")
    db10 = load_database(str(v10))
    codec = Codec.from_file()
    o = SternOutput(1_000_000, 0.1, 0.0, 1.0, (0.0,) * 3, Mode.FINE, SternStatus.IMU_OK | SternStatus.INCONSISTENT,
                    True, Integrity.DEGRADED, Integrity.INVALID)
    frames = dict(codec.encode_output(o))
    tid = codec.ids["STERN_TIME"]
    old = db10.get_message_by_name("STERN_TIME").decode(frames[tid], decode_choices=False)
    new = codec.decode_signals(tid, frames[tid])
    assert all(old[k] == new[k] for k in old) and set(new) - set(old) == set(V11_SIGNALS)
    assert (new["STATUS_INCONSISTENT"], new["RP_INTEGRITY"], new["HEADING_INTEGRITY"]) == (1, 2, 3)
    # a v1.0 unit: the same frame with the reserved bits 59..63 zero, through the v1.1 codec
    raw = int.from_bytes(frames[tid], "little") & ~(0x1F << 59)
    frame10 = e2e.apply(raw.to_bytes(8, "little"), codec.data_id_base["STERN_TIME"], frames[tid][1] & 0x0F)
    rx = Codec.from_file()
    got = one(rx, [(c, frame10 if c == tid else d) for c, d in frames.items()])
    assert got.rp_integrity is Integrity.NOT_REPORTED and got.heading_integrity is Integrity.NOT_REPORTED
    assert got.status == SternStatus.IMU_OK and got.att_valid
