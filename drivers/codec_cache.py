"""The codec without cantools: its :class:`~firmware_py.codec.DbcSummary` cached on disk.

Why: importing cantools and parsing the DBC is ~0.15 s of every ``shipatt replay`` (a 600 s log
replays in a few seconds, a batch runs thousands). The summary is plain data (message ids, E2E
data IDs, signal layouts) from which the codec is built exactly as from the database.

Safety: the cache key is the SHA-256 of the DBC file's bytes together with the summary's format
(the SignalLayout field names and FORMAT), so an edited DBC or a changed layout type is a miss,
never a stale hit; an unreadable, corrupt or foreign cache file is a miss too. The file is
written atomically (temporary file + rename). Where no cache directory is writable the codec is
built from cantools every time, as before.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import fields
from pathlib import Path

from firmware_py.codec import Codec, DbcSummary, load_database
from firmware_py.codec_gen import SignalLayout

FORMAT = 1
CACHE_ENV = "SHIPATT_CACHE_DIR"       # overrides the directory (tests, read-only homes)


def cache_dir() -> Path:
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "shipatt"


def _dbc_path(path: str | None) -> str:
    if path is None:
        from dbc import path as dbc_path
        return dbc_path()
    return str(path)


def cache_key(dbc_bytes: bytes) -> str:
    h = hashlib.sha256(dbc_bytes)
    h.update(f"|format {FORMAT}|{','.join(f.name for f in fields(SignalLayout))}".encode())
    return h.hexdigest()


def summary_for(path: str | None = None) -> DbcSummary:
    """The DBC's summary, from the cache when it holds this DBC's, else from cantools (and stored)."""
    real = _dbc_path(path)
    with open(real, "rb") as fh:
        key = cache_key(fh.read())
    file = cache_dir() / f"codec-{key}.json"
    try:
        d = json.loads(file.read_text(encoding="utf-8"))
        if d.get("key") == key:
            return DbcSummary.from_json(d["summary"])
    except (OSError, ValueError, KeyError, TypeError):
        pass        # absent, unreadable or not ours: built afresh below
    summary = DbcSummary.of(load_database(path), path)
    _store(file, {"key": key, "summary": summary.to_json()})
    return summary


def _store(file: Path, doc: dict) -> None:
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=file.parent, prefix=file.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump(doc, fh)
            os.replace(tmp, file)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass        # no writable cache: the next run builds from cantools again


def codec(path: str | None = None, id_overrides: dict[str, int] | None = None) -> Codec:
    """``Codec.from_file(path, id_overrides)``, without cantools when the cache holds the DBC."""
    return Codec(summary_for(path), id_overrides)
