"""Shared by the multi-process end-to-end tests: emulator, firmware and listener as separate
processes on one bus (udp_multicast in a private netns, or SocketCAN vcan0), then the listener's
log is checked against the emulator's truth."""
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.candump import read_log
from firmware_py.codec import Codec
from firmware_py.frames import SternOutput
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


def evaluate_live(workdir: Path, converge_s: float):
    """(times s, errors deg (N,3), receiver, firmware stderr) of the valid outputs."""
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
    sel = (t_rel > converge_s) & (t_rel < tt[-1])
    return t_rel[sel], err[sel], rx, (workdir / "run.err").read_text()


STARVED_OVERRUN_FRACTION = 0.05   # more missed loop deadlines than this: the host did not give real time


def starved(run_log: str) -> str | None:
    """Why the host starved the firmware's loop (from its final ``stopped`` line), or None.

    In the user-mode-Linux VM the emulators, the firmware and the listener share one slow virtual
    CPU; when it cannot keep the 200 Hz loop the master data go stale and accuracy says nothing
    about the firmware."""
    m = re.search(r"stopped ticks=(\d+) .*?overruns=(\d+)", run_log)
    if not m:
        return None
    ticks, overruns = int(m.group(1)), int(m.group(2))
    if ticks and overruns > STARVED_OVERRUN_FRACTION * ticks:
        return f"host starved the loop: {overruns} overruns in {ticks} ticks"
    return None


def check_live(res, workdir: Path, duration: float, converge_s: float = 15.0,
               skip_if_starved: bool = False) -> None:
    """The assertions both live tests make: the processes ran, the outputs arrived at ~100 Hz,
    none was rejected, and the attitude met the paper's 0.5 deg bound after convergence.
    ``skip_if_starved``: a run whose host could not keep the loop's deadlines is skipped with
    the figures (the VM tier), not judged on accuracy."""
    assert res.returncode == 0, (res.stdout, res.stderr, (workdir / "run.err").read_text(),
                                 (workdir / "emulate.err").read_text())
    if skip_if_starved:
        why = starved((workdir / "run.err").read_text())
        if why:
            pytest.skip(why)
    t, err, rx, run_log = evaluate_live(workdir, converge_s=converge_s)
    assert len(t) > 0.8 * 100 * (duration - converge_s), (len(t), run_log)
    assert rx.rejected == 0
    assert np.max(np.abs(err)) < 0.5, np.max(np.abs(err), axis=0)
    assert "to=FINE" in run_log
