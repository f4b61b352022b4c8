"""Learned calibration <-> bytes: a versioned, checksummed JSON document, and its validation.

Pure (no file I/O): ``drivers/statefile.py`` writes and reads the bytes. The document is

    {"format": "shipatt-calibration", "version": 1, "crc32": <int>,
     "calibration": {"mounting": [r, p, h], "lever_arm": [x, y, z], "gyro_bias": [...],
                     "accel_bias": [...], "delay": s, "gyro_scale": [6 values]},
     "meta": {...}}

with SI units (rad, m, rad/s, m/s^2, s). The CRC-32 covers the canonical JSON of ``calibration``
and ``meta`` (sorted keys, no spaces), so a bit flip in a value is caught even though JSON would
still parse. Validation bounds are physical plausibility, not accuracy: a value outside them is a
corrupt file, never a calibration to start from.
"""
from __future__ import annotations

import json
import math
import zlib

from .flexure_level import LEVEL_CEILING

FORMAT = "shipatt-calibration"
VERSION = 1

# name -> (length, bound on |value|); length 0 = scalar
FIELDS: dict[str, tuple[int, float]] = {
    "mounting": (3, math.pi),          # rad (roll, pitch, heading), heading in [-pi, pi]
    "lever_arm": (3, 500.0),           # m: beyond any ship
    "gyro_bias": (3, 0.1),             # rad/s (~6 deg/s: far beyond any MEMS turn-on bias)
    "accel_bias": (3, 2.0),            # m/s^2
    "delay": (0, 1.0),                 # s
    "gyro_scale": (6, 0.1),            # scale factors and misalignments (dimensionless)
}
# accepted when present (a partial or in-memory calibration), never required of a v1 document
OPTIONAL_FIELDS: dict[str, tuple[int, float]] = {
    "accel_scale": (6, 0.1),           # accelerometer scale factors and misalignments
    # the hull's flexure level learned (firmware_py/flexure_level.py), in sigma over the configured
    # flexure_sigma_arcmin per stern body axis; written only once one is above 1. A firmware
    # before it refuses such a file as having an unknown key and starts cold (phase 20)
    "flexure_level": (3, LEVEL_CEILING),
}


class CalibrationError(ValueError):
    """The calibration document is unusable; the message says why."""


def validate(d: object, partial: bool = False) -> dict:
    """A clean copy of calibration dict ``d`` (tuples of floats), or CalibrationError.

    The one validation of calibration values: the state file, the firmware's warm start and
    :meth:`firmware_py.alignment.TransferAlignment.load_calibration` all come through here.
    ``partial``: missing keys are allowed (and left out of the result)."""
    if not isinstance(d, dict):
        raise CalibrationError(f"calibration must be a mapping, got {type(d).__name__}")
    out: dict = {}
    for name, (n, bound) in (FIELDS | OPTIONAL_FIELDS).items():
        if name not in d:
            if partial or name in OPTIONAL_FIELDS:
                continue
            raise CalibrationError(f"calibration lacks {name!r}")
        v = d[name]
        vals = [v] if n == 0 else v
        if n and (not isinstance(v, (list, tuple)) or len(v) != n):
            raise CalibrationError(f"calibration {name!r} must be {n} numbers")
        try:
            vals = [float(x) for x in vals]
        except (TypeError, ValueError):
            raise CalibrationError(f"calibration {name!r} must be numbers") from None
        if not all(math.isfinite(x) and abs(x) <= bound for x in vals):
            raise CalibrationError(f"calibration {name!r} = {v!r} not finite or beyond +-{bound:g}")
        out[name] = vals[0] if n == 0 else tuple(vals)
    unknown = set(d) - set(FIELDS) - set(OPTIONAL_FIELDS)
    if unknown:
        raise CalibrationError(f"calibration has unknown keys {sorted(unknown)}")
    return out


def _canonical(cal: dict, meta: dict) -> bytes:
    body = {"calibration": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cal.items()},
            "meta": meta}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def to_bytes(cal: dict, meta: dict | None = None) -> bytes:
    """Serialize a (validated) calibration; ``meta`` is free JSON (e.g. mode, time, run count)."""
    cal = validate(cal)
    meta = dict(meta or {})
    crc = zlib.crc32(_canonical(cal, meta))
    doc = {"format": FORMAT, "version": VERSION, "crc32": crc,
           "calibration": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cal.items()},
           "meta": meta}
    return (json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def from_bytes(data: bytes) -> tuple[dict, dict]:
    """(calibration, meta) from :func:`to_bytes` output, or CalibrationError (truncated, corrupt,
    wrong format or version, checksum mismatch, implausible values)."""
    if not data:
        raise CalibrationError("empty state file")
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"not valid JSON (truncated or corrupt): {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibrationError(f"not a {FORMAT} document")
    if doc.get("version") != VERSION:
        raise CalibrationError(f"version {doc.get('version')!r} not supported (expected {VERSION})")
    cal, meta = doc.get("calibration"), doc.get("meta", {})
    if not isinstance(meta, dict):
        raise CalibrationError("meta must be a mapping")
    try:
        crc = zlib.crc32(_canonical(cal, meta)) if isinstance(cal, dict) else None
    except (TypeError, ValueError):
        crc = None
    if crc is None or crc != doc.get("crc32"):
        raise CalibrationError("checksum mismatch (corrupt file)")
    return validate(cal), meta
