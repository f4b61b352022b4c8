"""Protocol v1 codec: typed data sets <-> E2E-protected CAN frames, with multi-frame set assembly.

The data sets are specified by signal name in :mod:`firmware_py.set_specs` (encoders and
builders generated from it). Everything is looked up once in ``Codec.__init__`` from the cantools database: for every message a
packer and an unpacker are generated from the cantools ``Signal`` definitions (start bit, length,
sign, scale, offset, [min|max]) as straight-line Python over one ``int.from_bytes``. cantools'
own ``Message.decode`` costs tens of microseconds per frame, too slow for a 100x real-time replay
of ~900 frames/s; tests prove the generated code agrees with cantools on random frames.

Receive pipeline per frame (each failure returns a :class:`Rejection` with a typed reason):
unknown id -> DLC != 8 -> E2E CRC (data ID per message and counter) -> alive counter (repeat is
rejected; a skip is accepted and counted as lost frames) -> DBC [min|max] plausibility ->
set assembly (all frames of a set carry the same counter; a set superseded by a newer counter
before it completed is one INCOMPLETE rejection).

Times of validity are sent modulo 2^bits and unwrapped against a reference time: the caller's
(``decode(..., time_ref_us=t)``: the firmware passes its ship time, the receiver its clock, so
the time base has one owner), or, when none is given, the last accepted TOV (``time_ref_us``).
The result is the value congruent to the wire value that is nearest to the reference (within
+-2^(bits-1) us).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from types import MethodType
from typing import TYPE_CHECKING, Any, Callable

from . import e2e
from .codec_gen import (FULL_CIRCLE_DEG, UNIT_TO_SI, SignalLayout, make_packer, make_physical_unpacker,  # noqa: F401
                        make_unpacker, signal_layout)
from .frames import Diagnostics, DiagSigma, ImuSample, MasterNav, MasterPosition, Reject, SternAccuracy, SternOutput
# SCHEMA (each message's data signals, in the generated code's order) and SETS come from the
# signal-name-keyed set specifications
from .set_specs import ERRORS_A, ERRORS_B, SCHEMA, SETS, compile_sets  # noqa: F401 (re-exported)

E2E_SIGNALS = ("E2E_CRC", "E2E_COUNTER")
FRAME_LEN = e2e.FRAME_LEN
DATA_ID_ATTRIBUTE = "E2E_DataID"

INBOUND_SETS = ("IMU", "MASTER", "MASTER_POS")
OUTBOUND_SETS = ("STERN_OUTPUT", "STERN_ACCURACY", "DIAG", "DIAG_SIGMA")

# Signals whose encoder wraps instead of saturating: headings are modulo 360 deg (codec_gen).
WRAPPING = frozenset({("STERN_ATTITUDE", "HEADING"), ("MASTER_HEADING", "HEADING")})

_CRC_TABLE = e2e.CRC8_H2F_TABLE

if TYPE_CHECKING:
    import cantools


def load_database(path: str | None = None) -> "cantools.database.Database":
    """Load a protocol DBC (default: protocol v1 shipped in ``dbc/``) strictly."""
    import cantools     # here: ~0.1 s to import, and a codec built from a DbcSummary needs none

    if path is None:
        from dbc import path as dbc_path
        path = dbc_path()
    db = cantools.database.load_file(path, strict=True)
    if not isinstance(db, cantools.database.can.Database):
        raise ValueError(f"{path}: not a CAN database")
    return db


@dataclass(frozen=True, slots=True)
class MessageSummary:
    """What the codec takes from one DBC message (its signals in DBC order)."""
    frame_id: int
    length: int
    data_id: int | None                 # the E2E_DataID attribute
    signals: tuple[SignalLayout, ...]


@dataclass(frozen=True, slots=True)
class DbcSummary:
    """Everything the codec reads from the DBC, for the protocol's messages, as plain data: a
    codec built from it is the one built from the database (``drivers.codec_cache`` stores it
    keyed by the DBC's content so a replay need not import cantools)."""
    path: str | None                    # the DBC it came from (None: the shipped protocol v1)
    messages: dict[str, MessageSummary]

    @classmethod
    def of(cls, db: "cantools.database.Database", path: str | None = None) -> "DbcSummary":
        out = {}
        for name in SCHEMA:
            m = db.get_message_by_name(name)
            attr = m.dbc.attributes.get(DATA_ID_ATTRIBUTE) if m.dbc is not None else None
            out[name] = MessageSummary(int(m.frame_id), int(m.length),
                                       None if attr is None else int(attr.value),
                                       tuple(signal_layout(sg) for sg in m.signals))
        return cls(path, out)

    def to_json(self) -> dict:
        return {"path": self.path, "messages": {
            n: {"frame_id": m.frame_id, "length": m.length, "data_id": m.data_id,
                "signals": [asdict(sg) for sg in m.signals]} for n, m in self.messages.items()}}

    @classmethod
    def from_json(cls, d: dict) -> "DbcSummary":
        def layout(sd: dict) -> SignalLayout:
            ch = sd["choices"]
            return SignalLayout(**{**sd, "choices": None if ch is None else {int(k): v for k, v in ch.items()}})
        return cls(d["path"], {n: MessageSummary(m["frame_id"], m["length"], m["data_id"],
                                                 tuple(layout(sd) for sd in m["signals"]))
                               for n, m in d["messages"].items()})


@dataclass(slots=True)
class Rejection:
    """A rejected frame (or abandoned set): the loop counts ``reason``."""
    reason: Reject
    can_id: int
    detail: str


@dataclass(slots=True)
class CodecStats:
    lost_frames: dict[str, int] = field(default_factory=dict)   # per message, from counter skips

    @property
    def lost_total(self) -> int:
        return sum(self.lost_frames.values())


# --------------------------------------------------------------------------- receive state

class _RxSet:
    __slots__ = ("name", "parts", "counter", "have", "full", "build")

    def __init__(self, name: str, n: int, build: Callable[[list], object]):
        self.name = name
        self.parts: list = [None] * n
        self.counter = -1           # counter of the set being assembled, -1: none
        self.have = 0               # bit i: frame i of the set received
        self.full = (1 << n) - 1
        self.build = build


class _RxMessage:
    __slots__ = ("name", "can_id", "base", "last_counter", "unpack", "rx_set", "bit", "index", "layouts")

    def __init__(self, name, can_id, base, unpack, rx_set, index, layouts):
        self.name = name
        self.can_id = can_id
        self.base = base
        self.last_counter = -1
        self.unpack = unpack
        self.rx_set = rx_set
        self.index = index
        self.bit = 1 << index
        self.layouts = layouts


class _TxMessage:
    __slots__ = ("name", "can_id", "base", "pack")

    def __init__(self, name, can_id, base, pack):
        self.name = name
        self.can_id = can_id
        self.base = base
        self.pack = pack


# --------------------------------------------------------------------------- codec

class Codec:
    """Encode/decode protocol v1 data sets. One instance per node; not thread-safe."""

    def __init__(self, db: "cantools.database.Database | DbcSummary", id_overrides: dict[str, int] | None = None):
        """``db``: the loaded DBC, or its :class:`DbcSummary` (then the cantools database is
        loaded only if :attr:`db` / :attr:`messages` is asked for)."""
        if isinstance(db, DbcSummary):
            summary, self._db = db, None
        else:
            summary, self._db = DbcSummary.of(db), db
        self._summary = summary
        self._messages: dict | None = None
        missing_msgs = set(SCHEMA) - set(summary.messages)
        if missing_msgs:
            raise ValueError(f"DBC lacks messages {sorted(missing_msgs)}")
        msgs = summary.messages
        overrides = dict(id_overrides or {})
        unknown = set(overrides) - set(SCHEMA)
        if unknown:
            raise ValueError(f"id_overrides: unknown messages {sorted(unknown)}")
        self.ids: dict[str, int] = {n: overrides.get(n, msgs[n].frame_id) for n in SCHEMA}
        for n, i in self.ids.items():
            if not 0 <= i <= 0x7FF:
                raise ValueError(f"{n}: CAN id {i:#x} is not an 11-bit id")
        if len(set(self.ids.values())) != len(self.ids):
            raise ValueError(f"CAN ids are not unique: {self.ids}")
        self.data_id_base: dict[str, int] = {}
        for n in SCHEMA:
            m = msgs[n]
            if m.length != FRAME_LEN:
                raise ValueError(f"{n}: DLC {m.length}, protocol v1 frames are 8 bytes")
            if m.data_id is None:
                raise KeyError(DATA_ID_ATTRIBUTE)
            self.data_id_base[n] = m.data_id
        if len(set(self.data_id_base.values())) != len(self.data_id_base):
            raise ValueError("E2E data IDs are not unique per message")

        self.layouts: dict[str, dict[str, SignalLayout]] = {
            n: {sg.name: sg for sg in msgs[n].signals} for n in SCHEMA}
        for n, names in SCHEMA.items():
            missing = set(names + E2E_SIGNALS) - set(self.layouts[n])
            if missing:
                raise ValueError(f"{n}: DBC lacks signals {sorted(missing)}")

        self.time_ref_us: int | None = None
        self.stats = CodecStats({n: 0 for n in SCHEMA})
        builders = {n: MethodType(f, self) for n, f in _BUILDERS.items()}
        self._rx: dict[int, _RxMessage] = {}
        self._tx: dict[str, _TxMessage] = {}
        self._phys: dict[int, tuple[str, tuple[SignalLayout, ...], Callable]] = {}
        for set_name, members in SETS.items():
            rx_set = _RxSet(set_name, len(members), builders[set_name])
            for index, n in enumerate(members):
                ordered = [self.layouts[n][s] for s in SCHEMA[n]]
                fn = n.lower()
                unpack = make_unpacker(ordered, f"unpack_{fn}")
                wrap = [s for (m, s) in WRAPPING if m == n]
                pack = make_packer(ordered, wrap, f"pack_{fn}")
                can_id = self.ids[n]
                self._rx[can_id] = _RxMessage(n, can_id, self.data_id_base[n], unpack, rx_set, index, ordered)
                self._tx[n] = _TxMessage(n, can_id, self.data_id_base[n], pack)
                all_layouts = msgs[n].signals
                self._phys[can_id] = (n, all_layouts, make_physical_unpacker(all_layouts, f"phys_{fn}"))
        self._tx_counter = {s: 0 for s in SETS}
        self._set_tx = {s: tuple(self._tx[n] for n in members) for s, members in SETS.items()}
        self._rx_sets = {s: self._rx[self.ids[SETS[s][0]]].rx_set for s in SETS}
        # TOV widths on the wire (modulo 2^bits), from the DBC
        self._bits_imu = self.layouts["IMU_TIME"]["IMU_TOV"].length
        self._bits_master = self.layouts["MASTER_TIME"]["MASTER_TOV"].length
        self._bits_stern = self.layouts["STERN_TIME"]["STERN_TOV"].length

    @classmethod
    def from_file(cls, path: str | None = None, id_overrides: dict[str, int] | None = None) -> "Codec":
        return cls(load_database(path), id_overrides)

    @property
    def db(self) -> "cantools.database.Database":
        """The cantools database (loaded on first use when the codec was built from a summary)."""
        if self._db is None:
            self._db = load_database(self._summary.path)
        return self._db

    @property
    def messages(self) -> dict:
        """cantools ``Message`` per protocol message (test, fault-injection and log-tool paths)."""
        if self._messages is None:
            self._messages = {name: self.db.get_message_by_name(name) for name in SCHEMA}
        return self._messages

    @property
    def summary(self) -> DbcSummary:
        return self._summary

    # ------------------------------------------------------------------ ids
    def inbound_ids(self) -> list[int]:
        """IDs the stern firmware listens to (IMU set, master sets)."""
        return [self.ids[n] for s in INBOUND_SETS for n in SETS[s]]

    def outbound_ids(self) -> list[int]:
        """IDs the stern firmware sends (STERN_*, DIAG_*)."""
        return [self.ids[n] for s in OUTBOUND_SETS for n in SETS[s]]

    def name_of(self, can_id: int) -> str | None:
        rx = self._rx.get(can_id)
        return rx.name if rx is not None else None

    # ------------------------------------------------------------------ encoding
    def _frames(self, set_name: str, values: tuple[tuple, ...]) -> list[tuple[int, bytes]]:
        c = self._tx_counter[set_name]
        self._tx_counter[set_name] = (c + 1) & e2e.COUNTER_MASK
        out = []
        t = _CRC_TABLE
        counter_bits = c << 8
        for tx, vals in zip(self._set_tx[set_name], values):
            v = tx.pack(*vals) | counter_bits
            # e2e.frame_crc inlined (every outbound frame)
            _, b1, b2, b3, b4, b5, b6, b7 = v.to_bytes(FRAME_LEN, "little")
            crc = t[t[t[t[t[t[t[t[0xFF ^ b1] ^ b2] ^ b3] ^ b4] ^ b5] ^ b6] ^ b7]
                    ^ ((tx.base + 16 * (b1 & 0x0F)) & 0xFF)] ^ 0xFF
            out.append((tx.can_id, (v | crc).to_bytes(FRAME_LEN, "little")))
        return out

    def encode_imu(self, s: ImuSample) -> list[tuple[int, bytes]]:
        return self._frames("IMU", _ENCODERS["IMU"](s))

    def encode_master(self, m: MasterNav) -> list[tuple[int, bytes]]:
        return self._frames("MASTER", _ENCODERS["MASTER"](m))

    def encode_position(self, p: MasterPosition) -> list[tuple[int, bytes]]:
        return self._frames("MASTER_POS", _ENCODERS["MASTER_POS"](p))

    def encode_output(self, o: SternOutput) -> list[tuple[int, bytes]]:
        return self._frames("STERN_OUTPUT", _ENCODERS["STERN_OUTPUT"](o))

    def encode_accuracy(self, a: SternAccuracy) -> list[tuple[int, bytes]]:
        return self._frames("STERN_ACCURACY", _ENCODERS["STERN_ACCURACY"](a))

    def encode_diagnostics(self, d: Diagnostics) -> list[tuple[int, bytes]]:
        return self._frames("DIAG", _ENCODERS["DIAG"](d))

    def encode_diag_sigma(self, d: DiagSigma) -> list[tuple[int, bytes]]:
        """The v1.1 DIAG_SIGMA set (sigmas of the estimates, observability)."""
        return self._frames("DIAG_SIGMA", _ENCODERS["DIAG_SIGMA"](d))

    def encode_signals(self, name: str, signals: dict[str, float], counter: int | None = None) -> tuple[int, bytes]:
        """Encode one message from DBC physical values through cantools, without range checks
        (test and fault-injection path; E2E_* are filled in, missing signals are 0). ``counter`` defaults to the set's
        next transmit counter (which is then advanced)."""
        msg = self.messages[name]
        if counter is None:
            set_name = self._set_of(name)
            counter = self._tx_counter[set_name]
            self._tx_counter[set_name] = (counter + 1) & e2e.COUNTER_MASK
        full: dict[str, float] = {s.name: 0 for s in msg.signals}     # unnamed signals are sent as 0
        full.update(signals)
        full["E2E_CRC"] = 0
        full["E2E_COUNTER"] = counter & e2e.COUNTER_MASK
        data = msg.encode(full, scaling=True, padding=False, strict=False)
        return self.ids[name], e2e.apply(data, self.data_id_base[name], counter)

    def _set_of(self, name: str) -> str:
        for s, members in SETS.items():
            if name in members:
                return s
        raise KeyError(name)

    # ------------------------------------------------------------------ decoding
    def decode(self, can_id: int, data: bytes, time_ref_us: int | None = None) -> object | None | Rejection:
        """A completed data set, ``None`` (frame accepted, set not complete), or a Rejection.

        ``time_ref_us``: the reference a completed set's time of validity is unwrapped against
        (default: the last accepted one)."""
        if time_ref_us is not None:
            self.time_ref_us = time_ref_us
        rx = self._rx.get(can_id)
        if rx is None:
            return Rejection(Reject.UNKNOWN_ID, can_id, "id not in protocol")
        if len(data) != FRAME_LEN:
            return Rejection(Reject.DLC, can_id, f"{rx.name}: DLC {len(data)}, expected {FRAME_LEN}")
        # e2e.frame_crc inlined (hot path)
        b0, b1, b2, b3, b4, b5, b6, b7 = data
        t = _CRC_TABLE
        c = b1 & 0x0F
        crc = t[t[t[t[t[t[t[t[0xFF ^ b1] ^ b2] ^ b3] ^ b4] ^ b5] ^ b6] ^ b7] ^ ((rx.base + 16 * c) & 0xFF)] ^ 0xFF
        if b0 != crc:
            return Rejection(Reject.CRC, can_id, f"{rx.name}: E2E CRC mismatch")
        last = rx.last_counter
        if last >= 0:
            d = (c - last) & 0x0F
            if d == 0:
                return Rejection(Reject.COUNTER, can_id, f"{rx.name}: repeated alive counter {c}")
            if d != 1:
                self.stats.lost_frames[rx.name] += d - 1
        rx.last_counter = c
        vals = rx.unpack(int.from_bytes(data, "little"))
        if vals is None:
            return Rejection(Reject.RANGE, can_id, self._range_detail(rx, data))
        st = rx.rx_set
        abandoned = False
        if st.counter != c:
            abandoned = st.have != 0
            st.counter = c
            st.have = 0
        st.parts[rx.index] = vals
        st.have |= rx.bit
        if st.have == st.full:
            st.have = 0
            st.counter = -1
            return st.build(st.parts)
        if abandoned:
            return Rejection(Reject.INCOMPLETE, can_id, f"set {st.name}: superseded by counter {c} before complete")
        return None

    def reset_rx(self) -> None:
        """Forget counters and partial sets (e.g. after a bus-off or a gap in a replay)."""
        for rx in self._rx.values():
            rx.last_counter = -1
        for st in self._rx_sets.values():
            st.counter = -1
            st.have = 0

    def _range_detail(self, rx: _RxMessage, data: bytes) -> str:
        v = int.from_bytes(data, "little")
        for s in rx.layouts:
            r = (v >> s.start) & s.mask
            if s.signed and r >> (s.length - 1):
                r -= 1 << s.length
            if not s.raw_min <= r <= s.raw_max:
                return (f"{rx.name}.{s.name} = {r * s.scale + s.offset:g} {s.unit} outside "
                        f"[{s.minimum:g}|{s.maximum:g}]")
        return f"{rx.name}: out of range"

    def _unwrap(self, wire: int, bits: int) -> int:
        ref = self.time_ref_us
        if ref is None:
            t = wire
        else:
            half = 1 << (bits - 1)
            t = ref + ((wire - ref + half) & ((1 << bits) - 1)) - half
        self.time_ref_us = t
        return t

    # ------------------------------------------------------------------ generic (log decoder)
    def decode_signals(self, can_id: int, data: bytes, choices: bool = False) -> dict[str, Any] | None:
        """All signals of a frame in DBC physical units (like cantools ``decode``), no E2E or range
        checks; ``None`` if the id is unknown or the length is wrong. With ``choices`` enum
        values are given by name where the DBC has a value table."""
        entry = self._phys.get(can_id)
        if entry is None or len(data) != FRAME_LEN:
            return None
        _, layouts, unpack = entry
        vals = unpack(int.from_bytes(data, "little"))
        out = dict(zip((s.name for s in layouts), vals))
        if choices:
            for s in layouts:
                if s.choices and out[s.name] in s.choices:
                    out[s.name] = s.choices[out[s.name]]
        return out

    def check_e2e(self, can_id: int, data: bytes) -> bool:
        """CRC check only (no counter state), for log tools."""
        rx = self._rx.get(can_id)
        return rx is not None and e2e.check(data, rx.base)


def _ratio_db(ratio: float) -> float:
    """Linear ratio -> dB for the wire; non-positive ratios saturate at the lowest code."""
    if ratio <= 0.0:
        return -1e9     # saturates at the packer's lowest code
    return 10.0 * math.log10(ratio)


# generated from firmware_py/set_specs.py (after _ratio_db, which the DIAG encoder uses)
_ENCODERS, _BUILDERS = compile_sets(_ratio_db)
