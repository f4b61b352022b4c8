"""The NMEA 2000 node: PGN payloads decoded by the independent ``nmea2000`` package (canboat's
PGN database) and by cantools with our DBC, address claim contention against a second emulated
node, requests, heartbeat, fast packets, SIDs, bus load and the persisted address."""
from __future__ import annotations

import math
import random

import cantools
import pytest
from nmea2000 import NMEA2000Decoder

import dbc
from drivers.n2k_out import LogTransport, N2kOutput, load_address
from firmware_py import fast_packet, n2k
from firmware_py.frames import Mode, SternAccuracy, SternStatus
from firmware_py.n2k_node import CLAIM_SETTLE_US, ClaimState, N2kNode, NodeConfig, TRANSMIT_PGNS
from firmware_py.solution import Solution
from tools.busload import frame_bits_worst_case

DEG = math.pi / 180
EPOCH_US = 1_765_900_000_000_000
OUR_NAME = n2k.Name(unique_number=4711, manufacturer_code=2046)


def sol(roll=2.0, pitch=-1.0, heading=271.0, valid=True, tov_us=EPOCH_US, rate=(0.0, 0.0, -0.02),
        status=SternStatus.ALIGNED):
    return Solution(tov_us, roll * DEG, pitch * DEG, heading * DEG, rate, Mode.ALIGNED, status, valid,
                    SternAccuracy(0.001, 0.001, 0.002))


def decode_all(frames, t_s=1765900000.0):
    """Frames through the nmea2000 package, as candump -L lines (fast packets reassembled)."""
    d = NMEA2000Decoder()
    out = []
    for cid, data in frames:
        m = d.decode(f"({t_s:.6f}) can1 {cid:08X}#{data.hex().upper()}")
        if m is not None:
            out.append(m)
    return out


def fields(m) -> dict:
    return {f.id: f.value for f in m.fields}


def claimed_node(address=35, **kw) -> tuple[N2kNode, list]:
    node = N2kNode(NodeConfig(OUR_NAME, preferred_address=address, **kw))
    frames = node.start(0) + node.on_tick(CLAIM_SETTLE_US)
    assert node.state is ClaimState.CLAIMED
    return node, frames


def test_frame_bits_constant_is_the_busload_formula():
    assert n2k.FRAME_BITS == frame_bits_worst_case(8, extended=True)


def test_ids_round_trip_pdu1_and_pdu2():
    for pgn, dest in ((n2k.ATTITUDE, 255), (n2k.ISO_REQUEST, 17), (n2k.PGN_LIST, 3), (n2k.ISO_ADDRESS_CLAIM, 255)):
        h = n2k.parse_id(n2k.can_id(pgn, 42, dest))
        assert (h.pgn, h.source, h.dest, h.priority) == (pgn, 42, dest, n2k.PRIORITY[pgn])
    assert n2k.can_id(n2k.ATTITUDE, 0x23) == 0x0DF11923
    assert n2k.can_id(n2k.ISO_ADDRESS_CLAIM, 0x23) == 0x18EEFF23


def test_name_layout_decoded_by_nmea2000():
    name = n2k.Name(unique_number=0x12345, manufacturer_code=2046, device_instance=0x2B, system_instance=5)
    assert n2k.Name.from_bytes(name.to_bytes()) == name
    f = fields(decode_all([(n2k.can_id(n2k.ISO_ADDRESS_CLAIM, 35), name.to_bytes())])[0])
    assert f["uniqueNumber"] == 0x12345 and f["deviceFunction"] == "Ownship Attitude"
    assert f["deviceClass"] == "Navigation" and f["industryGroup"] == "Marine Industry"
    assert f["deviceInstanceLower"] == 0x2B & 7 and f["deviceInstanceUpper"] == 0x2B >> 3
    assert f["systemInstance"] == 5 and f["arbitraryAddressCapable"] == "Yes"


