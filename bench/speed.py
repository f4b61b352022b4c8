"""Speed: replay throughput with a per-stage profile, the live loop in real time, max frame rate.

Replay: simulated inbound frames (pre-encoded, held in memory) through
:func:`drivers.firmware_host.replay_columns` (what ``shipatt replay`` runs); the firmware decodes, checks, mechanizes, filters and encodes
its outputs (the sink drops them). Variants run interleaved in the same run.

Live: three threads in one process on a python-can ``virtual`` bus: an emulator pacing the
simulated frames to the wall clock, the firmware in :func:`drivers.firmware_host.run_live` on a
:class:`drivers.bus.CanPort`, and a receiver timestamping the STERN_ATTITUDE frames. Latency is
emulator send of the newest IMU frame -> receiver arrival of the attitude frame it produced (same
perf_counter clock). The three threads share one interpreter lock, so the figures include the
contention an in-process emulator adds (a real unit runs the firmware alone).

Firmware process alone: :mod:`bench.live_process`, ``shipatt run`` in a process of its own fed by
``shipatt emulate`` in another (udp_multicast in a private network namespace), the CPU of the whole
process: what the service costs a unit. The live CPU target is judged on it where it can run.

Max rate: the same stream time-compressed by a factor k (the firmware's ship clock runs k times
faster, so every frame is fully processed: k x the mechanization and filter work), and separately
the real-rate stream padded with foreign-id frames up to a target bus load (frames the port must
read and drop). The firmware's receive queue is bounded and the emulator never waits for room (a
frame that finds the queue full is lost, as with a full socket buffer); a step is sustained when
no frame is lost, the firmware did not raise and the emulator delivered the rate asked.

The emulator stands for the bus, so that the steps measure the firmware: its messages are built
before the timed window, frames due within PACE_EARLY_S go out without a sleep (a sleep overshoots
by about that much), and when the thread was held up (the machine's scheduler, the interpreter
lock) the backlog goes out at most at the rate of a 1 Mbit/s bus, not in one burst that no bus
could deliver and that would overflow the queue however fast the firmware is. The firmware runs
until DRAIN_S after the emulator's last frame, however late that was.
"""
from __future__ import annotations

import cProfile
import gc
import math
import pstats
import statistics
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from bench.common import Frame, output_latencies_us, percentiles, spread
from drivers.bus import MAX_CLASSIC_BITRATE

SCENARIO = "ship-ss5"
GRADE = "adis16470"
REPLAY_VARIANTS = (("robust", True), ("paper", True), ("kf", True), ("robust", False))
RX_QUEUE_FRAMES = 256        # bounded firmware receive queue for the loss criterion
FOREIGN_ID = 0x7F0           # filler frames: an id the protocol does not use
FULL_BUS_FPS = 4000.0        # 500 kbit/s fully loaded, ~125 bit frames
FRAME_OVERHEAD_BITS = 50     # standard-id frame without data, and the 3-bit intermission (no stuff bits)
RX_BATCH_S = 0.01            # the bench's receiver reads the bus's stamped frames this often
DRAIN_S = 0.3                # the firmware runs on this long after the emulator's last frame
CATCHUP_BURST_S = 1e-3       # bus time the emulator may run ahead of the modelled bus while catching up
PACE_EARLY_S = 1e-4          # the emulator sends a frame due within this without sleeping first
RATE_TOLERANCE = 0.98        # an offered rate within 2 % of the step's target counts as the target
# issue 17's targets (the issue-4 ones were 100x, 15 % and 2 ms)
TARGETS = {"replay_x_realtime": 300.0, "live_cpu_frac": 0.05, "p99_latency_ms": 1.0,
           "sustained_fps": FULL_BUS_FPS}


@dataclass
class SpeedSpec:
    replay_s: float = 60.0
    repeats: int = 5
    live_s: float = 60.0
    live_repeats: int = 3
    process_s: float = 60.0          # the firmware process alone (bench.live_process); 0: not run
    process_repeats: int = 3
    process_settle_s: float = 10.0
    step_s: float = 4.0
    scales: tuple = (1, 2, 3, 4, 5, 6, 8, 10, 12)
    filler_fps: tuple = (1000.0, 2000.0, 4000.0, 6000.0, 8000.0)
    profile: bool = True

    @classmethod
    def quick(cls) -> "SpeedSpec":
        return cls(replay_s=4.0, repeats=2, live_s=1.5, live_repeats=1, process_s=2.0, process_repeats=1,
                   process_settle_s=1.0, step_s=1.0, scales=(1, 3), filler_fps=(2000.0,))


def _variant_name(f: str, ext: bool) -> str:
    return f"{f}{'+ext' if ext else ''}"


def _config(filt: str, ext: bool, lever):
    from bench.accuracy import Variant, firmware_config
    return firmware_config(Variant(filt, ext), GRADE, lever)


def sim_run(duration_s: float, seed: int = 1):
    from tools.sim.simulation import simulate
    from tools.sim.scenarios import get_scenario
    scn = get_scenario(SCENARIO).with_overrides(duration_s=duration_s, imu_grade=GRADE)
    return scn, simulate(scn, seed)


def sim_frames(duration_s: float, seed: int = 1):
    from firmware_py.codec import Codec
    from tools.sim.transport import inbound_frames
    scn, run = sim_run(duration_s, seed)
    return scn, run, [Frame(t, c, d) for t, c, d in inbound_frames(run, Codec.from_file(), seed)]


