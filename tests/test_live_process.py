"""bench.live_process: the firmware process alone, fed by an emulator process (issue 17)."""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from bench import live_process as lp
from bench.common import tree_python

ROOT = Path(__file__).resolve().parent.parent


def test_process_cpu_counts_every_thread():
    """The counter is the whole process's: CPU a second thread burns shows up in it."""
    burnt = {}

    def burn():
        c0 = time.thread_time()
        while time.thread_time() - c0 < 0.3:
            pass
        burnt["s"] = time.thread_time() - c0

    before = lp.process_cpu_s(os.getpid())
    t = threading.Thread(target=burn)
    t.start()
    t.join()
    after = lp.process_cpu_s(os.getpid())
    assert after - before >= 0.9 * burnt["s"]


def test_stop_summary_reads_the_run_commands_last_line():
    line = ("12:00:00 INFO stopped ticks=10929 imu_samples=10213 master_sets=2553 outputs=5217 overruns=0 "
            "late_ticks=1 mode=FINE frame_errors=[none] port=[tx_ok=16913 rx=44426 rx_filtered=16913 state=active]\n")
    s = lp._stop_summary("INFO start bus=udp_multicast\n" + line)
    assert s == {"ticks": 10929, "imu_samples": 10213, "outputs": 5217, "overruns": 0, "late_ticks": 1,
                 "rx": 44426, "tx_ok": 16913}
    assert lp._stop_summary("shipatt run: stopped after 12 ticks") == {}   # an older tree: nothing made up


def test_measure_refuses_outside_a_private_namespace():
    from drivers.netns import in_private_netns
    if in_private_netns():
        pytest.skip("this test process is itself inside a private network namespace")
    with pytest.raises(lp.HarnessError, match="private network namespace"):
        lp.measure(ROOT, 1.0)


def test_bad_tree_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        lp.main(["--tree", str(tmp_path), "--seconds", "1"])
    assert exc.value.code == 2
    assert str(tmp_path) in capsys.readouterr().err


@pytest.mark.netns
@pytest.mark.slow
def test_the_firmware_process_alone_receives_everything_and_is_measured():
    """A short real run: `shipatt run` of this tree reads every frame the emulator process sent,
    runs its loop, and its CPU share is a fraction of a core."""
    if not Path(tree_python(ROOT)).exists():
        pytest.skip("this tree has no .venv/bin/python (the harness runs a tree's own interpreter)")
    r = lp.run(ROOT, seconds=2.0, settle_s=1.0)
    assert 0.0 < r["cpu_frac"] < 1.0 and r["window_s"] >= 2.0
    fw = r["firmware"]
    assert fw["ticks"] > 0 and fw["imu_samples"] > 0 and fw["outputs"] > 0
    assert r["emulator_sent"] > 1000 and r["lost"] == 0
    # the listener matched attitude frames to the IMU frames that drove them: after them, never before
    la = r["latency_us"]
    assert la["n"] > 50 and la["p50"] > 0.0


def test_side_by_side_renders_each_process_pair_and_the_ratio():
    from bench.side_by_side import report_markdown

    def row(rep, tree, cpu, p99=None):
        r = {"repeat": rep, "tree": tree, "cpu_frac": cpu, "load": 0.1, "lost": 0}
        if p99 is not None:
            r["latency_us"] = {"p50": p99 / 2, "p99": p99, "max": p99, "n": 10}
        return r

    result = {"started": "2026-12-24 04:00 UTC", "commits": {"base": "aaa", "new": "bbb"},
              "process": [row(1, "base", 0.05, 200.0), row(1, "new", 0.04, 150.0),
                          row(2, "new", 0.04), row(2, "base", 0.06)]}    # a result from before the latency
    md = report_markdown(result, "python -m bench.side_by_side A B --process-seconds 60", "test machine", None)
    assert "| 1 | 5.00 | 4.00 | 200 / 150 | 0 | 0 | 0.1 / 0.1 |" in md
    assert "| 2 | 6.00 | 4.00 | – / – | 0 | 0 | 0.1 / 0.1 |" in md
    assert "| **median** | **5.50** | **4.00** |" in md
    assert "base/new: 1.38x less CPU for the whole firmware process" in md
