"""shipatt report: numbers against an independent evaluation with the exact truth, plots, summaries,
frame statistics of corrupted logs, CLI errors."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from firmware_py.codec import Codec
from firmware_py.frames import Mode
from tools import evaluate, logdata, report

DURATION_S = 40.0
CONVERGE_S = 20.0
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    """A 40-s sea-state-5 simulation replayed through the firmware: (dir, SimRun, report summary)."""
    from tools.configtool import load
    from tools.replay import replay_file
    from tools.sim.simulation import simulate
    from tools.sim.writers import write_outputs
    from tools.sim.scenarios import get_scenario

    d = tmp_path_factory.mktemp("trial")
    # adis16465: the grade this 40-s trial reaches ALIGNED with (the report needs every mode)
    run = simulate(get_scenario("ship-ss5").with_overrides(duration_s=DURATION_S, imu_grade="adis16465"), seed=3)
    write_outputs(run, d, Codec.from_file(), csv=False)
    replay_file(str(d / "bus.log"), str(d / "out.log"), load(None), progress=False)
    s = report.make_report(str(d / "out.log"), str(d / "rep"), truth=str(d / "truth.npz"),
                           inbound=str(d / "bus.log"), converge_s=CONVERGE_S, progress=False)
    return d, run, s


def _outputs(path):
    scan = logdata.read_scan(str(path), progress=False)
    return logdata.output_data(scan)


def test_accuracy_matches_an_independent_evaluation_with_the_exact_truth(trial):
    d, run, s = trial
    out = _outputs(d / "out.log")
    # the report interpolates truth.npz; here the simulator's model is evaluated exactly
    tr, tp, th = run.truth.stern_attitude_at(out.tov_us)
    err = evaluate.attitude_errors(out.att[:, 0], out.att[:, 1], out.att[:, 2], tr, tp, th)
    ref = evaluate.summarize(out.tov_us / 1e6, err, out.valid, converge_s=CONVERGE_S)
    acc = s["accuracy"]
    assert acc["samples"] == ref.samples > 0.4 * DURATION_S * 100
    for ax in evaluate.AXES:
        assert acc[ax]["rms_deg"] == pytest.approx(getattr(ref, ax).rms_deg, abs=1e-4)
        assert acc[ax]["max_deg"] == pytest.approx(getattr(ref, ax).max_deg, abs=1e-4)
    assert s["pass_0p5_deg"] == (ref.max_deg < 0.5)
    assert s["pass_0p1_deg"] == (ref.max_deg < 0.1)
    # 3-sigma consistency: percentages, computed on the same samples
    w = s["within_3sigma_percent"]
    assert all(0.0 <= w[ax] <= 100.0 for ax in evaluate.AXES)


def test_modes_and_times(trial):
    d, _run, s = trial
    out = _outputs(d / "out.log")
    total = sum(s["time_in_mode_s"].values())
    span = (out.tov_us[-1] - out.tov_us[0]) / 1e6
    assert total == pytest.approx(span, abs=0.02)       # each output holds one period
    assert s["time_in_mode_s"]["ALIGNED"] > 0
    first = (out.tov_us[np.argmax(out.mode == int(Mode.ALIGNED))] - out.tov_us[0]) / 1e6
    assert s["first_aligned_s"] == pytest.approx(first)
    assert sum(s["time_in_mode_percent"].values()) == pytest.approx(100.0)


def test_frame_statistics_match_the_scenario(trial):
    d, run, s = trial
    sc = run.scenario
    inbound = s["frames"]["inbound"]
    assert inbound["sets"]["IMU"]["rate_hz"] == pytest.approx(sc.imu_rate_hz, rel=0.01)
    assert inbound["sets"]["MASTER"]["rate_hz"] == pytest.approx(sc.master_rate_hz, rel=0.01)
    assert s["frames"]["outbound"]["sets"]["STERN_OUTPUT"]["rate_hz"] == pytest.approx(100.0, rel=0.01)
    # master latency = output latency + bus latency + jitter (+ the 5 frames of the set)
    tp = sc.transport
    lo_ms = 1e3 * (sc.master.latency_s + tp.master_bus_latency_s)
    hi_ms = lo_ms + 1e3 * tp.master_jitter_s + 1e3 * 5 * tp.frame_time_s + 0.01
    lat = inbound["sets"]["MASTER"]["latency_ms"]
    assert lo_ms <= lat["min"] <= lat["p50"] <= lat["max"] <= hi_ms
    assert inbound["e2e_failures"] == 0 and s["frames"]["outbound"]["e2e_failures"] == 0


def test_estimates_against_truth(trial):
    _d, run, s = trial
    la = s["estimates"]["lever_arm"]
    assert la["truth"] == pytest.approx(list(run.truth.lever_arm))
    assert np.allclose(np.array(la["estimate"]) - np.array(la["truth"]), la["error"])
    g = s["estimates"]["gyro_bias"]
    truth_deg_h = np.degrees(run.truth.gyro_bias[-1]) * 3600.0
    assert g["truth"] == pytest.approx(list(truth_deg_h), abs=0.5)   # at the last DIAG, not the last row


def test_plots_and_summaries_are_written(trial):
    d, _run, s = trial
    rep = d / "rep"
    expected = {"attitude.png", "attitude_error.png", "estimates.png", "innovations.png", "health.png",
                "modes.png", "frames.png"}
    assert set(s["plots"]) == expected
    for name in expected:
        data = (rep / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 20_000
    loaded = json.loads((rep / "summary.json").read_text())
    assert loaded["accuracy"]["max_deg"] == pytest.approx(s["accuracy"]["max_deg"])
    md = (rep / "summary.md").read_text()
    verdict = "PASS" if s["pass_0p5_deg"] else "FAIL"
    assert f"| 0.5 deg (paper's requirement) | **{verdict}** |" in md
    assert f"{s['accuracy']['roll']['rms_deg']:.4f}" in md
    for name in expected:
        assert f"({name})" in md


def test_corrupted_frames_are_counted_per_reason(trial, tmp_path):
    d, _run, _s = trial
    lines = (d / "out.log").read_text().splitlines()
    flipped = 0
    for i, line in enumerate(lines):
        if " 0C0#" in line and i % 97 == 0:       # STERN_ATTITUDE: flip one data bit
            head, data = line.rsplit("#", 1)
            b = bytearray.fromhex(data)
            b[5] ^= 0x10
            lines[i] = f"{head}#{b.hex().upper()}"
            flipped += 1
    assert flipped > 5
    bad = tmp_path / "bad.log"
    bad.write_text("\n".join(lines) + "\n")
    s = report.make_report(str(bad), str(tmp_path / "rep"), converge_s=CONVERGE_S, progress=False)
    fr = s["frames"]["outbound"]
    assert fr["rejected_frames"] == {"CRC": flipped}
    assert fr["e2e_failures"] == flipped
    assert fr["sets"]["STERN_OUTPUT"]["incomplete"] == flipped
    assert "accuracy" not in s and "pass_0p5_deg" not in s       # no truth given
    assert (tmp_path / "rep" / "attitude_error.png").exists()     # envelope only


def test_unwrap_counter_and_mode_durations():
    wire = np.array([4090, 4094, 3, 3, 10]) % 4096
    assert list(logdata.unwrap_counter(wire, 12)) == [4090, 4094, 4099, 4099, 4106]
    tov = np.arange(0, 100_000, 10_000)
    mode = np.array([0, 1, 2, 2, 2, 3, 3, 3, 3, 3])
    d = logdata.mode_durations(tov, mode)
    assert d["WAITING"] == pytest.approx(0.01) and d["FINE"] == pytest.approx(0.03)
    assert d["ALIGNED"] == pytest.approx(0.05) and d["FAULT"] == 0.0


def test_interp_attitude_heading_across_north():
    t = np.array([0, 10])
    att = np.array([[0.0, 0.0, math.radians(359.0)], [0.0, 0.0, math.radians(1.0)]])
    mid = logdata.interp_attitude(np.array([5]), t, att)
    assert math.degrees(mid[0, 2]) == pytest.approx(0.0, abs=1e-9) or \
        math.degrees(mid[0, 2]) == pytest.approx(360.0, abs=1e-9)


def test_cli_errors(tmp_path, capsys):
    assert report.main([str(tmp_path / "missing.log"), "-o", str(tmp_path / "r")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.log"
    bad.write_text("(0.010000) can0 0C0#7B00000000000000\nnot a frame\n")
    assert report.main([str(bad), "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "line 2" in err and "Traceback" not in err
    inbound_only = tmp_path / "in.log"
    inbound_only.write_text("(0.005442) can0 0A0#27B013C0E4DF0700\n")
    assert report.main([str(inbound_only), "-o", str(tmp_path / "r")]) == 2
    assert "no attitude outputs" in capsys.readouterr().err
    npz = tmp_path / "t.npz"
    np.savez(npz, t_us=np.arange(3))
    assert report.main([str(bad), "--truth", str(npz), "-o", str(tmp_path / "r")]) == 2
    assert "not a shipatt truth file" in capsys.readouterr().err   # checked before the logs are read


def test_one_log_of_all_traffic(trial, tmp_path):
    import heapq

    from drivers.candump import LogWriter, read_log
    d, _run, s_sep = trial
    both = tmp_path / "all.log"
    with LogWriter(both, flush_every=0) as w:
        for f in heapq.merge(read_log(d / "bus.log"), read_log(d / "out.log"), key=lambda f: f.t_us):
            w.write_frame(f)
    s = report.make_report(str(both), str(tmp_path / "rep"), converge_s=CONVERGE_S, progress=False,
                           make_plots=False)
    fr = s["frames"]["all traffic"]
    sep = {**s_sep["frames"]["inbound"]["sets"], **s_sep["frames"]["outbound"]["sets"]}
    assert set(fr["sets"]) == set(sep)
    for name, st in fr["sets"].items():
        assert st["sets"] == sep[name]["sets"] and st["latency_ms"] == sep[name]["latency_ms"]
    assert s["time_in_mode_s"] == s_sep["time_in_mode_s"]


def test_log_shorter_than_the_convergence_window_gives_no_verdict(trial, tmp_path):
    d, _run, _s = trial
    s = report.make_report(str(d / "out.log"), str(tmp_path / "rep"), truth=str(d / "truth.npz"),
                           converge_s=2 * DURATION_S, progress=False, make_plots=False)
    assert s["accuracy"]["samples"] == 0 and s["pass_0p5_deg"] is False
    assert "no verdict" in (tmp_path / "rep" / "summary.md").read_text()
