"""Shared by the multi-process end-to-end tests: emulator, firmware and listener as separate
processes on one bus (udp_multicast in a private netns, or SocketCAN vcan0), then the listener's
log is checked against the emulator's truth."""
import json
import math
import os
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.candump import read_log
from firmware_py.codec import Codec
from firmware_py.frames import Reject, SternOutput
from tools.evaluate import attitude_errors
from tools.listen import Receiver

REPO = Path(__file__).resolve().parents[1]


def live_script(interface: str, channel: str, workdir: Path, duration: float, seed: int = 2) -> str:
    """Python source that runs the three processes and returns when the emulator is done."""
    return f"""
import signal, subprocess, sys, time
cli = [sys.executable, "-m", "tools.cli"]
bus = ["--interface", {interface!r}, "--channel", {channel!r}]
wd = {str(workdir)!r}
# the listener first: subscribed before the firmware's first frames (else it may catch half a set)
lis = subprocess.Popen(cli + ["listen"] + bus + ["--log", wd + "/rx.log", "--every", "1000000"],
                       stdout=subprocess.DEVNULL, stderr=open(wd + "/listen.err", "w"), cwd={str(REPO)!r})
import os
for _ in range(200):   # its log opens right before its bus does
    if os.path.exists(wd + "/rx.log"):
        break
    time.sleep(0.1)
time.sleep(0.5)
fw = subprocess.Popen(cli + ["run"] + bus, stderr=open(wd + "/run.err", "w"), cwd={str(REPO)!r})
time.sleep(2.0)   # the firmware subscribed before the devices start
em = subprocess.run(cli + ["emulate", "ship-ss5", "--imu", "adis16470", "--seed", "{seed}",
                           "--duration", str({duration}), "-o", wd] + bus,
                    stderr=open(wd + "/emulate.err", "w"), cwd={str(REPO)!r}, timeout={duration} + 60)
time.sleep(1.0)
fw.send_signal(signal.SIGTERM)   # a clean shutdown, as on the ship (however slow the start was)
fw.wait(timeout=30)
time.sleep(0.5)
lis.terminate(); lis.wait(timeout=10)
sys.exit(em.returncode or fw.returncode)
"""


def _valid_output_errors(workdir: Path):
    """(times s from the emulator's epoch, errors deg (N,3), modes, receiver, truth end s) of
    every valid output the listener logged."""
    meta = json.loads((workdir / "emulate.json").read_text())
    truth = np.load(workdir / "truth.npz")
    rx = Receiver(Codec.from_file())
    for f in read_log(str(workdir / "rx.log")):
        rx.on_frame(f.t_us, f.can_id, f.data)
    outs = [o for _, o in rx.outputs if isinstance(o, SternOutput) and o.att_valid]
    t_rel = (np.array([o.tov_us for o in outs]) - meta["epoch_us"]) / 1e6
    tt = truth["t_us"] / 1e6
    att = truth["stern_att"]
    tr = [np.interp(t_rel, tt, att[:, 0]), np.interp(t_rel, tt, att[:, 1]),
          np.interp(t_rel, tt, np.unwrap(att[:, 2])) % (2 * math.pi)]
    err = np.degrees(attitude_errors([o.roll for o in outs], [o.pitch for o in outs],
                                     [o.heading for o in outs], *tr))
    return t_rel, err, np.array([int(o.mode) for o in outs]), rx, tt[-1]


#: Seconds the unit is given to converge, from its first valid output (alignment start). Counted
#: from the unit, not from the emulator's epoch: on a slow host the first master set may be
#: processed seconds late, and a window fixed to the epoch would score the alignment transient.
#: (13 s from the first output at ~2 s is the 15 s from the epoch of a run that keeps real time.)
CONVERGE_S = 13.0
MIN_JUDGED_S = 10.0     # a run must leave at least this much converged time to judge


