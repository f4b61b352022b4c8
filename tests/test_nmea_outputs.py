"""End to end: the firmware over a simulated sea-state-5 run, with every output port at once.

A pty pair is the serial line (pyserial opens it at the configured baud; the test reads the
other end), UDP goes to 127.0.0.1, a file gets TAG blocks, the NMEA 2000 node writes a candump
log. Independent decoders (pynmeagps, the nmea2000 package, cantools with the DBCs) read them
back, and every decoded heading/roll/pitch must match the STERN_ATTITUDE frame of the same
instant (decoded by cantools from the firmware's own CAN output).
"""
from __future__ import annotations

import io
import math
import os
import select
import socket
import subprocess
import sys
import termios
import threading
from pathlib import Path

import cantools
import pytest
from nmea2000 import NMEA2000Decoder
from pynmeagps import NMEAReader

import dbc
from drivers import outputs as outputs_mod
from drivers.firmware_host import replay
from firmware_py import n2k
from firmware_py.codec import Codec
from firmware_py.config import default_config, with_overrides
from firmware_py.loop import Firmware
from tools.sim.harness import frames_of, simulate_run

EPOCH_US = 1_765_900_000_000_000          # ship time of the run's start (unix us)
DAY_MS = 86_400_000
SENTENCES = ["HDT", "THS", "ROT", "PASHR", "PHTRO", "PHINF"]
STERN_LSB_DEG = 0.005                      # STERN_ATTITUDE resolution
N2K_LSB_RAD = 1e-4


class PtyReader(threading.Thread):
    """Drains the master side of a pty (what a receiver on the serial line gets)."""

    def __init__(self, fd: int):
        super().__init__(daemon=True)
        self.fd, self.data, self.done = fd, bytearray(), threading.Event()

    def run(self) -> None:
        while True:
            r, _, _ = select.select([self.fd], [], [], 0.05)
            if r:
                try:
                    chunk = os.read(self.fd, 65536)
                except OSError:      # EIO: the writer closed the line
                    return
                if not chunk:
                    return
                self.data += chunk
            elif self.done.is_set():
                return


def stern_instants(sent) -> dict[int, tuple[float, float, float, bool]]:
    """STERN_TOV (us) -> (roll, pitch, heading in deg, ATT_VALID), decoded by cantools."""
    db = cantools.database.load_file(dbc.path())
    att_id = db.get_message_by_name("STERN_ATTITUDE").frame_id
    time_id = db.get_message_by_name("STERN_TIME").frame_id
    out, pending = {}, None
    for t, cid, data in sent:
        if cid == att_id:
            pending = db.decode_message(cid, data, decode_choices=False)
        elif cid == time_id and pending is not None:
            wire = db.decode_message(cid, data, decode_choices=False)["STERN_TOV"]
            tov = t + ((wire - t + (1 << 31)) % (1 << 32)) - (1 << 31)   # unwrap the 32-bit TOV near t
            out[tov] = (pending["ROLL"], pending["PITCH"], pending["HEADING"], bool(pending["ATT_VALID"]))
            pending = None
    return out


