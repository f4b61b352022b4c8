"""The column-wise inbound path (firmware_py/inbound_columns.py) against the frame-by-frame one.

The replay feeds chunks through :class:`ColumnInbound` by default; the frame-by-frame path
(``replay_columns(..., columnar=False)``) is the reference. Every test replays the same frames
both ways and requires the same sent frames (time, id, bytes) and the same receive state and
counters afterwards, on traffic that exercises every way a frame leaves the column plan: hostile
frames of every kind, genuine repeats (a quiet unit at the quay), sets cut by chunk boundaries,
an internal error, and chunks whose times go backwards.
"""
from __future__ import annotations

import random

import pytest

from drivers.firmware_host import replay_columns
from firmware_py.codec import Codec
from firmware_py.config import default_config
from firmware_py.inbound_columns import ColumnInbound
from firmware_py.loop import Firmware
from tools.sim.harness import hostile_mix, sim_frames



def chunked(frames, sizes):
    """Columns (t_us, can_id, data) in chunks of the given sizes (cycled)."""
    out, i, k = [], 0, 0
    while i < len(frames):
        part = frames[i:i + sizes[k % len(sizes)]]
        out.append(([f.t_us for f in part], [f.can_id for f in part], [bytes(f.data) for f in part]))
        i += len(part)
        k += 1
    return out


def state(fw: Firmware) -> dict:
    """What the receive path leaves behind, and what the firmware counted."""
    g, c = fw._inbound, fw.codec
    return {
        "stats": repr(fw.stats), "lost": dict(c.stats.lost_frames), "time_ref": c.time_ref_us,
        "counters": {i: r.last_counter for i, r in c._rx.items()},
        # the slots of the set being assembled (a slot not received yet keeps a value no set uses)
        "sets": {n: (s.have, s.counter, [p for k, p in enumerate(s.parts) if s.have >> k & 1])
                 for n, s in c._rx_sets.items()},
        "seen": {i: dict(s) for i, s in g._seen.items()}, "fifo": list(g._fifo),
        "last_ctr": dict(g._last_ctr), "proven": dict(g._proven), "pending": {k: list(v) for k, v in g._pending.items()},
        "mode": fw.mode, "events": list(fw.events), "clock": fw._clock_us,
    }


def both_ways(chunks, cfg=None, before_each=None):
    """(frames fed, frames sent, state, firmware) frame by frame, then column-wise;
    ``before_each()`` runs before each of the two replays."""
    cfg = cfg or default_config()
    period = int(round(1e6 / cfg.rates.loop_hz))
    got = []
    for columnar in (False, True):
        if before_each is not None:
            before_each()
        fw = Firmware(cfg, Codec.from_file())
        sent: list = []
        batches: list = []      # what a host's NMEA/N2K outputs get: every frame's batch
        n = replay_columns(fw, chunks, period, lambda t, i, d: sent.append((t, i, d)),
                           outputs=lambda t, outs: batches.append((t, list(outs))), columnar=columnar)
        got.append((n, sent, {**state(fw), "batches": batches}, fw))
    return got


def assert_same(got):
    (n0, sent0, st0, _), (n1, sent1, st1, _) = got
    assert n0 == n1
    assert len(sent0) == len(sent1) and sent0 == sent1
    for key in st0:
        assert st0[key] == st1[key], key


@pytest.fixture(scope="module")
def sea():
    _, frames = sim_frames(duration=40.0, imu_grade="adis16470")
    return frames


def test_a_clean_log_takes_the_column_plan_and_gives_the_same_bytes(sea):
    chunks = chunked(sea, [2048])
    got = both_ways(chunks)
    assert_same(got)
    assert len(got[0][1]) > 10_000
    # the plan really carries the frames: nearly none go through on_frame one by one
    fw = Firmware(default_config(), Codec.from_file())
    col = ColumnInbound(fw)
    plans = [col.plan(*c) for c in chunks[1:]]
    assert all(p is not None for p in plans)
    special = sum(p.kind.count(0) for p in plans)
    assert special < 0.01 * sum(p.n for p in plans)


def test_hostile_traffic_of_every_kind_gives_the_same_bytes_and_counters(sea):
    merged, hostile = hostile_mix(sea, 6000, seed=5, codec=Codec.from_file())
    got = both_ways(chunked(merged, [2048, 777, 3, 1500]))
    assert_same(got)
    fw = got[1][3]
    assert sum(fw.stats.frame_errors.values()) > 3000       # the hostile frames were seen and counted
    assert fw.stats.imu_samples > 7000


