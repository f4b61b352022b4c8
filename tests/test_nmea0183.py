"""NMEA 0183 encoders: checksums, field widths, validity rules, rates and the line budget.

Sentences are parsed back by pynmeagps (an independent parser) wherever it knows the sentence.
"""
from __future__ import annotations

import math
import random

import pytest
from pynmeagps import NMEAReader

from firmware_py import nmea0183 as N
from firmware_py.config import ConfigError, parse_config
from firmware_py.frames import Mode, SternAccuracy, SternStatus
from firmware_py.solution import Solution

DEG = math.pi / 180
EPOCH_US = 1_765_900_000_000_000


def sol(roll=0.0, pitch=0.0, heading=0.0, rate=(0.0, 0.0, 0.0), mode=Mode.ALIGNED, valid=True,
        sigma=(0.01, 0.02, 0.05), tov_us=EPOCH_US, status=SternStatus.ALIGNED):
    s = None if sigma is None else SternAccuracy(*(x * DEG for x in sigma))
    return Solution(tov_us, roll * DEG, pitch * DEG, heading * DEG % (2 * math.pi), rate, mode, status, valid, s)


def random_solution(rng: random.Random) -> Solution:
    extreme = rng.random() < 0.2
    return sol(roll=rng.choice([-180, 180, -179.999]) if extreme else rng.uniform(-60, 60),
               pitch=rng.choice([-90, 90, -89.999]) if extreme else rng.uniform(-30, 30),
               heading=rng.choice([0.0, 359.999, 359.9951, 1e-9]) if extreme else rng.uniform(0, 360),
               rate=tuple(rng.uniform(-2.8, 2.8) if extreme else rng.gauss(0, 0.05) for _ in range(3)),
               mode=rng.choice(list(Mode)), valid=rng.random() < 0.8,
               sigma=None if rng.random() < 0.1 else tuple(rng.uniform(0, 20 if extreme else 1) for _ in range(3)),
               tov_us=EPOCH_US + rng.randrange(0, 10**12), status=SternStatus(rng.randrange(0, 1 << 11)))


