"""Everyday mistakes through the real console script (issue 14): each gives ONE line on stderr
naming the file or option, a non-zero exit and no traceback; nothing a user gave is overwritten.

Every case runs ``python -m tools.cli`` in a subprocess, as a user's shell would.
"""
from __future__ import annotations

import argparse
import hashlib
import importlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def shipatt(*args: str, cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd or REPO, timeout=timeout)


def one_line_error(r: subprocess.CompletedProcess, *names: str, rc: int = 2) -> str:
    """Exit ``rc``, exactly one line on stderr that names every one of ``names``, no traceback."""
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == rc, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for n in names:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sim")
    r = shipatt("sim", "ship-ss3", "--duration", "8", "--seed", "1", "-o", d / "run")
    assert r.returncode == 0, r.stderr
    return d / "run"


# --------------------------------------------------------------------------- data loss

def test_replay_refuses_to_overwrite_its_input_by_path_or_inode(sim, tmp_path):
    log = tmp_path / "trial.log"
    log.write_bytes((sim / "bus.log").read_bytes())
    before = digest(log)
    one_line_error(shipatt("replay", log, "-o", log), str(log), "input")
    link = tmp_path / "link.log"
    os.link(log, link)
    one_line_error(shipatt("replay", log, "-o", link), str(link), "input")
    sym = tmp_path / "sym.log"
    sym.symlink_to(log)
    one_line_error(shipatt("replay", sym, "-o", log), str(log), "input")
    assert digest(log) == before


def test_import_and_sim_refuse_to_overwrite_their_inputs(tmp_path):
    imu, master = _csvs(tmp_path, 0.0, 0.0)
    before = digest(imu)
    one_line_error(shipatt("import", imu, master, "-o", imu), str(imu), "input")
    assert digest(imu) == before
    d = tmp_path / "s"
    assert shipatt("sim", "ship-ss3", "--duration", "1", "-o", d, "--no-csv").returncode == 0
    toml = d / "scenario.toml"
    before = digest(toml)
    one_line_error(shipatt("sim", toml, "-o", d), "scenario.toml", "input")
    assert digest(toml) == before


def test_run_refuses_a_file_nmea_target_on_a_file_it_reads(tmp_path):
    # a live run writes its file: NMEA target in place: over the configuration it was given or
    # the calibration it keeps, that file would be lost
    state = tmp_path / "cal.json"
    state.write_text("{}\n")
    cfg = tmp_path / "fw.toml"
    cfg.write_text(f'[calibration]\nstate_file = "{state}"\n')
    before = {p: digest(p) for p in (cfg, state)}
    for target in (cfg, state):
        one_line_error(shipatt("run", "--interface", "virtual", "--duration", "0.2", "--config", cfg,
                               "--nmea0183", f"file:{target}"), str(target), "--nmea0183", "input")
    assert {p: digest(p) for p in (cfg, state)} == before
    # two targets on one file: the configuration's and the command line's
    nmea = tmp_path / "a.nmea"
    cfg.write_text(f'[nmea0183]\ntarget = "file:{nmea}"\n')
    one_line_error(shipatt("run", "--interface", "virtual", "--duration", "0.2", "--config", cfg,
                           "--nmea0183", f"file:{nmea}"), "--nmea0183", "[nmea0183] target")
    assert not nmea.exists()


@pytest.mark.parametrize("which", ["accuracy", "speed"])
def test_bench_refuses_results_over_its_markdown(which, tmp_path):
    md = tmp_path / "B.md"
    md.write_text("# mine\n\nkept\n")
    one_line_error(shipatt("bench", which, "--quick", "-o", md, "--results", md), "--results", "-o", str(md))
    assert md.read_text() == "# mine\n\nkept\n"