def test_sets_cut_by_every_chunk_boundary(sea):
    # chunk sizes prime to the 3-frame IMU and 5-frame master sets: sets start and end anywhere
    assert_same(both_ways(chunked(sea[:40_000], [7, 11, 13, 2, 1, 4096])))


def test_genuine_repeats_of_a_quiet_unit_at_the_quay():
    # a moored ship: the IMU's quantized samples repeat byte for byte, the replay guard holds and
    # releases them (firmware_py/inbound.py); each goes through on_frame, the rest is planned
    _, frames = sim_frames("ship-quay", duration=30.0)
    got = both_ways(chunked(frames, [2048, 500]))
    assert_same(got)
    assert got[1][3].stats.imu_samples > 5000


@pytest.mark.interpreted_only       # patches a method of the firmware's class
def test_an_internal_error_while_a_set_is_handed_over(sea, monkeypatch):
    # the firmware's own error path (counted, alignment restarted, receive state reset) in the
    # middle of a planned chunk: the plan stops, writes its state back first, and resumes later
    calls = {"n": 0}
    real = Firmware.on_data_set

    def flaky(self, now_us, result):
        calls["n"] += 1
        if calls["n"] in (3000, 3001, 6000):
            raise RuntimeError("injected")
        return real(self, now_us, result)

    monkeypatch.setattr(Firmware, "on_data_set", flaky)
    got = both_ways(chunked(sea[:30_000], [2048]), before_each=lambda: calls.update(n=0))
    assert_same(got)
    assert got[1][3].stats.internal_errors == 3


def test_a_chunk_whose_times_go_backwards_is_fed_frame_by_frame(sea):
    frames = list(sea[:12_000])
    rng = random.Random(3)
    for _ in range(40):         # swap neighbours: a log merged from two interfaces
        i = rng.randrange(1, len(frames) - 1)
        frames[i], frames[i + 1] = frames[i + 1], frames[i]
    chunks = chunked(frames, [1024])
    fw = Firmware(default_config(), Codec.from_file())
    assert any(ColumnInbound(fw).plan(*c) is None for c in chunks)
    assert_same(both_ways(chunks))


def test_a_candump_of_the_whole_bus_with_the_units_own_outputs(sea):
    # a log taken on the ship's bus also holds what a unit sent (its STERN_* and DIAG_* sets):
    # those frames are the codec's to decode and drop, one by one, between planned stretches
    from types import SimpleNamespace

    frames = sea[:30_000]
    _, sent, _, _ = both_ways(chunked(frames, [2048]))[0]
    echoed = [SimpleNamespace(t_us=t + 150, can_id=i, data=d) for t, i, d in sent]
    merged = sorted(list(frames) + echoed, key=lambda f: f.t_us)
    got = both_ways(chunked(merged, [2048]))
    assert_same(got)
    assert got[1][3].stats.imu_samples > 5000


@pytest.mark.interpreted_only       # patches a method of the codec's class
def test_an_internal_error_on_a_foreign_frame(sea, monkeypatch):
    # a frame of no inbound set whose decoding fails: the error resets the inbound receive state,
    # so the planned frames before it are written back first, as on_frame had left them
    from types import SimpleNamespace

    frames = sea[:20_000]
    _, sent, _, _ = both_ways(chunked(frames, [2048]))[0]
    out_ids = set(Codec.from_file().outbound_ids())
    merged = sorted(list(frames) + [SimpleNamespace(t_us=t + 150, can_id=i, data=d) for t, i, d in sent],
                    key=lambda f: f.t_us)
    calls = {"n": 0}
    real = Codec.decode

    def flaky(self, can_id, data, time_ref_us=None):
        if can_id in out_ids:
            calls["n"] += 1
            if calls["n"] in (500, 4000):
                raise RuntimeError("injected")
        return real(self, can_id, data, time_ref_us)

    monkeypatch.setattr(Codec, "decode", flaky)
    got = both_ways(chunked(merged, [2048]), before_each=lambda: calls.update(n=0))
    assert_same(got)
    assert got[1][3].stats.internal_errors == 2
