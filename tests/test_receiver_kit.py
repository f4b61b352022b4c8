"""receiver/: the C integration kit decodes exactly what the Python receiver (tools/listen.py
Receiver over firmware_py/codec.py) decodes, frame by frame, over a simulated bus log with
corrupted frames; and receiver/generated/ is what receiver/generate.py makes from the DBC."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from drivers.candump import LogWriter, read_log
from firmware_py import e2e
from firmware_py.codec import Codec, Rejection
from firmware_py.frames import Diagnostics, DiagSigma, SternAccuracy, SternOutput
from tools.listen import Receiver

from tools.sim.harness import run_firmware, sim_frames

REPO = Path(__file__).resolve().parents[1]
KIT = REPO / "receiver"
SOURCES = ["example_receiver.c", "shipatt_rx.c", "generated/shipatt_v1.c", "generated/shipatt_v1_protocol.c"]
DEG = 180.0 / 3.141592653589793


@pytest.fixture(scope="module")
def receiver_binary(tmp_path_factory):
    cc = shutil.which(os.environ.get("CC", "cc"))
    if cc is None:
        pytest.skip("no C compiler: 'cc' is not on PATH (Debian: apt-get install gcc)")
    out = tmp_path_factory.mktemp("rx") / "shipatt_receiver"
    res = subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(out), *SOURCES],
                         cwd=KIT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return out


def corrupt(frames, codec: Codec):
    """The unit's output traffic with every kind of fault a receiver must reject."""
    ids = codec.ids
    out, kinds = [], set()
    n_stern = 0
    for t, cid, data in frames:
        if cid in (ids["STERN_ATTITUDE"], ids["STERN_TIME"], ids["STERN_RATE"]):
            n_stern += 1
            k = n_stern % 211
            if k == 10:                                    # a flipped bit
                data = data[:4] + bytes([data[4] ^ 0x04]) + data[5:]
                kinds.add("CRC")
            elif k == 50:                                  # a duplicated frame
                out.append((t, cid, data))
                kinds.add("COUNTER")
            elif k == 90 and cid == ids["STERN_RATE"]:     # a lost frame
                kinds.add("INCOMPLETE")
                continue
            elif k == 130:                                 # a short frame
                data = data[:7]
                kinds.add("DLC")
            elif k == 170 and cid == ids["STERN_ATTITUDE"]:    # PITCH 100 deg with a valid CRC
                v = int.from_bytes(data, "little")
                v = (v & ~(0xFFFF << 29)) | (20000 << 29)
                data = e2e.apply(v.to_bytes(8, "little"), codec.data_id_base["STERN_ATTITUDE"], data[1] & 0xF)
                kinds.add("RANGE")
            elif k == 200 and cid == ids["STERN_RATE"]:    # a frame sent under another id
                cid = ids["STERN_ATTITUDE"]
        out.append((t, cid, data))
    return out, kinds


@pytest.fixture(scope="module")
def bus_log(tmp_path_factory):
    run, inbound = sim_frames("ship-ss5", duration=40.0, seed=7)
    _, _, sent = run_firmware(inbound)
    codec = Codec.from_file()
    outs, kinds = corrupt(sent, codec)
    assert kinds == {"CRC", "COUNTER", "INCOMPLETE", "DLC", "RANGE"}
    merged = sorted([(f.t_us, f.can_id, f.data) for f in inbound] + outs, key=lambda x: x[0])
    path = tmp_path_factory.mktemp("log") / "bus.log"
    w = LogWriter(str(path), channel="can0", flush_every=0)
    for t, cid, data in merged:
        w.write(t, cid, data)
    w.close()
    return path


def python_records(path):
    rx = Receiver(Codec.from_file())
    recs = {}
    for n, f in enumerate(read_log(str(path)), start=1):
        r = rx.on_frame(f.t_us, f.can_id, f.data)
        if isinstance(r, Rejection):
            recs[n] = ("REJ", f"0x{r.can_id:03X}", r.reason.name)
        elif isinstance(r, SternOutput):
            recs[n] = ("ATT", r.tov_us, r.roll * DEG, r.pitch * DEG, r.heading * DEG,
                       *(x * DEG for x in r.rate_body), int(r.mode), int(r.status), int(r.rp_integrity),
                       int(r.heading_integrity), int(r.att_valid))
        elif isinstance(r, SternAccuracy):
            recs[n] = ("ACC", r.roll_sigma * DEG, r.pitch_sigma * DEG, r.heading_sigma * DEG)
        elif isinstance(r, (Diagnostics, DiagSigma)):       # the C example prints DIAG for both sets
            recs[n] = ("DIAG",)
    return recs