@pytest.mark.parametrize("which", ["accuracy", "consistency"])
@pytest.mark.parametrize("bad, names", [
    (("--scenarios", "ship-ss5,nosuch"), ("--scenarios", "nosuch")),
    (("--grades", "nosuch"), ("--grades", "nosuch")),
    (("--seeds", "0"), ("--seeds",)),
    (("--jobs", "0"), ("--jobs",)),
    (("--converge", "-1"), ("--converge",)),
    (("--duration", "10", "--converge", "20"), ("--converge", "--duration")),
])
def test_bench_matrix_options_are_checked_before_the_run(which, bad, names, tmp_path):
    """A bad matrix option is refused before any worker starts (an unknown scenario or grade
    stopped `bench accuracy` with a traceback; zero seeds wrote an empty table over the section)."""
    md = tmp_path / "B.md"
    md.write_text("# mine\n\nkept\n")
    one_line_error(shipatt("bench", which, *bad, "-o", md, timeout=60), *names)
    assert md.read_text() == "# mine\n\nkept\n"
    assert not (tmp_path / "bench").exists()


@pytest.mark.parametrize("argv, option", [
    (["sim", "ship-ss5", "--duration", "nan", "-o", "{tmp}/s"], "--duration"),
    (["sim", "ship-ss5", "--duration", "inf", "-o", "{tmp}/s"], "--duration"),
    (["demo", "--duration", "inf", "-o", "{tmp}/d"], "--duration"),
    (["emulate", "ship-ss5", "--duration", "inf"], "--duration"),
    (["emulate", "ship-ss5", "--speed", "inf"], "--speed"),
    (["run", "--interface", "virtual", "--duration", "nan"], "--duration"),
    (["run", "--interface", "virtual", "--duration", "-1"], "--duration"),
    (["report", "{tmp}/none.log", "-o", "{tmp}/r", "--converge", "-1"], "--converge"),
    (["batch", "{tmp}/none.log", "-o", "{tmp}/b", "--converge", "inf"], "--converge"),
    (["monitor", "--interface", "virtual", "--duration", "-1"], "--duration"),
    (["busload", "--limit", "inf"], "--limit"),
    (["bench", "speed", "--replay-seconds", "nan", "-o", "{tmp}/B.md"], "--replay-seconds"),
])
def test_a_non_finite_or_negative_number_is_refused_by_its_option(argv, option, tmp_path):
    """A duration, window, speed or limit of NaN, infinity or below 0 is refused by the option's
    type (before: tracebacks converting NaN/inf to an integer, a live run stopping at once as an
    internal error, a negative convergence window taken)."""
    r = shipatt(*[a.replace("{tmp}", str(tmp_path)) for a in argv], timeout=60)
    one_line_error(r, option)
    assert not any(tmp_path.iterdir())


def test_replay_and_import_create_missing_output_directories(sim, tmp_path):
    out = tmp_path / "a" / "b" / "out.log"
    r = shipatt("replay", sim / "bus.log", "-o", out)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 0 and not list(out.parent.glob(".*tmp*"))
    imu, master = _csvs(tmp_path, 0.0, 0.0)
    out2 = tmp_path / "c" / "d" / "field.log"
    r = shipatt("import", imu, master, "-o", out2)
    assert r.returncode == 0 and out2.stat().st_size > 0, r.stderr


def test_ctrl_c_leaves_no_half_file_under_the_final_name_and_says_what_was_written(tmp_path):
    d = tmp_path / "long"
    assert shipatt("sim", "ship-ss3", "--duration", "200", "-o", d, "--no-csv").returncode == 0
    out = tmp_path / "out.log"
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", "replay", str(d / "bus.log"), "-o", str(out)],
                         cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # interrupt once the replay is writing (its temporary file has data), as a user's Ctrl-C would
    for _ in range(1200):
        tmp = list(tmp_path.glob(".out.tmp*.log"))
        if tmp and tmp[0].stat().st_size > 0 or p.poll() is not None:
            break
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    if p.returncode == 0:
        pytest.skip("the replay finished before the interrupt arrived (a very fast machine)")
    assert p.returncode == 130 and "Traceback" not in err
    assert not out.exists()
    partial = tmp_path / "out.log.partial"
    assert partial.stat().st_size > 0
    assert f"{out} not written" in err and str(partial) in err
    assert not list(tmp_path.glob(".out.tmp*"))