def evaluate_live(workdir: Path, converge_s: float = CONVERGE_S):
    """(times s, errors deg (N,3), receiver, firmware stderr, judged from s) of the valid outputs
    from ``converge_s`` after the first one to the end of the truth."""
    t_rel, err, _, rx, t_end = _valid_output_errors(workdir)
    start = (t_rel[0] if len(t_rel) else 0.0) + converge_s
    sel = (t_rel > start) & (t_rel < t_end)
    return t_rel[sel], err[sel], rx, (workdir / "run.err").read_text(), start


STARVED_OVERRUN_FRACTION = 0.05   # more missed loop deadlines than this: the host did not give real time


def starved(run_log: str, emulate_log: str = "") -> str | None:
    """Why the run cannot be judged on accuracy, or None: the host did not give it real time and
    that cost the unit its master data.

    The host was too slow when the firmware's loop missed more than STARVED_OVERRUN_FRACTION of
    its deadlines (its final ``stopped`` line) or the emulated devices sent frames late (their
    warning). It mattered when the unit then rejected master frames as STALE (older than
    ``max_master_age_s`` on arrival) and coasted, which the accuracy bound is not about. A slow
    host without stale master data is judged (the outputs are IMU-driven; missed housekeeping
    ticks do not move them), and so are stale master data on a host that kept real time.

    In the user-mode-Linux VM the emulators, the firmware and the listener share one slow virtual
    CPU: the emulator falls seconds behind its schedule and the 200 Hz loop misses deadlines."""
    slow = []
    m = re.search(r"stopped ticks=(\d+) .*?overruns=(\d+)", run_log)
    if m:
        ticks, overruns = int(m.group(1)), int(m.group(2))
        if ticks and overruns > STARVED_OVERRUN_FRACTION * ticks:
            slow.append(f"host starved the loop: {overruns} overruns in {ticks} ticks")
    m = re.search(r"frames left more than .*\(up to ([\d.]+) s\)", emulate_log)
    if m:
        slow.append(f"the emulated devices sent up to {float(m.group(1)):.2f} s late")
    m = re.search(r"frame_errors=\[[^]]*\bSTALE=(\d+)", run_log)
    stale = int(m.group(1)) if m else 0
    if not (slow and stale):
        return None
    return "; ".join(slow) + f"; the unit rejected {stale} master frames as stale and coasted"


#: Where a live run's logs are kept (pytest's own tmp directories are rotated away after three
#: sessions, and every session on the machine shares them): this variable, else build/live-e2e/.
KEEP_ENV = "SHIPATT_LIVE_LOGS"


def keep_root() -> Path:
    return Path(os.environ.get(KEEP_ENV) or REPO / "build" / "live-e2e")


