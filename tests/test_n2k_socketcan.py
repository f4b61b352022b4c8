"""The NMEA 2000 node live on a real SocketCAN vcan1 (``shipatt run --n2k-interface socketcan``).

A second node on vcan1 (python-can) requests Product Information and then claims the unit's
address with a higher-priority NAME: the unit must answer with a fast packet, move to another
address and go on sending from there. Skipped without vcan0 and vcan1 (.ci/socketcan-tier
creates both, natively or in the user-mode-Linux VM).
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from firmware_py import fast_packet, n2k

pytestmark = pytest.mark.socketcan

N2K = "vcan1"
REPO = Path(__file__).resolve().parents[1]
WINNER = n2k.Name(unique_number=1, manufacturer_code=100)      # lower NAME than the unit's default
REQUESTER = 77


def _frames_until(bus, pred, timeout):
    got, end = [], time.monotonic() + timeout
    while time.monotonic() < end:
        m = bus.recv(0.2)
        if m is None:
            continue
        got.append(m)
        if pred(m):
            return got, True
    return got, False


def _is_claim_from(address):
    def pred(m):
        h = n2k.parse_id(m.arbitration_id)
        return m.is_extended_id and h.pgn == n2k.ISO_ADDRESS_CLAIM and h.source == address
    return pred


@pytest.mark.skipif(not os.path.exists(f"/sys/class/net/{N2K}"), reason=f"no SocketCAN {N2K} (.ci/socketcan-tier makes one)")
def test_node_claims_answers_and_moves_on_vcan1(tmp_path):
    addr_file = tmp_path / "n2k.json"
    cfg = tmp_path / "shipatt.toml"
    cfg.write_text(f'[nmea2000]\naddress_file = "{addr_file}"\n')
    with can.Bus(interface="socketcan", channel=N2K) as bus:
        proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "--interface", "socketcan",
                                 "--channel", "vcan0", "--config", str(cfg), "--duration", "20",
                                 "--n2k-interface", "socketcan", "--n2k-channel", N2K],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _, ok = _frames_until(bus, _is_claim_from(35), 60)
            assert ok, "no address claim from 35"
            time.sleep(0.5)                                  # past the 250 ms settling
            bus.send(can.Message(arbitration_id=n2k.can_id(n2k.ISO_REQUEST, REQUESTER, 35),
                                 data=n2k.iso_request(n2k.PRODUCT_INFO), is_extended_id=True))
            r = fast_packet.Reassembler()

            def product_info(m):
                h = n2k.parse_id(m.arbitration_id)
                return h.pgn == n2k.PRODUCT_INFO and r.feed(h.source, h.pgn, bytes(m.data)) is not None
            _, ok = _frames_until(bus, product_info, 30)
            assert ok, "no Product Information answer"
            bus.send(can.Message(arbitration_id=n2k.can_id(n2k.ISO_ADDRESS_CLAIM, 35), data=WINNER.to_bytes(),
                                 is_extended_id=True))
            _, ok = _frames_until(bus, _is_claim_from(36), 30)
            assert ok, "the unit did not move to 36"

            def attitude_from_36(m):
                h = n2k.parse_id(m.arbitration_id)
                return h.pgn == n2k.ATTITUDE and h.source == 36
            got, ok = _frames_until(bus, attitude_from_36, 30)
            assert ok, "no attitude from the new address"
            # no master on vcan0: the attitude is not available, and says so
            assert bytes(got[-1].data[1:7]) == b"\xff\x7f" * 3
        finally:
            proc.terminate()
            out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "NMEA 2000: address 36 (claimed)" in err
    assert '"address": 36' in addr_file.read_text()
