"""CAN bus access for the firmware: open from configuration, filter, send, poll, bus health.

Interfaces (``BusConfig.interface``):

* ``socketcan``: a Linux CAN netdev (``can0`` on the ship, ``vcan0`` in tests). Receive filters
  are installed in the kernel; error frames are enabled (CAN_RAW_ERR_FILTER, python-can default).
  Bitrate and ``restart-ms`` belong to the netdev (``ip link set can0 type can bitrate 500000
  restart-ms 100``); ``BusConfig.bitrate`` is checked for sanity only.
* ``virtual``: python-can's in-process bus (all ports on one channel name see each other).
* ``udp_multicast``: python-can's multi-process bus over IP multicast. Refused unless this process
  is inside a private network namespace (see :mod:`drivers.netns`) or the configuration says
  ``allow_multicast_outside_netns=True`` explicitly.

Timestamps: ``poll``/``recv`` return ``t_us``, the interface's receive timestamp in integer
microseconds since the Unix epoch. All three interfaces stamp on the wall clock: SocketCAN and
udp_multicast with the kernel's SO_TIMESTAMPNS, the virtual bus with ``time.time()`` at send.

Faults never raise out of ``send``/``poll``: a full transmit queue, a failed send, error frames and
state changes are counted in :class:`PortStats` and logged; ``stats.state`` follows the
controller (ACTIVE / PASSIVE / BUS_OFF) from SocketCAN error frames (linux/can/error.h), from
``bus.state`` of interfaces that implement it, and recovers without a restart of the program
(kernel ``restart-ms`` -> CAN_ERR_RESTARTED frame, or any frame received after bus-off).
:class:`FaultyBus` injects those faults around a virtual bus for tests.
"""
from __future__ import annotations

import collections
import enum
import errno
import ipaddress
import json
import logging
import os
import shutil
import subprocess
import time
from dataclasses import dataclass, fields
from typing import Any, Callable, Iterable, Mapping

import can

from drivers import netns
from drivers.candump import LogFrame
from firmware_py.config import BUS_INTERFACES

log = logging.getLogger(__name__)

INTERFACES = BUS_INTERFACES   # the list lives with the configuration that validates it
CAN_SFF_MASK = 0x7FF
CAN_EFF_MASK = 0x1FFFFFFF
CAN_ERR_MASK = 0x1FFFFFFF
MAX_CLASSIC_DLC = 8
_CAN_ERR_FLAG = 0x20000000  # linux/can.h: id bit marking error frames
MAX_CLASSIC_BITRATE = 1_000_000
DEFAULT_MULTICAST_PORT = 43113  # python-can's udp_multicast default
SYS_CLASS_NET = "/sys/class/net"

# Error-frame layout, linux/can/error.h: class bits live in the CAN id, details in data bytes.
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
ERR_DATA_CRTL = 1  # data[1]: controller status
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40
_CRTL_PASSIVE = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
_CRTL_OVERFLOW = CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW

#: ``poll()``/``recv()`` read ``bus.state`` once every this many calls (0.2-1 s in the live loop,
#: which receives a frame or times out at a 5 ms tick ~1000 times a second): on some interfaces
#: it is a driver query, too slow for every call.
STATE_CHECK_POLLS = 200
_FULL_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK})
# python-can reports a full queue by message only on these paths (socketcan select() timeout;
# virtual bus: a receiver's bounded queue is full).
_FULL_MESSAGES = ("Transmit buffer full", "Could not send message to one or more recipients")
_LOG_EVERY_N_ERRORS = 1000


class BusConfigError(ValueError):
    """Invalid bus configuration."""


class BusOpenError(can.CanInitializationError):
    """The bus cannot be opened as configured: no such interface or channel, no permission, no
    driver. Raised by :func:`open_bus` for every interface, with one line naming the bus, so
    every command (run, listen, emulate, monitor, ...) can print it and exit 2."""


class MulticastOutsideNetnsError(BusOpenError, RuntimeError):
    """udp_multicast was asked for outside a private network namespace."""


class PortState(enum.Enum):
    ACTIVE = "active"
    PASSIVE = "passive"
    BUS_OFF = "bus_off"


_FROM_BUS_STATE = {
    can.BusState.ACTIVE: PortState.ACTIVE,
    can.BusState.PASSIVE: PortState.PASSIVE,
    can.BusState.ERROR: PortState.BUS_OFF,
}


