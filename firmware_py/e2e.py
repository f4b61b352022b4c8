"""End-to-end protection, AUTOSAR profile 2 style, for 8-byte classic CAN frames.

Layout: byte 0 is the CRC, the low nibble of byte 1 the alive counter (0..15, +1 per transmission).
The CRC is CRC-8 H2F (polynomial 0x2F, init 0xFF, final xor 0xFF) over bytes 1..7 followed by one
data-ID byte. The data ID depends on the message and the counter value: ``(base + 16*c) mod 256``
(profile 2's DataIDList of 16 entries). Because the data ID enters the CRC but is never sent, a frame
copied to another CAN id fails the check, and so does a frame whose counter bits were corrupted.

This is bit-exact with ``cantools.autosar.end_to_end.compute_profile2_crc(payload, data_id)``;
the table-driven version here exists because the firmware checks ~900 frames/s and replays logs
at 100x real time.
"""
from __future__ import annotations

POLY_H2F = 0x2F
CRC_INIT = 0xFF
CRC_XOR_OUT = 0xFF
COUNTER_MASK = 0x0F
COUNTER_MODULO = 16
FRAME_LEN = 8


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_H2F_TABLE = _make_table(POLY_H2F)


def crc8_h2f(data: bytes, crc: int = CRC_INIT) -> int:
    """CRC-8 H2F of ``data`` (init 0xFF, final xor 0xFF, as AUTOSAR Crc_CalculateCRC8H2F)."""
    t = CRC8_H2F_TABLE
    for b in data:
        crc = t[crc ^ b]
    return crc ^ CRC_XOR_OUT


def data_id(base: int, counter: int) -> int:
    """Profile-2 data ID for alive counter value ``counter``."""
    return (base + COUNTER_MODULO * counter) & 0xFF


def data_id_list(base: int) -> tuple[int, ...]:
    """The 16-entry DataIDList of a message (as cantools' ``autosar.e2e.data_ids`` would hold)."""
    return tuple(data_id(base, c) for c in range(COUNTER_MODULO))


def frame_crc(frame: bytes | bytearray, base: int) -> int:
    """CRC of an 8-byte frame (byte 0 ignored); the counter is read from byte 1."""
    t = CRC8_H2F_TABLE
    _, b1, b2, b3, b4, b5, b6, b7 = frame
    # unrolled: this runs for every frame in and out
    crc = t[CRC_INIT ^ b1]
    crc = t[crc ^ b2]
    crc = t[crc ^ b3]
    crc = t[crc ^ b4]
    crc = t[crc ^ b5]
    crc = t[crc ^ b6]
    crc = t[crc ^ b7]
    crc = t[crc ^ ((base + COUNTER_MODULO * (b1 & COUNTER_MASK)) & 0xFF)]
    return crc ^ CRC_XOR_OUT


def apply(frame: bytes | bytearray, base: int, counter: int) -> bytes:
    """Return ``frame`` with the alive counter written into byte 1 and the CRC into byte 0."""
    buf = bytearray(frame)
    if len(buf) != FRAME_LEN:
        raise ValueError(f"E2E frames are {FRAME_LEN} bytes, got {len(buf)}")
    buf[1] = (buf[1] & ~COUNTER_MASK & 0xFF) | (counter & COUNTER_MASK)
    buf[0] = frame_crc(buf, base)
    return bytes(buf)


def check(frame: bytes, base: int) -> bool:
    """True if the 8-byte frame's CRC matches for this message's data-ID base."""
    return len(frame) == FRAME_LEN and frame[0] == frame_crc(frame, base)


def counter_of(frame: bytes) -> int:
    return frame[1] & COUNTER_MASK
