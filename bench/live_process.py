"""The live loop as a unit runs it: ``shipatt run`` alone in its process, the ship in another.

    python -m bench.live_process [--tree TREE] [--seconds 60] [--settle 10] [--repeats 1]

:func:`bench.speed.live_loop` measures the firmware THREAD of a co-simulation: the emulator and
the receiver are threads of the same process, and every hand-over of the interpreter lock between
them and the firmware is charged to the firmware thread. A unit on a ship runs ``shipatt run``
(the service's command) as a process of its own. Here the two are processes as they are on a ship:
``shipatt emulate`` sends the scenario's master and IMU traffic in real time, ``shipatt run`` of
the tree measured (its own ``.venv/bin/python``, cwd = the tree, so the base commit of a side by
side runs its own code) reads it, runs the firmware and sends its outputs, with the default
configuration. The bus is python-can's ``udp_multicast``, inside a private network namespace
(:mod:`drivers.netns`: traffic never leaves loopback); the emulator is always this tree's, so two
trees get the same traffic.

The figure is the firmware process's CPU time (every thread, user + system, ``/proc/PID/stat``;
clock ticks of 10 ms, 0.02 % of a 60 s window) over ``seconds`` of wall time, starting
``settle`` s after the emulator's first IMU frame was seen on the bus (start-up and the first
filter steps out of it). The harness reads two counters around the window; its listener (another process than the
firmware's) stamps the IMU and attitude frames for the latency.

What this bus costs that a ship's SocketCAN does not, so the figure is an upper bound for it:
udp_multicast delivers the unit's own transmissions back to it (python-can cannot turn the
multicast loop off), about 330 frames/s here, each received, unpacked and dropped by the port;
SocketCAN does not echo a socket's frames to itself. Latency: the kernel's receive stamps at a
passive listener of the attitude frame and of the newest IMU frame before it (:class:`Listener`).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import output_latencies_us, percentiles, repo_root, tree_python

SCENARIO = "ship-ss5"
GROUP = "239.74.163.17"          # an administratively scoped group: the namespace's lo only
SETTLE_S = 10.0                  # after the first frame: start-up and the filter's first steps
FIRST_FRAME_TIMEOUT_S = 180.0    # the emulator simulates the scenario before it sends
STOP_TIMEOUT_S = 20.0
IMU_MESSAGES = ("IMU_GYRO", "IMU_ACCEL", "IMU_TIME")
ATTITUDE_MESSAGE = "STERN_ATTITUDE"
EMULATOR_MARGIN_S = 3.0          # the emulator sends this long past the window
# the emulator's first frame leaves this long after its bus is open (it simulates the scenario
# first): the firmware, started first, has its bus open by then, so no frame is sent before it listens
EMULATOR_LEAD_S = 3.0
RESULT_PREFIX = "RESULT "
_HERE = repo_root()     # the tree whose emulator sends
_UTIME = 11          # utime, then stime: fields 14 and 15 of proc(5), counted after the ")"


class HarnessError(RuntimeError):
    """The measurement could not be taken (one line for the caller)."""


def process_cpu_s(pid: int) -> float:
    """CPU time of ``pid`` so far, every thread (also those that have ended), user + system, s."""
    with open(f"/proc/{pid}/stat", "r", encoding="ascii") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()   # the command name may hold spaces
    return (int(fields[_UTIME]) + int(fields[_UTIME + 1])) / os.sysconf("SC_CLK_TCK")


class Listener:
    """A passive node on the bus: when the emulator's first IMU frame came, and the kernel's receive stamps of the
    IMU frames and the attitude frames inside the measured window (the latency, :func:`latencies`).

    Its socket gets every frame at the same kernel moment as the firmware's, so an attitude stamp
    minus the stamp of the newest IMU frame before it is the firmware's whole path: waking up,
    processing and sending. It runs in the harness's process, not the firmware's.
    """

    def __init__(self, group: str) -> None:
        import can
        from firmware_py.codec import Codec
        codec = Codec.from_file()
        self._imu_ids = frozenset(codec.ids[n] for n in IMU_MESSAGES)
        self._att_id = codec.ids[ATTITUDE_MESSAGE]
        self._bus = can.Bus(interface="udp_multicast", channel=group)
        self.first_frame = threading.Event()
        self.first_mono = math.nan
        self.recording = False
        self.imu_ns: list[int] = []
        self.att_ns: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        recv, imu_ids, att_id = self._bus.recv, self._imu_ids, self._att_id
        while not self._stop.is_set():
            m = recv(0.2)
            if m is None:
                continue
            # the emulator's stream, not the firmware's own status frames, which start first
            if not self.first_frame.is_set() and m.arbitration_id in imu_ids:
                self.first_mono = time.monotonic()
                self.first_frame.set()
            if self.recording and not m.is_extended_id:
                if m.arbitration_id in imu_ids:
                    self.imu_ns.append(round(m.timestamp * 1e9))
                elif m.arbitration_id == att_id:
                    self.att_ns.append(round(m.timestamp * 1e9))

    def wait_first_frame(self, timeout_s: float) -> float:
        if not self.first_frame.wait(timeout_s):
            raise HarnessError(f"no frame on the bus within {timeout_s:.0f} s (the emulator did not start)")
        return self.first_mono

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._bus.shutdown()


def latencies_us(imu_ns: list[int], att_ns: list[int]) -> dict:
    """Percentiles of attitude arrival minus the newest IMU frame's arrival before it, us (as
    bench.speed matches them; unambiguous while below the 5 ms IMU period)."""
    att = np.array(att_ns, dtype=np.int64)
    imu = np.array(imu_ns, dtype=np.int64)
    if len(imu):
        att = att[att >= imu.min()]   # an attitude frame from before the first IMU frame recorded
    return percentiles(output_latencies_us(imu, att), ps=(50, 99))


def _drain(stream, sink: list[str]) -> threading.Thread:
    t = threading.Thread(target=lambda: sink.extend(stream), daemon=True)
    t.start()
    return t


def _stop_summary(text: str) -> dict:
    """Counters from ``shipatt run``'s last lines (today's key=value line; older trees give less)."""
    out: dict = {}
    for key in ("ticks", "imu_samples", "outputs", "overruns", "late_ticks", "rx", "tx_ok"):
        m = re.findall(rf"\b{key}=(\d+)", text)
        if m:
            out[key] = int(m[-1])
    return out


def measure(tree: Path, seconds: float, settle_s: float = SETTLE_S, seed: int = 1,
            group: str = GROUP) -> dict:
    """One measurement; must run inside a private network namespace (see :func:`run`)."""
    from drivers.netns import in_private_netns
    if not in_private_netns():
        raise HarnessError("not inside a private network namespace (udp_multicast would leave loopback)")
    tree = tree.resolve()
    emu_s = settle_s + seconds + EMULATOR_MARGIN_S
    fw_err: list[str] = []
    emu_err: list[str] = []
    fw = subprocess.Popen([tree_python(tree), "-m", "tools.cli", "run", "--interface", "udp_multicast",
                           "--channel", group], cwd=tree, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    emu = subprocess.Popen([sys.executable, "-m", "tools.cli", "emulate", SCENARIO, "--interface",
                            "udp_multicast", "--channel", group, "--seed", str(seed), "--duration",
                            f"{emu_s:.1f}", "--lead", str(EMULATOR_LEAD_S)], cwd=_HERE, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    threads = [_drain(fw.stderr, fw_err), _drain(emu.stderr, emu_err)]
    listener = None
    try:
        listener = Listener(group)
        first = listener.wait_first_frame(FIRST_FRAME_TIMEOUT_S)
        time.sleep(max(0.0, first + settle_s - time.monotonic()))
        if fw.poll() is not None:
            raise HarnessError(f"shipatt run of {tree} exited ({fw.returncode}): {''.join(fw_err[-2:]).strip()}")
        listener.recording = True
        c0, t0 = process_cpu_s(fw.pid), time.monotonic()
        time.sleep(seconds)
        c1, t1 = process_cpu_s(fw.pid), time.monotonic()
        listener.recording = False
        if fw.poll() is not None:
            raise HarnessError(f"shipatt run of {tree} exited during the window ({fw.returncode})")
        emu.wait(timeout=emu_s + 60.0)
        fw.send_signal(signal.SIGINT)
        fw.wait(timeout=STOP_TIMEOUT_S)
    finally:
        if listener is not None:
            listener.close()
        for p in (fw, emu):
            if p.poll() is None:
                p.kill()
                p.wait()
        for t in threads:
            t.join(timeout=5.0)
    sent = re.findall(r"sent (\d+) frames", "".join(emu_err))
    summary = _stop_summary("".join(fw_err))
    res = {"path": str(tree), "cpu_frac": (c1 - c0) / (t1 - t0), "window_s": t1 - t0, "settle_s": settle_s,
           "emulator_sent": int(sent[-1]) if sent else None, "firmware": summary,
           "firmware_exit": fw.returncode, "latency_us": latencies_us(listener.imu_ns, listener.att_ns)}
    if res["emulator_sent"] is not None and "rx" in summary:
        res["lost"] = res["emulator_sent"] - summary["rx"]
    return res


def run(tree: Path, seconds: float, settle_s: float = SETTLE_S, seed: int = 1, timeout_s: float | None = None) -> dict:
    """:func:`measure` in a fresh private network namespace (a child process of this tree's Python)."""
    from drivers.netns import NetnsUnavailableError, run_in_netns
    argv = [sys.executable, "-m", "bench.live_process", "--inner", "--tree", str(tree), "--seconds", str(seconds),
            "--settle", str(settle_s), "--seed", str(seed)]
    limit = timeout_s or (FIRST_FRAME_TIMEOUT_S + settle_s + seconds + 120.0)
    try:
        res = run_in_netns(argv, timeout=limit, cwd=str(_HERE))
    except NetnsUnavailableError as exc:
        raise HarnessError(f"no private network namespace here: {exc}") from None
    except subprocess.TimeoutExpired:
        raise HarnessError(f"live process measurement of {tree} took more than {limit:.0f} s") from None
    line = [x for x in res.stdout.splitlines() if x.startswith(RESULT_PREFIX)]
    if res.returncode != 0 or not line:
        tail = (res.stderr.strip().splitlines() or ["no output"])[-1]
        raise HarnessError(f"live process measurement of {tree} failed: {tail}")
    return json.loads(line[-1][len(RESULT_PREFIX):])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.live_process", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", default=str(_HERE), help="source tree whose `shipatt run` is measured "
                                                       "(its .venv/bin/python; default: this one)")
    ap.add_argument("--seconds", type=float, default=60.0, help="measured window, s (default 60)")
    ap.add_argument("--settle", type=float, default=SETTLE_S, help=f"after the first frame, s (default {SETTLE_S:g})")
    ap.add_argument("--seed", type=int, default=1, help="the emulator's seed (default 1)")
    ap.add_argument("--repeats", type=int, default=1, help="measurements, one after the other (default 1)")
    ap.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    tree = Path(args.tree)
    if not Path(tree_python(tree)).exists():
        ap.error(f"--tree {tree}: no .venv/bin/python there")
    if args.seconds <= 0 or args.settle < 0:
        ap.error("--seconds must be > 0 and --settle >= 0")
    try:
        if args.inner:
            print(RESULT_PREFIX + json.dumps(measure(tree, args.seconds, args.settle, args.seed)), flush=True)
            return 0
        for i in range(args.repeats):
            r = run(tree, args.seconds, args.settle, args.seed)
            la = r["latency_us"]
            print(f"{i + 1}: firmware process {100 * r['cpu_frac']:.2f} % of a core over {r['window_s']:.0f} s; "
                  f"IMU-to-attitude p50 {la['p50']:.0f} us, p99 {la['p99']:.0f} us; lost {r.get('lost', '?')}; "
                  f"{r['firmware']}", flush=True)
    except HarnessError as exc:
        print(f"python -m bench.live_process: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
