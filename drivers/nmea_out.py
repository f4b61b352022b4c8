"""NMEA 0183 transports: serial line (pyserial), UDP datagrams, a file with TAG blocks.

The sentences themselves come from ``firmware_py/nmea0183.py``; this module only moves text:

- ``serial:/dev/ttyUSB0:38400``: 8N1, non-blocking writes (a full driver buffer drops the
  sentence and counts it: the line budget check keeps that from happening in normal use);
- ``udp:HOST:PORT``: one sentence per datagram (IEC 61162-450 style receivers; no 450 header);
- ``file:PATH``: one line per sentence, each with an NMEA 4 TAG block carrying the ship time of
  validity (``\\c:<unix seconds>*hh\\$HEHDT,...``), so replayed output can be scored against truth.
"""
from __future__ import annotations

import socket
from typing import Protocol

from firmware_py import nmea0183
from firmware_py.nmea0183 import SentenceScheduler, Target
from firmware_py.solution import Solution


class Writer(Protocol):
    dropped: int

    def write(self, tov_us: int, text: str) -> None: ...

    def close(self) -> None: ...


class SerialWriter:
    def __init__(self, target: Target):
        import serial   # pyserial; only needed for a serial target

        self.target = target
        self.dropped = 0
        self._timeout_error = serial.SerialTimeoutException
        self._port = serial.Serial(target.path, baudrate=target.baud, bytesize=8, parity="N", stopbits=1,
                                   write_timeout=0)

    def write(self, tov_us: int, text: str) -> None:   # noqa: ARG002 - the line carries no time
        try:
            self._port.write(text.encode("ascii"))
        except self._timeout_error:
            self.dropped += 1

    def close(self) -> None:
        self._port.close()


class UdpWriter:
    def __init__(self, target: Target):
        self.target = target
        self.dropped = 0
        self._addr = (target.host, target.port)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)   # a broadcast HOST works too
        self._sock.setblocking(False)

    def write(self, tov_us: int, text: str) -> None:   # noqa: ARG002
        try:
            self._sock.sendto(text.encode("ascii"), self._addr)
        except OSError:   # no route, buffer full, nobody listening (ICMP): a datagram is lost
            self.dropped += 1

    def close(self) -> None:
        self._sock.close()


class FileWriter:
    def __init__(self, target: Target, path=None):
        """``path``: where to write instead of ``target.path`` (a temporary name, renamed later)."""
        self.target = target
        self.dropped = 0
        self._fh = open(path or target.path, "w", encoding="ascii", newline="")   # keep CR LF as sent

    def write(self, tov_us: int, text: str) -> None:
        self._fh.write(nmea0183.tag_block(tov_us) + text)

    def close(self) -> None:
        self._fh.close()


WRITERS = {"serial": SerialWriter, "udp": UdpWriter, "file": FileWriter}


def open_writer(target: Target, file_path=str) -> Writer:
    """``file_path(final)``: the path a ``file:`` target is written to (default: its own)."""
    if target.kind == "file":
        return FileWriter(target, file_path(target.path))
    return WRITERS[target.kind](target)


class Nmea0183Output:
    """A solution sink: the configured sentences at their rates, to every target."""

    def __init__(self, scheduler: SentenceScheduler, writers: list[Writer]):
        self.scheduler = scheduler
        self.writers = writers
        self.sentences = 0

    def on_solution(self, t_us: int, sol: Solution) -> None:   # noqa: ARG002
        for text in self.scheduler.on_solution(sol):
            self.sentences += 1
            for w in self.writers:
                w.write(sol.tov_us, text)

    def on_tick(self, t_us: int) -> None:
        pass

    def close(self) -> None:
        for w in self.writers:
            w.close()

    def summary(self) -> str:
        dropped = sum(w.dropped for w in self.writers)
        return (f"NMEA 0183: {self.sentences} sentences to {', '.join(str(w.target) for w in self.writers)}"
                + (f", {dropped} dropped" if dropped else ""))
