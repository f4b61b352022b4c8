"""candump ``-L`` log format: reader and writer.

One frame per line, exactly as can-utils ``candump -L`` writes it and ``canplayer`` /
``cantools decode`` read it::

    (1699999999.123456) can0 123#0011223344556677     standard 11-bit id, 3 hex digits
    (1699999999.123456) can0 1ABCDEF0#00FF            extended 29-bit id, 8 hex digits
    (1699999999.123456) can0 123#R                    remote frame (``#R4``: requested DLC 4)
    (1699999999.123456) can0 20000004#0004000000000000  error frame (CAN_ERR_FLAG set)

Timestamps are kept as integer microseconds end to end (never a float) so a replayed log is
bit-exact. An optional trailing ``R``/``T`` token (``candump -L -x`` direction marker) is accepted
and ignored. CAN FD (``##``) lines are rejected with a clear reason: the ship's bus is classic CAN.
"""
from __future__ import annotations

import io
import os
import re
from dataclasses import dataclass
from itertools import islice
from typing import IO, Iterable, Iterator

# Bit layout of a Linux ``struct can_frame`` id as candump prints it (linux/can.h).
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_SFF_MASK = 0x000007FF
CAN_EFF_MASK = 0x1FFFFFFF
CAN_ERR_MASK = 0x1FFFFFFF

MAX_CLASSIC_DLC = 8
US_PER_S = 1_000_000
_SFF_DIGITS = 3
_EFF_DIGITS = 8
_FRACTION_DIGITS = 6
_HEX_UPPER = frozenset("0123456789ABCDEF")
_HEX_ANY = frozenset("0123456789abcdefABCDEF")
_DIRECTION_MARKERS = ("R", "T")

# Fast path: the common well-formed line (six fraction digits, plain channel name, standard id,
# 0..8 data bytes, nothing after). Everything it matches the full parser accepts with the same
# result; anything else (errors included) goes through the full parser. ASCII-only classes, so
# Unicode digits or whitespace never slip through.
_FAST_BODY = r"\(([0-9]+)\.([0-9]{6})\) ([A-Za-z0-9_.\-]+) ([0-9A-F]{3})#((?:[0-9A-Fa-f]{2}){0,8})"
_FAST_LINE = re.compile(_FAST_BODY + r"\n?\Z")
_FAST_LINES = re.compile("^" + _FAST_BODY + "$", re.MULTILINE)
_CHUNK_LINES = 2048
_SHOWN_CHARS = 60       # of a bad line, in an error message (a binary "line" can be kilobytes)
_FIRST_SHOWN = 5        # bad line numbers named in a SkippedLines summary
# Lines are read with undecodable bytes kept as surrogates, so a binary or non-ASCII file gives a
# bad line (with its number) rather than a UnicodeDecodeError.
_ERRORS = "surrogateescape"


class CandumpFormatError(ValueError):
    """A line that is not a valid candump -L classic-CAN frame."""

    def __init__(self, lineno: int, text: str, reason: str) -> None:
        self.lineno = lineno
        self.text = text
        self.reason = reason
        where = f"line {lineno}: " if lineno else ""
        shown = text.rstrip()
        shown = shown if len(shown) <= _SHOWN_CHARS else shown[:_SHOWN_CHARS] + "..."
        super().__init__(f"{where}{reason}: {shown!r}")


class SkippedLines:
    """Bad lines a lenient reader skipped: after a sea trial the last line is often cut (candump
    killed, power lost) and a few lines may be garbage; the frames around them are good."""

    def __init__(self) -> None:
        self.count = 0
        self.first: list[CandumpFormatError] = []

    def add(self, exc: CandumpFormatError) -> None:
        self.count += 1
        if len(self.first) < _FIRST_SHOWN:
            self.first.append(exc)

    def why_empty(self) -> str:
        """For a log with no good frame: what its lines were."""
        if not self.count:
            return ""
        return f" (all {self.count} lines are bad; first: line {self.first[0].lineno}: {self.first[0].reason})"

    def summary(self, path: str | os.PathLike) -> str:
        """One line for stderr, naming the file and the first bad lines."""
        lines = ", ".join(str(e.lineno) for e in self.first) + (", ..." if self.count > len(self.first) else "")
        return (f"{path}: skipped {self.count} bad line{'s' if self.count != 1 else ''} (line {lines}; "
                f"first: {self.first[0].reason}); --strict refuses such a log")