# --------------------------------------------------------------------------- tracebacks -> one line

@pytest.mark.parametrize("command,rc", [(["run", "--duration", "1"], 3), (["listen"], 2),
                                        (["emulate", "ship-ss3", "--duration", "1"], 2),
                                        (["monitor", "--once", "--duration", "0.1"], 2)])
def test_a_missing_can_interface_is_one_line(command, rc):
    # run: exit 3, its documented code for a bus that cannot be opened (tools/exitcodes.py)
    one_line_error(shipatt(*command, "--interface", "socketcan", "--channel", "nosuchcan7"), "nosuchcan7", rc=rc)


def test_udp_multicast_without_a_group_address_is_one_line():
    one_line_error(shipatt("listen", "--interface", "udp_multicast"), "--channel", "multicast group")


@pytest.mark.parametrize("args,names", [
    (["--scenario", "bogus"], ["--scenario", "bogus"]),
    (["--imu-grade", "bogus"], ["--imu-grade", "bogus"]),
    (["--imu", "bogus"], ["--imu", "bogus"]),
    (["--duration", "-5"], ["--duration"]),
    (["--duration", "30", "--converge", "100"], ["--duration", "--converge"]),
])
def test_demo_refuses_bad_options_by_name(args, names):
    one_line_error(shipatt("demo", *args), *names)


def test_demo_with_a_bad_config_is_one_line(tmp_path):
    bad = tmp_path / "BAD.toml"
    bad.write_text("[thresholds]\naligned_hold_s = 1e9\n")
    one_line_error(shipatt("demo", "--config", bad), str(bad), "aligned_hold_s")


@pytest.mark.parametrize("command", [["replay", "{log}", "-o", "{tmp}/o.log"], ["decode", "{log}", "-o", "{tmp}/d"],
                                     ["busload", "{log}"], ["monitor", "{log}", "--once", "--speed", "0"]])
def test_a_binary_file_given_as_a_log(command, tmp_path):
    log = tmp_path / "photo.jpg"
    log.write_bytes(bytes(range(256)) * 40)
    r = shipatt(*[c.format(log=log, tmp=tmp_path) for c in command])
    assert r.returncode == 2 and "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert str(log) in last and "no frames" in last
    assert "not text (a binary file?)" in r.stderr
    assert not (tmp_path / "o.log").exists() and not (tmp_path / "d").exists()


@pytest.mark.parametrize("args,names", [(["--rate", "FOO=100"], ["--rate", "FOO"]),
                                        (["--bitrate", "0"], ["--bitrate"])])
def test_busload_bad_options(args, names):
    one_line_error(shipatt("busload", "--dbc", *args), *names)


def test_report_truth_must_be_a_truth_file(sim, tmp_path):
    out = tmp_path / "out.log"
    assert shipatt("replay", sim / "bus.log", "-o", out).returncode == 0
    for wrong in (sim / "bus.log", sim / "scenario.toml"):
        one_line_error(shipatt("report", out, "--truth", wrong, "-o", tmp_path / "r"), str(wrong), "truth")
    # truth.csv is accepted as well as truth.npz: the same truth (in-process: no plots needed)
    import numpy as np

    from tools.report import load_truth
    a, b = load_truth(str(sim / "truth.npz")), load_truth(str(sim / "truth.csv"))
    assert np.array_equal(a.t_us, b.t_us)
    for k in ("stern_att", "gyro_bias", "accel_bias", "lever_arm", "relative_att"):
        assert np.allclose(getattr(a, k), getattr(b, k), rtol=1e-5, atol=1e-9), k   # the CSV has 6 to 10 digits


# --------------------------------------------------------------------------- accepted nonsense