# --------------------------------------------------------------------------- replay

def _columns(frames, size: int):
    """The frames as ``shipatt replay`` hands them over: chunks of columns (drivers.candump_fast)."""
    return [([f.t_us for f in part], [f.can_id for f in part], [bytes(f.data) for f in part])
            for part in (frames[i:i + size] for i in range(0, len(frames), size))]


def _replay_once(frames, cfg, profiler: cProfile.Profile | None = None):
    # the path of shipatt replay (the column-wise inbound plan, firmware_py/inbound_columns.py),
    # over frames read beforehand: the figure is the firmware's, not the log reader's
    from drivers.candump_fast import CHUNK_LINES
    from drivers.firmware_host import replay_columns
    from firmware_py.codec import Codec
    from firmware_py.loop import Firmware
    fw = Firmware(cfg, Codec.from_file())
    sink = lambda t, c, d: None  # noqa: E731 - outputs are encoded by the firmware, then dropped
    chunks = _columns(frames, CHUNK_LINES)
    gc.collect()
    if profiler is not None:
        profiler.enable()
    t0 = time.perf_counter()
    replay_columns(fw, chunks, int(round(1e6 / cfg.rates.loop_hz)), sink)
    wall = time.perf_counter() - t0
    if profiler is not None:
        profiler.disable()
    return wall, fw


