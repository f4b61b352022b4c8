"""CanPort on the virtual bus: configuration, filters, send/poll/recv, injected faults."""
from __future__ import annotations

import random
import time

import can
import pytest

from drivers import bus as busmod
from drivers.bus import (
    CAN_ERR_ACK, CAN_ERR_PROT, BusConfig, BusConfigError, CanPort, FaultyBus,
    MulticastOutsideNetnsError, PortState,
)
from drivers.netns import in_private_netns


# ---- configuration ----------------------------------------------------------------------------
def test_unknown_interface_is_a_clear_error():
    with pytest.raises(BusConfigError, match="unknown CAN interface 'pcan'.*socketcan, virtual, udp_multicast"):
        BusConfig(interface="pcan")


@pytest.mark.parametrize("kwargs, match", [
    ({"interface": "udp_multicast", "channel": "vcan0"}, "multicast group address"),
    ({"interface": "udp_multicast", "channel": "10.0.0.1"}, "multicast group address"),
    ({"bitrate": 0}, "bitrate"),
    ({"bitrate": 2_000_000}, "bitrate"),
    ({"port": 70000}, "port"),
    ({"channel": ""}, "channel"),
    ({"rx_queue_size": -1}, "rx_queue_size"),
])
def test_bad_config_values_rejected(kwargs, match):
    with pytest.raises(BusConfigError, match=match):
        BusConfig(**kwargs)


def test_from_mapping_rejects_unknown_keys():
    assert BusConfig.from_mapping({"interface": "socketcan", "channel": "can0"}).channel == "can0"
    with pytest.raises(BusConfigError, match="bitrat"):
        BusConfig.from_mapping({"interface": "socketcan", "bitrat": 250000})


def test_socketcan_missing_interface_error_names_it():
    with pytest.raises(can.CanInitializationError, match="'nosuchcan7' does not exist"):
        CanPort(BusConfig(interface="socketcan", channel="nosuchcan7"))


@pytest.mark.skipif(in_private_netns(), reason="this check is about the normal namespace")
def test_udp_multicast_refused_outside_private_netns(monkeypatch):
    opened = []
    monkeypatch.setattr(can, "Bus", lambda *a, **k: opened.append(k))
    with pytest.raises(MulticastOutsideNetnsError, match="refusing to open udp_multicast"):
        CanPort(BusConfig(interface="udp_multicast", channel="239.74.163.2"))
    assert opened == []  # refused before any socket was created


@pytest.mark.skipif(in_private_netns(), reason="this check is about the normal namespace")
def test_udp_multicast_env_marker_cannot_fake_privacy_but_override_can(monkeypatch):
    opened = []
    monkeypatch.setattr(can, "Bus", lambda *a, **k: opened.append(k) or "bus")
    monkeypatch.setenv(busmod.netns.NETNS_ENV_MARKER, "1")
    with pytest.raises(MulticastOutsideNetnsError):
        busmod.open_bus(BusConfig(interface="udp_multicast", channel="239.74.163.2"))
    cfg = BusConfig(interface="udp_multicast", channel="239.74.163.2", port=43200,
                    allow_multicast_outside_netns=True)
    assert busmod.open_bus(cfg) == "bus"  # (python-can is stubbed: no socket is opened here)
    assert opened == [{"interface": "udp_multicast", "channel": "239.74.163.2", "port": 43200,
                       "hop_limit": 1, "fd": False}]


def test_udp_multicast_guard_reads_this_process_interfaces(tmp_path):
    only_lo = tmp_path / "dev_lo"
    only_lo.write_text("Inter-|Receive\n face |bytes\n    lo: 1 2 3\n")
    with_eth = tmp_path / "dev_eth"
    with_eth.write_text("Inter-|Receive\n face |bytes\n    lo: 1 2 3\n  eth0: 4 5 6\n")
    assert busmod.netns.in_private_netns(str(only_lo))
    assert not busmod.netns.in_private_netns(str(with_eth))
    assert not busmod.netns.in_private_netns(str(tmp_path / "missing"))


