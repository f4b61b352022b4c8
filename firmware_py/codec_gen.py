"""Code generation for the codec: signal layouts from cantools Signals, and straight-line Python
packers/unpackers over one ``int.from_bytes`` (cantools' own ``Message.decode`` costs tens of
microseconds per frame; tests prove the generated code agrees with cantools on random frames)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable

_DEG = math.pi / 180.0
FULL_CIRCLE_DEG = 360.0      # wrapping signals (headings) are modulo this

# DBC unit -> factor to SI (the dataclasses' units). dB is converted separately (ratio = 10^(dB/10)).
UNIT_TO_SI: dict[str, float] = {
    "": 1.0, "us": 1.0, "deg": _DEG, "deg/s": _DEG, "deg/h": _DEG / 3600.0, "m/s^2": 1.0,
    "m/s": 1.0, "m": 1.0, "degC": 1.0, "ms": 1e-3, "%": 1e-2, "dB": 1.0,
}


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

    @property
    def si_linear(self) -> tuple[float, float]:
        """(k, o): a float signal's SI value is ``raw * k + o`` (the unpackers' arithmetic)."""
        return self.scale * self.si_factor, self.offset * self.si_factor

    @property
    def range_checked(self) -> bool:
        """Does the DBC's [min|max] narrow the raw range (so the receiver must check it)?"""
        return (self.raw_min, self.raw_max) != self.full_range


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
        if s.range_checked:
            lines.append(f"    if r{i} < {s.raw_min} or r{i} > {s.raw_max}: return None")
        kind = s.kind
        if kind == "bool":
            outs.append(f"r{i} != 0")
        elif kind == "int":
            outs.append(f"r{i}")
        else:
            k, o = s.si_linear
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
