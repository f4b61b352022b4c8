"""The signal-name-keyed set specifications: SCHEMA and SETS derive from them, and a signal name
used twice in one set (the builder's locals would collide) is refused."""
from __future__ import annotations

import pytest

from firmware_py import set_specs
from firmware_py.codec import SCHEMA, SETS
from firmware_py.frames import SternOutput, SternStatus


def test_schema_and_sets_are_the_spec_order():
    for s, spec in set_specs.ENCODE.items():
        msgs = [m for m in spec if m != "pre"]
        assert SETS[s] == tuple(msgs)
        for m in msgs:
            assert SCHEMA[m] == tuple(spec[m])


def test_status_bits_round_trip():
    for word in (0, 1, int(SternStatus.ALIGNED | SternStatus.WARM_START), (1 << len(SternStatus)) - 1):
        assert int(set_specs.status_word(set_specs.status_bits(word))) == word


def test_generated_encoder_names_signals_not_positions():
    enc, _ = set_specs.compile_sets(lambda r: r)
    o = SternOutput(7, 0.1, 0.2, 0.3, (1.0, 2.0, 3.0), 2, SternStatus.IMU_OK, True)
    att, time_, rate = enc["STERN_OUTPUT"](o)
    assert att == (0.1, 0.2, 0.3, True) and rate == (1.0, 2.0, 3.0)
    assert time_[:2] == (7, 2) and time_[2 + SternStatus.IMU_OK.bit_length() - 1] == 1


def test_a_signal_twice_in_one_set_is_refused(monkeypatch):
    bad = dict(set_specs.ENCODE)
    bad["MASTER_POS"] = {"MASTER_POS_LAT": {"LATITUDE": "o.lat", "HEIGHT": "o.height"},
                         "MASTER_POS_LON": {"LATITUDE": "o.lon", "POS_SIGMA": "o.pos_sigma"}}
    monkeypatch.setattr(set_specs, "ENCODE", bad)
    with pytest.raises(ValueError, match="LATITUDE"):
        set_specs.compile_sets(lambda r: r)