# ---- virtual bus traffic ----------------------------------------------------------------------
def test_virtual_send_receive_with_filters(virtual_channel):
    rng = random.Random(42)
    accepted = {0x100, 0x2A0, 0x18FF0001}
    ids = [0x100, 0x101, 0x2A0, 0x7FF, 0x18FF0001, 0x18FF0002]
    sent = [(rng.choice(ids), rng.randbytes(rng.randrange(9))) for _ in range(300)]
    with CanPort(BusConfig(channel=virtual_channel), receive_ids=accepted) as rx, \
            CanPort(BusConfig(channel=virtual_channel)) as tx, \
            can.Bus(interface="virtual", channel=virtual_channel) as raw:
        t_before = time.time()
        for can_id, data in sent:
            assert tx.send(can_id, data)
        # Same numeric id but extended: must not pass a standard-id filter.
        raw.send(can.Message(arbitration_id=0x100, is_extended_id=True, data=b"\x99"))
        got = rx.poll()
        assert rx.poll() == []
    want = [(i, d) for i, d in sent if i in accepted]
    assert [(i, d) for _, i, d in got] == want
    assert all(type(d) is bytes for _, _, d in got)
    assert rx.stats.rx == len(want)
    assert rx.stats.rx_filtered == len(sent) - len(want) + 1
    assert tx.stats.tx_ok == len(sent)
    # Virtual-bus timestamps are time.time() at send, as integer microseconds, in order.
    times = [t for t, _, _ in got]
    assert times == sorted(times)
    assert t_before * 1e6 - 1 <= times[0] and times[-1] <= time.time() * 1e6 + 1


def test_remote_frames_are_not_returned(virtual_channel):
    with CanPort(BusConfig(channel=virtual_channel)) as rx, \
            can.Bus(interface="virtual", channel=virtual_channel) as raw:
        raw.send(can.Message(arbitration_id=0x10, is_remote_frame=True, dlc=4, is_extended_id=False))
        raw.send(can.Message(arbitration_id=0x10, data=b"\x01", is_extended_id=False))
        assert [(i, d) for _, i, d in rx.poll()] == [(0x10, b"\x01")]
        assert rx.stats.rx_filtered == 1


def test_poll_is_bounded_and_recv_waits_for_accepted_frame(virtual_channel):
    with CanPort(BusConfig(channel=virtual_channel), receive_ids=[0x10]) as rx, \
            CanPort(BusConfig(channel=virtual_channel)) as tx:
        for k in range(10):
            tx.send(0x10, bytes([k]))
        assert [d for _, _, d in rx.poll(max_frames=4)] == [bytes([k]) for k in range(4)]
        assert len(rx.poll()) == 6
        tx.send(0x11, b"skip")
        tx.send(0x10, b"take")
        item = rx.recv(timeout=1.0)
        assert item is not None and item[1:] == (0x10, b"take")
        assert rx.recv(timeout=0.01) is None
        assert rx.stats.rx_filtered == 1


def test_sent_frames_keep_the_callers_bytes_and_arrive_as_python_can_messages(virtual_channel):
    # the port reuses one Message and hands bytes (not a fresh bytearray) to the interface
    with CanPort(BusConfig(channel=virtual_channel)) as tx, \
            can.Bus(interface="virtual", channel=virtual_channel) as raw:
        buf = bytearray(b"\x01\x02\x03")
        assert tx.send(0x10, buf)
        buf[0] = 0xFF                       # the caller reuses its buffer after the send
        assert tx.send(0x18FF0001, b"\xaa" * 8)
        assert tx.send(0x11, b"")
        got = [raw.recv(1.0) for _ in range(3)]
    assert [(m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data)) for m in got] == [
        (0x10, False, 3, b"\x01\x02\x03"), (0x18FF0001, True, 8, b"\xaa" * 8), (0x11, False, 0, b"")]
    assert all(type(m.data) is bytearray and not m.is_error_frame for m in got)


def test_recv_alone_filters_counts_errors_and_checks_bus_state(virtual_channel):
    # run_live receives with recv only: it must do everything poll does for the loop
    fb, port, peer = _faulty_pair(virtual_channel, receive_ids=[0x20])
    with port, peer:
        peer.send(0x21, b"foreign")
        fb.inject_error_frame(CAN_ERR_PROT)
        peer.send(0x20, b"mine")
        item = port.recv(1.0)
        assert item is not None and item[1:] == (0x20, b"mine")
        assert (port.stats.rx, port.stats.rx_filtered, port.stats.rx_error_frames) == (1, 1, 1)
        assert port.recv(0.0) is None
        fb.inject_bus_off(error_frame=False)        # only bus.state tells
        for _ in range(busmod.STATE_CHECK_POLLS):
            port.recv(0.0)
        assert port.stats.state is PortState.BUS_OFF and port.stats.bus_off_events == 1


def test_send_rejects_invalid_frames(virtual_channel):
    with CanPort(BusConfig(channel=virtual_channel)) as tx:
        with pytest.raises(ValueError):
            tx.send(0x10, bytes(9))
        with pytest.raises(ValueError):
            tx.send(0x2000_0000, b"")


