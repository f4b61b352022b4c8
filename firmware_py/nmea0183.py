"""NMEA 0183 / IEC 61162-1 sentences from the attitude solution: encoders, rates, line budget.

Pure: a :class:`~firmware_py.solution.Solution` in, sentence text out (with CR LF); the
transports (serial, UDP, file) are in ``drivers/nmea_out.py``. Field formats, sign conventions and
their sources are in docs/nmea.md. The rules that matter to a receiver:

- never a valid-looking sentence for an invalid attitude: HDT and PHTRO are not sent at all
  while ``att_valid`` is false, THS carries mode V, ROT status V, PASHR quality 0 (the numeric
  fields of THS/ROT are then empty rather than a stale or meaningless number);
- every sentence has a fixed worst-case length (:data:`MAX_LENGTH`), so the characters per
  second a configuration needs are known before anything is sent and a configuration that does
  not fit its serial line is refused (:func:`line_load`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

from .frames import Mode

if TYPE_CHECKING:       # config.py imports this module: keep it free of the codec (cantools)
    from .solution import Solution

DEG = 180.0 / math.pi
US = 1_000_000
BITS_PER_CHAR = 10                  # 8N1: start bit, 8 data bits, stop bit (IEC 61162-1)
MAX_LINE_LOAD = 0.9                 # refuse above this fraction of the line: leaves room for
                                    # inter-character gaps of real UARTs and USB adapters
DEFAULT_RATE_HZ = 10.0
DEFAULT_TALKER = "HE"               # heading, north-seeking gyro: first in the SAILOR/XTR priority
MAX_SENTENCE_CHARS = 82             # IEC 61162-1: at most 82 characters including $ and CR LF
MAX_RATE_HZ = 100.0                 # a sentence per output set at most (STERN_* at 100 Hz)
BAUD_RATES = (4800, 9600, 19200, 38400, 57600, 115200)


def checksum(body: str) -> int:
    """XOR of every character between ``$`` (or ``\\``) and ``*``."""
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return c


def sentence(address: str, fields: list[str]) -> str:
    """``$ADDRESS,f1,f2,...*hh<CR><LF>``."""
    body = ",".join([address] + fields)
    return f"${body}*{checksum(body):02X}\r\n"


def tag_block(tov_us: int) -> str:
    """NMEA 4 TAG block carrying the ship time of validity: ``\\c:<unix seconds>*hh\\``.

    The seconds carry a millisecond fraction: outputs come at up to 100 Hz, and whole seconds
    would not tie a sentence to its instant (the file is scored against truth)."""
    sec, us = divmod(tov_us, US)
    body = f"c:{sec}.{us // 1000:03d}"
    return f"\\{body}*{checksum(body):02X}\\"


# ----------------------------------------------------------------------------- field formats

def _heading_deg(rad: float, decimals: int) -> str:
    """Degrees in [0, 360) with ``decimals``; rounding never gives 360.00."""
    v = round(math.degrees(rad) % 360.0, decimals)
    if v >= 360.0:
        v -= 360.0
    return f"{v:.{decimals}f}"


def _signed(value: float, decimals: int, limit: float) -> str:
    v = max(-limit, min(limit, value))
    s = f"{v:.{decimals}f}"
    return "0." + "0" * decimals if s.lstrip("-") == "0." + "0" * decimals else s   # no "-0.00"


def _utc(tov_us: int) -> str:
    sec, us = divmod(tov_us, US)
    t = time.gmtime(sec)
    return f"{t.tm_hour:02d}{t.tm_min:02d}{t.tm_sec:02d}.{us // 1000:03d}"


ROT_LIMIT_DPM = 9999.9              # deg/min: keeps the ROT field at a known width
SIGMA_LIMIT_DEG = 9.999             # PASHR accuracy fields a.aaa


def hdt(sol: Solution, talker: str) -> str | None:
    """True heading, degrees. Not sent while the attitude is invalid."""
    if not sol.att_valid:
        return None
    return sentence(talker + "HDT", [_heading_deg(sol.heading, 2), "T"])


def ths_mode(sol: Solution) -> str:
    """THS mode indicator: A autonomous, E estimated (dead reckoning: COASTING), V not valid."""
    if not sol.att_valid:
        return "V"
    return "E" if sol.mode is Mode.COASTING else "A"


def ths(sol: Solution, talker: str) -> str:
    mode = ths_mode(sol)
    return sentence(talker + "THS", ["" if mode == "V" else _heading_deg(sol.heading, 2), mode])


def rot(sol: Solution, talker: str) -> str:
    """Rate of turn, degrees per minute, negative = bow turns to port; status A / V."""
    if not sol.att_valid:
        return sentence(talker + "ROT", ["", "V"])
    return sentence(talker + "ROT", [_signed(sol.heading_rate * DEG * 60.0, 1, ROT_LIMIT_DPM), "A"])


def pashr_alignment(sol: Solution) -> int:
    """PASHR IMU alignment status: 0 none/invalid, 1 coarse, 2 fine or coasting (degraded), 3 aligned."""
    if not sol.att_valid:
        return 0
    return {Mode.COARSE: 1, Mode.FINE: 2, Mode.COASTING: 2, Mode.ALIGNED: 3}.get(sol.mode, 0)


def pashr(sol: Solution, talker: str) -> str:    # noqa: ARG001 - proprietary: no talker
    """Time, true heading, roll, pitch, heave (0: not estimated), 1-sigma roll/pitch/heading,
    quality (1 valid, 0 invalid) and alignment status."""
    s = sol.sigma
    sig = ["", "", ""] if s is None else [
        f"{min(math.degrees(v), SIGMA_LIMIT_DEG):.3f}" for v in (s.roll_sigma, s.pitch_sigma, s.heading_sigma)]
    return sentence("PASHR", [_utc(sol.tov_us), _heading_deg(sol.heading, 2), "T",
                              _signed(math.degrees(sol.roll), 2, 180.0),
                              _signed(math.degrees(sol.pitch), 2, 90.0), "0.00"] + sig
                    + ["1" if sol.att_valid else "0", str(pashr_alignment(sol))])


def phtro(sol: Solution, talker: str) -> str | None:    # noqa: ARG001
    """iXblue pitch/roll: magnitudes with letters, pitch M bow up / P bow down, roll B port down /
    T port up (our roll is positive starboard down = port up). Not sent while invalid."""
    if not sol.att_valid:
        return None
    p, r = math.degrees(sol.pitch), math.degrees(sol.roll)
    return sentence("PHTRO", [f"{min(abs(p), 90.0):.2f}", "M" if p >= 0 else "P",
                              f"{min(abs(r), 180.0):.2f}", "T" if r >= 0 else "B"])


# PHINF status word (32 bits, 8 hex digits): bits 0..15 the STERN_TIME status bits, bits 16..19
# the mode, bit 20 ATT_VALID. Our own layout (docs/nmea.md), not an iXblue bit map.
PHINF_MODE_SHIFT = 16
PHINF_VALID_BIT = 1 << 20


def phinf_word(sol: Solution) -> int:
    return (int(sol.status) & 0xFFFF) | (int(sol.mode) << PHINF_MODE_SHIFT) | (PHINF_VALID_BIT if sol.att_valid else 0)


def phinf(sol: Solution, talker: str) -> str:    # noqa: ARG001
    return sentence("PHINF", [f"{phinf_word(sol):08X}"])


@dataclass(frozen=True)
class SentenceSpec:
    encode: Callable[[Solution, str], str | None]
    max_length: int                 # worst case, including $ ... *hh CR LF (talker of 2 letters)


# One place for the sentences, their encoders and worst-case lengths (checked by the tests
# against the longest values each field can take).
SENTENCES: dict[str, SentenceSpec] = {
    "HDT": SentenceSpec(hdt, len("$HEHDT,359.99,T*hh\r\n")),
    "THS": SentenceSpec(ths, len("$HETHS,359.99,A*hh\r\n")),
    "ROT": SentenceSpec(rot, len("$HEROT,-9999.9,A*hh\r\n")),
    "PASHR": SentenceSpec(pashr, len("$PASHR,235959.999,359.99,T,-180.00,-90.00,0.00,9.999,9.999,9.999,1,3*hh\r\n")),
    "PHTRO": SentenceSpec(phtro, len("$PHTRO,90.00,M,180.00,T*hh\r\n")),
    "PHINF": SentenceSpec(phinf, len("$PHINF,FFFFFFFF*hh\r\n")),
}
DEFAULT_SENTENCES = ("HDT", "THS", "ROT", "PASHR")
TAG_BLOCK_LENGTH = len("\\c:1234567890.123*hh\\")


def line_load(sentences: dict[str, float], baud: int) -> float:
    """Fraction of a serial line at ``baud`` (8N1) that ``{name: rate_hz}`` needs, worst case."""
    chars = sum(SENTENCES[n].max_length * hz for n, hz in sentences.items())
    return chars * BITS_PER_CHAR / baud


def budget_error(sentences: dict[str, float], baud: int) -> str | None:
    """None when the configuration fits the line, else the reason (with the numbers)."""
    load = line_load(sentences, baud)
    if load <= MAX_LINE_LOAD:
        return None
    parts = ", ".join(f"{n} {hz:g} Hz x {SENTENCES[n].max_length} chars" for n, hz in sentences.items())
    return (f"{parts} need {100 * load:.0f} % of {baud} baud (at most {100 * MAX_LINE_LOAD:.0f} %): "
            "lower the rates, drop sentences or raise the baud rate")


class SentenceScheduler:
    """Which sentences are due for each solution: each on its own grid of the time of validity
    (k / rate), so rates are exact over time and the same log gives the same sentences."""

    def __init__(self, rates_hz: dict[str, float], talker: str = DEFAULT_TALKER):
        unknown = set(rates_hz) - set(SENTENCES)
        if unknown:
            raise ValueError(f"unknown sentences {sorted(unknown)}; known: {', '.join(SENTENCES)}")
        self.talker = talker
        self._period = {n: int(round(US / hz)) for n, hz in rates_hz.items()}
        self._next: dict[str, int | None] = {n: None for n in rates_hz}

    def on_solution(self, sol: Solution) -> list[str]:
        out: list[str] = []
        t = sol.tov_us
        for name, period in self._period.items():
            due = self._next[name]
            if due is not None and t < due:
                continue
            self._next[name] = t - t % period + period
            text = SENTENCES[name].encode(sol, self.talker)
            if text is not None:
                out.append(text)
        return out


# ----------------------------------------------------------------------------- targets

@dataclass(frozen=True)
class Target:
    """Where sentences go: ``serial:/dev/ttyUSB0:38400``, ``udp:HOST:PORT`` or ``file:PATH``."""
    kind: str                       # serial | udp | file
    path: str = ""                  # serial device or file path
    host: str = ""
    port: int = 0
    baud: int = 0                   # serial only

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.path}:{self.baud}"
        if self.kind == "udp":
            return f"udp:{self.host}:{self.port}"
        return f"file:{self.path}"


def parse_target(text: str, default_baud: int = 38400) -> Target:
    """Parse a target string; raises ValueError with what is expected."""
    kind, sep, rest = text.partition(":")
    if not sep or not rest:
        raise ValueError(f"{text!r}: expected serial:DEVICE[:BAUD], udp:HOST:PORT or file:PATH")
    if kind == "file":
        return Target("file", path=rest)
    if kind == "serial":
        dev, sep, baud_s = rest.rpartition(":")
        if not sep:
            dev, baud_s = rest, str(default_baud)
        if not baud_s.isdigit() or int(baud_s) not in BAUD_RATES:
            raise ValueError(f"{text!r}: baud rate {baud_s!r} is not one of {', '.join(map(str, BAUD_RATES))}")
        if not dev:
            raise ValueError(f"{text!r}: no serial device")
        return Target("serial", path=dev, baud=int(baud_s))
    if kind == "udp":
        host, sep, port_s = rest.rpartition(":")
        if not sep or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
            raise ValueError(f"{text!r}: expected udp:HOST:PORT with PORT 1..65535")
        return Target("udp", host=host, port=int(port_s))
    raise ValueError(f"{text!r}: unknown target kind {kind!r} (serial, udp or file)")


def check_target(target: Target, rates_hz: dict[str, float]) -> None:
    """Refuse a serial target whose line cannot carry the configured sentences (ValueError)."""
    if target.kind == "serial":
        err = budget_error(rates_hz, target.baud)
        if err:
            raise ValueError(f"{target}: {err}")