@pytest.mark.parametrize("text,names", [
    ("[ids]\nSTERN_ATTITUDE = 0x0A0\n", ["ids.STERN_ATTITUDE", "IMU_GYRO"]),
    ("[thresholds]\naligned_hold_s = 1e9\n", ["thresholds.aligned_hold_s"]),
    ("[bus]\nbitrate = 12\n", ["bus.bitrate"]),
])
def test_config_check_refuses_nonsense(text, names, tmp_path, sim):
    cfg = tmp_path / "fw.toml"
    cfg.write_text(text)
    one_line_error(shipatt("config", "--check", cfg), str(cfg), *names)
    one_line_error(shipatt("replay", sim / "bus.log", "-o", tmp_path / "o.log", "--config", cfg), *names)
    assert not (tmp_path / "o.log").exists()


def test_replay_says_what_is_wrong_with_an_empty_an_outbound_or_a_reversed_log(sim, tmp_path):
    empty = tmp_path / "empty.log"
    empty.write_text("")
    one_line_error(shipatt("replay", empty, "-o", tmp_path / "o1.log"), str(empty), "no frames")
    assert not (tmp_path / "o1.log").exists()
    out = tmp_path / "out.log"
    assert shipatt("replay", sim / "bus.log", "-o", out).returncode == 0
    one_line_error(shipatt("replay", out, "-o", tmp_path / "o2.log"), str(out), "inbound")
    rev = tmp_path / "rev.log"
    rev.write_text("".join(reversed((sim / "bus.log").read_text().splitlines(keepends=True))))
    r = shipatt("replay", rev, "-o", tmp_path / "o3.log")
    assert "Traceback" not in r.stderr
    assert any(str(rev) in line and "earlier than the frame before" in line for line in r.stderr.splitlines())


def test_a_log_cut_short_is_replayed_with_a_warning_and_refused_with_strict(sim, tmp_path):
    lines = (sim / "bus.log").read_text().splitlines(keepends=True)
    cut = tmp_path / "cut.log"
    cut.write_text("".join(lines[:2000]) + "garbage\n" + "".join(lines[2000:4000]) + lines[4000][:17])
    r = shipatt("replay", cut, "-o", tmp_path / "o.log")
    assert r.returncode == 0 and "Traceback" not in r.stderr
    warn = [x for x in r.stderr.splitlines() if "skipped 2 bad lines" in x]
    assert len(warn) == 1 and str(cut) in warn[0] and "2001, 4002" in warn[0]
    one_line_error(shipatt("replay", cut, "-o", tmp_path / "o2.log", "--strict"), str(cut), "line 2001")
    assert not (tmp_path / "o2.log").exists()


