"""NMEA 2000 fast packets: payloads of 9..223 bytes over a run of 8-byte frames of one PGN.

Frame 0: byte 0 = sequence (3 bits) << 5 | frame index 0, byte 1 = payload length, 6 payload
bytes; frame k > 0: byte 0 = sequence << 5 | k, 7 payload bytes; the last frame is padded with
0xFF. The sequence counter tells two interleaved transfers of one PGN from one source apart.
"""
from __future__ import annotations

from dataclasses import dataclass, field

MAX_PAYLOAD = 6 + 31 * 7            # 223 bytes: frame index is 5 bits
SEQUENCE_MODULO = 8


def split(payload: bytes, sequence: int) -> list[bytes]:
    if not 0 < len(payload) <= MAX_PAYLOAD:
        raise ValueError(f"fast packet payload of {len(payload)} bytes (1..{MAX_PAYLOAD})")
    seq = (sequence % SEQUENCE_MODULO) << 5
    frames = [bytes([seq, len(payload)]) + payload[:6]]
    rest = payload[6:]
    k = 1
    while rest:
        frames.append(bytes([seq | k]) + rest[:7])
        rest = rest[7:]
        k += 1
    last = frames[-1]
    frames[-1] = last + b"\xff" * (8 - len(last))
    return frames


@dataclass
class _Transfer:
    sequence: int
    length: int
    data: bytearray = field(default_factory=bytearray)
    next_index: int = 1


class Reassembler:
    """Collects fast-packet frames per (source, PGN); returns the payload when complete.

    A frame out of order, or a new first frame, drops the transfer in progress (no guessing)."""

    def __init__(self) -> None:
        self._open: dict[tuple[int, int], _Transfer] = {}
        self.dropped = 0

    def feed(self, source: int, pgn: int, data: bytes) -> bytes | None:
        if not data:
            return None
        key = (source, pgn)
        seq, index = data[0] >> 5, data[0] & 0x1F
        if index == 0:
            if key in self._open:
                self.dropped += 1
            if len(data) < 2:
                return None
            t = _Transfer(seq, data[1], bytearray(data[2:8]))
            self._open[key] = t
        else:
            t = self._open.get(key)
            if t is None or t.sequence != seq or t.next_index != index:
                if t is not None:
                    self.dropped += 1
                    del self._open[key]
                return None
            t.data += data[1:8]
            t.next_index += 1
        if len(t.data) >= t.length:
            del self._open[key]
            return bytes(t.data[:t.length])
        return None
