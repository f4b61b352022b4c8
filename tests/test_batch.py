"""``shipatt batch`` and the job runner: a Dask LocalCluster gives exactly the serial results, bad
logs are failed rows, outputs never land on inputs."""
from __future__ import annotations

import csv
import math
import socket
from pathlib import Path

import pytest

from firmware_py.codec import Codec
from tools import batch, jobs
from tools.configtool import load

DURATION_S = 30.0
CONVERGE_S = 10.0


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two short simulated logs of different seeds (same file name, different folders) and a bad one."""
    from tools.sim.simulation import simulate
    from tools.sim.writers import write_outputs
    from tools.sim.scenarios import get_scenario

    root = tmp_path_factory.mktemp("fleet")
    paths = []
    for ship, seed in (("ship1", 1), ("ship2", 2)):
        run = simulate(get_scenario("ship-ss4").with_overrides(duration_s=DURATION_S), seed=seed)
        write_outputs(run, root / ship, Codec.from_file(), csv=False)
        paths.append(str(root / ship / "bus.log"))
    bad = root / "broken.log"
    bad.write_text("(1700000000.000000) can0 123#0011\nnot a candump line\n")
    return paths + [str(bad)]


def _tree(d: Path) -> dict[str, bytes]:
    """Every per-log output file, with the output directory's own path (in the summaries) as DIR."""
    return {str(p.relative_to(d)): p.read_bytes().replace(str(d).encode(), b"DIR")
            for p in sorted(d.rglob("*")) if p.is_file() and p.name not in (batch.TABLE_CSV, batch.TABLE_MD)}


def _comparable(rows):
    return [{k: v for k, v in r.flat().items() if k not in batch.TIMING_COLUMNS} for r in rows]


def test_local_cluster_gives_exactly_the_serial_results(logs, tmp_path):
    pytest.importorskip("distributed")
    cfg = load(None)
    serial = batch.run_batch(logs, str(tmp_path / "serial"), cfg, workers=1, converge_s=CONVERGE_S)
    seen = []
    dask = batch.run_batch(logs, str(tmp_path / "dask"), cfg, workers=2, converge_s=CONVERGE_S,
                           progress=lambda done, n: seen.append((done, n)))
    assert seen[-1] == (3, 3) and len(seen) == 3
    assert _comparable(serial) == _comparable(dask)
    # every per-log output byte for byte (replayed log, decoded CSVs, report summaries)
    a, b = _tree(tmp_path / "serial"), _tree(tmp_path / "dask")
    assert a.keys() == b.keys() and a == b
    assert "ship1_bus/out.log" in a and "ship2_bus/decoded/STERN_ATTITUDE.csv" in a and "ship1_bus/summary.md" in a
    # the table's rows follow the order given, the bad log included
    assert [r.name for r in dask] == ["ship1_bus", "ship2_bus", "broken"]
    ok1, ok2, bad = dask
    assert ok1.status == ok2.status == "ok" and bad.status == "failed"
    assert "broken.log: line 2" in bad.error and bad.verdict == "-"
    assert ok1.frames_in != ok2.frames_in or ok1.sigma_deg != ok2.sigma_deg   # two different runs
    for r in (ok1, ok2):
        assert math.isclose(r.duration_s, DURATION_S, abs_tol=0.1)
        assert math.isclose(sum(r.mode_s.values()), r.duration_s, rel_tol=1e-3)
        assert 0 < r.sigma_deg[50] <= r.sigma_deg[95] <= r.sigma_deg[99] < 1.0
        assert r.output_e2e_failures == 0 and r.verdict in ("PASS", "FAIL")
    rows = list(csv.DictReader((tmp_path / "dask" / batch.TABLE_CSV).open()))
    assert [r["status"] for r in rows] == ["ok", "ok", "failed"]
    assert rows[0]["pass_0p2_deg"] == ok1.verdict
    assert not list((tmp_path / "dask").glob(".*")), "no partial or temporary files left"


def test_runner_fallback_without_dask_keeps_job_order(monkeypatch):
    want = [math.factorial(n) for n in range(40, 0, -3)]
    monkeypatch.setattr(jobs, "have_dask", lambda: False)
    assert jobs.run_jobs(math.factorial, range(40, 0, -3), workers=2) == want      # process pool
    assert jobs.run_jobs(math.factorial, range(40, 0, -3), workers=1) == want      # serial
    with pytest.raises(jobs.JobsError, match=r"shipatt\[cluster\]"):
        jobs.run_jobs(math.factorial, [3], scheduler="tcp://127.0.0.1:8786")


def test_local_cluster_is_quiet_when_the_default_dashboard_port_is_taken(capfd, recwarn):
    """Another cluster (or any program) on port 8787 must not make a batch run print a warning."""
    pytest.importorskip("distributed")
    with socket.socket() as holder:
        try:
            holder.bind(("127.0.0.1", 8787))
            holder.listen()
        except OSError:
            pass   # taken already: the condition under test holds anyway
        assert jobs.run_jobs(math.factorial, [5, 6, 7], workers=2) == [120, 720, 5040]
    assert not [w for w in recwarn if "already in use" in str(w.message)]
    err = capfd.readouterr().err
    assert "already in use" not in err and "Hosting the HTTP server" not in err, err


def test_cli_bad_inputs_are_one_line_each_and_inputs_are_never_outputs(logs, tmp_path, capsys):
    good, bad = logs[0], logs[2]
    missing = str(tmp_path / "missing.log")
    rc = batch.main([good, bad, missing, "-o", str(tmp_path / "out"), "--workers", "1",
                     "--converge", str(CONVERGE_S)])
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("shipatt batch: ") for line in err)
    assert "missing.log: no such file" in err[1] and "Traceback" not in "".join(err)
    md = (tmp_path / "out" / batch.TABLE_MD).read_text()
    assert md.count("| failed |") == 2 and md.count("| ok |") == 1
    # a log inside what would be its own output folder is refused before anything is written
    inside = tmp_path / "out2" / "trip" / "trip.log"
    inside.parent.mkdir(parents=True)
    inside.write_bytes(Path(good).read_bytes())
    before = inside.read_bytes()
    assert batch.main([str(inside), "-o", str(tmp_path / "out2")]) == 2
    assert "choose another -o" in capsys.readouterr().err
    assert inside.read_bytes() == before and not (tmp_path / "out2" / batch.TABLE_CSV).exists()
    # so is a configuration there: the per-log folder it is in would be replaced whole
    cfg = tmp_path / "out3" / batch.unique_names([good])[0] / "fw.toml"
    cfg.parent.mkdir(parents=True)
    cfg.write_text("[bus]\nbitrate = 500000\n")
    assert batch.main([good, "-o", str(tmp_path / "out3"), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(cfg) in err[0] and "choose another -o" in err[0]
    assert cfg.read_text() == "[bus]\nbitrate = 500000\n" and not (tmp_path / "out3" / batch.TABLE_CSV).exists()
    assert batch.main([good, "-o", str(tmp_path / "out"), "--workers", "0"]) == 2
    assert batch.main([good, "-o", good]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 2


def test_unique_names():
    assert batch.unique_names(["/a/ship1/bus.log", "/a/ship2/bus.log", "/b/day.log"]) == \
        ["ship1_bus", "ship2_bus", "day"]
    assert batch.unique_names(["/x/d.log", "/x/d.log"]) == ["x_d", "x_d-2"]
