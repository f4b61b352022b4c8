"""Dataclass <-> TOML for scenario files (stdlib ``tomllib`` reads; this small writer writes).

Supports what scenarios use: nested dataclasses (tables), lists of dataclasses (arrays of
tables), tuples/lists of numbers, str, bool, int, float.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
import typing

from firmware_py.config import SCALAR_EXPECTED, coerce_scalar


def _scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"TOML cannot hold {v!r}")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _is_table(v) -> bool:
    return dataclasses.is_dataclass(v) and not isinstance(v, type)


def _is_table_list(v) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(_is_table(x) for x in v)


def _emit(obj, prefix: str, lines: list[str]) -> None:
    items = [(f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj)]
    for name, v in items:
        if v is None or _is_table(v) or _is_table_list(v):
            continue
        if isinstance(v, list) and not v and _list_of_dataclass(obj, name):
            continue  # empty array of tables: omitted, the default is empty
        lines.append(f"{name} = {_scalar(v)}")
    for name, v in items:
        key = f"{prefix}.{name}" if prefix else name
        if _is_table(v):
            lines.append("")
            lines.append(f"[{key}]")
            _emit(v, key, lines)
        elif _is_table_list(v):
            for x in v:
                lines.append("")
                lines.append(f"[[{key}]]")
                _emit(x, key, lines)


def _list_of_dataclass(obj, name) -> bool:
    hint = typing.get_type_hints(type(obj))[name]
    args = typing.get_args(hint)
    return typing.get_origin(hint) is list and bool(args) and dataclasses.is_dataclass(args[0])


def dumps(obj, header: str = "") -> str:
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    _emit(obj, "", lines)
    return "\n".join(lines).strip("\n") + "\n"


def _build(cls, data: dict, where: str):
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{where or 'scenario'}: unknown key(s) {sorted(unknown)}; "
                         f"known: {sorted(names)}")
    kw = {}
    for name, v in data.items():
        kw[name] = _convert(hints[name], v, f"{where}.{name}" if where else name)
    return cls(**kw)


def _convert(hint, v, where: str):
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(v, dict):
            raise ValueError(f"{where}: expected a table")
        return _build(hint, v, where)
    if origin is list:
        if not isinstance(v, list):
            raise ValueError(f"{where}: expected an array")
        return [_convert(args[0], x, f"{where}[{i}]") for i, x in enumerate(v)] if args else v
    if origin is tuple:
        if not isinstance(v, list):
            raise ValueError(f"{where}: expected an array")
        return tuple(float(x) if args and args[0] is float else x for x in v)
    if hint in SCALAR_EXPECTED:
        return coerce_scalar(where, v, hint, ValueError)
    return v


def loads(cls, text: str, ignore: tuple[str, ...] = ()):
    data = tomllib.loads(text)
    for k in ignore:
        data.pop(k, None)
    return _build(cls, data, "")
