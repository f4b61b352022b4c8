"""Protocol v1 codec: typed data sets <-> E2E-protected CAN frames, with multi-frame set assembly.

Everything is looked up once in ``Codec.__init__`` from the cantools database: for every message a
packer and an unpacker are generated from the cantools ``Signal`` definitions (start bit, length,
sign, scale, offset, [min|max]) as straight-line Python over one ``int.from_bytes``. cantools'
own ``Message.decode`` costs tens of microseconds per frame, too slow for a 100x real-time replay
of ~900 frames/s; tests prove the generated code agrees with cantools on random frames.

Receive pipeline per frame (each failure returns a :class:`Rejection` with a typed reason):
unknown id -> DLC != 8 -> E2E CRC (data ID per message and counter) -> alive counter (repeat is
rejected; a skip is accepted and counted as lost frames) -> DBC [min|max] plausibility ->
set assembly (all frames of a set carry the same counter; a set superseded by a newer counter
before it completed is one INCOMPLETE rejection).

Times of validity are sent modulo 2^bits and unwrapped against ``time_ref_us`` (the last accepted
TOV, or whatever the caller sets, e.g. its clock): the result is the value congruent to the wire
value that is nearest to the reference (within +-2^(bits-1) us).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import cantools

from . import e2e
from .frames import (Diagnostics, ImuSample, Integrity, MasterMode, MasterNav, MasterPosition, Mode,
                     Reject, SternAccuracy, SternOutput, SternStatus)

_DEG = math.pi / 180.0

# DBC unit -> factor to SI (the dataclasses' units). dB is converted separately (ratio = 10^(dB/10)).
UNIT_TO_SI: dict[str, float] = {
    "": 1.0, "us": 1.0, "deg": _DEG, "deg/s": _DEG, "deg/h": _DEG / 3600.0, "m/s^2": 1.0,
    "m/s": 1.0, "m": 1.0, "degC": 1.0, "ms": 1e-3, "%": 1e-2, "dB": 1.0,
}

E2E_SIGNALS = ("E2E_CRC", "E2E_COUNTER")
FRAME_LEN = e2e.FRAME_LEN
DATA_ID_ATTRIBUTE = "E2E_DataID"

# Data signals of every message in the order the unpackers return them (the builders rely on it).
SCHEMA: dict[str, tuple[str, ...]] = {
    "IMU_GYRO": ("GYRO_X", "GYRO_Y", "GYRO_Z"),
    "IMU_ACCEL": ("ACC_X", "ACC_Y", "IMU_TEMP"),
    "IMU_TIME": ("ACC_Z", "IMU_TOV", "IMU_GYRO_SAT", "IMU_ACC_SAT", "IMU_FAULT", "IMU_SAMPLE_CNT"),
    "STERN_ATTITUDE": ("ROLL", "PITCH", "HEADING", "ATT_VALID"),
    "STERN_TIME": ("STERN_TOV", "MODE") + tuple(f"STATUS_{f.name}" for f in SternStatus)
                  + ("RP_INTEGRITY", "HEADING_INTEGRITY"),
    "STERN_RATE": ("RATE_X", "RATE_Y", "RATE_Z"),
    "STERN_ACCURACY": ("ROLL_SIGMA", "PITCH_SIGMA", "HEADING_SIGMA"),
    "MASTER_TIME": ("MASTER_TOV", "MASTER_MODE", "ATT_VALID", "VEL_VALID", "RATE_VALID", "POS_VALID"),
    "MASTER_VEL": ("VEL_E", "VEL_N", "VEL_U"),
    "MASTER_ATT": ("ROLL", "PITCH", "ROLL_PITCH_SIGMA"),
    "MASTER_HEADING": ("HEADING", "HEADING_SIGMA", "VEL_SIGMA"),
    "MASTER_RATE": ("RATE_X", "RATE_Y", "RATE_Z"),
    "MASTER_POS_LAT": ("LATITUDE", "HEIGHT"),
    "MASTER_POS_LON": ("LONGITUDE", "POS_SIGMA"),
    "DIAG_GYRO_BIAS": ("GYRO_BIAS_X", "GYRO_BIAS_Y", "GYRO_BIAS_Z"),
    "DIAG_ACCEL_BIAS": ("ACC_BIAS_X", "ACC_BIAS_Y", "ACC_BIAS_Z"),
    "DIAG_LEVER_ARM": ("LEVER_ARM_X", "LEVER_ARM_Y", "LEVER_ARM_Z"),
    "DIAG_MOUNTING": ("MOUNT_ROLL", "MOUNT_PITCH", "MOUNT_HEADING"),
    "DIAG_INNOVATION": ("NIS_VEL", "NIS_ATT", "R_RATIO_VEL_DB", "R_RATIO_ATT_DB", "REJECTED_UPDATES"),
    "DIAG_HEALTH": ("OVERRUNS", "LATE_TICKS", "LOOP_LOAD", "MAX_TICK_TIME", "TIME_DELAY"),
    "DIAG_FRAME_ERRORS_A": ("ERR_UNKNOWN_ID", "ERR_DLC", "ERR_CRC", "ERR_COUNTER", "ERR_RANGE"),
    "DIAG_FRAME_ERRORS_B": ("ERR_INCOMPLETE", "ERR_STALE", "ERR_TIME", "ERR_LOST"),
}

# Data sets: frames sent together once per epoch with one alive counter value (the set tag).
SETS: dict[str, tuple[str, ...]] = {
    "IMU": ("IMU_GYRO", "IMU_ACCEL", "IMU_TIME"),
    "MASTER": ("MASTER_TIME", "MASTER_VEL", "MASTER_ATT", "MASTER_HEADING", "MASTER_RATE"),
    "MASTER_POS": ("MASTER_POS_LAT", "MASTER_POS_LON"),
    "STERN_OUTPUT": ("STERN_ATTITUDE", "STERN_TIME", "STERN_RATE"),
    "STERN_ACCURACY": ("STERN_ACCURACY",),
    "DIAG": ("DIAG_GYRO_BIAS", "DIAG_ACCEL_BIAS", "DIAG_LEVER_ARM", "DIAG_MOUNTING",
             "DIAG_INNOVATION", "DIAG_HEALTH", "DIAG_FRAME_ERRORS_A", "DIAG_FRAME_ERRORS_B"),
}
INBOUND_SETS = ("IMU", "MASTER", "MASTER_POS")
OUTBOUND_SETS = ("STERN_OUTPUT", "STERN_ACCURACY", "DIAG")

# Signals whose encoder wraps instead of saturating: headings are modulo 360 deg.
WRAPPING = frozenset({("STERN_ATTITUDE", "HEADING"), ("MASTER_HEADING", "HEADING")})
FULL_CIRCLE_DEG = 360.0

ERRORS_A = (Reject.UNKNOWN_ID, Reject.DLC, Reject.CRC, Reject.COUNTER, Reject.RANGE)
ERRORS_B = (Reject.INCOMPLETE, Reject.STALE, Reject.TIME)

_CRC_TABLE = e2e.CRC8_H2F_TABLE
_MODES = tuple(Mode)
_MASTER_MODES = tuple(MasterMode)
_INTEGRITY = tuple(Integrity)
_STATUS_SHIFTS = tuple(range(len(SternStatus)))     # STATUS_* signal i is SternStatus bit i
_STATUS_BITS: dict[int, tuple[int, ...]] = {}        # status word -> its STATUS_* signal values


def load_database(path: str | None = None) -> cantools.database.Database:
    """Load a protocol DBC (default: protocol v1 shipped in ``dbc/``) strictly."""
    if path is None:
        from dbc import path as dbc_path
        path = dbc_path()
    return cantools.database.load_file(path, strict=True)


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


# --------------------------------------------------------------------------- signal layouts

@dataclass(frozen=True, slots=True)
class SignalLayout:
    """One signal as the generated code needs it (from a cantools Signal)."""
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    raw_min: int            # plausibility range in raw counts (from DBC [min|max])
    raw_max: int
    unit: str
    choices: dict[int, str] | None

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    @property
    def full_range(self) -> tuple[int, int]:
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, self.mask

    @property
    def kind(self) -> str:
        """bool (1-bit), int (unscaled counts, enums, us) or float (scaled; SI on the typed side)."""
        if self.length == 1:
            return "bool"
        if self.scale == 1 and self.offset == 0 and self.unit in ("", "us"):
            return "int"
        return "float"

    @property
    def si_factor(self) -> float:
        try:
            return UNIT_TO_SI[self.unit]
        except KeyError:
            raise ValueError(f"signal {self.name}: unit {self.unit!r} has no SI conversion") from None


def _raw_limit(phys: float, scale: float, offset: float, up: bool) -> int:
    x = (phys - offset) / scale
    r = round(x)
    if abs(x - r) < 1e-6:       # min/max printed at a whole LSB: take it exactly
        return int(r)
    return int(math.floor(x) if up else math.ceil(x))


def signal_layout(sig) -> SignalLayout:
    """Layout of a cantools Signal (little-endian only, as protocol v1 uses)."""
    if sig.byte_order != "little_endian":
        raise ValueError(f"signal {sig.name}: only Intel (little-endian) signals are supported")
    scale = float(sig.scale)
    offset = float(sig.offset)
    signed = bool(sig.is_signed)
    lo_full = -(1 << (sig.length - 1)) if signed else 0
    hi_full = (1 << (sig.length - 1)) - 1 if signed else (1 << sig.length) - 1
    raw_min = lo_full if sig.minimum is None else max(lo_full, _raw_limit(float(sig.minimum), scale, offset, up=False))
    raw_max = hi_full if sig.maximum is None else min(hi_full, _raw_limit(float(sig.maximum), scale, offset, up=True))
    choices = {int(k): str(n) for k, n in sig.choices.items()} if sig.choices else None
    return SignalLayout(sig.name, sig.start, sig.length, signed, scale, offset,
                        float(raw_min * scale + offset) if sig.minimum is None else float(sig.minimum),
                        float(raw_max * scale + offset) if sig.maximum is None else float(sig.maximum),
                        raw_min, raw_max, sig.unit or "", choices)


# --------------------------------------------------------------------------- code generation

def _extract_expr(s: SignalLayout) -> str:
    expr = f"((v >> {s.start}) & {s.mask:#x})" if s.start else f"(v & {s.mask:#x})"
    if s.signed:
        sb = 1 << (s.length - 1)
        expr = f"(({expr} ^ {sb:#x}) - {sb:#x})"
    return expr


def _compile(name: str, src: str) -> Callable:
    scope: dict[str, Any] = {}
    exec(compile(src, f"<codec:{name}>", "exec"), {"round": round, "int": int}, scope)
    return scope[name]


def make_unpacker(layouts: Iterable[SignalLayout], fname: str = "unpack") -> Callable[[int], tuple | None]:
    """``f(v) -> tuple`` of typed values (SI floats, ints, bools) in the given order, or ``None``
    if any signal is outside its [min|max]; ``v`` is the frame as a little-endian integer."""
    lines = [f"def {fname}(v):"]
    outs = []
    for i, s in enumerate(layouts):
        lines.append(f"    r{i} = {_extract_expr(s)}")
        if (s.raw_min, s.raw_max) != s.full_range:
            lines.append(f"    if r{i} < {s.raw_min} or r{i} > {s.raw_max}: return None")
        kind = s.kind
        if kind == "bool":
            outs.append(f"r{i} != 0")
        elif kind == "int":
            outs.append(f"r{i}")
        else:
            k = s.scale * s.si_factor
            o = s.offset * s.si_factor
            outs.append(f"r{i} * {k!r}" + (f" + {o!r}" if o else ""))
    lines.append("    return (" + ", ".join(outs) + ("," if len(outs) == 1 else "") + ")")
    return _compile(fname, "\n".join(lines) + "\n")


def make_physical_unpacker(layouts: Iterable[SignalLayout], fname: str = "unpack_phys") -> Callable[[int], tuple]:
    """``f(v) -> tuple`` of DBC physical values (raw*scale+offset; ints when unscaled), no checks."""
    lines = [f"def {fname}(v):"]
    outs = []
    for i, s in enumerate(layouts):
        lines.append(f"    r{i} = {_extract_expr(s)}")
        if s.scale == 1 and s.offset == 0:
            outs.append(f"r{i}")
        else:
            outs.append(f"r{i} * {s.scale!r}" + (f" + {s.offset!r}" if s.offset else ""))
    lines.append("    return (" + ", ".join(outs) + ("," if len(outs) == 1 else "") + ")")
    return _compile(fname, "\n".join(lines) + "\n")


def make_packer(layouts: Iterable[SignalLayout], wrap: Iterable[str] = (), fname: str = "pack") -> Callable[..., int]:
    """``f(*values) -> int`` packing typed values (SI floats, ints, bools) in the given order.

    Floats are rounded to the nearest LSB and saturate at the DBC [min|max] (so an encoded frame
    always passes the receiver's plausibility check), except signals named in ``wrap``, which wrap
    modulo 360 deg. Ints and bools (counters, times of validity, enums, flags) are taken modulo
    2^length. NaN raises ValueError (from ``round``)."""
    layouts = list(layouts)
    wrap = set(wrap)
    args = [f"a{i}" for i in range(len(layouts))]
    lines = [f"def {fname}({', '.join(args)}):", "    v = 0"]
    for i, s in enumerate(layouts):
        kind = s.kind
        if kind in ("bool", "int"):
            lines.append(f"    v |= (int(a{i}) & {s.mask:#x}) << {s.start}")
            continue
        k = 1.0 / (s.scale * s.si_factor)
        o = s.offset / s.scale
        lines.append(f"    r = round(a{i} * {k!r}" + (f" - {o!r}" if o else "") + ")")
        if s.name in wrap:
            modulus = round(FULL_CIRCLE_DEG / s.scale)
            lines.append(f"    r %= {modulus}")
        else:
            lines.append(f"    if r < {s.raw_min}: r = {s.raw_min}")
            lines.append(f"    elif r > {s.raw_max}: r = {s.raw_max}")
        lines.append(f"    v |= (r & {s.mask:#x}) << {s.start}")
    lines.append("    return v")
    return _compile(fname, "\n".join(lines) + "\n")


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

    def __init__(self, db: cantools.database.Database, id_overrides: dict[str, int] | None = None):
        self.db = db
        self.messages = {name: db.get_message_by_name(name) for name in SCHEMA}
        overrides = dict(id_overrides or {})
        unknown = set(overrides) - set(SCHEMA)
        if unknown:
            raise ValueError(f"id_overrides: unknown messages {sorted(unknown)}")
        self.ids: dict[str, int] = {n: overrides.get(n, m.frame_id) for n, m in self.messages.items()}
        for n, i in self.ids.items():
            if not 0 <= i <= 0x7FF:
                raise ValueError(f"{n}: CAN id {i:#x} is not an 11-bit id")
        if len(set(self.ids.values())) != len(self.ids):
            raise ValueError(f"CAN ids are not unique: {self.ids}")
        self.data_id_base: dict[str, int] = {}
        for n, m in self.messages.items():
            if m.length != FRAME_LEN:
                raise ValueError(f"{n}: DLC {m.length}, protocol v1 frames are 8 bytes")
            self.data_id_base[n] = int(m.dbc.attributes[DATA_ID_ATTRIBUTE].value)
        if len(set(self.data_id_base.values())) != len(self.data_id_base):
            raise ValueError("E2E data IDs are not unique per message")

        self.layouts: dict[str, dict[str, SignalLayout]] = {
            n: {s.name: signal_layout(s) for s in m.signals} for n, m in self.messages.items()}
        for n, names in SCHEMA.items():
            missing = set(names + E2E_SIGNALS) - set(self.layouts[n])
            if missing:
                raise ValueError(f"{n}: DBC lacks signals {sorted(missing)}")

        self.time_ref_us: int | None = None
        self.stats = CodecStats({n: 0 for n in SCHEMA})
        builders = {"IMU": self._build_imu, "MASTER": self._build_master, "MASTER_POS": self._build_position,
                    "STERN_OUTPUT": self._build_output, "STERN_ACCURACY": self._build_accuracy,
                    "DIAG": self._build_diagnostics}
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
                all_layouts = tuple(self.layouts[n][s.name] for s in self.messages[n].signals)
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
        g, a = s.gyro, s.accel
        return self._frames("IMU", (
            g,
            (a[0], a[1], s.temp_c),
            (a[2], s.tov_us, s.gyro_sat, s.accel_sat, s.fault, s.sample_count)))

    def encode_master(self, m: MasterNav) -> list[tuple[int, bytes]]:
        return self._frames("MASTER", (
            (m.tov_us, m.mode, m.att_valid, m.vel_valid, m.rate_valid, m.pos_valid),
            m.vel_enu,
            (m.roll, m.pitch, m.roll_pitch_sigma),
            (m.heading, m.heading_sigma, m.vel_sigma),
            m.rate_body))

    def encode_position(self, p: MasterPosition) -> list[tuple[int, bytes]]:
        return self._frames("MASTER_POS", ((p.lat, p.height), (p.lon, p.pos_sigma)))

    def encode_output(self, o: SternOutput) -> list[tuple[int, bytes]]:
        st = int(o.status)
        bits = _STATUS_BITS.get(st)
        if bits is None:            # few distinct status words occur: split each once
            bits = _STATUS_BITS[st] = tuple((st >> i) & 1 for i in _STATUS_SHIFTS)
        return self._frames("STERN_OUTPUT", (
            (o.roll, o.pitch, o.heading, o.att_valid),
            (o.tov_us, o.mode) + bits + (o.rp_integrity, o.heading_integrity),
            o.rate_body))

    def encode_accuracy(self, a: SternAccuracy) -> list[tuple[int, bytes]]:
        return self._frames("STERN_ACCURACY", ((a.roll_sigma, a.pitch_sigma, a.heading_sigma),))

    def encode_diagnostics(self, d: Diagnostics) -> list[tuple[int, bytes]]:
        err = d.frame_errors
        return self._frames("DIAG", (
            d.gyro_bias, d.accel_bias, d.lever_arm, d.mounting,
            (d.nis_vel, d.nis_att, _ratio_db(d.r_ratio_vel), _ratio_db(d.r_ratio_att), d.rejected_updates),
            (d.overruns, d.late_ticks, d.loop_load, d.max_tick_time, d.time_delay),
            tuple(err.get(r, 0) for r in ERRORS_A),
            tuple(err.get(r, 0) for r in ERRORS_B) + (d.lost_frames,)))

    def encode_signals(self, name: str, signals: dict[str, float], counter: int | None = None) -> tuple[int, bytes]:
        """Encode one message from DBC physical values through cantools, without range checks
        (test and fault-injection path; E2E_* are filled in, missing signals are 0). ``counter`` defaults to the set's
        next transmit counter (which is then advanced)."""
        msg = self.messages[name]
        if counter is None:
            set_name = self._set_of(name)
            counter = self._tx_counter[set_name]
            self._tx_counter[set_name] = (counter + 1) & e2e.COUNTER_MASK
        full = {s.name: 0 for s in msg.signals}     # unnamed signals are sent as 0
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
    def decode(self, can_id: int, data: bytes) -> object | None | Rejection:
        """A completed data set, ``None`` (frame accepted, set not complete), or a Rejection."""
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

    # builders: parts are the unpackers' tuples in SCHEMA order
    def _build_imu(self, p: list) -> ImuSample:
        ax, ay, temp = p[1]
        az, tov, gsat, asat, fault, cnt = p[2]
        return ImuSample(self._unwrap(tov, self._bits_imu), p[0], (ax, ay, az), temp, gsat, asat, fault, cnt)

    def _build_master(self, p: list) -> MasterNav:
        tov, mode, att_v, vel_v, rate_v, pos_v = p[0]
        roll, pitch, rp_sigma = p[2]
        heading, h_sigma, v_sigma = p[3]
        return MasterNav(self._unwrap(tov, self._bits_master), p[1], roll, pitch, heading, p[4],
                         _MASTER_MODES[mode], att_v, vel_v, rate_v, pos_v, rp_sigma, h_sigma, v_sigma)

    def _build_position(self, p: list) -> MasterPosition:
        lat, height = p[0]
        lon, sigma = p[1]
        return MasterPosition(lat, lon, height, sigma)

    def _build_output(self, p: list) -> SternOutput:
        roll, pitch, heading, valid = p[0]
        t = p[1]
        status = 0
        for i, bit in enumerate(t[2:-2]):
            if bit:
                status |= 1 << i
        return SternOutput(self._unwrap(t[0], self._bits_stern), roll, pitch, heading, p[2],
                           _MODES[t[1]], SternStatus(status), valid, _INTEGRITY[t[-2]], _INTEGRITY[t[-1]])

    def _build_accuracy(self, p: list) -> SternAccuracy:
        return SternAccuracy(*p[0])

    def _build_diagnostics(self, p: list) -> Diagnostics:
        nis_v, nis_a, rv_db, ra_db, rejected = p[4]
        overruns, late, load, max_tick, delay = p[5]
        errors = dict(zip(ERRORS_A, p[6]))
        errors.update(zip(ERRORS_B, p[7][:3]))
        return Diagnostics(p[0], p[1], p[2], p[3], nis_v, nis_a, 10.0 ** (rv_db / 10.0), 10.0 ** (ra_db / 10.0),
                           rejected, overruns, late, load, max_tick, delay, errors, p[7][3])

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