@dataclass(slots=True, frozen=True)
class LogFrame:
    """One logged frame. ``can_id`` excludes flag bits; for an error frame it is the error class."""

    t_us: int
    channel: str
    can_id: int
    data: bytes
    extended: bool = False
    error: bool = False
    remote: bool = False
    remote_dlc: int = 0  # DLC requested by a remote frame ("#R4"); 0 prints as plain "#R"


def format_timestamp(t_us: int) -> str:
    """``(seconds.micros)`` with exactly six fraction digits, as candump writes."""
    if t_us < 0:
        raise ValueError(f"negative timestamp {t_us} us")
    sec, us = divmod(t_us, US_PER_S)
    return f"({sec}.{us:06d})"


def format_line(f: LogFrame) -> str:
    """Format one frame as a candump -L line (no trailing newline)."""
    if f.error:
        ident = f"{(f.can_id & CAN_ERR_MASK) | CAN_ERR_FLAG:08X}"
    elif f.extended:
        if not 0 <= f.can_id <= CAN_EFF_MASK:
            raise ValueError(f"extended id 0x{f.can_id:X} out of range")
        ident = f"{f.can_id:08X}"
    else:
        if not 0 <= f.can_id <= CAN_SFF_MASK:
            raise ValueError(f"standard id 0x{f.can_id:X} out of range (set extended=True?)")
        ident = f"{f.can_id:03X}"
    if f.remote:
        payload = f"R{f.remote_dlc}" if f.remote_dlc else "R"
    else:
        if len(f.data) > MAX_CLASSIC_DLC:
            raise ValueError(f"{len(f.data)} data bytes > {MAX_CLASSIC_DLC} (classic CAN)")
        payload = f.data.hex().upper()
    if not f.channel or any(c.isspace() for c in f.channel):
        raise ValueError(f"bad channel name {f.channel!r}")
    return f"{format_timestamp(f.t_us)} {f.channel} {ident}#{payload}"


def _parse_timestamp(tok: str, lineno: int, line: str) -> int:
    if len(tok) < 3 or tok[0] != "(" or tok[-1] != ")":
        raise CandumpFormatError(lineno, line, "timestamp must look like (seconds.micros)")
    sec_s, dot, frac_s = tok[1:-1].partition(".")
    if not dot or not sec_s.isdigit() or not frac_s.isdigit() or not sec_s.isascii() or not frac_s.isascii():
        raise CandumpFormatError(lineno, line, "timestamp must look like (seconds.micros)")
    if len(frac_s) > _FRACTION_DIGITS:
        raise CandumpFormatError(lineno, line, "sub-microsecond timestamp would be rounded")
    return int(sec_s) * US_PER_S + int(frac_s.ljust(_FRACTION_DIGITS, "0"))


def parse_line(line: str, lineno: int = 0) -> LogFrame:
    """Parse one candump -L line. Raises :class:`CandumpFormatError` with the reason."""
    m = _FAST_LINE.match(line)
    if m is not None:
        sec, us, channel, ident, payload = m.groups()
        return LogFrame(int(sec) * US_PER_S + int(us), channel, int(ident, 16), bytes.fromhex(payload))
    if not line.isascii() or not line.rstrip("\r\n").isprintable():
        raise CandumpFormatError(lineno, line, "not text (a binary file?)")
    toks = line.split()
    if len(toks) == 4 and toks[3] in _DIRECTION_MARKERS:
        toks = toks[:3]
    if len(toks) != 3:
        raise CandumpFormatError(lineno, line, "expected '(time) channel id#data'")
    t_us = _parse_timestamp(toks[0], lineno, line)
    channel = toks[1]
    ident_s, sep, payload = toks[2].partition("#")
    if not sep:
        raise CandumpFormatError(lineno, line, "missing '#' between id and data")
    if payload.startswith("#"):
        raise CandumpFormatError(lineno, line, "CAN FD frames are not supported")
    if not ident_s or not _HEX_UPPER.issuperset(ident_s):
        # cantools only matches upper-case ids, so accepting lower case here would let us
        # write logs it cannot decode.
        raise CandumpFormatError(lineno, line, "id must be upper-case hex")
    raw_id = int(ident_s, 16)
    error = extended = False
    if len(ident_s) == _SFF_DIGITS:
        can_id = raw_id
    elif len(ident_s) == _EFF_DIGITS:
        if raw_id & CAN_ERR_FLAG:
            error = True
            can_id = raw_id & CAN_ERR_MASK
        elif raw_id & ~CAN_EFF_MASK:
            raise CandumpFormatError(lineno, line, "extended id above 29 bits")
        else:
            extended = True
            can_id = raw_id
    else:
        raise CandumpFormatError(lineno, line, "id must have 3 (standard) or 8 (extended) hex digits")
    remote = False
    remote_dlc = 0
    if payload[:1] == "R":
        rest = payload[1:]
        if rest and not (len(rest) == 1 and rest.isdigit() and int(rest) <= MAX_CLASSIC_DLC):
            raise CandumpFormatError(lineno, line, "remote frame DLC must be one digit 0..8")
        remote = True
        remote_dlc = int(rest) if rest else 0
        data = b""
    else:
        if "_" in payload:
            raise CandumpFormatError(lineno, line, "len8_dlc ('_') suffix is not supported")
        if len(payload) % 2 or not _HEX_ANY.issuperset(payload):
            raise CandumpFormatError(lineno, line, "data must be pairs of hex digits")
        if len(payload) > 2 * MAX_CLASSIC_DLC:
            raise CandumpFormatError(lineno, line, "more than 8 data bytes (classic CAN)")
        data = bytes.fromhex(payload)
    return LogFrame(t_us, channel, can_id, data, extended, error, remote, remote_dlc)