def test_cyclic_pgns_decoded_by_nmea2000_share_one_sid_per_instant():
    node, _ = claimed_node()
    s = sol(roll=2.0, pitch=-1.0, heading=271.0)
    frames = node.on_solution(CLAIM_SETTLE_US, s)
    msgs = {m.PGN: fields(m) for m in decode_all(frames)}
    assert set(msgs) == {n2k.ATTITUDE, n2k.VESSEL_HEADING, n2k.RATE_OF_TURN, n2k.SYSTEM_TIME}
    assert {f["sid"] for f in msgs.values()} == {0}
    a = msgs[n2k.ATTITUDE]
    assert a["yaw"] == pytest.approx(math.remainder(271.0 * DEG, 2 * math.pi), abs=1e-4)   # yaw in [-pi, pi)
    assert a["pitch"] == pytest.approx(-1.0 * DEG, abs=1e-4) and a["roll"] == pytest.approx(2.0 * DEG, abs=1e-4)
    h = msgs[n2k.VESSEL_HEADING]
    assert h["heading"] == pytest.approx(271.0 * DEG, abs=1e-4) and h["reference"] == "True"
    assert h["deviation"] is None and h["variation"] is None
    expected_rate = 0.02 * math.cos(2 * DEG) * math.cos(1 * DEG)     # -z body rate: turning to starboard
    assert msgs[n2k.RATE_OF_TURN]["rate"] == pytest.approx(expected_rate, abs=1e-7)
    t = msgs[n2k.SYSTEM_TIME]
    assert str(t["date"]) == "2025-12-16" and t["source"] == "GPS"
    # the next instant on the 10 Hz grid: the next SID
    later = node.on_solution(CLAIM_SETTLE_US + 100_000, sol(tov_us=EPOCH_US + 100_000))
    assert {fields(m)["sid"] for m in decode_all(later)} == {1}
    assert node.on_solution(CLAIM_SETTLE_US + 110_000, sol(tov_us=EPOCH_US + 110_000)) == []


def test_invalid_attitude_is_sent_as_not_available():
    node, _ = claimed_node()
    msgs = {m.PGN: fields(m) for m in decode_all(node.on_solution(CLAIM_SETTLE_US, sol(valid=False)))}
    assert msgs[n2k.ATTITUDE]["yaw"] is None and msgs[n2k.ATTITUDE]["roll"] is None
    assert msgs[n2k.ATTITUDE]["pitch"] is None
    assert msgs[n2k.VESSEL_HEADING]["heading"] is None and msgs[n2k.RATE_OF_TURN]["rate"] is None
    node2, _ = claimed_node()
    bad_time = {m.PGN: fields(m) for m in decode_all(node2.on_solution(
        CLAIM_SETTLE_US, sol(status=SternStatus.TIME_INVALID)))}
    assert bad_time[n2k.SYSTEM_TIME]["date"] is None and bad_time[n2k.SYSTEM_TIME]["time"] is None


def test_no_data_before_the_claim_settles():
    node = N2kNode(NodeConfig(OUR_NAME))
    claim = node.start(0)
    assert [n2k.parse_id(c).pgn for c, _ in claim] == [n2k.ISO_ADDRESS_CLAIM]
    assert node.on_solution(CLAIM_SETTLE_US - 1, sol()) == []
    assert node.on_solution(CLAIM_SETTLE_US, sol())          # claimed: heartbeat + data


class OtherNode:
    """A second node on the bus: claims an address with its own NAME."""

    def __init__(self, name: n2k.Name):
        self.name = name

    def claim(self, address: int) -> tuple[int, bytes]:
        return n2k.can_id(n2k.ISO_ADDRESS_CLAIM, address), self.name.to_bytes()


def test_losing_the_address_to_a_higher_priority_name_moves_ours():
    node, _ = claimed_node(address=35)
    winner = OtherNode(n2k.Name(unique_number=1, manufacturer_code=100))      # lower NAME: higher priority
    assert winner.name.value < OUR_NAME.value
    out = node.on_frame(1_000_000, *winner.claim(35))
    assert node.address == 36 and node.state is ClaimState.CLAIMING
    (cid, data), = out
    h = n2k.parse_id(cid)
    assert (h.pgn, h.source) == (n2k.ISO_ADDRESS_CLAIM, 36) and n2k.Name.from_bytes(data) == OUR_NAME
    # and data flows again from the new address once settled
    frames = node.on_solution(1_000_000 + CLAIM_SETTLE_US, sol(tov_us=EPOCH_US + 10**6))
    assert frames and all(n2k.parse_id(c).source == 36 for c, _ in frames)
    # the nmea2000 decoder sees our claim from 36 with our NAME
    m = decode_all(out)[0]
    assert m.source == 36 and fields(m)["uniqueNumber"] == OUR_NAME.unique_number


def test_a_lower_priority_name_is_defended_against():
    node, _ = claimed_node(address=35)
    loser = OtherNode(n2k.Name(unique_number=99, manufacturer_code=2047, device_function=255))
    assert loser.name.value > OUR_NAME.value
    out = node.on_frame(1_000_000, *loser.claim(35))
    assert node.address == 35 and node.state is ClaimState.CLAIMED
    assert [(n2k.parse_id(c).pgn, n2k.parse_id(c).source) for c, _ in out] == [(n2k.ISO_ADDRESS_CLAIM, 35)]


