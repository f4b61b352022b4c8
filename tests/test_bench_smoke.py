"""Smoke runs of the benchmarks with tiny sizes: they still work and produce well-formed results.

No timing assertions (benchmarks are never tests): only structure, counts and physical sanity.
"""
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # bench/ is not an installed package

from bench import accuracy as acc
from bench import speed
from bench.common import spread, write_section


def test_spread_keeps_never_and_drops_nan():
    s = spread([1.0, 3.0, math.inf, math.nan])
    assert (s.median, s.lo, s.hi, s.n) == (3.0, 1.0, math.inf, 3)
    assert spread([math.inf, math.inf]).fmt() == "never"
    assert spread([]).fmt() == "–"


def test_write_section_replaces_only_its_own_section(tmp_path):
    p = tmp_path / "B.md"
    write_section(p, "accuracy", "A1")
    write_section(p, "speed", "S1")
    write_section(p, "accuracy", "A2")
    text = p.read_text()
    assert "A2" in text and "S1" in text and "A1" not in text
    assert text.count("<!-- bench:accuracy -->") == 1


def test_accuracy_job_structure_and_what_the_filter_buys():
    variants = (acc.Variant("robust", True), acc.Variant("kf", False))
    res = acc.run_job(("ship-ss4", "adis16470", 1, 25.0, 10.0, variants))
    assert [r.variant for r in res] == ["robust+ext", "kf", acc.FREE]
    for r in res:
        assert len(r.rms_deg) == 3 and len(r.max_deg) == 3
        assert all(0.0 <= x < 90.0 for x in r.rms_deg)
        assert all(m >= s for m, s in zip(r.max_deg, r.rms_deg))
        assert len(r.series["t_s"]) == len(r.series["err_deg"]) > 10
    filt, free = res[0], res[-1]
    assert filt.updates > 100 and 0.0 <= filt.rejected_frac <= 1.0
    assert filt.nees > 0.0 and math.isfinite(filt.nees)
    assert len(filt.series["sigma_deg"]) == len(filt.series["t_s"])
    # transfer alignment must beat the free-running MEMS solution by a wide margin
    assert max(filt.max_deg) < 0.25 * max(free.max_deg)
    assert math.isnan(free.nees) and free.updates == 0


def test_accuracy_report_and_plot(tmp_path):
    spec = acc.MatrixSpec(scenarios=("ship-ss3",), grades=("adis16465",),
                          variants=(acc.Variant("paper", True),), seeds=(1, 2), duration_s=25.0,
                          converge_s=10.0, jobs=2)
    results, wall = acc.run_matrix(spec)
    assert len(results) == 2 * 2              # 2 seeds x (1 variant + free inertial)
    cs = acc.cells(results)
    assert {c.variant for c in cs} == {"paper+ext", acc.FREE}
    assert all(len(c.runs) == 2 for c in cs)
    worst = acc.worst_cells(cs, 1)
    assert worst and worst[0].variant == "paper+ext"
    png = acc.plot_cell(worst[0], tmp_path / "w.png", spec.converge_s,
                        next(c for c in cs if c.variant == acc.FREE))
    assert png.stat().st_size > 1000
    md = acc.report_markdown(spec, results, wall, "shipatt bench accuracy --test", "test machine",
                             [(worst[0], "w.png")])
    assert "| adis16465 | paper+ext |" in md and "#### ship-ss3" in md and "![" in md
    json.dumps(acc.results_json(results))     # finite or None only: valid JSON


@pytest.mark.interpreted_only
def test_stage_grouping_charges_c_calls_to_callers():
    import cProfile
    import pstats

    from firmware_py import strapdown

    sd = strapdown.Strapdown(0.5, 2.0, 10.0)
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(200):
        sd.update_rates((0.01, 0.0, 0.0), (0.0, 0.0, 9.8), 0.005)
    prof.disable()
    own = speed.group_profile(pstats.Stats(prof))
    assert set(own) == set(speed.STAGES)
    assert own["strapdown"] > 0.5 * sum(own.values())