@dataclass
class BusConfig:
    interface: str = "virtual"
    channel: str = "vcan0"  # netdev name; virtual: any name; udp_multicast: group address
    bitrate: int = 500000
    port: int = DEFAULT_MULTICAST_PORT  # udp_multicast only
    receive_own_messages: bool = False
    rx_queue_size: int = 0  # virtual only: bounded receive queue (0 = unbounded)
    allow_multicast_outside_netns: bool = False  # explicit override of the netns guard

    def __post_init__(self) -> None:
        if self.interface not in INTERFACES:
            raise BusConfigError(
                f"unknown CAN interface {self.interface!r}; expected one of {', '.join(INTERFACES)}"
            )
        if not isinstance(self.channel, str) or not self.channel:
            raise BusConfigError(f"channel must be a non-empty string, not {self.channel!r}")
        if not isinstance(self.bitrate, int) or not 0 < self.bitrate <= MAX_CLASSIC_BITRATE:
            raise BusConfigError(f"bitrate {self.bitrate!r} outside 1..{MAX_CLASSIC_BITRATE} bit/s")
        if not isinstance(self.port, int) or not 0 < self.port < 65536:
            raise BusConfigError(f"port {self.port!r} outside 1..65535")
        if not isinstance(self.rx_queue_size, int) or self.rx_queue_size < 0:
            raise BusConfigError(f"rx_queue_size {self.rx_queue_size!r} must be >= 0")
        if self.interface == "udp_multicast":
            try:
                group = ipaddress.ip_address(self.channel)
            except ValueError:
                group = None
            if group is None or not group.is_multicast:
                raise BusConfigError(
                    f"udp_multicast channel must be a multicast group address such as "
                    f"239.74.163.2, not {self.channel!r}"
                )

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> "BusConfig":
        """Build from a parsed config section; unknown keys are an error (typos must not pass)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise BusConfigError(f"unknown bus config key(s) {unknown}; known: {sorted(known)}")
        return cls(**dict(values))


@dataclass(slots=True)
class PortStats:
    tx_ok: int = 0
    tx_full: int = 0  # transmit queue full / timed out: frame dropped, not fatal
    tx_errors: int = 0  # any other send failure (bus-off, interface down, ...)
    rx: int = 0  # accepted data frames returned to the caller
    rx_filtered: int = 0  # frames not in receive_ids, and remote frames
    rx_error_frames: int = 0
    rx_errors: int = 0  # receive calls that raised (interface down, ...)
    rx_overflows: int = 0  # controller reported RX/TX overflow
    bus_off_events: int = 0
    passive_events: int = 0
    recoveries: int = 0  # BUS_OFF -> ACTIVE
    last_error_class: int = 0  # CAN id bits of the last error frame
    state: PortState = PortState.ACTIVE


StateCallback = Callable[[PortState, PortState, int], None]  # (old, new, t_us)


def _is_queue_full(exc: BaseException) -> bool:
    if isinstance(exc, can.CanTimeoutError):
        return True
    if getattr(exc, "error_code", None) in _FULL_ERRNOS:
        return True
    cause = exc.__cause__
    if isinstance(cause, OSError) and cause.errno in _FULL_ERRNOS:
        return True
    text = str(exc)
    return any(m in text for m in _FULL_MESSAGES)


def _split_ids(receive_ids: Iterable[int] | None) -> tuple[frozenset[int], frozenset[int]] | None:
    if receive_ids is None:
        return None
    std, ext = set(), set()
    for can_id in receive_ids:
        if not isinstance(can_id, int) or not 0 <= can_id <= CAN_EFF_MASK:
            raise ValueError(f"bad CAN id {can_id!r}")
        # ids that fit 11 bits are standard frames: the ship protocol uses no short extended ids.
        (std if can_id <= CAN_SFF_MASK else ext).add(can_id)
    return frozenset(std), frozenset(ext)


def multicast_guard(config: BusConfig) -> None:
    """Raise unless multicast from this process cannot leave the machine (or override given)."""
    if config.allow_multicast_outside_netns or netns.in_private_netns():
        return
    try:
        seen = netns.interfaces()
    except OSError as exc:
        seen = [f"<unreadable: {exc}>"]
    raise MulticastOutsideNetnsError(
        "refusing to open udp_multicast: this process's network namespace has interfaces "
        f"{seen}, so multicast could leave the machine. Run inside a private namespace "
        "(drivers.netns.run_in_netns) or set BusConfig(allow_multicast_outside_netns=True)."
    )


def open_bus(config: BusConfig, filters: list[dict[str, Any]] | None = None) -> can.BusABC:
    """Create the python-can bus for ``config`` (kernel ``filters`` on SocketCAN only).

    Raises :class:`BusOpenError` (one line naming ``interface:channel``) when it cannot."""
    try:
        return _open_bus(config, filters)
    except BusOpenError:
        raise
    except (can.CanError, OSError, ImportError) as exc:
        raise BusOpenError(f"cannot open CAN bus {config.interface}:{config.channel}: {exc}") from None


def _open_bus(config: BusConfig, filters: list[dict[str, Any]] | None) -> can.BusABC:
    if config.interface == "virtual":
        return can.Bus(
            interface="virtual", channel=config.channel,
            receive_own_messages=config.receive_own_messages, rx_queue_size=config.rx_queue_size,
        )
    if config.interface == "socketcan":
        if not os.path.exists(os.path.join(SYS_CLASS_NET, config.channel)):
            raise BusOpenError(
                f"SocketCAN interface {config.channel!r} does not exist (create a test one with "
                f"'ip link add dev {config.channel} type vcan && ip link set up {config.channel}')"
            )
        return can.Bus(
            interface="socketcan", channel=config.channel,
            receive_own_messages=config.receive_own_messages, can_filters=filters,
        )
    if config.interface == "udp_multicast":
        multicast_guard(config)
        # hop_limit 1: even with the override, datagrams are not routed beyond the link.
        return can.Bus(interface="udp_multicast", channel=config.channel, port=config.port,
                       hop_limit=1, fd=False)
    raise BusConfigError(f"unknown CAN interface {config.interface!r}")  # unreachable: validated


@dataclass(frozen=True, slots=True)
class CanLinkInfo:
    """What ``ip -details link`` says about a SocketCAN netdev (real-CAN fields None on vcan)."""

    name: str
    kind: str  # "can" (real controller), "vcan", "vxcan", ...
    up: bool
    state: str | None = None  # controller state: ERROR-ACTIVE, ERROR-PASSIVE, BUS-OFF, ...
    restart_ms: int | None = None  # 0: no automatic restart after bus-off
    bitrate: int | None = None


def parse_link_info(ip_json: str) -> CanLinkInfo:
    """Parse ``ip -details -json link show dev X`` output."""
    entries = json.loads(ip_json)
    if not entries:
        raise ValueError("no link in ip output")
    e = entries[0]
    linkinfo = e.get("linkinfo", {})
    data = linkinfo.get("info_data", {}) or {}
    bittiming = data.get("bittiming", {}) or {}
    return CanLinkInfo(
        name=e.get("ifname", ""), kind=linkinfo.get("info_kind", ""), up="UP" in e.get("flags", ()),
        state=data.get("state"), restart_ms=data.get("restart_ms"), bitrate=bittiming.get("bitrate"),
    )


def socketcan_link_info(channel: str, timeout: float = 5.0) -> CanLinkInfo | None:
    """Link details of ``channel`` via iproute2, or None when they cannot be read."""
    if shutil.which("ip") is None:
        return None
    try:
        out = subprocess.run(["ip", "-details", "-json", "link", "show", "dev", channel],
                             capture_output=True, text=True, timeout=timeout)
        return parse_link_info(out.stdout) if out.returncode == 0 else None
    except (OSError, subprocess.TimeoutExpired, ValueError):
        return None


def link_warnings(info: CanLinkInfo, config: BusConfig) -> list[str]:
    """Configuration problems of a real CAN controller that defeat fault recovery or traffic."""
    if info.kind != "can":
        return []
    warnings = []
    if not info.up:
        warnings.append(f"{info.name} is down ('ip link set {info.name} up')")
    if info.restart_ms == 0:
        warnings.append(
            f"{info.name} has restart-ms 0: after bus-off it stays off until restarted by hand "
            f"('ip link set {info.name} type can restart-ms 100' enables automatic recovery)"
        )
    if info.bitrate is not None and info.bitrate != config.bitrate:
        warnings.append(f"{info.name} runs at {info.bitrate} bit/s but the configuration says {config.bitrate}")
    return warnings


class CanPort:
    """The firmware's CAN port: filtered, non-raising send/poll with bus-health bookkeeping.

    ``receive_ids``: accepted data-frame ids (None = all). Ids > 0x7FF are extended frames.
    ``bus``: an already-open python-can bus to use instead of opening one from ``config``
    (e.g. :class:`FaultyBus`); the port takes ownership and shuts it down on :meth:`close`.
    ``tap``: called with a :class:`LogFrame` for every accepted data frame, every error frame
    and (``tap_tx``) every frame sent successfully, e.g. ``LogWriter(...).write_frame`` for a
    candump log of the live bus. Sent frames are stamped with the wall clock at send.
    """

    def __init__(
        self,
        config: BusConfig,
        receive_ids: Iterable[int] | None = None,
        *,
        bus: can.BusABC | None = None,
        on_state_change: StateCallback | None = None,
        tap: Callable[[LogFrame], None] | None = None,
        tap_tx: bool = True,
    ) -> None:
        self.config = config
        self.tap = tap
        self.tap_tx = tap_tx
        self.link_info: CanLinkInfo | None = None
        split = _split_ids(receive_ids)
        self._accept_all = split is None
        self._std_ids, self._ext_ids = split if split is not None else (frozenset(), frozenset())
        kernel_filters = None
        if split is not None:
            kernel_filters = [{"can_id": i, "can_mask": CAN_SFF_MASK, "extended": False} for i in sorted(split[0])]
            kernel_filters += [{"can_id": i, "can_mask": CAN_EFF_MASK, "extended": True} for i in sorted(split[1])]
            if not kernel_filters:
                # python-can treats [] as "no filter" (accept all). Data frames never carry
                # CAN_ERR_FLAG in their id, so this filter accepts none of them.
                kernel_filters = [{"can_id": _CAN_ERR_FLAG, "can_mask": _CAN_ERR_FLAG}]
        if bus is None:
            # Only SocketCAN filters in the kernel. Elsewhere python-can filters in user space,
            # which would also drop error frames, so the port filters by itself instead.
            bus = open_bus(config, kernel_filters if config.interface == "socketcan" else None)
            if config.interface == "socketcan":
                self.link_info = socketcan_link_info(config.channel)
                for warning in link_warnings(self.link_info, config) if self.link_info else ():
                    log.warning("CAN %s: %s", config.channel, warning)
        self._bus = bus
        self._recv = bus.recv
        self._send = bus.send
        self._tx_msg = can.Message(check=False)
        self.stats = PortStats()
        self.on_state_change = on_state_change
        self._polls_since_state_check = 0
        self._last_bus_state = self._read_bus_state()
        self._closed = False

    # ---- transmit -------------------------------------------------------------------------
    def send(self, can_id: int, data: bytes, timeout: float = 0.0) -> bool:
        """Queue one data frame. False (and counted) when the queue is full or sending failed."""
        if len(data) > MAX_CLASSIC_DLC:
            raise ValueError(f"{len(data)} data bytes > {MAX_CLASSIC_DLC} (classic CAN)")
        if not 0 <= can_id <= CAN_EFF_MASK:
            raise ValueError(f"bad CAN id {can_id!r}")
        # One Message reused for every send: python-can interfaces serialise or copy it in
        # send(), and building a Message per frame was a large part of the live loop's cost.
        # Its data is bytes, not the bytearray can.Message(data=...) makes: every interface reads
        # it as a buffer, and the virtual bus deep-copies the message once per receiver, where a
        # bytearray costs a reduce/reconstruct and bytes are shared (receivers still get the
        # bytearray their Message constructor makes).
        msg = self._tx_msg
        msg.arbitration_id = can_id
        msg.is_extended_id = can_id > CAN_SFF_MASK
        msg.data = data if type(data) is bytes else bytes(data)
        msg.dlc = len(data)
        try:
            self._send(msg, timeout)
        except (can.CanError, OSError) as exc:
            stats = self.stats
            if _is_queue_full(exc):
                stats.tx_full += 1
                n = stats.tx_full
                what = "transmit queue full"
            else:
                stats.tx_errors += 1
                n = stats.tx_errors
                what = "send failed"
                self._check_bus_state()  # bus-off shows here first on drivers with a state query
            if n == 1 or n % _LOG_EVERY_N_ERRORS == 0:
                log.warning("%s on %s (%d so far): %s", what, self.config.channel, n, exc)
            return False
        self.stats.tx_ok += 1
        if self.tap is not None and self.tap_tx:
            self.tap(LogFrame(time.time_ns() // 1000, self.config.channel, can_id, bytes(data),
                              extended=can_id > CAN_SFF_MASK))
        return True

    # ---- receive --------------------------------------------------------------------------
    def poll(self, max_frames: int = 1000) -> list[tuple[int, int, bytes]]:
        """Drain up to ``max_frames`` queued frames without blocking.

        Returns accepted data frames as ``(t_us, can_id, data)`` in arrival order; error frames
        update the stats/state and are not returned.
        """
        self._count_state_check()
        out: list[tuple[int, int, bytes]] = []
        recv = self._recv
        for _ in range(max_frames):
            try:
                msg = recv(0.0)
            except (can.CanError, OSError) as exc:
                self._count_rx_error(exc)
                break
            if msg is None:
                break
            item = self._accept(msg)
            if item is not None:
                out.append(item)
        return out

    def recv(self, timeout: float) -> tuple[int, int, bytes] | None:
        """Block up to ``timeout`` s for the next accepted data frame; None on timeout."""
        self._count_state_check()
        deadline = time.monotonic() + timeout
        left = timeout
        while True:
            try:
                msg = self._recv(left if left > 0.0 else 0.0)
            except (can.CanError, OSError) as exc:
                self._count_rx_error(exc)
                if left > 0.0:
                    time.sleep(left)  # a dead interface must not turn the caller's wait into a spin
                return None
            if msg is None:
                return None
            item = self._accept(msg)
            if item is not None:
                return item
            if left <= 0.0:
                return None
            left = deadline - time.monotonic()   # a dropped frame: wait out the rest only

    def _count_state_check(self) -> None:
        self._polls_since_state_check += 1
        if self._polls_since_state_check >= STATE_CHECK_POLLS:
            self._polls_since_state_check = 0
            self._check_bus_state()

    def _accept(self, msg: can.Message) -> tuple[int, int, bytes] | None:
        stats = self.stats
        if msg.is_error_frame:
            self._on_error_frame(msg)
            return None
        can_id = msg.arbitration_id
        if msg.is_remote_frame or (
            not self._accept_all and can_id not in (self._ext_ids if msg.is_extended_id else self._std_ids)
        ):
            stats.rx_filtered += 1  # the protocol has no remote frames: they count as unwanted
            return None
        t_us = round(msg.timestamp * 1e6)
        if stats.state is PortState.BUS_OFF:
            # A frame received after bus-off proves the controller is back on the bus.
            self._set_state(PortState.ACTIVE, t_us)
        stats.rx += 1
        data = bytes(msg.data)
        if self.tap is not None:
            self.tap(LogFrame(t_us, self.config.channel, can_id, data, extended=msg.is_extended_id))
        return (t_us, can_id, data)

    def _count_rx_error(self, exc: BaseException) -> None:
        self.stats.rx_errors += 1
        n = self.stats.rx_errors
        if n == 1 or n % _LOG_EVERY_N_ERRORS == 0:
            log.warning("receive failed on %s (%d so far): %s", self.config.channel, n, exc)

    # ---- bus health -----------------------------------------------------------------------
    def _on_error_frame(self, msg: can.Message) -> None:
        stats = self.stats
        stats.rx_error_frames += 1
        err = msg.arbitration_id
        stats.last_error_class = err
        t_us = round(msg.timestamp * 1e6)
        if self.tap is not None:
            self.tap(LogFrame(t_us, self.config.channel, err & CAN_ERR_MASK, bytes(msg.data), error=True))
        crtl = msg.data[ERR_DATA_CRTL] if (err & CAN_ERR_CRTL) and len(msg.data) > ERR_DATA_CRTL else 0
        if crtl & _CRTL_OVERFLOW:
            stats.rx_overflows += 1
        if err & CAN_ERR_BUSOFF:
            self._set_state(PortState.BUS_OFF, t_us)
        elif err & CAN_ERR_RESTARTED:
            self._set_state(PortState.ACTIVE, t_us)
        elif crtl & _CRTL_PASSIVE:
            if stats.state is not PortState.BUS_OFF:
                self._set_state(PortState.PASSIVE, t_us)
        elif crtl & CAN_ERR_CRTL_ACTIVE:
            self._set_state(PortState.ACTIVE, t_us)

    def _read_bus_state(self) -> can.BusState | None:
        try:
            return self._bus.state
        except (can.CanError, OSError, NotImplementedError):
            return None

    def _check_bus_state(self) -> None:
        # Only a *change* of bus.state is applied: interfaces without a state query always say
        # ACTIVE, which must not overrule what error frames told us.
        now = self._read_bus_state()
        if now is None or now == self._last_bus_state:
            return
        self._last_bus_state = now
        self._set_state(_FROM_BUS_STATE[now], round(time.time() * 1e6))

    def _set_state(self, new: PortState, t_us: int) -> None:
        stats = self.stats
        old = stats.state
        if new is old:
            return
        stats.state = new
        if new is PortState.BUS_OFF:
            stats.bus_off_events += 1
            log.error("CAN %s: bus-off", self.config.channel)
        elif new is PortState.PASSIVE:
            stats.passive_events += 1
            log.warning("CAN %s: error passive", self.config.channel)
        elif old is PortState.BUS_OFF:
            stats.recoveries += 1
            log.warning("CAN %s: recovered from bus-off", self.config.channel)
        else:
            log.info("CAN %s: error active again", self.config.channel)
        if self.on_state_change is not None:
            self.on_state_change(old, new, t_us)

    # ---- lifetime -------------------------------------------------------------------------
    @property
    def bus(self) -> can.BusABC:
        return self._bus

    def fileno(self) -> int:
        return self._bus.fileno()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._bus.shutdown()

    def __enter__(self) -> "CanPort":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FaultyBus(can.BusABC):
    """Fault-injection double around a real python-can bus (normally ``virtual``).

    Traffic passes through to ``inner``. Injected error frames are delivered before anything still
    queued on ``inner`` (poll first if the order matters). Faults are what SocketCAN shows:

    * :meth:`inject_error_frame` / :meth:`inject_error_passive` / :meth:`inject_error_active`
    * :meth:`inject_bus_off`: ``state`` becomes ERROR, a CAN_ERR_BUSOFF frame is queued and sends
      fail with ENETDOWN until :meth:`inject_restart` (CAN_ERR_RESTARTED, like ``restart-ms``).
    * :meth:`fill_tx_queue`: the next ``n`` sends fail with ENOBUFS (full netdev queue).
    """

    def __init__(self, inner: can.BusABC, **kwargs: Any) -> None:
        super().__init__(channel=getattr(inner, "channel_info", "faulty"), **kwargs)
        self.inner = inner
        self.channel_info = f"faulty({getattr(inner, 'channel_info', inner)})"
        self._injected: collections.deque[can.Message] = collections.deque()
        self._state = can.BusState.ACTIVE
        self._tx_full_left = 0
        self.sent_to_inner = 0

    def inject_error_frame(self, error_class: int, data: bytes = bytes(MAX_CLASSIC_DLC)) -> None:
        self._injected.append(can.Message(
            timestamp=time.time(), arbitration_id=error_class, is_extended_id=True,
            is_error_frame=True, data=data, check=False,
        ))

    def _crtl_frame(self, status: int) -> None:
        data = bytearray(MAX_CLASSIC_DLC)
        data[ERR_DATA_CRTL] = status
        self.inject_error_frame(CAN_ERR_CRTL, bytes(data))

    def inject_error_passive(self) -> None:
        self._state = can.BusState.PASSIVE
        self._crtl_frame(CAN_ERR_CRTL_TX_PASSIVE)

    def inject_error_active(self) -> None:
        self._state = can.BusState.ACTIVE
        self._crtl_frame(CAN_ERR_CRTL_ACTIVE)

    def inject_rx_overflow(self) -> None:
        self._crtl_frame(CAN_ERR_CRTL_RX_OVERFLOW)

    def inject_bus_off(self, *, error_frame: bool = True) -> None:
        """Bus-off; ``error_frame=False`` leaves only ``state`` to tell (drivers without frames)."""
        self._state = can.BusState.ERROR
        if error_frame:
            self.inject_error_frame(CAN_ERR_BUSOFF)

    def inject_restart(self, *, error_frame: bool = True) -> None:
        self._state = can.BusState.ACTIVE
        if error_frame:
            self.inject_error_frame(CAN_ERR_RESTARTED)

    def fill_tx_queue(self, n_sends: int) -> None:
        self._tx_full_left = n_sends

    @property
    def state(self) -> can.BusState:
        return self._state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self._state = new_state

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._state is can.BusState.ERROR:
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        if self._tx_full_left > 0:
            self._tx_full_left -= 1
            raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
        self.inner.send(msg, timeout)
        self.sent_to_inner += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._injected:
            return self._injected.popleft(), False
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()