def test_moving_skips_addresses_others_hold_and_gives_up_when_none_is_left():
    node, _ = claimed_node(address=250)
    others = [OtherNode(n2k.Name(unique_number=k, manufacturer_code=1)) for k in range(3)]
    node.on_frame(0, *others[0].claim(251))
    node.on_frame(0, *others[1].claim(0))
    node.on_frame(0, *others[2].claim(250))            # takes ours
    assert node.address == 1                            # 251 and 0 are held: wraps past them
    # fill every address, then take ours again: nothing left
    crowd = [OtherNode(n2k.Name(unique_number=1000 + a, manufacturer_code=1)) for a in range(n2k.MAX_ADDRESS + 1)]
    for a, o in enumerate(crowd):
        if a != node.address:
            node.on_frame(0, *o.claim(a))
    out = node.on_frame(0, *crowd[node.address].claim(node.address))
    assert node.state is ClaimState.CANNOT_CLAIM
    assert [n2k.parse_id(c).source for c, _ in out] == [n2k.NULL_ADDRESS]
    assert node.on_solution(10**7, sol()) == []        # silent
    req = n2k.can_id(n2k.ISO_REQUEST, 7, n2k.BROADCAST), n2k.iso_request(n2k.ISO_ADDRESS_CLAIM)
    assert [n2k.parse_id(c).source for c, _ in node.on_frame(0, *req)] == [n2k.NULL_ADDRESS]


def request(node, pgn, dest, requester=9):
    return node.on_frame(2_000_000, n2k.can_id(n2k.ISO_REQUEST, requester, dest), n2k.iso_request(pgn))


@pytest.mark.parametrize("pgn", [p for p in TRANSMIT_PGNS if p != n2k.ISO_ACK])
def test_every_pgn_it_sends_is_answered_on_request(pgn):
    node, _ = claimed_node()
    node.on_solution(CLAIM_SETTLE_US, sol())
    for dest in (35, n2k.BROADCAST):
        msgs = decode_all(request(node, pgn, dest))
        assert msgs and {m.PGN for m in msgs} == {pgn}, pgn
        assert all(m.source == 35 for m in msgs)


def test_product_info_and_pgn_list_as_fast_packets():
    node, _ = claimed_node()
    frames = request(node, n2k.PRODUCT_INFO, 35)
    assert len(frames) == 20                     # 134 bytes: 6 + 19 x 7
    (m,) = decode_all(frames)
    f = fields(m)
    assert f["modelId"] == "shipatt stern attitude unit" and f["nmea2000Version"] == pytest.approx(2.1)
    lists = decode_all(request(node, n2k.PGN_LIST, 35, requester=9))
    assert [fields(m)["functionCode"] for m in lists] == ["Transmit PGN list", "Receive PGN list"]
    assert all(m.destination == 9 for m in lists)      # PDU1: to the requester
    sent = [e["pgn"].value for e in fields(lists[0])["##list##"]]
    assert sent == list(TRANSMIT_PGNS)


def test_unknown_request_to_us_is_nacked_and_a_global_one_ignored():
    node, _ = claimed_node()
    (m,) = decode_all(request(node, 130306, 35, requester=9))
    assert m.PGN == n2k.ISO_ACK and fields(m)["control"] == "NAK" and fields(m)["pgn"] == 130306
    assert m.destination == 9
    assert request(node, 130306, n2k.BROADCAST) == []
    assert request(node, n2k.ATTITUDE, 77) == []        # for another node


def test_heartbeat_every_60_s():
    node, frames = claimed_node()
    t0 = CLAIM_SETTLE_US
    beats = [t0] if any(n2k.parse_id(c).pgn == n2k.HEARTBEAT for c, _ in frames) else []
    for k in range(1, 1901):                 # 190 s of 10 Hz ticks
        t = t0 + k * 100_000
        if any(n2k.parse_id(c).pgn == n2k.HEARTBEAT for c, _ in node.on_tick(t)):
            beats.append(t)
    assert [b - t0 for b in beats] == [0, 60_000_000, 120_000_000, 180_000_000]
    f = fields(decode_all([node._heartbeat()])[0])
    assert f["dataTransmitOffset"] == pytest.approx(60.0) and f["equipmentStatus"] == "Operational"