def test_checksum_of_a_published_example():
    # the classic GGA example from the NMEA 0183 literature, checksum 47
    assert N.checksum("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == 0x47


def test_every_sentence_parses_with_its_checksum_and_fits_its_width():
    """Seeded random solutions (extremes included): pynmeagps accepts every checksum; no sentence
    is longer than its declared worst case or than IEC 61162-1's 82 characters."""
    rng = random.Random(15)
    seen = {n: 0 for n in N.SENTENCES}
    for _ in range(3000):
        s = random_solution(rng)
        for name, spec in N.SENTENCES.items():
            text = spec.encode(s, "HE")
            if text is None:
                continue
            seen[name] += 1
            assert text.endswith("\r\n") and text.startswith("$")
            assert len(text) <= spec.max_length <= N.MAX_SENTENCE_CHARS, (name, text)
            body, star, cs = text[1:-2].rpartition("*")
            assert star and int(cs, 16) == N.checksum(body)
            assert all(32 <= ord(c) < 127 for c in body) and "*" not in body and "$" not in body
            NMEAReader.parse(text.encode(), validate=1)   # raises on a bad checksum
    assert all(v > 100 for v in seen.values()), seen


def test_heading_never_rounds_to_360_and_negative_zero_never_appears():
    for h in (359.996, 359.9999, 360.0 - 1e-12):
        msg = NMEAReader.parse(N.hdt(sol(heading=h), "HE").encode())
        assert msg.headingT == 0.0
    text = N.pashr(sol(roll=-0.001, pitch=-0.004), "HE")
    assert "-0.00" not in text


def test_values_and_signs_decoded_by_pynmeagps():
    s = sol(roll=-3.21, pitch=1.5, heading=271.234, rate=(0.0, 0.0, -0.01))   # -z body rate: turning to starboard
    hdt = NMEAReader.parse(N.hdt(s, "HE").encode())
    assert hdt.talker == "HE" and hdt.headingT == pytest.approx(271.23) and hdt.headingTu == "T"
    rot = NMEAReader.parse(N.rot(s, "HE").encode())
    # the body z rate projected on the vertical (roll and pitch tilt the body axis)
    expected = 0.01 * math.cos(3.21 * DEG) * math.cos(1.5 * DEG) / DEG * 60
    assert rot.rot == pytest.approx(expected, abs=0.05) and rot.valid == "A"
    rot_port = NMEAReader.parse(N.rot(sol(rate=(0.0, 0.0, 0.01)), "HE").encode())
    assert rot_port.rot < 0                    # bow to port: negative
    ths = NMEAReader.parse(N.ths(s, "HE").encode())
    assert ths.headt == pytest.approx(271.23) and ths.mi == "A"
    p = NMEAReader.parse(N.pashr(s, "HE").encode())
    assert (p.trueHdg, p.roll, p.pitch) == (pytest.approx(271.23), pytest.approx(-3.21), pytest.approx(1.5))
    assert (p.rollAcc, p.pitchAcc, p.hdgAcc) == (pytest.approx(0.01), pytest.approx(0.02), pytest.approx(0.05))
    assert p.gnssQual == 1 and p.imuAlign == 3
    assert p.utctime.strftime("%H%M%S") == "154640"   # 1765900000 s = 2025-12-16 15:46:40 UTC
    # PHTRO: letters carry the sign (pitch M bow up / P bow down, roll B port down / T port up)
    assert N.phtro(s, "HE").startswith("$PHTRO,1.50,M,3.21,B*")
    assert N.phtro(sol(roll=2.0, pitch=-0.5), "HE").startswith("$PHTRO,0.50,P,2.00,T*")


def test_invalid_attitude_never_looks_valid():
    for mode in Mode:
        s = sol(mode=mode, valid=False, heading=123.0, roll=5.0)
        assert N.hdt(s, "HE") is None and N.phtro(s, "HE") is None
        ths = NMEAReader.parse(N.ths(s, "HE").encode())
        assert ths.mi == "V" and ths.headt == ""
        rot = NMEAReader.parse(N.rot(s, "HE").encode())
        assert rot.valid == "V" and rot.rot == ""
        p = NMEAReader.parse(N.pashr(s, "HE").encode())
        assert p.gnssQual == 0 and p.imuAlign == 0
        assert N.phinf_word(s) & N.PHINF_VALID_BIT == 0
    coasting = NMEAReader.parse(N.ths(sol(mode=Mode.COASTING), "HE").encode())
    assert coasting.mi == "E"


def test_phinf_word_carries_status_and_mode():
    s = sol(mode=Mode.COASTING, status=SternStatus.COASTING | SternStatus.IMU_OK)
    w = int(N.phinf(s, "HE")[7:15], 16)
    assert w & 0xFFFF == int(SternStatus.COASTING | SternStatus.IMU_OK)
    assert (w >> N.PHINF_MODE_SHIFT) & 0xF == Mode.COASTING and w & N.PHINF_VALID_BIT


def test_tag_block_checksum_and_time():
    t = N.tag_block(EPOCH_US + 123_456)
    assert t.startswith("\\c:1765900000.123*") and t.endswith("\\")
    body, _, cs = t[1:-1].partition("*")
    assert int(cs, 16) == N.checksum(body)


def test_line_budget_matches_the_issue_figures_and_refuses_what_does_not_fit():
    assert N.line_load({"HDT": 10}, 4800) == pytest.approx(0.42, abs=0.01)
    assert N.line_load({"HDT": 10, "ROT": 10}, 4800) == pytest.approx(0.85, abs=0.01)
    assert N.budget_error({"HDT": 10, "ROT": 10}, 4800) is None
    err = N.budget_error({"HDT": 10, "ROT": 10, "THS": 10}, 4800)
    assert err and "4800 baud" in err
    assert N.budget_error(dict.fromkeys(N.DEFAULT_SENTENCES, 10.0), 38400) is None
    with pytest.raises(ValueError, match="4800"):
        N.check_target(N.parse_target("serial:/dev/ttyS0:4800"), dict.fromkeys(N.DEFAULT_SENTENCES, 10.0))
    N.check_target(N.parse_target("udp:127.0.0.1:10110"), dict.fromkeys(N.SENTENCES, 100.0))   # no line limit


def test_config_refuses_a_target_that_does_not_fit():
    with pytest.raises(ConfigError, match=r"nmea0183\.target.*4800 baud"):
        parse_config('[nmea0183]\ntarget = "serial:/dev/ttyS0:4800"\n')
    cfg = parse_config('[nmea0183]\ntarget = "serial:/dev/ttyS0"\nbaud = 4800\nsentences = ["HDT", "ROT"]\n')
    assert cfg.nmea0183.rates_hz() == {"HDT": 10.0, "ROT": 10.0}
    cfg = parse_config('[nmea0183]\nsentences = ["HDT", "PHTRO", "PHINF"]\nrates = {HDT = 5, PHINF = 1}\n'
                       'talker = "GP"\n')
    assert cfg.nmea0183.rates_hz() == {"HDT": 5.0, "PHTRO": 10.0, "PHINF": 1.0}
    for bad, where in (('sentences = ["HDG"]', "sentences"), ('rates = {ROT = 5}', "rates.ROT"),
                       ('talker = "he"', "talker"), ('baud = 1234', "baud"), ('rates = {HDT = 0}', "rates.HDT"),
                       ('target = "tcp:1.2.3.4:5"', "target")):
        with pytest.raises(ConfigError, match=f"nmea0183.{where}"):
            parse_config(f"[nmea0183]\nsentences = [\"HDT\"]\n{bad}\n" if "sentences" not in bad
                         else f"[nmea0183]\n{bad}\n")


@pytest.mark.parametrize("text", ["serial:", "serial:/dev/ttyS0:1234", "udp:host", "udp:host:0", "udp::10110",
                                  "tcp:1.2.3.4:10110", "file:", "nothing"])
def test_bad_targets_are_refused_with_the_reason(text):
    with pytest.raises(ValueError, match="expected|baud|unknown|no serial"):
        N.parse_target(text)


def test_targets_parse():
    assert N.parse_target("serial:/dev/ttyUSB0:38400") == N.Target("serial", path="/dev/ttyUSB0", baud=38400)
    assert N.parse_target("serial:/dev/ttyUSB0", 4800).baud == 4800
    assert N.parse_target("udp:192.168.1.255:10110") == N.Target("udp", host="192.168.1.255", port=10110)
    assert N.parse_target("file:out/a:b.nmea").path == "out/a:b.nmea"


def test_scheduler_rates_follow_the_time_of_validity_grid():
    sched = N.SentenceScheduler({"HDT": 10.0, "ROT": 2.5, "PHINF": 1.0})
    counts = {"HDT": 0, "ROT": 0, "PHINF": 0}
    for k in range(1000):               # 10 s of 100 Hz solutions, with jitter
        t = EPOCH_US + k * 10_000 + (k * 7919) % 3000
        for text in sched.on_solution(sol(tov_us=t)):
            counts[text[3:6] if text[1:3] == "HE" else "PHINF"] += 1
    assert counts == {"HDT": 100, "ROT": 25, "PHINF": 10}
    with pytest.raises(ValueError, match="unknown"):
        N.SentenceScheduler({"XYZ": 1.0})
