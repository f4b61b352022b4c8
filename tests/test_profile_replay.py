"""bench.profile_replay --pieces: per-call CPU of the replay's pieces, wrappers removed after."""
from __future__ import annotations

import pytest

from bench import profile_replay
from drivers import candump_fast
from drivers.candump import LogWriter
from firmware_py.codec import Codec
from firmware_py.loop import Firmware
from tools.configtool import load
from tools.sim.harness import sim_frames


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    _, frames = sim_frames(duration=6.0, seed=2)
    path = tmp_path_factory.mktemp("pieces") / "in.log"
    with LogWriter(path, flush_every=0) as w:
        for f in frames:
            w.write(f.t_us, f.can_id, f.data)
    return str(path), len(frames)


@pytest.mark.interpreted_only
def test_pieces_count_every_call_and_restore_the_classes(log):
    path, n_frames = log
    decode, step = Codec.decode, Firmware._on_tick
    rows = {p: (n, s) for p, n, s in profile_replay.piece_times(
        path, load(None), ("firmware_py.codec:Codec.decode", "firmware_py.loop:Firmware._on_tick",
                           "firmware_py.alignment:TransferAlignment._step",
                           "firmware_py.inbound_columns:ColumnInbound.plan",
                           "firmware_py.loop:Firmware.on_data_set"))}
    # every chunk of the log is planned column-wise once (firmware_py/inbound_columns.py); the
    # codec decodes frame by frame only what the plan leaves to it, and each completed set
    # (IMU 200 Hz, master 50 Hz, position 10 Hz) is handed over once
    assert rows["firmware_py.inbound_columns:ColumnInbound.plan"][0] == -(-n_frames // candump_fast.CHUNK_LINES)
    assert rows["firmware_py.codec:Codec.decode"][0] < 0.01 * n_frames
    sets, _ = rows["firmware_py.loop:Firmware.on_data_set"]
    assert abs(sets - 6.0 * 260) <= 20
    ticks, _ = rows["firmware_py.loop:Firmware._on_tick"]
    assert abs(ticks - 6.0 * 200) <= 5                                  # 200 Hz housekeeping over ~6 s
    steps, cpu = rows["firmware_py.alignment:TransferAlignment._step"]
    assert steps > 20 and cpu > 0.0                                     # 10 Hz filter steps after the start
    assert Codec.decode is decode and Firmware._on_tick is step          # wrappers removed


def test_an_unknown_piece_is_refused_and_nothing_stays_wrapped(log):
    path, _ = log
    decode = Codec.decode
    with pytest.raises(AttributeError):
        profile_replay.piece_times(path, load(None), ("firmware_py.codec:Codec.decode",
                                                      "firmware_py.codec:Codec.no_such_method"))
    assert Codec.decode is decode