def test_fast_packet_reassembly_interleaved_and_out_of_order():
    payload = n2k.product_info(n2k.ProductInfo(model_id="unit A"))
    other = n2k.product_info(n2k.ProductInfo(model_id="unit B", serial_code="42"))
    fa, fb = fast_packet.split(payload, 3), fast_packet.split(other, 5)
    assert len(fa) == 20 and all(len(f) == 8 for f in fa)
    r = fast_packet.Reassembler()
    got = []
    for x, y in zip(fa, fb):                 # two sources interleaved
        got += [p for p in (r.feed(10, n2k.PRODUCT_INFO, x), r.feed(11, n2k.PRODUCT_INFO, y)) if p]
    assert got == [payload, other]
    broken = fa[:5] + fa[6:]                 # a lost frame: no payload, never a wrong one
    assert [p for p in (r.feed(10, n2k.PRODUCT_INFO, f) for f in broken) if p] == []
    assert r.dropped == 1
    rng = random.Random(7)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, fast_packet.MAX_PAYLOAD + 1)))
        out = [r.feed(1, 130820, f) for f in fast_packet.split(data, rng.randrange(8))]
        assert out[-1] == data and not any(out[:-1])
    with pytest.raises(ValueError):
        fast_packet.split(bytes(224), 0)


def test_bus_load_at_the_highest_rates_stays_under_30_percent():
    rates = dict.fromkeys((n2k.ATTITUDE, n2k.VESSEL_HEADING, n2k.RATE_OF_TURN, n2k.SYSTEM_TIME), 100.0)
    assert n2k.bus_load(rates) == pytest.approx(0.256)
    NodeConfig(OUR_NAME, rates_hz=rates)
    assert n2k.bus_load(dict.fromkeys(rates, 10.0)) == pytest.approx(0.0256)
    with pytest.raises(ValueError, match="rate"):
        NodeConfig(OUR_NAME, rates_hz={n2k.ATTITUDE: 200.0})


def test_cantools_decodes_our_frames_with_the_dbc_also_after_a_move():
    db = cantools.database.load_file(dbc.path(dbc.NMEA2000), strict=True)
    node, frames = claimed_node()
    frames += node.on_solution(CLAIM_SETTLE_US, sol(roll=2.0, pitch=-1.0, heading=271.0))
    byname = {db.get_message_by_frame_id(c).name: db.decode_message(c, d, decode_choices=False) for c, d in frames}
    assert byname["ATTITUDE_127257"]["ROLL"] == pytest.approx(2.0 * DEG, abs=1e-4)
    assert byname["VESSEL_HEADING_127250"]["HEADING"] == pytest.approx(271.0 * DEG, abs=1e-4)
    assert byname["ISO_ADDRESS_CLAIM_60928"]["DEVICE_CLASS"] == 60
    assert byname["ISO_ADDRESS_CLAIM_60928"]["DEVICE_FUNCTION"] == 140
    masked = cantools.database.load_file(dbc.path(dbc.NMEA2000), frame_id_mask=0x03FFFF00)
    moved = n2k.can_id(n2k.ATTITUDE, 36)
    assert masked.get_message_by_frame_id(moved).name == "ATTITUDE_127257"
    na = db.decode_message(n2k.can_id(n2k.ATTITUDE, 35), n2k.attitude(0, None, None, None))
    assert na["ROLL"] == "NotAvailable"


def test_a_claim_that_settles_on_a_solution_is_saved_at_once(tmp_path):
    # the node ticks itself on every solution, so its claim can settle there, between two polls;
    # a unit stopped before the next poll must not lose the address it claimed
    path = str(tmp_path / "n2k.json")
    out = N2kOutput(N2kNode(NodeConfig(OUR_NAME)), LogTransport(str(tmp_path / "n2k.log")), path)
    out.on_tick(0)
    out.on_solution(CLAIM_SETTLE_US, sol())
    assert out.node.state is ClaimState.CLAIMED
    assert load_address(path) == (35, None)
    out.close()


def test_the_claimed_address_persists_across_restarts(tmp_path):
    path = str(tmp_path / "n2k.json")
    log = str(tmp_path / "n2k.log")
    out = N2kOutput(N2kNode(NodeConfig(OUR_NAME)), LogTransport(log), path)
    out.on_tick(0)
    out.on_tick(CLAIM_SETTLE_US)
    assert load_address(path) == (35, None)
    winner = OtherNode(n2k.Name(unique_number=1, manufacturer_code=100))
    out.transport.poll = lambda: [(10**6, *winner.claim(35))]     # the other node's claim arrives
    out.on_tick(10**6)
    out.transport.poll = lambda: []
    out.on_tick(10**6 + CLAIM_SETTLE_US)
    out.close()
    assert load_address(path) == (36, None)
    # restart: the stored address is claimed, not the configured one
    stored, warning = load_address(path)
    node = N2kNode(NodeConfig(OUR_NAME), stored)
    assert n2k.parse_id(node.start(0)[0][0]).source == 36
    (tmp_path / "bad.json").write_text("{not json")
    assert load_address(str(tmp_path / "bad.json"))[0] is None
    assert "no N2K address file" in load_address(str(tmp_path / "missing.json"))[1]
