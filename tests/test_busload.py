"""Bus load: worst-case frame length, load from the DBC at default and configured rates, load from a log."""
import itertools

import pytest

from firmware_py.codec import SETS, load_database
from tools import busload
from tools.busload import LOAD_LIMIT, dbc_load, frame_bits_worst_case, log_load


@pytest.fixture(scope="module")
def db():
    return load_database()


def worst_case_stuffed_length(stuffable_bits: int) -> int:
    """Stuff the known worst-case pattern bit by bit: five equal bits, then runs of four that each
    stuff bit extends to five again (so every 4 data bits after the first add one stuff bit)."""
    stuff, run, last = 0, 0, None
    bits = [0] * 5 + list(itertools.chain.from_iterable([[1] * 4, [0] * 4] * 40))
    for b in bits[:stuffable_bits]:
        if b == last:
            run += 1
        else:
            run, last = 1, b
        if run == 5:
            stuff += 1
            last, run = 1 - b, 1            # the stuff bit is the complement and starts a new run
    return stuffable_bits + stuff


@pytest.mark.parametrize("dlc", range(9))
@pytest.mark.parametrize("extended", (False, True))
def test_frame_bits_match_brute_force_worst_case(dlc, extended):
    g = 34 if extended is False else 54
    assert frame_bits_worst_case(dlc, extended) == worst_case_stuffed_length(g + 8 * dlc) + 13


def test_frame_bits_published_values():
    # Davis et al. 2007: 135 bits (standard id) and 160 bits (extended id) for 8 data bytes
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(8, extended=True) == 160
    assert frame_bits_worst_case(0) == 55
    with pytest.raises(ValueError):
        frame_bits_worst_case(9)


def test_default_rates_within_limit(db):
    r = dbc_load(db)
    frames_per_s = 3 * 200 + 5 * 50 + 2 * 10 + 3 * 100 + 10 + 8 * 1 + 5 * 1     # ... DIAG, DIAG_SIGMA
    assert r.frames_per_s == pytest.approx(frames_per_s)
    assert r.bits_per_s == pytest.approx(frames_per_s * 135)
    assert r.load <= LOAD_LIMIT
    per_set = r.by_dataset()
    assert set(per_set) == set(SETS)
    assert per_set["IMU"][0] == pytest.approx(600.0)


def test_rate_overrides_by_set_and_message(db):
    base = dbc_load(db)
    fast = dbc_load(db, rates={"IMU": 400, "MASTER": 100})
    assert fast.frames_per_s - base.frames_per_s == pytest.approx(3 * 200 + 5 * 50)
    assert fast.load > LOAD_LIMIT              # only the default rates have to meet 35 %
    slow = dbc_load(db, rates={"IMU": 100, "MASTER": 10})
    assert slow.load < base.load
    one = dbc_load(db, rates={"STERN_ACCURACY": 1})
    assert base.frames_per_s - one.frames_per_s == pytest.approx(9)
    assert dbc_load(db, bitrate=250000).load == pytest.approx(2 * base.load)
    with pytest.raises(ValueError):
        dbc_load(db, rates={"NOPE": 1})


def test_log_load_matches_schedule(db):
    r = dbc_load(db)
    frames = []
    duration = 2.0
    for row in r.rows:
        period = 1.0 / row.rate_hz
        n = round(duration * row.rate_hz)
        frames += [(k * period + 1e-4 * (row.can_id % 7), row.can_id, 8, False) for k in range(n)]
    frames.sort()
    measured = log_load(frames, 500000)
    assert measured.frames == len(frames)
    assert measured.load == pytest.approx(r.load, rel=0.01)
    assert measured.peak_load == pytest.approx(r.load, rel=0.02)
    assert measured.per_id_frames[db.get_message_by_name("IMU_GYRO").frame_id] == 400
    assert log_load([], 500000).load == 0.0


def test_main_prints_table_and_checks_limit(capsys):
    assert busload.main([]) == 0
    out = capsys.readouterr().out
    assert "IMU_GYRO" in out and "total" in out and "32.21" in out
    assert busload.main(["--rate", "IMU=400", "--rate", "MASTER=100"]) == 1
    assert "55.16" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        busload.main(["--rate", "IMU"])


def test_main_measures_a_candump_log(tmp_path, capsys, db):
    from drivers.candump import LogFrame, format_line
    gyro = db.get_message_by_name("IMU_GYRO").frame_id
    lines = [format_line(LogFrame(1_000_000 + 5000 * k, "vcan0", gyro, bytes(8))) for k in range(400)]
    lines.append(format_line(LogFrame(3_000_000, "vcan0", 0x20000004 & 0x1FFFFFFF, bytes(8), error=True)))
    path = tmp_path / "bus.log"
    path.write_text("\n".join(lines) + "\n")
    assert busload.main(["--log", str(path)]) == 0
    out = capsys.readouterr().out
    # 400 frames at 200 Hz over 2 s, 135 bits each: 5.40 % of 500 kbit/s; the error frame is not traffic
    assert "IMU_GYRO" in out and "400" in out and "mean load 5.40 %" in out
    assert busload.main(["--log", str(tmp_path / "missing.log")]) == 2
