"""Vectorized candump ``-L`` reading for the replay path: whole chunks of lines decoded with numpy.

What :func:`drivers.candump.read_rx` yields frame by frame, :func:`iter_columns` yields as columns
per chunk of lines: ``(t_us, can_id, data)`` lists (Python ints and bytes), the three attributes a
replay uses (``drivers.firmware_host.replay``). Why: building one frame object per line and
converting its fields one by one was ~14 % of a replay; numpy does the digits of a whole chunk at
once and the host loop iterates the three lists with ``zip``.

Exactness: a chunk takes the vectorized path only when every line in it has the same shape as
a line the reader's own fast regex (``candump._FAST_LINE``) accepts, checked column by column:
the same length, ``(`` digits ``.`` six digits ``) `` the same channel name ``" "`` three
upper-case hex digits ``#`` pairs of hex digits, a newline. Such a line has exactly one parse, the
regex's. Any other chunk (blank lines, extended/error/remote frames, a line of another width,
a bad line) is parsed by :func:`drivers.candump.iter_lines` itself, with its line numbers, its
errors and its handling of anything unusual; the frames before a bad line are still delivered
before its error is raised, as with the frame-by-frame reader.
"""
from __future__ import annotations

import os
from itertools import islice
from typing import IO, Iterable, Iterator

import numpy as np

from drivers import candump

CHUNK_LINES = 2048
_MAX_SECOND_DIGITS = 12        # int64 microseconds hold 9.2e12 s; longer fields take the slow path
_BAD = 0xFF

# ASCII code -> hex digit value, _BAD elsewhere: upper case only (ids, as candump.parse_line
# requires) and either case (data bytes)
_HEX_UPPER = np.full(256, _BAD, np.uint8)
_HEX_ANY = np.full(256, _BAD, np.uint8)
for _i, _c in enumerate(b"0123456789ABCDEF"):
    _HEX_UPPER[_c] = _HEX_ANY[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _HEX_ANY[_c] = 10 + _i
_ZERO, _NINE = ord("0"), ord("9")

Columns = tuple[list[int], list[int], list[bytes]]


def _layout(first: str):
    """Column spans of a line the reader's fast regex accepts, else None."""
    m = candump._FAST_LINE.match(first)
    if m is None or not first.endswith("\n"):
        return None
    spans = [m.span(g) for g in range(1, 6)]
    sec, us, chan, ident, data = spans
    if sec[1] - sec[0] > _MAX_SECOND_DIGITS:
        return None
    return sec, us, chan, ident, data, len(first)


def _decode(text: str, n: int, layout) -> Columns | None:
    """Columns of ``n`` lines of one layout, or None when any line differs from it."""
    (s0, s1), (u0, u1), (c0, c1), (i0, i1), (d0, d1), width = layout
    try:
        raw = text.encode("ascii")
    except UnicodeEncodeError:          # a stream (not a file opened as ASCII) with other text
        return None
    if len(raw) != n * width:
        return None
    a = np.frombuffer(raw, np.uint8).reshape(n, width)
    # separators and the channel, compared with the first line (which the regex accepted)
    fixed = np.r_[0, s1, u1, u1 + 1, c1, i1, width - 1, c0:c1]
    if not (a[:, fixed] == a[0, fixed]).all():
        return None
    digits = a[:, s0:u1].copy()
    digits[:, s1 - s0] = _ZERO          # the '.' (checked above) counts as a digit 0 here
    if ((digits < _ZERO) | (digits > _NINE)).any():
        return None
    ident = _HEX_UPPER[a[:, i0:i1]]
    nib = _HEX_ANY[a[:, d0:d1]]
    if (ident == _BAD).any() or (nib == _BAD).any():
        return None
    dec = (digits - _ZERO).astype(np.int64)
    sec = dec[:, : s1 - s0] @ (10 ** np.arange(s1 - s0 - 1, -1, -1, dtype=np.int64))
    us = dec[:, u0 - s0: u1 - s0] @ (10 ** np.arange(u1 - u0 - 1, -1, -1, dtype=np.int64))
    t_us = (sec * candump.US_PER_S + us).tolist()
    can_id = (ident.astype(np.int64) @ np.array([256, 16, 1], np.int64)).tolist()
    k = (d1 - d0) // 2
    if k:
        b = (nib[:, 0::2] << 4) | nib[:, 1::2]
        data = np.ascontiguousarray(b).view(f"V{k}").ravel().tolist()
    else:
        data = [b""] * n
    return t_us, can_id, data


def _slow(lines: list[str], lineno: int, skipped: candump.SkippedLines | None) -> Iterator[Columns]:
    """The frame-by-frame reader over one chunk (skipping and counting bad lines with
    ``skipped``); frames before an error are delivered first."""
    ts: list[int] = []
    ids: list[int] = []
    ds: list[bytes] = []
    try:
        for f in candump.iter_lines(lines, lineno, candump.RxFrame, skipped):
            ts.append(f.t_us)
            ids.append(f.can_id)
            ds.append(f.data)
    except BaseException:
        if ts:
            yield ts, ids, ds
        raise
    if ts:
        yield ts, ids, ds


def iter_columns_stream(stream: Iterable[str], skipped: candump.SkippedLines | None = None) -> Iterator[Columns]:
    """Columns of the frames of an open text stream (as ``candump.iter_lines`` reads it, bad
    lines raising or, with ``skipped``, counted there and skipped)."""
    it = iter(stream)
    lineno = 1
    while True:
        lines = list(islice(it, CHUNK_LINES))
        if not lines:
            return
        n = len(lines)
        cols = None
        layout = _layout(lines[0])
        if layout is not None:
            text = "".join(lines)
            if not text.endswith("\n"):       # the file's last line without its newline
                text += "\n"
            cols = _decode(text, n, layout)
        if cols is not None:
            yield cols
        else:
            yield from _slow(lines, lineno, skipped)
        lineno += n


def iter_columns(path: str | os.PathLike[str] | IO[str],
                 skipped: candump.SkippedLines | None = None) -> Iterator[Columns]:
    """Columns of a candump -L log (a path, opened as ``candump.read_rx`` opens it, or a stream)."""
    if isinstance(path, (str, os.PathLike)):
        with open(path, "r", encoding="ascii", errors=candump._ERRORS, newline=None) as fh:
            yield from iter_columns_stream(fh, skipped)
    else:
        yield from iter_columns_stream(path, skipped)

