"""Calibration persistence: document format, atomic state file, warm start in the firmware."""
import json
import math
import os

import pytest

from drivers import statefile
from firmware_py import calibration as calmod
from firmware_py.codec import Codec
from firmware_py.config import default_config
from firmware_py.frames import Mode, SternStatus
from firmware_py.loop import Firmware

CAL = {"mounting": (0.01, -0.02, 0.5), "lever_arm": (0.3, -24.1, 1.2),
       "gyro_bias": (1e-4, -2e-4, 5e-5), "accel_bias": (0.01, -0.02, 0.003), "delay": 0.012,
       "gyro_scale": (1e-4, -2e-4, 3e-4, 1e-5, -1e-5, 2e-5)}


def test_round_trip_keeps_every_value():
    blob = calmod.to_bytes(CAL, {"mode": "ALIGNED"})
    cal, meta = calmod.from_bytes(blob)
    assert meta == {"mode": "ALIGNED"}
    for k, v in CAL.items():
        assert cal[k] == pytest.approx(v, abs=0, rel=0), k   # JSON keeps doubles exactly


@pytest.mark.parametrize("damage, match", [
    (lambda b: b[: len(b) // 2], "truncated or corrupt"),
    (lambda b: b"", "empty"),
    (lambda b: b.replace(b"0.012", b"0.013"), "checksum"),
    (lambda b: b.replace(b'"version": 1', b'"version": 9'), "version"),
    (lambda b: b.replace(b"shipatt-calibration", b"something-else"), "not a shipatt"),
    (lambda b: b"\xff\xfe" + b[2:], "truncated or corrupt"),
])
def test_damaged_documents_are_rejected_with_a_reason(damage, match):
    with pytest.raises(calmod.CalibrationError, match=match):
        calmod.from_bytes(damage(calmod.to_bytes(CAL)))


@pytest.mark.parametrize("key, value", [("mounting", (0, 0, 7.0)), ("gyro_bias", (math.nan, 0, 0)),
                                        ("lever_arm", (1, 2)), ("delay", "x"), ("gyro_scale", (0,) * 5)])
def test_implausible_values_are_invalid(key, value):
    bad = dict(CAL, **{key: value})
    with pytest.raises(calmod.CalibrationError, match=key):
        calmod.validate(bad)


def test_a_value_out_of_bounds_with_a_valid_checksum_is_still_rejected():
    doc = json.loads(calmod.to_bytes(CAL))
    doc["calibration"]["accel_bias"] = [5.0, 0.0, 0.0]
    doc["crc32"] = __import__("zlib").crc32(calmod._canonical(doc["calibration"], doc["meta"]))
    with pytest.raises(calmod.CalibrationError, match="accel_bias"):
        calmod.from_bytes(json.dumps(doc).encode())


def test_statefile_save_is_atomic_and_load_never_raises(tmp_path, caplog):
    path = str(tmp_path / "cal.json")
    r = statefile.load_calibration(path)
    assert r.calibration is None and "no calibration state file" in r.warning
    assert statefile.save_calibration(path, CAL, {"n": 1})
    assert statefile.load_calibration(path).calibration["delay"] == CAL["delay"]
    # a save that fails half-way (here: the value cannot be serialized) leaves the old file intact
    assert not statefile.save_calibration(path, dict(CAL, delay=math.inf))
    assert statefile.load_calibration(path).calibration["delay"] == CAL["delay"]
    assert [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")] == []   # no temp files left
    # a crash between write and rename: the temp file is ignored, the state file is the old one
    with open(tmp_path / ".tmp-cal.json.abc", "wb") as f:
        f.write(b"{partial")
    assert statefile.load_calibration(path).warning is None
    for damage in (b"", b"{\"format\": \"shipatt-cal", os.urandom(300)):
        with open(path, "wb") as f:
            f.write(damage)
        r = statefile.load_calibration(path)
        assert r.calibration is None and "cold start" in r.warning
    os.mkdir(tmp_path / "dir.json")
    r = statefile.load_calibration(str(tmp_path / "dir.json"))
    assert r.calibration is None and "unreadable" in r.warning


def test_save_atomic_replaces_by_rename(tmp_path, monkeypatch):
    path = tmp_path / "s.json"
    path.write_bytes(b"old")
    calls = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append((os.path.dirname(a), b)), real(a, b)))
    statefile.save_atomic(str(path), b"new")
    assert path.read_bytes() == b"new"
    assert calls == [(str(tmp_path), str(path))]      # temp file in the same directory, renamed


def test_firmware_takes_and_gives_calibration():
    fw = Firmware(default_config(), Codec.from_file(), calibration=CAL)
    assert fw.warm_start and fw.calibration()["lever_arm"] == CAL["lever_arm"]
    cold = Firmware(default_config(), Codec.from_file(), calibration=dict(CAL, delay=5.0))
    assert not cold.warm_start and cold.calibration() is None
    assert any("cold start" in t for _, t in cold.events)
    assert Firmware(default_config(), Codec.from_file()).calibration() is None


@pytest.mark.parametrize("content", ["valid", "corrupt", "missing"])
def test_shipatt_run_loads_and_saves_the_state_file(tmp_path, capsys, content):
    import signal

    from tools.run import main
    state = tmp_path / "cal.json"
    if content == "valid":
        state.write_bytes(calmod.to_bytes(CAL))
    elif content == "corrupt":
        state.write_bytes(calmod.to_bytes(CAL)[:40])
    cfg = tmp_path / "fw.toml"
    cfg.write_text(f'[calibration]\nstate_file = "{state}"\nsave_interval_s = 0.2\n')
    try:
        rc = main(["--interface", "virtual", "--channel", f"cal-{os.getpid()}-{content}",
                   "--config", str(cfg), "--duration", "0.5"])
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    err = capsys.readouterr().err
    assert rc == 0
    if content == "valid":
        assert "warm start from stored calibration" in err and f"calibration=saved:{state}" in err
        cal, meta = calmod.from_bytes(state.read_bytes())
        assert cal["lever_arm"] == CAL["lever_arm"] and meta["warm_start"] is True
    else:
        assert "WARNING" in err and "cold start" in err and "calibration=not_saved" in err
        assert err.count("cold start") == 1     # the state file's problem is said once
        # a cold unit that learned nothing does not overwrite what is there
        assert state.exists() == (content == "corrupt")


@pytest.mark.slow
def test_warm_start_converges_faster_than_cold():
    """Learn on one run (120 s), then start runs with other noise/turn-on biases warm and cold."""
    import numpy as np

    from tools.sim.harness import convergence_time, errors_deg, outputs, run_firmware, sim_frames
    _, f1 = sim_frames(duration=120.0, seed=3, imu_grade="adis16470")
    learned = run_firmware(f1)[0].calibration()
    assert learned is not None
    gains, t_cold, t_warm = [], [], []
    for seed in (5, 6, 7):
        run, f = sim_frames(duration=40.0, seed=seed, imu_grade="adis16470")
        early = {}
        for name, c in (("cold", None), ("warm", learned)):
            fw, rx, _ = run_firmware(f, calibration=c)
            assert fw.warm_start == (c is not None)
            outs = [o for o in outputs(rx) if o.att_valid]
            assert all((SternStatus.WARM_START in o.status) == (c is not None) for o in outs)
            t, e = errors_deg(run, outs)
            early[name] = np.linalg.norm(np.sqrt(np.mean(e[(t > 2) & (t < 10)] ** 2, axis=0)))
            (t_warm if c else t_cold).append(convergence_time(run, rx, 0.5))
        gains.append(early["warm"] / early["cold"])
    assert max(gains) < 0.9, gains                 # every warm start has a smaller early error
    assert sum(t_warm) < 0.7 * sum(t_cold), (t_warm, t_cold)
