"""The NMEA 2000 node on its port: a live second CAN bus, or a candump -L log in a replay.

The node (``firmware_py/n2k_node.py``) is pure; this module gives it a bus, polls the bus for
requests and address claims at every host tick, and keeps the claimed address in a small JSON
file (atomic save) so the unit comes back at the same address after a restart, as NMEA 2000
devices must.
"""
from __future__ import annotations

import json
import logging
from typing import Protocol

from drivers.statefile import save_atomic
from firmware_py import n2k
from firmware_py.n2k_node import ClaimState, N2kNode
from firmware_py.solution import Solution

log = logging.getLogger(__name__)
POLL_INTERVAL_US = 5_000     # the bus is polled at most this often (the host calls on every frame)


class N2kTransport(Protocol):
    def send(self, t_us: int, can_id: int, data: bytes) -> None: ...

    def poll(self) -> list[tuple[int, int, bytes]]: ...

    def close(self) -> None: ...


class PortTransport:
    """A live bus (``drivers.bus.CanPort``, 29-bit ids, 250 kbit/s)."""

    def __init__(self, port):
        self.port = port

    def send(self, t_us: int, can_id: int, data: bytes) -> None:   # noqa: ARG002 - sent now
        self.port.send(can_id, data)

    def poll(self) -> list[tuple[int, int, bytes]]:
        return self.port.poll()

    def close(self) -> None:
        self.port.close()


class LogTransport:
    """A replay: every frame the node sends goes to a candump -L log, stamped with ship time."""

    def __init__(self, path: str, channel: str = "can1"):
        from drivers.candump import LogWriter

        self.writer = LogWriter(path, channel=channel, flush_every=0)

    def send(self, t_us: int, can_id: int, data: bytes) -> None:
        self.writer.write(t_us, can_id, data, extended=True)

    def poll(self) -> list[tuple[int, int, bytes]]:
        return []

    def close(self) -> None:
        self.writer.close()


def load_address(path: str) -> tuple[int | None, str | None]:
    """The stored claimed address, or (None, warning). Never raises."""
    try:
        with open(path, encoding="utf-8") as fh:
            value = json.load(fh)["address"]
    except FileNotFoundError:
        return None, f"no N2K address file {path}: claiming the configured address"
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return None, f"N2K address file {path} unusable ({exc}): claiming the configured address"
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= n2k.MAX_ADDRESS:
        return None, f"N2K address file {path}: address {value!r} outside 0..{n2k.MAX_ADDRESS}"
    return value, None


def save_address(path: str, address: int, name: n2k.Name) -> bool:
    try:
        save_atomic(path, json.dumps({"address": address, "name": f"{name.value:016X}"}).encode() + b"\n")
        return True
    except OSError as exc:
        log.warning("N2K address not saved to %s: %s", path, exc)
        return False


class N2kOutput:
    """A solution sink: the node, its transport and the address file."""

    def __init__(self, node: N2kNode, transport: N2kTransport, address_file: str = "",
                 saved: int | None = None):
        """``saved``: the address the file holds now (not written again until it changes)."""
        self.node = node
        self.transport = transport
        self.address_file = address_file
        self._saved = saved
        self._started = False
        self._next_poll = 0

    def _send(self, t_us: int, frames) -> None:
        for can_id, data in frames:
            self.transport.send(t_us, can_id, data)

    def on_tick(self, t_us: int) -> None:
        if not self._started:
            self._started = True
            self._send(t_us, self.node.start(t_us))
        if t_us < self._next_poll:
            return
        self._next_poll = t_us + POLL_INTERVAL_US
        for _rx_t, can_id, data in self.transport.poll():
            self._send(t_us, self.node.on_frame(t_us, can_id, data))
        self._send(t_us, self.node.on_tick(t_us))
        self._persist()

    def on_solution(self, t_us: int, sol: Solution) -> None:
        if not self._started:
            self.on_tick(t_us)
        self._send(t_us, self.node.on_solution(t_us, sol))
        self._persist()     # the node ticks itself here: a claim can settle on a solution

    def _persist(self) -> None:
        node = self.node
        if self.address_file and node.state is ClaimState.CLAIMED and node.address != self._saved:
            if save_address(self.address_file, node.address, node.name):
                self._saved = node.address

    def close(self) -> None:
        self.transport.close()

    def summary(self) -> str:
        n = self.node
        return f"NMEA 2000: address {n.address} ({n.state.value}), {n.stats['sent']} frames, {n.stats['requests']} requests"