def angle_diff(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nmea")
    frames = frames_of(simulate_run("ship-ss5", duration=20.0, seed=3), seed=3, epoch_us=EPOCH_US)
    cfg = with_overrides(default_config(), "nmea0183", sentences=SENTENCES)
    master, slave = os.openpty()
    reader = PtyReader(master)
    reader.start()
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    nmea_file, n2k_log = tmp / "out.nmea", tmp / "n2k.log"
    targets = [f"serial:{os.ttyname(slave)}:38400", f"udp:127.0.0.1:{udp.getsockname()[1]}", f"file:{nmea_file}"]
    db = cantools.database.load_file(dbc.path())
    outs = outputs_mod.build(cfg, lambda: Codec(db), targets, n2k_log=str(n2k_log))
    line = termios.tcgetattr(slave)
    sent = []
    fw = Firmware(cfg, Codec(db))
    replay(fw, frames, int(1e6 / cfg.rates.loop_hz), lambda t, c, d: sent.append((t, c, d)), outputs=outs)
    summary = outs.summary()
    outs.close()
    os.close(slave)
    reader.done.set()
    reader.join(10)
    udp.setblocking(False)
    datagrams = []
    while True:
        try:
            datagrams.append(udp.recv(4096))
        except BlockingIOError:
            break
    udp.close()
    os.close(master)
    return {"stern": stern_instants(sent), "serial": bytes(reader.data), "udp": datagrams,
            "file": nmea_file.read_bytes().decode("ascii"), "n2k": n2k_log.read_text(), "line": line,
            "summary": summary, "fw": fw}


def sentences_of(text: str) -> list[str]:
    return [s + "\r\n" for s in text.split("\r\n") if s]


def test_serial_line_at_the_configured_baud_carries_what_the_file_and_udp_carry(run):
    assert run["line"][4] == termios.B38400 and run["line"][5] == termios.B38400   # ispeed, ospeed
    serial = sentences_of(run["serial"].decode("ascii"))
    in_file = [line.split("\\", 2)[2] for line in sentences_of(run["file"])]
    assert len(serial) > 500 and serial == in_file
    assert [d.decode("ascii") for d in run["udp"]] == serial      # one sentence per datagram
    assert "dropped" not in run["summary"]


def test_pynmeagps_reads_the_serial_line_and_it_matches_stern_attitude(run):
    stern = run["stern"]
    by_tod = {(tov // 1000) % DAY_MS: v for tov, v in stern.items()}
    msgs = [m for _raw, m in NMEAReader(io.BytesIO(run["serial"]), validate=1, quitonerror=2)]
    checked = valid = 0
    last_hdt = None
    for m in msgs:
        if m.msgID == "HDT":
            last_hdt = m.headingT
        if m.msgID != "ASHR":
            continue
        t = m.utctime
        tod = ((t.hour * 60 + t.minute) * 60 + t.second) * 1000 + t.microsecond // 1000
        roll, pitch, heading, ok = by_tod[tod]
        assert (m.gnssQual == 1) == ok
        if ok:
            assert angle_diff(m.trueHdg, heading) <= STERN_LSB_DEG + 1e-9
            assert abs(m.roll - roll) <= STERN_LSB_DEG + 1e-9 and abs(m.pitch - pitch) <= STERN_LSB_DEG + 1e-9
            assert last_hdt is not None and angle_diff(last_hdt, heading) <= STERN_LSB_DEG + 1e-9
            valid += 1
        last_hdt = None
        checked += 1
    assert checked >= 190 and valid >= 180             # 20 s at 10 Hz, valid from the first second


def test_file_tag_blocks_carry_the_ship_time_of_each_instant(run):
    stern = run["stern"]
    by_ms = {tov // 1000: v for tov, v in stern.items()}
    n = 0
    for line in sentences_of(run["file"]):
        assert line.startswith("\\c:")
        tag, text = line[1:].split("\\", 1)
        sec, ms = tag[2:tag.index("*")].split(".")
        roll, pitch, heading, ok = by_ms[int(sec) * 1000 + int(ms)]
        m = NMEAReader.parse(text.encode(), validate=1)
        if m.msgID == "THS":
            assert (m.mi == "V") == (not ok)
            if ok:
                assert angle_diff(m.headt, heading) <= STERN_LSB_DEG + 1e-9
            n += 1
        elif m.msgID == "HDT":
            assert ok
        elif m.msgID == "HTRO":
            assert ok
            pitch_signed = float(m.field_01) * (1 if m.field_02 == "M" else -1)
            roll_signed = float(m.field_03) * (1 if m.field_04 == "T" else -1)
            assert abs(pitch_signed - pitch) <= STERN_LSB_DEG + 1e-9 and abs(roll_signed - roll) <= STERN_LSB_DEG + 1e-9
    assert n >= 190


def test_n2k_log_decoded_by_nmea2000_and_cantools_matches_stern_attitude(run):
    stern = run["stern"]
    by_100us = {tov // 100: v for tov, v in stern.items()}
    dec = NMEA2000Decoder()
    by_sid: dict[int, dict[int, dict]] = {}
    sids = []
    for line in run["n2k"].splitlines():
        m = dec.decode(line)
        if m is None or m.PGN not in (n2k.ATTITUDE, n2k.SYSTEM_TIME, n2k.VESSEL_HEADING, n2k.RATE_OF_TURN):
            continue
        f = {x.id: x.value for x in m.fields}
        f["raw"] = {x.id: x.raw_value for x in m.fields}
        if not by_sid.get(f["sid"]) or m.PGN in by_sid[f["sid"]]:
            by_sid[f["sid"]] = {}
            sids.append(by_sid[f["sid"]])
        by_sid[f["sid"]][m.PGN] = f
    checked = 0
    for inst in sids:
        assert set(inst) == {n2k.ATTITUDE, n2k.SYSTEM_TIME, n2k.VESSEL_HEADING, n2k.RATE_OF_TURN}
        t = inst[n2k.SYSTEM_TIME]["raw"]        # days since 1970, seconds of the day (0.1 ms)
        key = t["date"] * 864_000_000 + round(t["time"] * 10_000)
        roll, pitch, heading, ok = by_100us[key]
        a = inst[n2k.ATTITUDE]
        if not ok:
            assert a["yaw"] is None and inst[n2k.VESSEL_HEADING]["heading"] is None
            continue
        tol = N2K_LSB_RAD / 2 + 1e-9
        assert abs(math.remainder(a["yaw"] - math.radians(heading), 2 * math.pi)) <= tol
        assert abs(a["pitch"] - math.radians(pitch)) <= tol and abs(a["roll"] - math.radians(roll)) <= tol
        assert abs(math.remainder(inst[n2k.VESSEL_HEADING]["heading"] - math.radians(heading), 2 * math.pi)) <= tol
        checked += 1
    assert checked >= 180
    # cantools with our DBC reads the same log (source address 35 is the DBC's)
    db = cantools.database.load_file(dbc.path(dbc.NMEA2000), strict=True)
    names = set()
    for line in run["n2k"].splitlines():
        ident, data = line.split()[2].split("#")
        names.add(db.get_message_by_frame_id(int(ident, 16)).name)
        db.decode_message(int(ident, 16), bytes.fromhex(data))
    assert {"ATTITUDE_127257", "ISO_ADDRESS_CLAIM_60928", "HEARTBEAT_126993"} <= names


def _cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=Path(__file__).resolve().parents[1])


def test_replay_cli_writes_nmea_and_n2k_logs_and_never_overwrites_the_input(tmp_path):
    log = tmp_path / "bus.log"
    sim = _cli("sim", "ship-ss5", "--seed", "1", "--duration", "5", "-o", str(tmp_path / "sim"), "--no-csv")
    assert sim.returncode == 0, sim.stderr
    log = tmp_path / "sim" / "bus.log"
    r = _cli("replay", str(log), "-o", str(tmp_path / "out.log"), "--nmea0183", f"file:{tmp_path / 'out.nmea'}",
             "--n2k-log", str(tmp_path / "n2k.log"))
    assert r.returncode == 0, r.stderr
    assert "NMEA 0183:" in r.stdout and "NMEA 2000: address 35" in r.stdout
    lines = (tmp_path / "out.nmea").read_text().splitlines()
    assert len(lines) >= 4 * 45 and all(x.startswith("\\c:") for x in lines)
    assert (tmp_path / "n2k.log").read_text().startswith("(")
    before = log.read_bytes()
    for bad in (["--n2k-log", str(log)], ["--nmea0183", f"file:{log}"], ["--nmea0183", "tcp:x:1"],
                ["--nmea0183", "serial:/dev/nonexistent-tty:38400"]):
        r = _cli("replay", str(log), "-o", str(tmp_path / "o2.log"), *bad)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, (bad, r.stderr)
        assert "Traceback" not in r.stderr
    assert log.read_bytes() == before


def test_run_cli_sends_nmea_over_udp_and_claims_on_the_n2k_port():
    """No traffic on the main bus: the unit still speaks, and says nothing is valid."""
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    r = _cli("run", "--interface", "virtual", "--channel", "nmea-test-main", "--duration", "1.5",
             "--nmea0183", f"udp:127.0.0.1:{udp.getsockname()[1]}",
             "--n2k-interface", "virtual", "--n2k-channel", "nmea-test-n2k")
    assert r.returncode == 0, r.stderr
    assert "NMEA 2000: address 35 (claimed)" in r.stderr
    udp.setblocking(False)
    got = []
    while True:
        try:
            got.append(udp.recv(4096).decode("ascii"))
        except BlockingIOError:
            break
    assert got and not any("HDT" in s for s in got)
    assert any(s.startswith("$HETHS,,V*") for s in got) and any(s.startswith("$HEROT,,V*") for s in got)
    bad = _cli("run", "--interface", "virtual", "--duration", "0.1", "--nmea0183", "serial:/dev/ttyS0:4800")
    assert bad.returncode == 2 and "4800 baud" in bad.stderr and "Traceback" not in bad.stderr