def run_figures(workdir: Path, converge_s: float) -> dict:
    """The numbers a failed or skipped run is judged by: the loop's deadline figures, when the
    modes changed, the loop load and stale master frames per second (DIAG, as the unit sent them),
    and the attitude error from ``converge_s`` after the first valid output (max, its time, RMS,
    per axis; every valid output's error and mode in errors.csv)."""
    log = (workdir / "run.err").read_text() if (workdir / "run.err").exists() else ""
    fig: dict = {"converge_s": converge_s}
    m = re.search(r"stopped ticks=(\d+) .*?outputs=(\d+) overruns=(\d+) late_ticks=(\d+)", log)
    if m:
        fig.update(ticks=int(m.group(1)), outputs=int(m.group(2)), overruns=int(m.group(3)),
                   late_ticks=int(m.group(4)))
    m = re.search(r"frame_errors=\[([^]]*)\]", log)
    if m:
        fig["frame_errors"] = m.group(1)
    if (workdir / "emulate.err").exists():
        fig["emulator"] = (workdir / "emulate.err").read_text().splitlines()
    meta = workdir / "emulate.json"
    epoch_us = json.loads(meta.read_text())["epoch_us"] if meta.exists() else 0
    fig["modes"] = [f"{a}->{b} at {float(t) - epoch_us / 1e6:.2f} s"
                    for a, b, t in re.findall(r"mode from=(\w+) to=(\w+) t=([\d.]+)", log)]
    try:
        t, err, mode, rx, t_end = _valid_output_errors(workdir)
    except Exception as exc:   # no emulator output or no listener log: say so, keep the rest
        fig["evaluation"] = f"not possible: {exc}"
        return fig
    np.savetxt(workdir / "errors.csv", np.column_stack([t, err, mode]), fmt="%.4f", delimiter=",",
               header="t_s,roll_err_deg,pitch_err_deg,heading_err_deg,mode", comments="")
    fig["diag_per_s"] = [f"{(lt - epoch_us) / 1e6:.0f} s: load {d.loop_load:.2f} max_tick "
                         f"{d.max_tick_time * 1e3:.0f} ms overruns {d.overruns} STALE "
                         f"{d.frame_errors.get(Reject.STALE, 0)}" for lt, d in rx.diagnostics]
    fig.update(valid_outputs=int(len(t)), first_valid_s=float(t[0]) if len(t) else None,
               rejected=rx.rejected)
    start = (t[0] if len(t) else 0.0) + converge_s
    fig["judged_from_s"] = round(float(start), 2)
    sel = (t > start) & (t < t_end)
    if sel.any():
        e = np.abs(err[sel])
        k = np.argmax(e, axis=0)
        fig.update(max_err_deg=np.round(e.max(axis=0), 4).tolist(),
                   max_err_at_s=np.round(t[sel][k], 2).tolist(),
                   rms_err_deg=np.round(np.sqrt(np.mean(err[sel] ** 2, axis=0)), 4).tolist())
    return fig


def keep_logs(workdir: Path, converge_s: float) -> Path:
    """Copy the run's logs (firmware run.err, listener rx.log, emulator truth) to keep_root() with
    figures.json and errors.csv beside them; returns the directory (named in failure messages)."""
    dest = keep_root() / f"{workdir.name}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    shutil.copytree(workdir, dest)
    (dest / "figures.json").write_text(json.dumps(run_figures(dest, converge_s), indent=1) + "\n")
    return dest


def check_live(res, workdir: Path, duration: float, converge_s: float = CONVERGE_S,
               skip_if_starved: bool = False) -> None:
    """The assertions both live tests make: the processes ran, the outputs arrived at ~100 Hz,
    none was rejected, and the attitude met the paper's 0.5 deg bound after convergence.
    ``skip_if_starved``: a run whose host did not give it real time (:func:`starved`) is skipped
    with the figures (the VM tier), not judged on accuracy. A failed or skipped run keeps its logs
    (keep_logs) and names the directory; with $SHIPATT_LIVE_LOGS set every run does."""
    try:
        _check_live(res, workdir, duration, converge_s, skip_if_starved)
    except pytest.skip.Exception as exc:
        pytest.skip(f"{exc.msg} [logs and figures kept in {keep_logs(workdir, converge_s)}]")
    except Exception as exc:
        raise AssertionError(f"{type(exc).__name__}: {exc} [logs and figures kept in "
                             f"{keep_logs(workdir, converge_s)}]") from exc
    if os.environ.get(KEEP_ENV):
        keep_logs(workdir, converge_s)


def _check_live(res, workdir: Path, duration: float, converge_s: float, skip_if_starved: bool) -> None:
    run_log = (workdir / "run.err").read_text()
    emulate_log = (workdir / "emulate.err").read_text()
    assert res.returncode == 0, (res.stdout, res.stderr, run_log, emulate_log)
    if skip_if_starved:
        why = starved(run_log, emulate_log)
        if why:
            pytest.skip(why)
    t, err, rx, run_log, start = evaluate_live(workdir, converge_s=converge_s)
    assert start < duration - MIN_JUDGED_S, f"the first valid output came {start - converge_s:.1f} s after the start"
    assert len(t) > 0.8 * 100 * (duration - start), (len(t), run_log)
    assert rx.rejected == 0
    assert np.max(np.abs(err)) < 0.5, np.max(np.abs(err), axis=0)
    assert "to=FINE" in run_log