def replay_throughput(spec: SpeedSpec, progress=None) -> dict:
    scn, run, frames = sim_frames(spec.replay_s)
    ship_s = (frames[-1].t_us - frames[0].t_us) / 1e6
    cfgs = {_variant_name(f, e): _config(f, e, scn.lever_arm_m) for f, e in REPLAY_VARIANTS}
    walls: dict = {k: [] for k in cfgs}
    counts: dict = {}
    _replay_once(frames[: len(frames) // 10], cfgs[next(iter(cfgs))])  # warm caches and imports
    for rep in range(spec.repeats):
        for name, cfg in cfgs.items():   # interleaved: drift of the machine hits every variant alike
            wall, fw = _replay_once(frames, cfg)
            walls[name].append(wall)
            counts[name] = (fw.stats.imu_samples, fw.stats.frames, fw.stats.outputs)
        if progress:
            progress(f"replay repeat {rep + 1}/{spec.repeats}")
    out = {"ship_s": ship_s, "frames": len(frames), "variants": {}}
    for name, w in walls.items():
        imu, nfr, nout = counts[name]
        out["variants"][name] = {
            "wall_s": spread(w).to_dict(),
            "imu_per_s": spread(imu / x for x in w).to_dict(),
            "frames_per_s": spread(nfr / x for x in w).to_dict(),
            "x_realtime": spread(ship_s / x for x in w).to_dict(),
            "imu_samples": imu, "outputs": nout}
    if spec.profile:
        out["profile"] = profile_stages(frames, cfgs[next(iter(cfgs))])
    return out


STAGES = ("codec/decode", "encode", "strapdown", "filter/kalman", "attitude/earth math", "loop/other")


def _stage_of(filename: str, func: str) -> str | None:
    f = filename.replace("\\", "/")
    if f.endswith("firmware_py/codec.py") or f.endswith("firmware_py/e2e.py"):
        return "encode" if ("encode" in func or func == "_frames") else "codec/decode"
    if f.endswith("firmware_py/inbound.py") or f.endswith("firmware_py/inbound_columns.py"):
        return "codec/decode"
    if f.endswith("firmware_py/strapdown.py"):
        return "strapdown"
    if any(f.endswith(f"firmware_py/{m}.py") for m in ("alignment", "kalman", "error_model", "measurements")):
        return "filter/kalman"
    if any(f.endswith(f"firmware_py/{m}.py") for m in ("attitude", "earth")):
        return "attitude/earth math"
    if f.startswith("~") or f.startswith("<"):
        return None   # builtins / numpy C functions: charged to the module that called them
    return "loop/other"


def group_profile(stats: pstats.Stats) -> dict[str, float]:
    """Own time per stage; C functions' time is split over their callers' stages."""
    own = {s: 0.0 for s in STAGES}
    raw = stats.stats  # type: ignore[attr-defined]
    for (fn, _line, func), (_cc, _nc, tt, _ct, callers) in raw.items():
        stage = _stage_of(fn, func)
        if stage is not None:
            own[stage] += tt
            continue
        total = sum(c[2] for c in callers.values()) or 0.0
        for (cfn, _cl, cfunc), (_c1, _c2, ctt, _c3) in callers.items():
            cst = _stage_of(cfn, cfunc) or "loop/other"
            own[cst] += tt * (ctt / total) if total > 0 else tt / max(len(callers), 1)
        if not callers:
            own["loop/other"] += tt
    return own


def profile_stages(frames, cfg) -> dict:
    prof = cProfile.Profile()
    wall, fw = _replay_once(frames, cfg, prof)
    st = pstats.Stats(prof)
    own = group_profile(st)
    total = sum(own.values()) or 1.0
    top = sorted(((v[2], k) for k, v in st.stats.items()), reverse=True)[:12]  # type: ignore[attr-defined]
    n = max(fw.stats.imu_samples, 1)
    return {"wall_profiled_s": wall, "stages_s": own,
            "stages_frac": {k: v / total for k, v in own.items()},
            "stages_us_per_imu_sample": {k: 1e6 * v / n for k, v in own.items()},
            "top_functions": [{"tottime_s": t, "function": f"{k[0].split('/')[-1]}:{k[1]} {k[2]}"}
                              for t, k in top]}


# --------------------------------------------------------------------------- live

class ScaledClock:
    """Ship time running ``scale`` times faster than the monotonic clock (time-compressed streams)."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale
        self._mono0 = time.monotonic_ns()
        self._wall0_us = time.time_ns() // 1000

    def now_us(self) -> int:
        return self._wall0_us + int((time.monotonic_ns() - self._mono0) * self.scale) // 1000

    def restart(self) -> None:
        """Ship time ``_wall0_us`` is now (the stream was encoded against it before)."""
        self._mono0 = time.monotonic_ns()


@dataclass
class LiveResult:
    wall_s: float
    sent: int
    processed: int
    lost: int
    cpu_frac: float               # firmware thread CPU time / wall time
    busy_frac: float              # run_live's own busy time (frame + tick processing) / wall time
    tick_jitter_us: dict
    latency_us: dict              # IMU frame send -> attitude frame arrival
    processing_us: dict           # run_live: frame receive -> outputs sent
    overruns: int
    late_ticks: int
    outputs: int
    offered_fps: float
    emulator_late_ms: float       # how far the emulator fell behind its schedule at worst
    crashed: str | None = None    # the firmware raised: the exception text
    scheduled_fps: float = 0.0    # the rate the schedule asked for (offered_fps is what went out)
    extra: dict = field(default_factory=dict)


class BusPacer:
    """When the emulator sends its next frame: on schedule, and when behind, no faster than a bus.

    ``delay(target, now)`` is how long to sleep before sending a frame due at ``target``; frames
    due within ``early_s`` go out at once (a sleep overshoots by about that much). After the
    thread was held up (the machine's scheduler, the interpreter lock) the backlog goes out no
    faster than the modelled bus carries it (``sent(t, frame_s)``: the frame occupies the bus
    for ``frame_s``), in bursts of at most ``burst_s`` of bus time: a backlog sent all at once is
    a burst no bus delivers, and it would overflow the firmware's queue however fast it is.
    """

    def __init__(self, early_s: float = PACE_EARLY_S, burst_s: float = CATCHUP_BURST_S) -> None:
        self.early_s, self.burst_s = early_s, burst_s
        self.free = -math.inf      # when the modelled bus has carried the previous frame

    def delay(self, target: float, now: float) -> float:
        if target - now > self.early_s:
            return target - now
        if self.free - now > self.burst_s:
            return self.free - now - self.burst_s
        return 0.0

    def sent(self, t: float, frame_s: float) -> None:
        self.free = (t if t > self.free else self.free) + frame_s


def _frame_s(dlc: int) -> float:
    """Time a classic standard-id data frame occupies a CAN bus at its highest bit rate."""
    return (FRAME_OVERHEAD_BITS + 8 * dlc) / MAX_CLASSIC_BITRATE


def _schedule(frames, t_ref_us: int, scale: float, duration_s: float, filler_fps: float, lead_s: float):
    """(wall offset s, can_id, data): arrival ship time ``t_ref + k*offset``, plus filler frames."""
    sched = [((t - t_ref_us) / 1e6 / scale, c, d) for t, c, d in frames]
    sched = [x for x in sched if x[0] < duration_s + lead_s]
    if filler_fps > 0:
        n = int(duration_s * filler_fps)
        fill = bytes(8)
        sched += [(lead_s + (i + 0.5) / filler_fps, FOREIGN_ID, fill) for i in range(n)]
        sched.sort(key=lambda x: x[0])
    return sched


def live_session(run, seed: int, cfg, duration_s: float, scale: float = 1.0, filler_fps: float = 0.0,
                 receiver: bool = True, channel: str = "shipatt-bench", lead_s: float = 0.1) -> LiveResult:
    """The firmware live on a virtual bus for ``duration_s`` of wall time (see the module docstring)."""
    import can

    from drivers.bus import BusConfig, CanPort
    from drivers.firmware_host import LiveStats, StopFlag, run_live
    from firmware_py.codec import Codec
    from firmware_py.loop import Firmware

    codec = Codec.from_file()
    fw = Firmware(cfg, codec)
    imu_ids = frozenset(codec.ids[n] for n in ("IMU_GYRO", "IMU_ACCEL", "IMU_TIME"))
    att_id = codec.ids["STERN_ATTITUDE"]
    channel = f"{channel}-{time.monotonic_ns()}"
    port = CanPort(BusConfig(interface="virtual", channel=channel, rx_queue_size=RX_QUEUE_FRAMES),
                   receive_ids=codec.inbound_ids())
    tx = can.Bus(interface="virtual", channel=channel)
    # no can_filters: recv(0.0) of a filtering bus returns None at the first frame it drops
    rx = can.Bus(interface="virtual", channel=channel) if receiver else None
    from tools.sim.transport import inbound_frames
    # ship time of the run's t = 0 on the firmware's clock, ``lead_s`` of wall time from now, as
    # ``shipatt emulate`` does; frames encoded up front so the emulator only paces and sends
    clock = ScaledClock(scale)
    epoch_us = clock._wall0_us + int(lead_s * scale * 1e6)
    limit_us = int((duration_s + lead_s) * scale * 1e6)
    frames = []
    for t, c, d in inbound_frames(run, Codec.from_file(), seed, epoch_us=epoch_us):
        if t - clock._wall0_us > limit_us:
            break
        frames.append((t, c, d))
    sched = _schedule(frames, clock._wall0_us, scale, duration_s, filler_fps, lead_s)
    stop = StopFlag(install_signals=False)
    rx_stop = threading.Event()
    abort = threading.Event()
    imu_send_ns: list[int] = []
    att_recv_ns: list[int] = []
    emu = {"sent": 0, "late_s": 0.0, "span_s": 0.0}
    fw_cpu = {}
    period_us = int(round(1e6 / cfg.rates.loop_hz))
    pc = time.perf_counter
    wall_ns = time.time_ns   # the virtual bus stamps every frame with time.time() when it is sent

    # every message built before the timed window: the emulator thread only paces and sends
    plan = [(off, can.Message(arbitration_id=cid, is_extended_id=False, data=bytes(data)), cid in imu_ids,
             _frame_s(len(data))) for off, cid, data in sched]
    # the clocks start once all that is built (it takes longer than the lead at high rates, and
    # the first frames would start late and in a catch-up burst), with the setup's garbage gone
    gc.collect()
    clock.restart()
    pc0 = time.perf_counter() - (time.monotonic_ns() - clock._mono0) / 1e9
    wall0_ns = time.time_ns()     # the wall clock at ship time clock._wall0_us

    def emulator(start: float):
        late = 0.0
        n = dropped = 0
        first = None
        sleep, send = time.sleep, tx.send
        pacer = BusPacer()
        for off, msg, is_imu, frame_s in plan:
            if abort.is_set():
                break
            target = start + off
            d = pacer.delay(target, pc())
            if d > 0.0:
                sleep(d)
            sent = pc()
            if first is None:
                first = sent
            if sent - target > late:
                late = sent - target
            if is_imu:
                imu_send_ns.append(wall_ns())   # the bus's stamp of the frame, as the receiver's
            try:
                # no waiting: a full receive queue loses the frame, as a full socket buffer does
                send(msg, timeout=0.0)
            except can.CanError:
                dropped += 1
            n += 1
            pacer.sent(sent, frame_s)
        emu["sent"], emu["late_s"], emu["dropped"] = n, late, dropped
        emu["span_s"] = pc() - first if first is not None else 0.0

    def firmware_thread():
        c0 = time.thread_time()
        w0 = pc()
        try:
            # until the emulator is done and DRAIN_S more (stop below), however late it ran:
            # a frame the firmware never got to read is lost, one still being sent is not
            stats = run_live(fw, port, period_us, stop, clock=clock)
        except Exception as exc:  # noqa: BLE001 - a firmware crash is a result to report, not a hang
            fw_cpu["error"] = f"{type(exc).__name__}: {exc}"
            abort.set()
            stats = LiveStats()
        fw_cpu["cpu"] = time.thread_time() - c0
        fw_cpu["wall"] = pc() - w0
        fw_cpu["stats"] = stats

    def receiver_thread():
        # Arrival = the bus's receive stamp of the attitude frame, read in batches: a receiver
        # blocked in recv would be woken by every frame the firmware sends, and that wake-up (a
        # futex call and an interpreter-lock hand-over) would be charged to the firmware thread,
        # which a unit on a real bus, with its receivers elsewhere, does not pay.
        stopping = False
        while not stopping:
            stopping = rx_stop.wait(RX_BATCH_S)
            while (m := rx.recv(0.0)) is not None:
                if m.arbitration_id == att_id and not m.is_extended_id:
                    att_recv_ns.append(round(m.timestamp * 1e9))

    threads = [threading.Thread(target=firmware_thread, name="firmware")]
    if rx is not None:
        threads.append(threading.Thread(target=receiver_thread, name="receiver"))
    try:
        for t in threads:
            t.start()
        et = threading.Thread(target=emulator, args=(pc0,), name="emulator")
        et.start()
        et.join()
        time.sleep(DRAIN_S)
        stop.stop = True
        threads[0].join()
        rx_stop.set()
        for t in threads[1:]:
            t.join()
    finally:
        stop.stop = True
        port.close()
        tx.shutdown()
        if rx is not None:
            rx.shutdown()
    stats = fw_cpu["stats"]
    wall = fw_cpu["wall"]
    # only IMU-driven outputs: from the firmware's first one (before, outputs come from the tick
    # while it waits for the master) to one IMU period after the emulator's last IMU frame
    recv = np.array(att_recv_ns, dtype=np.int64)
    if fw.first_output_us is not None and len(imu_send_ns):
        first_ns = wall0_ns + int((fw.first_output_us - clock._wall0_us) * 1000 / scale)
        last_ns = imu_send_ns[-1] + int(1e9 / cfg.rates.imu_hz / scale)
        recv = recv[(recv >= first_ns) & (recv <= last_ns)]
    else:
        recv = recv[:0]
    lat = output_latencies_us(np.array(imu_send_ns, dtype=np.int64), recv)
    return LiveResult(
        # every frame on the bus must come out of the bounded queue (own ids used, foreign ids dropped)
        wall_s=wall, sent=emu["sent"], processed=port.stats.rx + port.stats.rx_filtered,
        lost=emu["sent"] - port.stats.rx - port.stats.rx_filtered, crashed=fw_cpu.get("error"),
        cpu_frac=fw_cpu["cpu"] / wall, busy_frac=stats.busy_s / wall,
        tick_jitter_us=percentiles(stats.tick_jitter_us), latency_us=percentiles(lat),
        processing_us=percentiles(stats.latencies_us), overruns=stats.overruns, late_ticks=stats.late_ticks,
        outputs=fw.stats.outputs, offered_fps=emu["sent"] / max(duration_s, emu["span_s"]),
        emulator_late_ms=1e3 * emu["late_s"], scheduled_fps=len(plan) / duration_s,
        extra={"imu_samples": fw.stats.imu_samples, "updates": fw.stats.updates, "mode": fw.mode.name,
               "master_sets": fw.stats.master_sets, "master_invalid": fw.stats.master_invalid,
               "frame_errors": {k.name: v for k, v in fw.stats.frame_errors.items() if v},
               "firmware_frames": fw.stats.frames, "port_rx": port.stats.rx,
               "port_rx_filtered": port.stats.rx_filtered, "ticks_per_s": stats.ticks / wall})


def live_loop(spec: SpeedSpec, progress=None) -> dict:
    scn, run = sim_run(spec.live_s + 2.0, seed=2)
    cfg = _config("robust", True, scn.lever_arm_m)
    runs = []
    for i in range(spec.live_repeats):
        runs.append(live_session(run, 2, cfg, spec.live_s))
        if progress:
            progress(f"live run {i + 1}/{spec.live_repeats}: cpu {100 * runs[-1].cpu_frac:.1f} %, "
                     f"p99 latency {runs[-1].latency_us['p99']:.0f} us")
    return {"runs": [r.__dict__ for r in runs], "summary": _live_summary(runs)}


def _live_summary(runs: list[LiveResult]) -> dict:
    def s(fn):
        return spread(fn(r) for r in runs).to_dict()
    return {"cpu_frac": s(lambda r: r.cpu_frac), "busy_frac": s(lambda r: r.busy_frac),
            "latency_p50_us": s(lambda r: r.latency_us["p50"]), "latency_p99_us": s(lambda r: r.latency_us["p99"]),
            "latency_max_us": s(lambda r: r.latency_us["max"]),
            "processing_p50_us": s(lambda r: r.processing_us["p50"]),
            "processing_p99_us": s(lambda r: r.processing_us["p99"]),
            "processing_max_us": s(lambda r: r.processing_us["max"]),
            "jitter_p50_us": s(lambda r: r.tick_jitter_us["p50"]), "jitter_p99_us": s(lambda r: r.tick_jitter_us["p99"]),
            "jitter_max_us": s(lambda r: r.tick_jitter_us["max"]),
            "overruns": s(lambda r: r.overruns), "late_ticks": s(lambda r: r.late_ticks),
            "lost": s(lambda r: r.lost), "offered_fps": s(lambda r: r.offered_fps),
            "ticks_per_s": s(lambda r: r.extra.get("ticks_per_s", math.nan)),
            "crashes": [r.crashed for r in runs if r.crashed]}


def process_alone(spec: SpeedSpec, progress=None) -> dict:
    """``shipatt run`` alone in its process, fed from another (bench.live_process); skipped, with the
    reason, where no private network namespace can be made."""
    from bench.common import repo_root
    from bench.live_process import HarnessError, run
    if spec.process_s <= 0:
        return {"runs": [], "skipped": "not asked (process_s = 0)"}
    runs = []
    for i in range(spec.process_repeats):
        try:     # run() says so where no private network namespace can be made
            runs.append(run(repo_root(), spec.process_s, spec.process_settle_s))
        except HarnessError as exc:
            return {"runs": runs, "skipped": str(exc)}
        if progress:
            progress(f"firmware process alone {i + 1}/{spec.process_repeats}: cpu {100 * runs[-1]['cpu_frac']:.2f} %")
    return {"runs": runs, "skipped": None,
            "summary": {"cpu_frac": spread(r["cpu_frac"] for r in runs).to_dict(),
                        "latency_p50_us": spread(r["latency_us"]["p50"] for r in runs).to_dict(),
                        "latency_p99_us": spread(r["latency_us"]["p99"] for r in runs).to_dict(),
                        "latency_max_us": spread(r["latency_us"]["max"] for r in runs).to_dict(),
                        "lost": spread(r.get("lost", math.nan) for r in runs).to_dict()}}


def max_rate(spec: SpeedSpec, progress=None) -> dict:
    longest = spec.step_s * max(spec.scales) + 2.0
    scn, run = sim_run(longest, seed=3)
    cfg = _config("robust", True, scn.lever_arm_m)
    from firmware_py.codec import Codec
    from tools.sim.transport import inbound_frames
    base_fps = sum(1 for _ in inbound_frames(run, Codec.from_file(), 3)) / run.scenario.duration_s
    compressed = []
    for k in spec.scales:
        r = live_session(run, 3, cfg, spec.step_s, scale=float(k), receiver=False)
        compressed.append({"scale": k, **_rate_row(r)})
        if progress:
            progress(f"rate x{k}: {r.offered_fps:.0f} frames/s offered, lost {r.lost}, cpu {100 * r.cpu_frac:.0f} %")
        if not _sustained(compressed[-1]):
            break
    padded = []
    for fps in spec.filler_fps:
        filler = max(fps - base_fps, 0.0)
        r = live_session(run, 3, cfg, spec.step_s, scale=1.0, filler_fps=filler, receiver=False)
        padded.append({"target_fps": fps, **_rate_row(r)})
        if progress:
            progress(f"padded to {fps:.0f} frames/s: offered {r.offered_fps:.0f}, lost {r.lost}, "
                     f"cpu {100 * r.cpu_frac:.0f} %")
        if not _sustained(padded[-1]):
            break
    ok_c = [row["offered_fps"] for row in compressed if _sustained(row)]
    ok_p = [row["offered_fps"] for row in padded if _sustained(row)]
    return {"compressed": compressed, "padded": padded,
            "max_sustained_compressed_fps": max(ok_c) if ok_c else 0.0,
            "max_sustained_padded_fps": max(ok_p) if ok_p else 0.0,
            # the firmware lost frames or raised: its limit was found
            "compressed_limit_reached": any(_failed(row) for row in compressed),
            "padded_limit_reached": any(_failed(row) for row in padded),
            # the emulator could not deliver the step (more than its 1 Mbit/s bus carries)
            "compressed_bus_limited": any(not _delivered(row) for row in compressed),
            "padded_bus_limited": any(not _delivered(row) for row in padded)}


def _sustained(row: dict) -> bool:
    """A step the firmware kept up with, at the rate asked."""
    return not _failed(row) and _delivered(row)


def _failed(row: dict) -> bool:
    return row["lost"] > 0 or bool(row["crashed"])


def _delivered(row: dict) -> bool:
    """The emulator sent the step's frames at (nearly) the rate asked (not when the step is beyond
    what its bus carries, or the thread fell behind with too little spare bus time to catch up);
    rows without the figure (older results) count as delivered."""
    return row["offered_fps"] >= RATE_TOLERANCE * row.get("scheduled_fps", 0.0)


def _rate_row(r: LiveResult) -> dict:
    return {"offered_fps": r.offered_fps, "sent": r.sent, "processed": r.processed, "lost": r.lost,
            "crashed": r.crashed,
            "cpu_frac": r.cpu_frac, "busy_frac": r.busy_frac, "overruns": r.overruns,
            "processing_p99_us": r.processing_us["p99"], "emulator_late_ms": r.emulator_late_ms,
            "scheduled_fps": r.scheduled_fps}


def run_all(spec: SpeedSpec, progress=None) -> dict:
    t0 = time.perf_counter()
    out = {"replay": replay_throughput(spec, progress)}
    out["live"] = live_loop(spec, progress)
    out["process"] = process_alone(spec, progress)
    out["rate"] = max_rate(spec, progress)
    out["wall_s"] = time.perf_counter() - t0
    out["spec"] = spec.__dict__
    return out


# --------------------------------------------------------------------------- report

def _sp(d: dict, digits=1, scale=1.0) -> str:
    if d["n"] == 0 or d["median"] is None or (isinstance(d["median"], float) and math.isnan(d["median"])):
        return "–"
    m, lo, hi = d["median"] * scale, d["min"] * scale, d["max"] * scale
    if d["n"] == 1 or lo == hi:
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}–{hi:.{digits}f}]"


def _lost(r: dict) -> str:
    if r.get("crashed"):
        return f"{r['lost']} (firmware raised {r['crashed']})"
    if not _delivered(r):
        return f"{r['lost']} (not delivered: {r['scheduled_fps']:.0f} asked)"
    return str(r["lost"])


def _verdict(ok: bool, text: str) -> str:
    return ("met" if ok else "**MISSED**") + (f" ({text})" if text else "")


def report_markdown(spec: SpeedSpec, res: dict, command: str, machine: str) -> str:
    rp, lv, rt = res["replay"], res["live"], res["rate"]
    L = ["## Speed (`shipatt bench speed`)\n", f"Command: `{command}`  ", f"Machine: {machine}  ",
         f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {res['wall_s']:.0f} s. "
         f"Scenario {SCENARIO}, {GRADE}, 200 Hz IMU / 50 Hz master, firmware defaults (robust filter, "
         "extension states on) unless a variant says otherwise. Medians over repeated runs with [min–max].\n"]
    default = rp["variants"]["robust+ext"]
    x = default["x_realtime"]["median"]
    L.append("### Targets\n")
    L.append("| target | measured (median) | verdict |")
    L.append("|---|---|---|")
    tx, tc, tl = TARGETS["replay_x_realtime"], TARGETS["live_cpu_frac"], TARGETS["p99_latency_ms"]
    L.append(f"| replay >= {tx:.0f}x real time | {x:.0f}x | "
             f"{_verdict(x >= tx, '' if x >= tx else f'short by {100 * (1 - x / tx):.0f} %: needs {tx / x:.2f}x faster')} |")
    ls = lv["summary"]
    thread_cpu = ls["cpu_frac"]["median"]
    pc = res.get("process") or {}
    if pc.get("runs"):
        cpu = pc["summary"]["cpu_frac"]["median"]
        what = (f"{100 * cpu:.1f} % (the firmware process alone; the co-simulated firmware thread "
                f"{100 * thread_cpu:.1f} %)")
    else:
        cpu = thread_cpu
        what = f"{100 * cpu:.1f} % (co-simulated firmware thread; process alone not run: {pc.get('skipped')})"
    L.append(f"| live CPU <= {100 * tc:.0f} % of one core | {what} | "
             f"{_verdict(cpu <= tc, '' if cpu <= tc else f'over by {100 * (cpu - tc):.1f} points')} |")
    p99 = ls["latency_p99_us"]["median"] / 1e3
    L.append(f"| p99 latency <= {tl:g} ms | {p99:.2f} ms | "
             f"{_verdict(p99 <= tl, '' if p99 <= tl else f'over by {p99 - tl:.2f} ms')} |")
    sc, sp_ = rt["max_sustained_compressed_fps"], rt["max_sustained_padded_fps"]
    full = FULL_BUS_FPS * RATE_TOLERANCE
    met = sc >= full and sp_ >= full
    if met:
        why = ""
    elif not rt["compressed_limit_reached"] and not rt["padded_limit_reached"]:
        why = "not shown: no loss at the highest step tried, steps too small (quick run?)"
    else:
        short = [f"{name} short by {FULL_BUS_FPS - v:.0f} frames/s" for name, v in
                 (("all-firmware traffic", sc), ("padded", sp_)) if v < full]
        why = "; ".join(short)
    L.append(f"| fully loaded bus (4000 frames/s) sustained | {sc:.0f} frames/s all-firmware traffic; "
             f"{sp_:.0f} frames/s padded | {_verdict(met, why)} |")
    L.append("")

    L.append(f"### Replay throughput ({rp['ship_s']:.0f} s of ship time, {rp['frames']} frames, "
             f"{spec.repeats} repeats, variants interleaved)\n")
    L.append("| variant | wall s | IMU samples/s | frames/s | x real time |")
    L.append("|---|---|---|---|---|")
    for name, v in rp["variants"].items():
        L.append(f"| {name} | {_sp(v['wall_s'], 3)} | {_sp(v['imu_per_s'], 0)} | {_sp(v['frames_per_s'], 0)} | "
                 f"{_sp(v['x_realtime'], 0)} |")
    L.append("")
    if "profile" in rp:
        pr = rp["profile"]
        L.append("Where the time goes (cProfile of one robust+ext replay, own time grouped by module; C/numpy "
                 f"calls charged to their caller; profiling slows the run to {pr['wall_profiled_s']:.1f} s, "
                 "so read the shares, not the absolute times):\n")
        L.append("| stage | share | us per IMU sample (profiled) |")
        L.append("|---|---|---|")
        for k in STAGES:
            L.append(f"| {k} | {100 * pr['stages_frac'][k]:.1f} % | {pr['stages_us_per_imu_sample'][k]:.1f} |")
        L.append("\nTop functions by own time:\n")
        for t in pr["top_functions"][:8]:
            L.append(f"- {t['tottime_s']:.3f} s  `{t['function']}`")
        L.append("")

    L.append(f"### Live loop ({spec.live_s:.0f} s x {spec.live_repeats} runs, virtual bus, real time)\n")
    L.append("| figure | median [min–max] over runs |")
    L.append("|---|---|")
    rows = [("firmware thread CPU, % of one core", ls["cpu_frac"], 100.0, 1),
            ("of which frame + tick processing (run_live busy), %", ls["busy_frac"], 100.0, 1),
            ("IMU frame sent -> attitude frame received, p50 us", ls["latency_p50_us"], 1.0, 0),
            ("... p99 us", ls["latency_p99_us"], 1.0, 0), ("... max us", ls["latency_max_us"], 1.0, 0),
            ("firmware processing per IMU frame, p50 us", ls["processing_p50_us"], 1.0, 0),
            ("... p99 us", ls["processing_p99_us"], 1.0, 0), ("... max us", ls["processing_max_us"], 1.0, 0),
            ("tick lateness (jitter), p50 us", ls["jitter_p50_us"], 1.0, 0),
            ("... p99 us", ls["jitter_p99_us"], 1.0, 0), ("... max us", ls["jitter_max_us"], 1.0, 0),
            ("missed deadlines (overruns)", ls["overruns"], 1.0, 0), ("late ticks (> half a period)", ls["late_ticks"], 1.0, 0),
            ("frames lost", ls["lost"], 1.0, 0), ("offered frames/s", ls["offered_fps"], 1.0, 0)]
    for name, d, scale, digits in rows:
        L.append(f"| {name} | {_sp(d, digits, scale)} |")
    lat99, proc99 = ls["latency_p99_us"]["median"], ls["processing_p99_us"]["median"]
    ticks = (ls.get("ticks_per_s") or {}).get("median") or math.nan
    if lat99 == lat99 and proc99 == proc99:
        L.append(f"\nWhere the latency goes: of the p99 {lat99:.0f} us, the firmware's own processing of the frame "
                 f"(p99 {proc99:.0f} us) is {100 * proc99 / max(lat99, 1e-9):.0f} %; the rest is waiting: the firmware "
                 "thread being scheduled (other processes on the machine, the emulator and receiver threads holding "
                 "the interpreter lock). Of the CPU, "
                 f"{100 * ls['busy_frac']['median']:.1f} points are frame and tick processing (sending included) and "
                 f"{100 * (ls['cpu_frac']['median'] - ls['busy_frac']['median']):.1f} points the bus receive path "
                 f"and the loop around it: mostly waking up, ~{ls['offered_fps']['median'] + ticks:.0f} times a second "
                 f"(every frame arrives on its own, the frames of a set 250 us apart, and {ticks:.0f} ticks), each a "
                 "kernel wait and an interpreter-lock hand-over; then python-can's virtual bus and CanPort's "
                 "filter.")
    if ls.get("crashes"):
        L.append(f"\n**The firmware raised during {len(ls['crashes'])} live run(s):** `{ls['crashes'][0]}`")
    L.append("\nEmulator, firmware and receiver are threads of one process (one interpreter lock): the latency "
             "and jitter include waiting for the emulator thread; the firmware alone on a unit would see less. "
             "Latency is from the bus's own stamps: the IMU frame put on the bus to the attitude frame put on "
             f"the bus (the receiver reads the stamped frames every {RX_BATCH_S * 1e3:.0f} ms, so that waking it "
             "is not charged to the firmware), matched to the newest IMU frame sent before the attitude frame "
             "(unambiguous while it stays below the 5 ms IMU period).\n")

    if pc.get("runs"):
        runs = pc["runs"]
        L.append(f"### Live loop, the firmware process alone ({spec.process_s:.0f} s x {len(runs)} runs, "
                 "`bench.live_process`)\n")
        L.append("`shipatt run` with the default configuration alone in its process, fed by `shipatt emulate` "
                 "in another over udp_multicast (a private network namespace); CPU of the whole process, every "
                 f"thread, user + system, over the window, {spec.process_settle_s:.0f} s after the emulator's "
                 "first IMU frame. "
                 "This is what the service costs a unit. udp_multicast echoes the unit's own ~330 frames/s back "
                 "to it (read and dropped), which SocketCAN does not: an upper bound for a ship's bus.\n")
        L.append("| figure | median [min–max] over runs |")
        L.append("|---|---|")
        ps = pc["summary"]
        L.append(f"| firmware process CPU, % of one core | {_sp(ps['cpu_frac'], 2, 100.0)} |")
        L.append(f"| IMU frame -> attitude frame (kernel stamps at a listener), p50 us | {_sp(ps['latency_p50_us'], 0)} |")
        L.append(f"| ... p99 us | {_sp(ps['latency_p99_us'], 0)} |")
        L.append(f"| ... max us | {_sp(ps['latency_max_us'], 0)} |")
        L.append(f"| frames lost (emulator sent - firmware received) | {_sp(ps['lost'], 0)} |")
        L.append(f"| overruns at stop | {', '.join(str(r['firmware'].get('overruns', '?')) for r in runs)} |")
        L.append("")
    elif pc.get("skipped"):
        L.append(f"Firmware process alone: not measured ({pc['skipped']}).\n")

    L.append(f"### Highest inbound frame rate (steps of {spec.step_s:.0f} s, receive queue {RX_QUEUE_FRAMES} frames; "
             "a frame that finds it full is lost)\n")
    L.append("All-firmware traffic (the real stream compressed in time: every frame decoded and used, k x the "
             "mechanization and filter work):\n")
    L.append("| k | offered frames/s | lost | firmware CPU % | overruns | processing p99 us | emulator behind ms |")
    L.append("|---|---|---|---|---|---|---|")
    for r in rt["compressed"]:
        L.append(f"| {r['scale']} | {r['offered_fps']:.0f} | {_lost(r)} | {100 * r['cpu_frac']:.0f} | {r['overruns']} | "
                 f"{r['processing_p99_us']:.0f} | {r['emulator_late_ms']:.1f} |")
    L.append("\nReal-rate stream padded with foreign-id frames (read and dropped by the port's user-space filter, "
             "as on virtual/udp_multicast; SocketCAN filters them in the kernel):\n")
    L.append("| target frames/s | offered | lost | firmware CPU % | overruns | processing p99 us | emulator behind ms |")
    L.append("|---|---|---|---|---|---|---|")
    for r in rt["padded"]:
        L.append(f"| {r['target_fps']:.0f} | {r['offered_fps']:.0f} | {_lost(r)} | {100 * r['cpu_frac']:.0f} | "
                 f"{r['overruns']} | {r['processing_p99_us']:.0f} | {r['emulator_late_ms']:.1f} |")
    def limit(kind: str) -> str:
        if rt[f"{kind}_limit_reached"]:
            return ""
        if rt.get(f"{kind}_bus_limited"):
            return (" (no loss: the emulator could not deliver the next step at the rate of the bus it models, "
                    "so the emulator, not the firmware, ended the ladder)")
        return " (no loss at the highest step tried: the limit is higher)"
    L.append(f"\nHighest sustained: {sc:.0f} frames/s all-firmware traffic{limit('compressed')}; "
             f"{sp_:.0f} frames/s padded{limit('padded')}. A step is sustained when every frame was read "
             f"(none found the queue full, the firmware did not raise) and at least {100 * RATE_TOLERANCE:.0f} % of "
             "the asked rate went out. The emulator models the bus: frames are built before the timed window, "
             f"sent on schedule, and after the emulator thread was held up (the machine's scheduler, the "
             f"interpreter lock) the backlog goes out no faster than a {MAX_CLASSIC_BITRATE // 1000} kbit/s "
             "bus carries it (a burst no bus could deliver would measure the emulator, not the firmware). "
             "'emulator behind' is the latest a frame went out against its schedule.\n")
    return "\n".join(L)
