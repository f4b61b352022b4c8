"""NMEA 2000 (ISO 11783 / J1939 network layer): identifiers, the 64-bit NAME and PGN payloads.

Pure encoders and decoders; the node's behaviour (address claim, requests, schedules) is in
``n2k_node.py``, fast packets in ``fast_packet.py``. Field layouts follow the public canboat PGN
database (docs/nmea.md lists each field and the source). Angles go in as SI radians; a value that
is not valid is sent as the field's "not available" code (all ones, or 0x7F.. for signed fields).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

US = 1_000_000
BITRATE = 250_000
BROADCAST = 255                     # global destination
NULL_ADDRESS = 254                  # "cannot claim" source address
MAX_ADDRESS = 251                   # 0..251 claimable; 252..253 reserved
SID_MODULO = 253                    # SID 0..252 (253..255 reserved)

# PGNs
ISO_ACK = 59392
ISO_REQUEST = 59904
ISO_ADDRESS_CLAIM = 60928
PGN_LIST = 126464
SYSTEM_TIME = 126992
HEARTBEAT = 126993
PRODUCT_INFO = 126996
VESSEL_HEADING = 127250
RATE_OF_TURN = 127251
ATTITUDE = 127257

# default priorities (canboat / NMEA 2000 defaults)
PRIORITY = {ISO_ACK: 6, ISO_REQUEST: 6, ISO_ADDRESS_CLAIM: 6, PGN_LIST: 6, SYSTEM_TIME: 3, HEARTBEAT: 7,
            PRODUCT_INFO: 6, VESSEL_HEADING: 2, RATE_OF_TURN: 2, ATTITUDE: 3}

# "not available" codes
NA_U8, NA_I16, NA_U16, NA_I32, NA_U32 = 0xFF, 0x7FFF, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF
ANGLE_LSB = 1e-4                    # rad, 127257 / 127250
RATE_LSB = 3.125e-8                 # rad/s, 127251
TIME_LSB_US = 100                   # 126992 time of day, 0.0001 s

# Worst-case bits of one 8-byte extended (29-bit) classic CAN frame with bit stuffing: the
# formula is tools/busload.frame_bits_worst_case (a test pins the two together).
FRAME_BITS = 160
MAX_BUS_LOAD = 0.30                 # cyclic traffic must leave 70 % of the bus to the others
MAX_RATE_HZ = 100.0                 # per PGN: one per STERN_* output set at most


def can_id(pgn: int, source: int, dest: int = BROADCAST, priority: int | None = None) -> int:
    """29-bit identifier: priority(3) | DP+PF+PS(18) | source(8); PDU1 (PF < 240) puts ``dest`` in PS."""
    pri = PRIORITY.get(pgn, 6) if priority is None else priority
    pf = (pgn >> 8) & 0xFF
    if pf < 240:
        pgn = (pgn & 0x3FF00) | (dest & 0xFF)
    return (pri << 26) | (pgn << 8) | (source & 0xFF)


@dataclass(frozen=True, slots=True)
class Header:
    priority: int
    pgn: int
    source: int
    dest: int


def parse_id(ident: int) -> Header:
    pri = (ident >> 26) & 0x7
    pgn = (ident >> 8) & 0x3FFFF
    src = ident & 0xFF
    if ((pgn >> 8) & 0xFF) < 240:
        dest = pgn & 0xFF
        pgn &= 0x3FF00
    else:
        dest = BROADCAST
    return Header(pri, pgn, src, dest)


# ----------------------------------------------------------------------------- NAME

@dataclass(frozen=True, slots=True)
class Name:
    """ISO 11783-5 NAME (64 bits). Lower numeric value = higher priority in address contention."""
    unique_number: int              # 21 bits
    manufacturer_code: int          # 11 bits
    device_instance: int = 0        # 8 bits (lower 3 + upper 5)
    device_function: int = 140      # Ownship Attitude
    device_class: int = 60          # Navigation
    system_instance: int = 0        # 4 bits
    industry_group: int = 4         # Marine
    arbitrary_address: bool = True  # self-configurable: may move to another address

    def __post_init__(self) -> None:
        for field_name, bits in (("unique_number", 21), ("manufacturer_code", 11), ("device_instance", 8),
                                 ("device_function", 8), ("device_class", 7), ("system_instance", 4),
                                 ("industry_group", 3)):
            v = getattr(self, field_name)
            if not 0 <= v < (1 << bits):
                raise ValueError(f"NAME {field_name} {v} does not fit {bits} bits")

    @property
    def value(self) -> int:
        return (self.unique_number | self.manufacturer_code << 21 | self.device_instance << 32
                | self.device_function << 40 | self.device_class << 49 | self.system_instance << 56
                | self.industry_group << 60 | int(self.arbitrary_address) << 63)

    def to_bytes(self) -> bytes:
        return self.value.to_bytes(8, "little")

    @classmethod
    def from_bytes(cls, data: bytes) -> "Name":
        v = int.from_bytes(data[:8], "little")
        return cls(v & 0x1FFFFF, (v >> 21) & 0x7FF, (v >> 32) & 0xFF, (v >> 40) & 0xFF, (v >> 49) & 0x7F,
                   (v >> 56) & 0xF, (v >> 60) & 0x7, bool(v >> 63))


# ----------------------------------------------------------------------------- payloads

def _i16(x: float | None, lsb: float) -> int:
    if x is None or not math.isfinite(x):
        return NA_I16
    return max(-0x7FFF, min(0x7FFD, round(x / lsb))) & 0xFFFF     # 0x7FFE/0x7FFF are codes


def _u16(x: float | None, lsb: float) -> int:
    if x is None or not math.isfinite(x):
        return NA_U16
    return max(0, min(0xFFFD, round(x / lsb)))


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def attitude(sid: int, yaw: float | None, pitch: float | None, roll: float | None) -> bytes:
    """127257: SID, yaw, pitch, roll (int16 x 1e-4 rad), reserved. Yaw = heading in [-pi, pi)
    (an int16 of 1e-4 rad cannot hold 0..2*pi)."""
    yaw = None if yaw is None else wrap_pi(yaw)
    return (bytes([sid]) + _i16(yaw, ANGLE_LSB).to_bytes(2, "little") + _i16(pitch, ANGLE_LSB).to_bytes(2, "little")
            + _i16(roll, ANGLE_LSB).to_bytes(2, "little") + b"\xff")


def vessel_heading(sid: int, heading: float | None) -> bytes:
    """127250: SID, heading (uint16 x 1e-4 rad), deviation and variation not available, reference
    True (0) in 2 bits, 6 reserved bits."""
    h = None if heading is None else heading % (2.0 * math.pi)
    return (bytes([sid]) + _u16(h, ANGLE_LSB).to_bytes(2, "little") + NA_I16.to_bytes(2, "little")
            + NA_I16.to_bytes(2, "little") + bytes([0xFC | 0]))


def rate_of_turn(sid: int, rate: float | None) -> bytes:
    """127251: SID, rate (int32 x 3.125e-8 rad/s, positive turning to starboard), 3 reserved bytes."""
    if rate is None or not math.isfinite(rate):
        raw = NA_I32
    else:
        raw = max(-0x7FFFFFFF, min(0x7FFFFFFD, round(rate / RATE_LSB))) & 0xFFFFFFFF
    return bytes([sid]) + raw.to_bytes(4, "little") + b"\xff\xff\xff"


TIME_SOURCE_GPS = 0


def system_time(sid: int, unix_us: int | None, source: int = TIME_SOURCE_GPS) -> bytes:
    """126992: SID, source (4 bits) + 4 reserved, date (uint16 days since 1970-01-01), time of day
    (uint32 x 1e-4 s)."""
    if unix_us is None:
        days, tod = NA_U16, NA_U32
    else:
        days, rest = divmod(unix_us, 86_400 * US)
        tod = rest // TIME_LSB_US
    return bytes([sid, 0xF0 | source]) + days.to_bytes(2, "little") + tod.to_bytes(4, "little")


def heartbeat(interval_s: float, sequence: int) -> bytes:
    """126993: interval (canboat "data transmit offset", uint16 x 1 ms), sequence counter (uint8),
    controller 1/2 state (2 bits each: 0 error active), equipment status (2 bits: 0
    operational), reserved."""
    return round(interval_s * 1000).to_bytes(2, "little") + bytes([sequence & 0xFF, 0xC0, 0xFF, 0xFF, 0xFF, 0xFF])


def address_claim(name: Name) -> bytes:
    return name.to_bytes()


def iso_request(pgn: int) -> bytes:
    return pgn.to_bytes(3, "little")


def iso_nack(pgn: int) -> bytes:
    """59392 ISO Acknowledgement: control 1 (NACK: we do not send that PGN), group function and
    3 reserved bytes 0xFF, the PGN (24 bits)."""
    return bytes([1, 0xFF, 0xFF, 0xFF, 0xFF]) + pgn.to_bytes(3, "little")


def _text(s: str, n: int = 32) -> bytes:
    return s.encode("ascii", "replace")[:n].ljust(n, b"\xff")


@dataclass(frozen=True)
class ProductInfo:
    nmea2000_version: int = 2100            # 2.100 (x 0.001)
    product_code: int = 1
    model_id: str = "shipatt stern attitude unit"
    software_version: str = "0.1.0"
    model_version: str = "1"
    serial_code: str = "0"
    certification_level: int = 0            # not certified
    load_equivalency: int = 1               # x 50 mA


def product_info(p: ProductInfo) -> bytes:
    """126996 (134 bytes, fast packet): version, product code, four 32-byte strings padded with
    0xFF, certification level, load equivalency."""
    return (p.nmea2000_version.to_bytes(2, "little") + p.product_code.to_bytes(2, "little")
            + _text(p.model_id) + _text(p.software_version) + _text(p.model_version) + _text(p.serial_code)
            + bytes([p.certification_level, p.load_equivalency]))


def pgn_list(pgns: list[int], function: int = 0) -> bytes:
    """126464: function code (0 transmit list, 1 receive list) then 24-bit PGNs."""
    return bytes([function]) + b"".join(p.to_bytes(3, "little") for p in pgns)


def bus_load(rates_hz: dict[int, float], bitrate: int = BITRATE) -> float:
    """Fraction of the bus the cyclic single-frame PGNs need (worst-case stuffing)."""
    return sum(rates_hz.values()) * FRAME_BITS / bitrate
