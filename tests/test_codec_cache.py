"""The cached DBC summary builds the codec the database builds; a changed DBC or a damaged cache
file is never used."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from dbc import path as dbc_path
from drivers import codec_cache
from firmware_py.codec import Codec, DbcSummary
from firmware_py.frames import ImuSample


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(codec_cache.CACHE_ENV, str(d))
    return d


def _sample() -> ImuSample:
    return ImuSample(tov_us=123_456_789, gyro=(0.01, -0.02, 0.003), accel=(0.1, -0.2, 9.81))


def test_codec_from_the_cache_is_the_codec_from_the_database(cache):
    ref = Codec.from_file()
    first = codec_cache.codec()              # miss: built by cantools, stored
    assert len(list(cache.glob("codec-*.json"))) == 1
    second = codec_cache.codec()             # hit
    for c in (first, second):
        assert c.ids == ref.ids and c.data_id_base == ref.data_id_base and c.layouts == ref.layouts
        assert c.summary == ref.summary
        assert c.encode_imu(_sample()) == Codec.from_file().encode_imu(_sample())
    frames = ref.encode_imu(_sample())
    rx_ref = Codec.from_file()
    got = [second.decode(i, d, 123_000_000) for i, d in frames]
    want = [rx_ref.decode(i, d, 123_000_000) for i, d in frames]
    assert got == want and isinstance(got[-1], ImuSample)
    assert second.messages["IMU_GYRO"].frame_id == ref.ids["IMU_GYRO"]    # cantools on demand


def test_summary_json_round_trip_is_exact():
    s = Codec.from_file().summary
    assert DbcSummary.from_json(json.loads(json.dumps(s.to_json()))) == s


def test_an_edited_dbc_is_a_miss(cache, tmp_path):
    dbc = tmp_path / "proto.dbc"
    shutil.copy(dbc_path(), dbc)
    codec_cache.codec(str(dbc))
    text = dbc.read_text()
    moved = text.replace("BO_ 160 ", "BO_ 176 ").replace("SG_ 160 ", "SG_ 176 ")   # IMU_GYRO 0xA0 -> 0xB0
    assert moved != text
    dbc.write_text(moved)
    got = codec_cache.codec(str(dbc))
    assert len(list(cache.glob("codec-*.json"))) == 2
    assert got.ids["IMU_GYRO"] == 176 and got.ids == Codec.from_file(str(dbc)).ids


def test_a_damaged_cache_file_is_rebuilt(cache):
    codec_cache.codec()
    (f,) = cache.glob("codec-*.json")
    f.write_text("{not json")
    assert codec_cache.codec().layouts == Codec.from_file().layouts
    assert json.loads(f.read_text())["key"] in f.name


def test_no_writable_cache_still_gives_the_codec(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(codec_cache.CACHE_ENV, str(blocker / "sub"))   # cannot be created
    assert codec_cache.codec().ids == Codec.from_file().ids


def test_replay_with_a_warm_cache_imports_no_cantools(cache, tmp_path):
    from drivers.candump import LogFrame, format_line
    from tools.sim.harness import sim_frames

    _, frames = sim_frames(duration=3.0)
    log = tmp_path / "in.log"
    log.write_text("".join(format_line(LogFrame(f.t_us, "can0", f.can_id, f.data)) + "\n" for f in frames))
    codec_cache.codec()
    code = ("import sys; from tools.configtool import load; from tools.replay import replay_file; "
            f"r = replay_file({str(log)!r}, {str(tmp_path / 'out.log')!r}, load(None), progress=False); "
            "print(r['firmware'].stats.imu_samples > 0, 'cantools' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True False"