class RxFrame:
    """A plain standard data frame as :func:`read_rx` yields it: the attributes of a
    :class:`LogFrame` (flags fixed at their defaults), without a frozen dataclass's construction
    cost (~1 us of the ~3 us a replayed line costs)."""

    __slots__ = ("t_us", "channel", "can_id", "data")
    extended = False
    error = False
    remote = False
    remote_dlc = 0

    def __init__(self, t_us: int, channel: str, can_id: int, data: bytes) -> None:
        self.t_us = t_us
        self.channel = channel
        self.can_id = can_id
        self.data = data

    def __repr__(self) -> str:
        return f"RxFrame(t_us={self.t_us}, channel={self.channel!r}, can_id={self.can_id:#x}, data={self.data!r})"


def iter_lines(stream: Iterable[str], first_lineno: int = 1, _make=LogFrame,
               skipped: SkippedLines | None = None) -> Iterator[LogFrame]:
    """Parse frames from an open text stream, skipping blank lines. A bad line raises
    :class:`CandumpFormatError`, or with ``skipped`` is counted there and skipped."""
    # Hot path of every replay: lines are taken in chunks and matched with one multi-line regex;
    # when every line of a chunk is a common well-formed frame (the usual case) the frames are
    # built straight from the match groups, otherwise the chunk goes line by line through
    # parse_line (blank lines, other frame kinds, errors with their line number).
    it = iter(stream)
    lineno = first_lineno
    findall = _FAST_LINES.findall
    fromhex = bytes.fromhex
    frame = _make
    while True:
        lines = list(islice(it, _CHUNK_LINES))
        if not lines:
            return
        text = "".join(lines)
        n = len(lines)
        # the text's lines are exactly the chunk's lines (one "\n" ending each but maybe the
        # last), and a match never spans lines: as many matches as lines means all matched
        if (text.count("\n") == (n if text[-1] == "\n" else n - 1)
                and len(found := findall(text)) == n):
            for sec, us, channel, ident, payload in found:
                yield frame(int(sec) * US_PER_S + int(us), channel, int(ident, 16), fromhex(payload))
        else:
            for k, line in enumerate(lines, lineno):
                if line.isspace() or not line:
                    continue
                if skipped is None:
                    yield parse_line(line, k)
                    continue
                try:
                    f = parse_line(line, k)
                except CandumpFormatError as exc:
                    skipped.add(exc)
                    continue
                yield f
        lineno += len(lines)


def read_log(path: str | os.PathLike[str] | IO[str], skipped: SkippedLines | None = None) -> Iterator[LogFrame]:
    """Frames of a candump -L log (a path or an open text stream), in file order.

    Blank lines are skipped; a bad line raises :class:`CandumpFormatError` naming its line number,
    or, with ``skipped``, is counted there and skipped (a log cut short, a few garbage lines).
    """
    if isinstance(path, (str, os.PathLike)):
        with open(path, "r", encoding="ascii", errors=_ERRORS, newline=None) as fh:
            yield from iter_lines(fh, 1, LogFrame, skipped)
    else:
        yield from iter_lines(path, 1, LogFrame, skipped)