def _paced(pacer, targets, frame_s, stall_until=0.0):
    """Send times the pacer gives on a virtual clock (the emulator thread held up until ``stall_until``)."""
    now, out = stall_until, []
    for target in targets:
        now += pacer.delay(target, now)
        out.append(now)
        pacer.sent(now, frame_s)
    return out


def test_emulator_pacer_keeps_schedule_and_drains_a_backlog_at_the_bus_rate():
    frame_s = speed._frame_s(8)
    assert frame_s == pytest.approx(114e-6)                 # 8 data bytes at 1 Mbit/s
    # on schedule: every frame at its time (those due within early_s at once)
    targets = [0.001 * k for k in range(20)]
    sent = _paced(speed.BusPacer(), targets, frame_s)
    assert all(t <= s <= t + 1e-12 for t, s in zip(targets, sent))
    # held up 50 ms: the 50 frames now due go out no faster than the bus carries them, in bursts
    # of at most burst_s of bus time, then the schedule resumes
    p = speed.BusPacer()
    sent = _paced(p, [0.001 * k for k in range(200)], frame_s, stall_until=0.05)
    for i in range(len(sent)):
        for j in range(i + 1, min(i + 60, len(sent))):
            assert sent[j] - sent[i] >= (j - i) * frame_s - p.burst_s - 1e-12
    assert sent[-1] == pytest.approx(0.199)                 # caught up: back on schedule
    assert all(s >= 0.05 for s in sent)


@pytest.mark.slow
def test_speed_quick_runs_end_to_end(tmp_path):
    spec = speed.SpeedSpec(replay_s=3.0, repeats=1, live_s=1.0, live_repeats=1, process_s=1.0, process_repeats=1,
                           process_settle_s=0.5, step_s=0.6, scales=(2,), filler_fps=(1500.0,))
    res = speed.run_all(spec)
    rp = res["replay"]
    assert set(rp["variants"]) == {"robust+ext", "paper+ext", "kf+ext", "robust"}
    v = rp["variants"]["robust+ext"]
    assert v["imu_samples"] == pytest.approx(3.0 * 200, abs=5) and v["x_realtime"]["n"] == 1
    assert abs(sum(rp["profile"]["stages_frac"].values()) - 1.0) < 1e-9
    run = res["live"]["runs"][0]
    assert run["sent"] > 500 and run["crashed"] is None
    assert run["extra"]["imu_samples"] > 100 and run["latency_us"]["n"] > 10
    assert 0.0 < run["cpu_frac"] < 1.0
    rows = res["rate"]["compressed"] + res["rate"]["padded"]
    assert len(rows) == 2 and all(r["sent"] > 0 for r in rows)
    # x2 compression doubles the ~870 frames/s of the real stream; padding tops it up to the target
    assert 1500 < rows[0]["offered_fps"] < 2000
    assert rows[1]["offered_fps"] == pytest.approx(1500.0, rel=0.1)
    pc = res["process"]
    if pc["skipped"] is None:       # the firmware process alone (needs a private network namespace)
        assert len(pc["runs"]) == 1 and 0.0 < pc["runs"][0]["cpu_frac"] < 1.0
    md = speed.report_markdown(spec, res, "shipatt bench speed --test", "test machine")
    assert "### Targets" in md and "| robust+ext |" in md
    assert ("the firmware process alone" in md) == (pc["skipped"] is None)
    assert np.isfinite(res["wall_s"])


def test_bench_entry_points_turn_a_bad_log_into_one_line(tmp_path, capsys):
    """`python -m bench.profile_replay` on a cut log: one line naming the problem, exit 2."""
    from bench.common import run_main
    from bench.profile_replay import main
    log = tmp_path / "cut.log"
    log.write_text("(1.000000) can0 101#0011\n(1.005000) can0 10")
    assert run_main("python -m bench.profile_replay", main, [str(log), "--repeats", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("python -m bench.profile_replay: line 2")
    assert run_main("x", main, [str(tmp_path / "missing.log")]) == 2
    assert "missing.log" in capsys.readouterr().err
    with pytest.raises(ZeroDivisionError):          # a bug keeps its traceback
        run_main("x", lambda argv: 1 / 0)