def c_records(binary, path):
    with open(path) as fh:
        res = subprocess.run([str(binary)], stdin=fh, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    recs, usable = {}, {}
    for line in res.stdout.splitlines():
        kind, rest = line.split(" ", 1)
        kv = dict(item.split("=", 1) for item in rest.split())
        n = int(kv["n"])
        if kind == "REJ":
            recs[n] = ("REJ", kv["id"], kv["reason"])
        elif kind == "ATT":
            recs[n] = ("ATT", int(kv["tov_us"]), float(kv["roll"]), float(kv["pitch"]), float(kv["heading"]),
                       *(float(x) for x in kv["rate"].split(",")), int(kv["mode"]), int(kv["status"], 16),
                       int(kv["rp"]), int(kv["hdg"]), int(kv["valid"]))
            usable[n] = int(kv["usable"])
        elif kind == "ACC":
            recs[n] = ("ACC", float(kv["roll_sigma"]), float(kv["pitch_sigma"]), float(kv["heading_sigma"]))
        else:
            recs[n] = ("DIAG",)
    return recs, usable, res.stderr


def test_c_receiver_equals_python_receiver_for_every_frame(receiver_binary, bus_log):
    py = python_records(bus_log)
    c, usable, summary = c_records(receiver_binary, bus_log)
    assert sorted(c) == sorted(py)            # the same frames produce something, in both
    for n, want in py.items():
        got = c[n]
        assert got[0] == want[0], (n, got, want)
        for g, w in zip(got[1:], want[1:]):
            if isinstance(w, float):
                assert g == pytest.approx(w, abs=1e-6), (n, got, want)     # printed with 6 decimals
            else:
                assert g == w, (n, got, want)
    reasons = {r[2] for r in py.values() if r[0] == "REJ"}
    assert reasons == {"CRC", "COUNTER", "INCOMPLETE", "DLC", "RANGE"}
    att = [r for r in py.values() if r[0] == "ATT"]
    assert len(att) > 3000 and sum(r[-1] for r in att) > 1000      # valid attitude decoded
    assert sum(r[0] == "ACC" for r in py.values()) > 300 and sum(r[0] == "DIAG" for r in py.values()) > 30
    # the validity rule never makes an invalid attitude usable
    assert all(c[n][-1] == 1 for n, u in usable.items() if u) and any(usable.values())
    assert "frames lost" in summary


def test_c_receiver_rejects_what_it_must_on_hand_made_frames(receiver_binary, tmp_path):
    codec = Codec.from_file()
    from firmware_py.frames import Mode, SternOutput, SternStatus
    o = SternOutput(tov_us=5_000_000_000, roll=0.1, pitch=-0.05, heading=6.2, rate_body=(0.01, 0.0, -0.02),
                    mode=Mode.ALIGNED, status=SternStatus.ALIGNED | SternStatus.FAULT, att_valid=True)
    frames = codec.encode_output(o)
    log = tmp_path / "x.log"
    lines = [f"(5000.000000) can0 {cid:03X}#{d.hex().upper()}" for cid, d in frames]
    lines.append("(5000.001000) can0 123#0011")          # other traffic: ignored
    log.write_text("\n".join(lines) + "\n")
    c, usable, _ = c_records(receiver_binary, log)
    (n, rec), = c.items()
    assert rec[0] == "ATT" and rec[-1] == 1 and usable[n] == 0    # FAULT: valid but not usable
    assert rec[1] == 5_000_000_000      # STERN_TOV sent mod 2^32, unwrapped against the log time
    assert rec[2:5] == pytest.approx((0.1 * DEG, -0.05 * DEG, 6.2 * DEG), abs=0.0025)
    assert rec[8] == int(Mode.ALIGNED) and rec[9] == int(SternStatus.ALIGNED | SternStatus.FAULT)


def test_generated_files_are_what_generate_py_makes(tmp_path):
    header = (KIT / "generated" / "shipatt_v1.h").read_text()
    made_with = re.search(r"generated by cantools version (\S+)", header).group(1)
    if made_with != cantools.__version__:
        pytest.skip(f"receiver/generated/ was made with cantools {made_with}, {cantools.__version__} is "
                    "installed: run `make -C receiver generate` with that version to compare")
    res = subprocess.run([sys.executable, str(KIT / "generate.py"), "-o", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    committed = sorted(p.name for p in (KIT / "generated").iterdir())
    assert sorted(p.name for p in tmp_path.iterdir()) == committed
    for name in committed:
        assert (tmp_path / name).read_bytes() == (KIT / "generated" / name).read_bytes(), \
            f"receiver/generated/{name} is stale: run `make -C receiver generate` and commit"


def test_c_receiver_validity_follows_the_reported_channel_integrity(receiver_binary, tmp_path):
    """v1.1: a channel reported INVALID makes the attitude unusable even with ATT_VALID set;
    DEGRADED stays usable (with its sigma); 0 (a v1.0 unit) leaves ATT_VALID to decide."""
    from firmware_py.frames import Integrity, Mode, SternStatus
    codec = Codec.from_file()
    cases = [(Integrity.NOT_REPORTED, Integrity.NOT_REPORTED, 1), (Integrity.GOOD, Integrity.GOOD, 1),
             (Integrity.GOOD, Integrity.DEGRADED, 1), (Integrity.INVALID, Integrity.GOOD, 0),
             (Integrity.GOOD, Integrity.INVALID, 0)]
    lines = []
    for k, (rp, hdg, _) in enumerate(cases):
        o = SternOutput(tov_us=5_000_000_000 + 10_000 * k, roll=0.1, pitch=-0.05, heading=6.2,
                        rate_body=(0.0,) * 3, mode=Mode.FINE, status=SternStatus.INCONSISTENT,
                        att_valid=True, rp_integrity=rp, heading_integrity=hdg)
        lines += [f"({5000 + 0.01 * k:.6f}) can0 {cid:03X}#{d.hex().upper()}" for cid, d in codec.encode_output(o)]
    log = tmp_path / "v11.log"
    log.write_text("\n".join(lines) + "\n")
    c, usable, _ = c_records(receiver_binary, log)
    py = python_records(log)
    assert sorted(c) == sorted(py) and all(c[n][8:] == py[n][8:] for n in c)    # mode .. valid
    got = [(c[n][10], c[n][11], usable[n]) for n in sorted(c)]
    assert got == [(int(rp), int(hdg), u) for rp, hdg, u in cases]
    assert all(c[n][9] & int(SternStatus.INCONSISTENT) for n in c)