def test_full_receive_queue_counts_tx_full_not_fatal(virtual_channel):
    # A bounded virtual receive queue stands in for a full transmit path.
    with CanPort(BusConfig(channel=virtual_channel, rx_queue_size=3)) as rx, \
            CanPort(BusConfig(channel=virtual_channel)) as tx:
        results = [tx.send(0x10, bytes([k]), timeout=0.0) for k in range(5)]
        assert results == [True, True, True, False, False]
        assert (tx.stats.tx_ok, tx.stats.tx_full, tx.stats.tx_errors) == (3, 2, 0)
        assert [d for _, _, d in rx.poll()] == [b"\x00", b"\x01", b"\x02"]
        assert tx.send(0x10, b"\x05")  # drained: sending works again, no restart
        assert [d for _, _, d in rx.poll()] == [b"\x05"]


# ---- injected faults --------------------------------------------------------------------------
def _faulty_pair(channel, receive_ids=None, on_state_change=None):
    fb = FaultyBus(can.Bus(interface="virtual", channel=channel))
    port = CanPort(BusConfig(channel=channel), receive_ids, bus=fb, on_state_change=on_state_change)
    peer = CanPort(BusConfig(channel=channel))
    return fb, port, peer


def test_error_frames_counted_not_returned(virtual_channel):
    fb, port, peer = _faulty_pair(virtual_channel, receive_ids=[0x20])
    with port, peer:
        peer.send(0x20, b"a")
        assert [d for _, _, d in port.poll()] == [b"a"]
        fb.inject_error_frame(CAN_ERR_PROT)
        fb.inject_error_frame(CAN_ERR_ACK)
        peer.send(0x20, b"b")
        assert [d for _, _, d in port.poll()] == [b"b"]
        assert port.stats.rx_error_frames == 2
        assert port.stats.last_error_class == CAN_ERR_ACK
        assert port.stats.state is PortState.ACTIVE  # bus errors alone change no state
        fb.inject_rx_overflow()
        assert port.poll() == []
        assert port.stats.rx_overflows == 1 and port.stats.rx_error_frames == 3


def test_bus_off_detected_and_recovered_without_restart(virtual_channel):
    changes = []
    fb, port, peer = _faulty_pair(virtual_channel, [0x20], lambda o, n, t: changes.append((o, n)))
    with port, peer:
        assert port.send(0x30, b"ok")
        fb.inject_bus_off()
        assert port.poll() == []
        assert port.stats.state is PortState.BUS_OFF and port.stats.bus_off_events == 1
        assert not port.send(0x30, b"lost")
        assert (port.stats.tx_errors, port.stats.tx_full) == (1, 0)
        fb.inject_restart()  # what the kernel does after restart-ms
        assert port.poll() == []
        assert port.stats.state is PortState.ACTIVE and port.stats.recoveries == 1
        assert port.send(0x30, b"again")
        peer.send(0x20, b"in")
        assert [d for _, _, d in port.poll()] == [b"in"]
        assert [d for _, _, d in peer.poll()] == [b"ok", b"again"]
    assert changes == [(PortState.ACTIVE, PortState.BUS_OFF), (PortState.BUS_OFF, PortState.ACTIVE)]


def test_bus_off_from_state_only_seen_on_send_failure(virtual_channel):
    fb, port, peer = _faulty_pair(virtual_channel)
    with port, peer:
        fb.inject_bus_off(error_frame=False)
        assert port.poll() == []
        assert port.stats.state is PortState.ACTIVE  # nothing told us yet
        assert not port.send(0x30, b"x")
        assert port.stats.state is PortState.BUS_OFF
        fb.inject_restart(error_frame=False)
        for _ in range(busmod.STATE_CHECK_POLLS):  # the periodic bus.state check sees recovery
            port.poll()
        assert port.stats.state is PortState.ACTIVE and port.stats.recoveries == 1


def test_bus_off_from_state_seen_by_periodic_poll_check(virtual_channel):
    fb, port, peer = _faulty_pair(virtual_channel)
    with port, peer:
        fb.inject_bus_off(error_frame=False)
        for _ in range(busmod.STATE_CHECK_POLLS - 1):
            port.poll()
        assert port.stats.state is PortState.ACTIVE
        port.poll()
        assert port.stats.state is PortState.BUS_OFF


def test_frame_received_after_bus_off_means_recovered(virtual_channel):
    fb, port, peer = _faulty_pair(virtual_channel)
    with port, peer:
        fb.inject_error_frame(busmod.CAN_ERR_BUSOFF)
        port.poll()
        assert port.stats.state is PortState.BUS_OFF
        peer.send(0x40, b"hello")
        assert [d for _, _, d in port.poll()] == [b"hello"]
        assert port.stats.state is PortState.ACTIVE and port.stats.recoveries == 1


def test_error_passive_and_back_to_active(virtual_channel):
    fb, port, peer = _faulty_pair(virtual_channel)
    with port, peer:
        fb.inject_error_passive()
        port.poll()
        assert port.stats.state is PortState.PASSIVE and port.stats.passive_events == 1
        assert port.send(0x50, b"p")  # error passive still transmits
        fb.inject_error_active()
        port.poll()
        assert port.stats.state is PortState.ACTIVE and port.stats.recoveries == 0