def read_rx(path: str | os.PathLike[str] | IO[str], skipped: SkippedLines | None = None) -> Iterator[LogFrame | RxFrame]:
    """As :func:`read_log` (same parsing, same errors), for hot consumers that only read the
    attributes: common standard data frames come as :class:`RxFrame`, all others as
    :class:`LogFrame`."""
    if isinstance(path, (str, os.PathLike)):
        with open(path, "r", encoding="ascii", errors=_ERRORS, newline=None) as fh:
            yield from iter_lines(fh, 1, RxFrame, skipped)
    else:
        yield from iter_lines(path, 1, RxFrame, skipped)


def add_strict_option(ap) -> None:
    """``--strict`` for every command that reads a candump log (one spelling, one help text)."""
    ap.add_argument("--strict", action="store_true", help="refuse a log with any bad line (default: skip "
                    "cut or garbage lines, with a count and their line numbers on stderr)")


def log_reader_for(strict: bool) -> SkippedLines | None:
    """``skipped`` argument for :func:`read_log` / :func:`read_rx`: None (refuse) when strict."""
    return None if strict else SkippedLines()


_ID_HEX = [f"{i:03X}#" for i in range(CAN_SFF_MASK + 1)]     # standard id -> "ID#" (writer hot path)


class LogWriter:
    """Write frames as candump -L lines.

    ``target`` is a path (opened for writing, closed by :meth:`close`) or a text stream (left
    open). Every ``flush_every`` lines the stream is flushed so a log survives a crash; pass
    ``flush_every=0`` to flush only on :meth:`flush` / :meth:`close`.
    """

    def __init__(
        self,
        target: str | os.PathLike[str] | IO[str],
        channel: str = "can0",
        *,
        append: bool = False,
        flush_every: int = 1,
    ) -> None:
        if not channel or any(c.isspace() for c in channel):
            raise ValueError(f"bad channel name {channel!r}")
        if isinstance(target, (str, os.PathLike)):
            self._fh: IO[str] = open(target, "a" if append else "w", encoding="ascii", newline="\n")
            self._owns = True
        elif isinstance(target, io.TextIOBase) or hasattr(target, "write"):
            self._fh = target
            self._owns = False
        else:
            raise TypeError(f"LogWriter target must be a path or text stream, not {type(target)!r}")
        self.channel = channel
        self.flush_every = flush_every
        self.lines_written = 0
        self._unflushed = 0
        self._closed = False
        self._prefix_t, self._prefix = -1, ""
        self._prefix_chan: str | None = None

    def write(
        self,
        t_us: int,
        can_id: int,
        data: bytes = b"",
        *,
        extended: bool | None = None,
        error: bool = False,
        remote: bool = False,
        remote_dlc: int = 0,
        channel: str | None = None,
    ) -> None:
        """Write one frame. ``extended=None``: ids above 0x7FF are extended (the CanPort rule)."""
        if (type(t_us) is int and type(data) is bytes and extended is None and channel is None
                and not (error or remote) and 0 <= can_id <= CAN_SFF_MASK and t_us >= 0
                and len(data) <= MAX_CLASSIC_DLC and not self._closed):
            # hot path (every firmware output in a replay): a plain standard data frame, the
            # same text format_line gives, without building a LogFrame
            # the frames of one output set share their time: "(sec.us) chan " formatted once each
            if t_us != self._prefix_t or self.channel is not self._prefix_chan:
                sec, us = divmod(t_us, US_PER_S)
                self._prefix = f"({sec}.{us:06d}) {self.channel} "
                self._prefix_t, self._prefix_chan = t_us, self.channel
            self._fh.write(self._prefix + _ID_HEX[can_id] + data.hex().upper() + "\n")
            self.lines_written += 1
            self._unflushed += 1
            if self.flush_every and self._unflushed >= self.flush_every:
                self.flush()
            return
        if extended is None:
            extended = can_id > CAN_SFF_MASK and not error
        self.write_frame(
            LogFrame(int(t_us), channel or self.channel, can_id, bytes(data), extended, error, remote, remote_dlc)
        )

    def write_frame(self, frame: LogFrame) -> None:
        if self._closed:
            raise ValueError("write to a closed LogWriter")
        self._fh.write(format_line(frame) + "\n")
        self.lines_written += 1
        self._unflushed += 1
        if self.flush_every and self._unflushed >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        self._fh.flush()
        self._unflushed = 0

    def close(self) -> None:
        if self._closed:
            return
        self.flush()
        if self._owns:
            self._fh.close()
        self._closed = True

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
