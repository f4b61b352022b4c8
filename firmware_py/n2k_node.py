"""The unit as an NMEA 2000 node: address claim, requests, heartbeat and the cyclic PGNs.

Pure and deterministic like the firmware: the host calls

- :meth:`N2kNode.start` once (sends the address claim),
- :meth:`N2kNode.on_frame` for every frame received on the N2K bus,
- :meth:`N2kNode.on_solution` with every attitude solution (``solution.OutputTap``),
- :meth:`N2kNode.on_tick` periodically (claim settling, heartbeat),

each with the host time in microseconds, and sends the ``(can_id, data)`` frames they return.
The claimed address is an attribute; storing it across restarts is the host's (drivers/).

Network management (ISO 11783-5 / J1939-81 as NMEA 2000 uses it): the node claims its
preferred address and waits 250 ms before sending data; when another node claims the same
address, the lower NAME wins: we defend by claiming again, or, losing, move to the next address
no other node has claimed; with none left it sends "cannot claim" (source 254) and falls silent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING

from . import fast_packet
from . import n2k
from .frames import SternStatus
from .n2k import Name, ProductInfo

if TYPE_CHECKING:       # config.py validates through NodeConfig: keep this free of the codec
    from .solution import Solution

US = 1_000_000
CLAIM_SETTLE_US = 250_000           # J1939-81: wait this long after a claim before other traffic
HEARTBEAT_S = 60.0
CYCLIC_PGNS = (n2k.ATTITUDE, n2k.VESSEL_HEADING, n2k.RATE_OF_TURN, n2k.SYSTEM_TIME)
TRANSMIT_PGNS = (n2k.ISO_ACK, n2k.ISO_ADDRESS_CLAIM, n2k.PGN_LIST, n2k.SYSTEM_TIME, n2k.HEARTBEAT,
                 n2k.PRODUCT_INFO, n2k.VESSEL_HEADING, n2k.RATE_OF_TURN, n2k.ATTITUDE)
RECEIVE_PGNS = (n2k.ISO_REQUEST, n2k.ISO_ADDRESS_CLAIM)


class ClaimState(Enum):
    IDLE = "idle"                   # start() not called yet
    CLAIMING = "claiming"           # claim sent, settling
    CLAIMED = "claimed"
    CANNOT_CLAIM = "cannot claim"


@dataclass(frozen=True)
class NodeConfig:
    name: Name
    preferred_address: int = 35
    rates_hz: dict[int, float] = field(default_factory=lambda: {p: 10.0 for p in CYCLIC_PGNS})
    heartbeat_s: float = HEARTBEAT_S
    product: ProductInfo = field(default_factory=ProductInfo)

    def __post_init__(self) -> None:
        if not 0 <= self.preferred_address <= n2k.MAX_ADDRESS:
            raise ValueError(f"address {self.preferred_address} outside 0..{n2k.MAX_ADDRESS}")
        for pgn, hz in self.rates_hz.items():
            if pgn not in CYCLIC_PGNS:
                raise ValueError(f"PGN {pgn} is not one the node sends cyclically")
            if not 0 < hz <= n2k.MAX_RATE_HZ:
                raise ValueError(f"PGN {pgn}: rate {hz} Hz outside (0, {n2k.MAX_RATE_HZ:g}]")
        load = n2k.bus_load(self.rates_hz)
        if load >= n2k.MAX_BUS_LOAD:
            raise ValueError(f"the configured PGN rates load the bus {100 * load:.1f} % "
                             f"(must stay under {100 * n2k.MAX_BUS_LOAD:.0f} % of 250 kbit/s)")

    @classmethod
    def from_section(cls, sec) -> "NodeConfig":
        """From a validated ``config.Nmea2000Section``."""
        name = Name(unique_number=sec.unique_number, manufacturer_code=sec.manufacturer_code,
                    device_instance=sec.device_instance, system_instance=sec.system_instance)
        return cls(name=name, preferred_address=sec.address, rates_hz=sec.rates_hz())


Frames = list[tuple[int, bytes]]


class N2kNode:
    def __init__(self, cfg: NodeConfig, address: int | None = None):
        """``address``: the one claimed last time (persisted by the host), else the preferred one."""
        self.cfg = cfg
        self.name = cfg.name
        self.address = cfg.preferred_address if address is None else address
        self.state = ClaimState.IDLE
        self.events: list[tuple[int, str]] = []
        self.others: dict[int, int] = {}            # address -> NAME value claimed by another node
        self._claim_t: int | None = None
        self._periods = {p: int(round(US / hz)) for p, hz in cfg.rates_hz.items()}
        self._next_due: dict[int, int | None] = {p: None for p in cfg.rates_hz}
        self._sid = 0
        self._last: Solution | None = None
        self._next_heartbeat: int | None = None
        self._heartbeat_seq = 0
        self._fp_seq: dict[int, int] = {}
        self.stats = {"sent": 0, "requests": 0, "moves": 0}

    # ------------------------------------------------------------------ host interface

    def start(self, t_us: int) -> Frames:
        return self._claim(t_us)

    def on_tick(self, t_us: int) -> Frames:
        out: Frames = []
        if self.state is ClaimState.CLAIMING and t_us - self._claim_t >= CLAIM_SETTLE_US:
            self.state = ClaimState.CLAIMED
            self._event(t_us, f"address {self.address} claimed")
            self._next_heartbeat = t_us
        if self.state is ClaimState.CLAIMED and t_us >= self._next_heartbeat:
            self._next_heartbeat = t_us + int(self.cfg.heartbeat_s * US)
            out.append(self._heartbeat())
        return self._count(out)

    def on_solution(self, t_us: int, sol: Solution) -> Frames:
        self._last = sol
        out = self.on_tick(t_us)
        if self.state is not ClaimState.CLAIMED:
            return out
        due = []
        t = sol.tov_us
        for pgn, period in self._periods.items():
            nxt = self._next_due[pgn]
            if nxt is None or t >= nxt:
                self._next_due[pgn] = t - t % period + period
                due.append(pgn)
        if not due:
            return out
        sid = self._sid
        self._sid = (sid + 1) % n2k.SID_MODULO     # one SID ties the PGNs of one instant
        return out + self._count([self._data_frame(p, sid, sol) for p in due])

    def on_frame(self, t_us: int, can_id: int, data: bytes) -> Frames:
        if can_id <= 0x7FF:                 # 11-bit frames are not NMEA 2000
            return []
        h = n2k.parse_id(can_id)
        if h.pgn == n2k.ISO_ADDRESS_CLAIM and len(data) >= 8:
            return self._count(self._on_claim(t_us, h.source, Name.from_bytes(data)))
        if h.pgn == n2k.ISO_REQUEST and len(data) >= 3 and h.dest in (self.address, n2k.BROADCAST):
            return self._count(self._on_request(h, int.from_bytes(data[:3], "little")))
        return []

    # ------------------------------------------------------------------ address claim

    def _claim(self, t_us: int) -> Frames:
        self.state = ClaimState.CLAIMING
        self._claim_t = t_us
        return [(n2k.can_id(n2k.ISO_ADDRESS_CLAIM, self.address), n2k.address_claim(self.name))]

    def _cannot_claim(self) -> tuple[int, bytes]:
        return (n2k.can_id(n2k.ISO_ADDRESS_CLAIM, n2k.NULL_ADDRESS), n2k.address_claim(self.name))

    def _on_claim(self, t_us: int, source: int, other: Name) -> Frames:
        theirs = other.value
        if theirs == self.name.value:
            return []                       # our own claim echoed back
        for a in [a for a, v in self.others.items() if v == theirs]:
            del self.others[a]              # that node moved
        if source != n2k.NULL_ADDRESS:
            self.others[source] = theirs
        if source != self.address or self.state in (ClaimState.IDLE, ClaimState.CANNOT_CLAIM):
            return []
        if self.name.value < theirs:        # we win: defend the address
            return [(n2k.can_id(n2k.ISO_ADDRESS_CLAIM, self.address), n2k.address_claim(self.name))]
        new = self._free_address()
        self.stats["moves"] += 1
        if new is None:
            self._event(t_us, f"address {self.address} lost to NAME {theirs:016X}; no free address: cannot claim")
            self.state = ClaimState.CANNOT_CLAIM
            return [self._cannot_claim()]
        self._event(t_us, f"address {self.address} lost to NAME {theirs:016X}: moving to {new}")
        self.address = new
        return self._claim(t_us)

    def _free_address(self) -> int | None:
        if not self.name.arbitrary_address:
            return None
        n = n2k.MAX_ADDRESS + 1
        for k in range(1, n):
            a = (self.address + k) % n
            if a not in self.others:
                return a
        return None

    # ------------------------------------------------------------------ requests

    def _on_request(self, h: n2k.Header, pgn: int) -> Frames:
        self.stats["requests"] += 1
        if pgn == n2k.ISO_ADDRESS_CLAIM:
            if self.state is ClaimState.CANNOT_CLAIM:
                return [self._cannot_claim()]
            if self.state is ClaimState.IDLE:
                return []
            return [(n2k.can_id(n2k.ISO_ADDRESS_CLAIM, self.address), n2k.address_claim(self.name))]
        if self.state is not ClaimState.CLAIMED:
            return []
        if pgn in CYCLIC_PGNS:
            return [self._data_frame(pgn, self._sid, self._last)]
        if pgn == n2k.HEARTBEAT:
            return [self._heartbeat()]
        if pgn == n2k.PRODUCT_INFO:
            return self._fast(n2k.PRODUCT_INFO, n2k.product_info(self.cfg.product), n2k.BROADCAST)
        if pgn == n2k.PGN_LIST:
            dest = h.source if h.dest == self.address else n2k.BROADCAST
            return (self._fast(n2k.PGN_LIST, n2k.pgn_list(list(TRANSMIT_PGNS), 0), dest)
                    + self._fast(n2k.PGN_LIST, n2k.pgn_list(list(RECEIVE_PGNS), 1), dest))
        if h.dest == self.address:          # addressed to us and not ours to send: NACK
            return [(n2k.can_id(n2k.ISO_ACK, self.address, h.source), n2k.iso_nack(pgn))]
        return []

    # ------------------------------------------------------------------ payloads

    def _data_frame(self, pgn: int, sid: int, sol: Solution | None) -> tuple[int, bytes]:
        valid = sol is not None and sol.att_valid
        if pgn == n2k.ATTITUDE:
            data = (n2k.attitude(sid, sol.heading, sol.pitch, sol.roll) if valid
                    else n2k.attitude(sid, None, None, None))
        elif pgn == n2k.VESSEL_HEADING:
            data = n2k.vessel_heading(sid, sol.heading if valid else None)
        elif pgn == n2k.RATE_OF_TURN:
            rate = sol.heading_rate if valid else None
            data = n2k.rate_of_turn(sid, rate if rate is None or math.isfinite(rate) else None)
        else:
            time_ok = sol is not None and not sol.status & SternStatus.TIME_INVALID
            data = n2k.system_time(sid, sol.tov_us if time_ok else None)
        return (n2k.can_id(pgn, self.address), data)

    def _heartbeat(self) -> tuple[int, bytes]:
        seq = self._heartbeat_seq
        self._heartbeat_seq = (seq + 1) % n2k.SID_MODULO
        return (n2k.can_id(n2k.HEARTBEAT, self.address), n2k.heartbeat(self.cfg.heartbeat_s, seq))

    def _fast(self, pgn: int, payload: bytes, dest: int) -> Frames:
        seq = self._fp_seq.get(pgn, 0)
        self._fp_seq[pgn] = (seq + 1) % fast_packet.SEQUENCE_MODULO
        ident = n2k.can_id(pgn, self.address, dest)
        return [(ident, f) for f in fast_packet.split(payload, seq)]

    def _count(self, frames: Frames) -> Frames:
        self.stats["sent"] += len(frames)
        return frames

    def _event(self, t_us: int, text: str) -> None:
        if len(self.events) < 1000:
            self.events.append((t_us, text))