def test_injected_full_tx_queue_counted_then_clears(virtual_channel):
    fb, port, peer = _faulty_pair(virtual_channel)
    with port, peer:
        fb.fill_tx_queue(3)
        results = [port.send(0x60, bytes([k])) for k in range(5)]
        assert results == [False, False, False, True, True]
        assert (port.stats.tx_full, port.stats.tx_errors, port.stats.tx_ok) == (3, 0, 2)
        assert [d for _, _, d in peer.poll()] == [b"\x03", b"\x04"]
        assert port.stats.state is PortState.ACTIVE


def test_close_is_idempotent_and_shuts_bus(virtual_channel):
    port = CanPort(BusConfig(channel=virtual_channel))
    port.close()
    port.close()
    with pytest.raises(can.CanOperationError):
        port.bus.send(can.Message(arbitration_id=1))


# ---- live logging tap -------------------------------------------------------------------------
def test_tap_logs_rx_tx_and_error_frames_in_candump_format(virtual_channel):
    import io

    from drivers.candump import LogWriter, read_log
    buf = io.StringIO()
    writer = LogWriter(buf, channel="can0")
    fb = FaultyBus(can.Bus(interface="virtual", channel=virtual_channel))
    with CanPort(BusConfig(channel=virtual_channel), [0x20], bus=fb, tap=writer.write_frame) as port, \
            CanPort(BusConfig(channel=virtual_channel)) as peer:
        peer.send(0x20, b"\x01\x02")
        peer.send(0x21, b"filtered")
        assert len(port.poll()) == 1
        fb.inject_error_frame(CAN_ERR_PROT, bytes(8))
        port.poll()
        assert port.send(0x18FF0001, b"\xaa")
        fb.fill_tx_queue(1)
        assert not port.send(0x30, b"dropped")  # not sent, so not logged
    buf.seek(0)
    logged = list(read_log(buf))
    assert [(f.channel, f.can_id, f.data, f.extended, f.error) for f in logged] == [
        (virtual_channel, 0x20, b"\x01\x02", False, False),
        (virtual_channel, CAN_ERR_PROT, bytes(8), False, True),
        (virtual_channel, 0x18FF0001, b"\xaa", True, False),
    ]
    assert [f.t_us for f in logged] == sorted(f.t_us for f in logged)


# ---- SocketCAN link details -------------------------------------------------------------------
# Captured from `ip -details -json link show dev vcan0` (iproute2 6.x).
_VCAN_JSON = ('[{"ifindex":2,"ifname":"vcan0","flags":["NOARP","UP","LOWER_UP"],"mtu":72,'
              '"link_type":"can","linkinfo":{"info_kind":"vcan"},"num_tx_queues":1}]')
# Shape iproute2 prints for a real controller (ip/iplink_can.c), here bus-off without restart.
_CAN_JSON = ('[{"ifindex":3,"ifname":"can0","flags":["NOARP","UP","LOWER_UP","ECHO"],"mtu":16,'
             '"linkinfo":{"info_kind":"can","info_data":{"ctrlmode":[],"state":"BUS-OFF",'
             '"berr_counter":{"tx":248,"rx":0},"restart_ms":0,"bittiming":{"bitrate":250000,'
             '"sample_point":"0.875","tq":250,"prop_seg":6,"phase_seg1":7,"phase_seg2":2,"sjw":1},'
             '"clock":8000000}}}]')


def test_parse_link_info_and_warnings():
    vcan = busmod.parse_link_info(_VCAN_JSON)
    assert (vcan.name, vcan.kind, vcan.up, vcan.restart_ms, vcan.bitrate) == ("vcan0", "vcan", True, None, None)
    assert busmod.link_warnings(vcan, BusConfig(interface="socketcan")) == []
    real = busmod.parse_link_info(_CAN_JSON)
    assert (real.kind, real.state, real.restart_ms, real.bitrate) == ("can", "BUS-OFF", 0, 250000)
    warnings = busmod.link_warnings(real, BusConfig(interface="socketcan", channel="can0", bitrate=500000))
    assert len(warnings) == 2
    assert "restart-ms 0" in warnings[0] and "250000 bit/s" in warnings[1]


def test_receive_failure_is_counted_not_raised(virtual_channel):
    port = CanPort(BusConfig(channel=virtual_channel))
    port.bus.shutdown()  # the interface disappears under the port
    assert port.poll() == []
    assert port.recv(0.01) is None
    assert port.stats.rx_errors == 2
    assert not port.send(0x1, b"")
    assert port.stats.tx_errors == 1
    port.close()