def _csvs(d: Path, master_t0: float, imu_scale: float | None, n: int = 400) -> tuple[Path, Path]:
    imu, master = d / "IMU.csv", d / "MASTER.csv"
    step = 0.005 * (imu_scale or 1.0)
    imu.write_text("t,gx,gy,gz,ax,ay,az\n" + "".join(f"{k * step:.6f},0,0,0,0,0,9.8\n" for k in range(1, n)))
    master.write_text("t,roll,pitch,heading,ve,vn,vu,lat,lon,h\n"
                      + "".join(f"{master_t0 + k * 0.02:.6f},0,0,10,0,0,0,31,122,10\n" for k in range(1, n // 4)))
    return imu, master


def test_import_warns_about_clocks_that_cannot_be_one(tmp_path):
    imu, master = _csvs(tmp_path, 5000.0, None)
    r = shipatt("import", imu, master, "-o", tmp_path / "a.log")
    assert "Traceback" not in r.stderr
    assert any("do not overlap" in x and "IMU times" in x and "master times" in x for x in r.stderr.splitlines())
    imu, master = _csvs(tmp_path, 0.0, 1000.0)      # IMU t in milliseconds
    r = shipatt("import", imu, master, "-o", tmp_path / "b.log")
    assert any("milliseconds" in x for x in r.stderr.splitlines()), r.stderr


# --------------------------------------------------------------------------- consistency

def test_version_and_bare_command():
    r = shipatt("--version")
    assert r.returncode == 0 and r.stdout.startswith("shipatt ")
    r = shipatt()
    assert r.returncode == 2 and "commands:" in r.stderr


def test_old_spellings_still_work(tmp_path):
    r = shipatt("sim", "ship-ss3", "--duration", "1", "--outdir", tmp_path / "old", "--no-csv")
    assert r.returncode == 0 and (tmp_path / "old" / "bus.log").exists(), r.stderr
    assert "-o DIR" in (tmp_path / "old" / "scenario.toml").read_text()   # the "reproduce with" line


def _parsers() -> dict[str, argparse.ArgumentParser]:
    """Every command's parser, captured in-process (no subprocess needed to read a parser)."""
    import tools.args
    from tools.cli import COMMANDS

    class Got(Exception):
        pass
    got: dict[str, argparse.ArgumentParser] = {}

    def capture(self, args=None, namespace=None):
        got[self.prog] = self
        raise Got
    orig = argparse.ArgumentParser.parse_args
    argparse.ArgumentParser.parse_args = capture    # every parser, whatever class a command uses
    try:
        for name, (target, _) in COMMANDS.items():
            mod, fn = target.split(":")
            for sub in (["accuracy"], ["speed"]) if name == "bench" else ([],):
                try:
                    getattr(importlib.import_module(mod), fn)(sub)
                except Got:
                    pass
    finally:
        argparse.ArgumentParser.parse_args = orig
    return got


def test_every_option_has_a_help_line_with_its_default():
    parsers = _parsers()
    from tools.cli import COMMANDS
    assert len(parsers) == len(COMMANDS) + 1      # bench has two
    missing = []
    for prog, p in parsers.items():
        fmt = p._get_formatter()
        for a in p._actions:
            if isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
                continue
            text = fmt._get_help_string(a) if a.help else ""
            if not text or (a.option_strings and not isinstance(a, argparse._StoreTrueAction)
                            and "default" not in text and "required" not in text):
                missing.append((prog, a.option_strings or a.dest, text))
    assert missing == []


def test_run_emulate_listen_monitor_share_one_default_bus():
    from firmware_py.config import default_config
    bus = default_config().bus
    assert bus.interface == "socketcan"      # other processes can join it (virtual is in-process)
    parsers = _parsers()
    for prog in ("shipatt emulate", "shipatt listen", "shipatt monitor"):
        d = {a.dest: a.default for a in parsers[prog]._actions}
        assert (d["interface"], d["channel"]) == (bus.interface, bus.channel), prog
    d = {a.dest: a.default for a in parsers["shipatt run"]._actions}
    assert d["interface"] is None and d["channel"] is None     # run: the configuration's bus


def test_run_alone_on_the_virtual_bus_says_so():
    r = shipatt("run", "--interface", "virtual", "--duration", "0.3", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "virtual bus is in-process only" in r.stderr


def test_the_cli_gives_numpy_one_blas_thread_unless_told_otherwise():
    """tools/cli.py: one BLAS thread per process (the firmware's matrices are small; parallel work
    runs in processes). numpy reads the setting when it loads, so the CLI sets it first."""
    from tools import cli
    code = ("import os; from tools import cli; cli.main(['--version']); import numpy; "
            "print(os.environ['OPENBLAS_NUM_THREADS'], len(os.listdir('/proc/self/task')))")
    root = Path(__file__).resolve().parent.parent
    env = {k: v for k, v in os.environ.items() if k not in cli.BLAS_THREAD_VARS}

    def threads(extra: dict) -> list[str]:
        res = subprocess.run([sys.executable, "-c", code], env={**env, **extra}, cwd=root,
                             capture_output=True, text=True, check=True)
        return res.stdout.split()[-2:]

    assert threads({}) == ["1", "1"]                 # the loop's thread, no BLAS pool beside it
    if (os.cpu_count() or 1) > 1:                    # a user's own setting is kept (and is a pool)
        value, n = threads({"OPENBLAS_NUM_THREADS": "2"})
        assert value == "2" and int(n) == 2
