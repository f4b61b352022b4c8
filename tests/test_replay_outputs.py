"""``shipatt replay``'s NMEA outputs (``--nmea0183 file:...``, ``--n2k-log``, a ``file:`` target in
the configuration) go through drivers.outfiles.OutputFiles like its ``-o``: never over the input
(same path, hard link or symlink), written under a temporary name and renamed only when the replay
succeeds, kept as ``NAME.partial`` on Ctrl-C."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from drivers import candump_fast, outfiles
from tools import replay
from tools.configtool import load

REPO = Path(__file__).resolve().parents[1]


def _cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "tools.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sim")
    r = _cli("sim", "ship-ss5", "--seed", "1", "--duration", "5", "-o", d, "--no-csv")
    assert r.returncode == 0, r.stderr
    return d


def _temporaries(d: Path) -> list[Path]:
    return [p for p in d.iterdir() if p.name.startswith(".") and ".tmp" in p.name]


def test_an_nmea_output_on_the_input_is_refused_in_one_line_and_the_input_is_untouched(sim, tmp_path):
    log = tmp_path / "trial.log"
    log.write_bytes((sim / "bus.log").read_bytes())
    before = _digest(log)
    link = tmp_path / "link.log"
    os.link(log, link)              # a hard link: a different path, the same file
    sym = tmp_path / "sym.log"
    sym.symlink_to(log)
    cfg = tmp_path / "nmea.toml"
    cfg.write_text(f'[nmea0183]\ntarget = "file:{link}"\n')
    cases = [(["--n2k-log", log], str(log)), (["--n2k-log", link], str(link)),
             (["--nmea0183", f"file:{sym}"], str(sym)), (["--nmea0183", f"file:{link}"], str(link)),
             (["--config", cfg], str(link))]
    for extra, named in cases:
        r = _cli("replay", log, "-o", tmp_path / "out.log", *extra)
        assert r.returncode == 2 and "Traceback" not in r.stderr, (extra, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and named in lines[0] and "input" in lines[0], (extra, r.stderr)
        assert _digest(log) == before, extra
    assert not (tmp_path / "out.log").exists() and not _temporaries(tmp_path)


def test_nmea_outputs_appear_only_when_the_replay_succeeds(sim, tmp_path):
    nmea, n2k = tmp_path / "a" / "out.nmea", tmp_path / "a" / "n2k.log"
    ok = _cli("replay", sim / "bus.log", "-o", tmp_path / "out.log", "--nmea0183", f"file:{nmea}", "--n2k-log", n2k)
    assert ok.returncode == 0, ok.stderr
    assert nmea.read_text().startswith("\\c:") and n2k.read_text().startswith("(")
    assert not _temporaries(tmp_path / "a")
    # an output log as input: no inbound traffic, an error; nothing lands under a final name
    nmea2, n2k2 = tmp_path / "b" / "out.nmea", tmp_path / "b" / "n2k.log"
    bad = _cli("replay", tmp_path / "out.log", "-o", tmp_path / "b" / "o.log", "--nmea0183", f"file:{nmea2}",
               "--n2k-log", n2k2)
    assert bad.returncode == 2 and "inbound" in bad.stderr, bad.stderr
    assert not (tmp_path / "b").exists(), list((tmp_path / "b").iterdir())   # the directory it made is gone


def test_ctrl_c_keeps_every_output_as_partial(sim, tmp_path, monkeypatch):
    """Ctrl-C in the middle of the log: no output under its final name, each one's data so far
    in NAME.partial (and in the list the shipatt entry point prints)."""
    real = candump_fast.iter_columns

    def interrupted(path, skipped=None):
        for k, chunk in enumerate(real(path, skipped)):
            if k == 1:      # after 2048 frames (of ~4400)
                raise KeyboardInterrupt
            yield chunk

    monkeypatch.setattr(candump_fast, "iter_columns", interrupted)
    monkeypatch.setattr(outfiles, "INTERRUPTED", [])
    out, nmea, n2k = tmp_path / "out.log", tmp_path / "out.nmea", tmp_path / "n2k.log"
    with pytest.raises(KeyboardInterrupt):
        replay.replay_file(str(sim / "bus.log"), str(out), load(None), progress=False,
                           nmea_targets=[f"file:{nmea}"], n2k_log=str(n2k))
    for p in (out, nmea, n2k):
        assert not p.exists()
        assert p.with_name(p.name + outfiles.PARTIAL_SUFFIX).stat().st_size > 0, p
    assert {final for final, _, _ in outfiles.INTERRUPTED} == {out, nmea, n2k}
    assert not _temporaries(tmp_path)


def test_two_outputs_on_one_file_are_refused_by_output_files_naming_both_options(tmp_path):
    # every command writing through OutputFiles gets the check: by path, spelling, symlink, hard link
    a = tmp_path / "new" / "a.log"
    existing = tmp_path / "b.log"
    existing.write_text("kept\n")
    sym, link = tmp_path / "sym.log", tmp_path / "link.log"
    sym.symlink_to(existing)
    os.link(existing, link)
    for first, second in ((a, a), (a, tmp_path / "new" / ".." / "new" / "a.log"), (existing, sym), (existing, link)):
        with pytest.raises(outfiles.OutputError) as e:
            with outfiles.OutputFiles() as outs:
                outs.path(first, "-o")
                outs.path(second, "--n2k-log")
        assert str(e.value) == f"--n2k-log {second}: same file as -o {first}"
        assert not (tmp_path / "new").exists() and existing.read_text() == "kept\n"
    with outfiles.OutputFiles() as outs:       # two files, one directory: both written
        outs.path(tmp_path / "x.log").write_text("x")
        outs.path(tmp_path / "y.log", "--n2k-log").write_text("y")
    assert (tmp_path / "x.log").read_text() == "x" and (tmp_path / "y.log").read_text() == "y"


def test_replay_with_two_outputs_on_one_file_is_one_line_and_writes_nothing(sim, tmp_path, capsys):
    out, nmea = tmp_path / "out.log", tmp_path / "out.nmea"
    for extra, names in ((["--n2k-log", out], ["--n2k-log", "-o"]),
                         (["--nmea0183", f"file:{nmea}", "--n2k-log", nmea], ["--n2k-log", "--nmea0183"]),
                         (["--nmea0183", f"file:{nmea}", "--nmea0183", f"file:{nmea}"], ["--nmea0183"])):
        rc = replay.main([str(sim / "bus.log"), "-o", str(out), *map(str, extra)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "same file as" in err[0], (extra, err)
        assert all(n in err[0] for n in names), (extra, err)
        assert not out.exists() and not nmea.exists() and not _temporaries(tmp_path)
