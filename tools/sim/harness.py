"""Test and benchmark harness: run the firmware on simulated frames and compare with truth;
hostile traffic.

Used by the tests and by ``bench/robustness*.py`` (an importable module, so that bench/ needs
nothing from tests/).
"""
from __future__ import annotations

import bisect
import math
import random
from dataclasses import dataclass

import numpy as np

from drivers.firmware_host import replay
from firmware_py import e2e
from firmware_py.codec import Codec
from firmware_py.config import default_config
from firmware_py.frames import Reject
from firmware_py.loop import Firmware
from tools.evaluate import attitude_errors
from tools.listen import Receiver
from tools.sim.simulation import simulate
from tools.sim.transport import inbound_frames
from tools.sim.scenarios import get_scenario

DEG = math.pi / 180


class Frame:
    __slots__ = ("t_us", "can_id", "data")

    def __init__(self, t_us, can_id, data):
        self.t_us, self.can_id, self.data = t_us, can_id, data

    def __repr__(self):
        return f"Frame({self.t_us}, {self.can_id:#x}, {self.data.hex()})"


def run_firmware(frames, cfg=None, calibration=None, wrap=None, fw=None):
    """Replay ``frames`` through a fresh firmware; ``wrap(fw)`` may return a proxy (checks)."""
    cfg = cfg or default_config()
    fw = fw or Firmware(cfg, Codec.from_file(), calibration=calibration)
    rx = Receiver(Codec.from_file())
    sent = []

    def sink(t_us, cid, data):
        sent.append((t_us, cid, data))
        rx.on_frame(t_us, cid, data)

    replay(wrap(fw) if wrap else fw, frames, int(1e6 / cfg.rates.loop_hz), sink)
    return fw, rx, sent


def simulate_run(name="ship-ss5", duration=60.0, seed=3, **overrides):
    scn = get_scenario(name).with_overrides(duration_s=duration, **overrides)
    return simulate(scn, seed)


def frames_of(run, seed=3, epoch_us=0):
    return [Frame(*f) for f in inbound_frames(run, Codec.from_file(), seed, epoch_us)]


def sim_frames(name="ship-ss5", duration=60.0, seed=3, **overrides):
    run = simulate_run(name, duration, seed, **overrides)
    return run, frames_of(run, seed)


def outputs(rx):
    return [o for _, o in rx.outputs]


def errors_deg(run, outs):
    tov = np.array([o.tov_us for o in outs])
    tr = run.truth.stern_attitude_at(tov)
    e = attitude_errors([o.roll for o in outs], [o.pitch for o in outs], [o.heading for o in outs], *tr)
    return tov / 1e6, np.degrees(e)


def rms_after(run, rx, t0_s):
    """Per-axis RMS error (deg) of the valid outputs after ``t0_s``."""
    outs = [o for o in outputs(rx) if o.att_valid and o.tov_us > t0_s * 1e6]
    _, e = errors_deg(run, outs)
    return np.sqrt(np.mean(e ** 2, axis=0))


def master_ids(codec):
    return {codec.ids[n] for n in codec.ids if n.startswith("MASTER_")}


def imu_ids(codec):
    return {codec.ids[n] for n in ("IMU_GYRO", "IMU_ACCEL", "IMU_TIME")}


# ------------------------------------------------------------------ hostile traffic
KINDS = ("random", "dlc", "bitflip", "burst", "replay", "wrong_data_id")


@dataclass
class Hostile:
    frame: Frame
    kind: str
    expect: Reject | None        # the reason it must be counted under (None: depends on content)


def hostile_mix(frames: list, n_hostile: int, seed: int, codec: Codec) -> tuple[list, list[Hostile]]:
    """``frames`` with ``n_hostile`` hostile frames interleaved (valid frames kept, in order).

    Kinds (equal shares): random id (ours and others) with random DLC 0..8 and payload; a valid
    frame truncated or extended to another DLC; one flipped bit; a burst of 2..8 flipped bits;
    an exact replay of a frame 1..10 s old; a valid payload with the E2E of another data ID.
    A hostile frame is placed 1..999 us after a random valid frame.
    """
    rng = random.Random(seed)
    ours = sorted(set(codec.inbound_ids()) | set(codec.outbound_ids()))
    inbound = set(codec.inbound_ids())
    imu = imu_ids(codec)
    bases = list(codec.data_id_base.values())
    known = set(ours)
    by_time = frames
    times = [f.t_us for f in frames]
    n = len(frames)
    out: list[Hostile] = []
    for k in range(n_hostile):
        kind = KINDS[k % len(KINDS)]
        i = rng.randrange(n)
        ref = by_time[i]
        t = ref.t_us + rng.randrange(1, 1000)
        if kind == "random":
            cid = rng.choice(ours) if rng.random() < 0.5 else rng.randrange(0x800)
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
            if cid not in known:
                exp = Reject.UNKNOWN_ID
            elif len(data) != e2e.FRAME_LEN:
                exp = Reject.DLC
            else:
                exp = None      # 1 in 256 passes the CRC: counter, range, set or physics decide
            out.append(Hostile(Frame(t, cid, data), kind, exp))
        elif kind == "dlc":
            dlc = rng.choice([d for d in range(9) if d != 8])
            data = (ref.data + bytes(8))[:dlc]
            out.append(Hostile(Frame(t, ref.can_id, data), kind, Reject.DLC))
        elif kind in ("bitflip", "burst"):
            # positions in the CRC's bit order: bytes in order, each MSB first; a burst stays in
            # bytes 1..7 (the CRC byte is not adjacent to them in the codeword)
            length = 1 if kind == "bitflip" else rng.randrange(2, 9)
            start = rng.randrange(8, 64 - length + 1)
            pattern = [True] + [rng.random() < 0.5 for _ in range(length - 2)] + ([True] if length > 1 else [])
            buf = bytearray(ref.data)
            for k2, on in enumerate(pattern):
                if on:
                    p = start + k2
                    buf[p // 8] ^= 0x80 >> (p % 8)
            # a flip in the counter nibble also changes the data ID: it may pass the CRC with
            # another counter (then counter or set checks decide); every other burst is CRC
            hits_counter = (buf[1] ^ ref.data[1]) & 0x0F
            out.append(Hostile(Frame(t, ref.can_id, bytes(buf)), kind, None if hits_counter else Reject.CRC))
        elif kind == "replay":
            j = bisect.bisect_left(times, ref.t_us - rng.randrange(1_000_000, 10_000_000))
            old = by_time[max(j, 0)]
            # IMU frames never repeat legitimately: a replay of one is always caught; a master
            # frame replayed in counter sequence is indistinguishable from a slow signal
            out.append(Hostile(Frame(t, old.can_id, old.data), kind,
                               Reject.COUNTER if old.can_id in imu else None))
        else:  # wrong_data_id: a well-formed frame protected with another message's data ID
            if ref.can_id not in inbound:
                continue
            c = ref.data[1] & 0x0F
            own = codec.data_id_base[codec.name_of(ref.can_id)]
            base = rng.choice([b for b in bases if b != own])
            data = e2e.apply(ref.data, base, c)
            exp = Reject.CRC if data[0] != ref.data[0] else None
            out.append(Hostile(Frame(t, ref.can_id, data), kind, exp))
    merged = sorted(list(frames) + [h.frame for h in out], key=lambda f: f.t_us)
    return merged, out


class CheckingFirmware:
    """Proxy that checks, per hostile frame, that it was counted under the expected reason.

    The replay guard may hold a repeated frame back until its set is decided (firmware_py/inbound.py):
    such a frame is judged at a later frame, so a COUNTER expected for it is checked against the
    frames the guard judged replays by the end of the run, and the COUNTER of a frame judged during
    another frame's call is not charged to that other frame."""

    def __init__(self, fw: Firmware, hostile: list[Hostile]):
        self.fw = fw
        self.expect = {id(h.frame): h for h in hostile}
        self._mismatches: list[tuple[Hostile, dict]] = []
        self._deferred: dict[tuple[int, int, bytes], Hostile] = {}
        self.judged: set[tuple[int, int, bytes]] = set()
        self._judged_now: list[tuple[int, int, bytes]] = []
        self.checked = 0
        self._current = None
        guard = fw._inbound
        drain = guard.drain_replays

        def recording_drain():
            r = drain()
            self._judged_now += r
            self.judged.update(r)
            return r
        guard.drain_replays = recording_drain

    @property
    def mismatches(self) -> list[tuple[Hostile, dict]]:
        return self._mismatches + [(h, {}) for k, h in self._deferred.items() if k not in self.judged]

    def on_frame(self, t_us, can_id, data):
        h = self.expect.get(id(self._current)) if self._current is not None else None
        before = dict(self.fw.stats.frame_errors) if h is not None and h.expect is not None else None
        self._judged_now = []
        out = self.fw.on_frame(t_us, can_id, data)
        if before is not None:
            after = self.fw.stats.frame_errors
            delta = {r: after[r] - before[r] for r in after if after[r] != before[r]}
            me = (t_us, can_id, data)
            others = sum(1 for j in self._judged_now if j != me)
            if others:
                delta[Reject.COUNTER] -= others
                if not delta[Reject.COUNTER]:
                    del delta[Reject.COUNTER]
            self.checked += 1
            if delta == {} and h.expect is Reject.COUNTER:
                self._deferred[me] = h
            elif delta != {h.expect: 1}:
                self._mismatches.append((h, delta))
        return out

    def on_tick(self, t_us):
        return self.fw.on_tick(t_us)

    def __getattr__(self, name):
        return getattr(self.fw, name)


def checked_frames(frames, proxy: CheckingFirmware):
    """Iterate frames, telling the proxy which one is being handed to ``on_frame``."""
    for f in frames:
        proxy._current = f
        yield f
    proxy._current = None


def convergence_time(run, rx, thr_deg: float) -> float:
    """Seconds from the first output until every later valid output is within ``thr_deg`` on every
    axis (inf if never)."""
    outs = [o for o in outputs(rx) if o.att_valid]
    if not outs:
        return math.inf
    t, e = errors_deg(run, outs)
    bad = np.flatnonzero(np.max(np.abs(e), axis=1) >= thr_deg)
    t0 = outputs(rx)[0].tov_us / 1e6
    if len(bad) == 0:
        return t[0] - t0
    if bad[-1] == len(t) - 1:
        return math.inf
    return t[bad[-1] + 1] - t0


def time_to(fw, text: str) -> float:
    """Seconds from the first event to the first event containing ``text`` (inf if none)."""
    ev = fw.events
    hits = [t for t, x in ev if text in x]
    return (hits[0] - ev[0][0]) / 1e6 if hits else math.inf


def patch_signal(codec: Codec, frame: Frame, signal: str, raw: int) -> Frame:
    """A copy of ``frame`` with one signal's raw value replaced and a valid E2E CRC (same counter):
    a well-formed frame carrying a bad value."""
    name = codec.name_of(frame.can_id)
    lay = codec.layouts[name][signal]
    v = int.from_bytes(frame.data, "little")
    v &= ~(lay.mask << lay.start)
    v |= (raw & lay.mask) << lay.start
    data = e2e.apply(v.to_bytes(8, "little"), codec.data_id_base[name], frame.data[1] & 0x0F)
    return Frame(frame.t_us, frame.can_id, data)


def raw_of(codec: Codec, frame: Frame, signal: str) -> int:
    lay = codec.layouts[codec.name_of(frame.can_id)][signal]
    r = (int.from_bytes(frame.data, "little") >> lay.start) & lay.mask
    if lay.signed and r >> (lay.length - 1):
        r -= 1 << lay.length
    return r


def dropout_metrics(run, fw, rx, gap_s: tuple[float, float], master_period_s: float = 0.02):
    """Entry delay into COASTING (s after the last master set), error and reported sigma at the end
    of the gap (deg), and the re-convergence time after the master returns (s until every later
    output is within max(0.2 deg, 1.5x the pre-gap RMS) on every axis)."""
    t0, t1 = gap_s[0] * 1e6, gap_s[1] * 1e6
    coast = [t for t, x in fw.events if "-> COASTING" in x and t >= t0 - 1e6]
    outs = [o for o in outputs(rx) if o.att_valid]
    t, e = errors_deg(run, outs)
    pre = (t > gap_s[0] - 20) & (t < gap_s[0])
    pre_rms = float(np.max(np.sqrt(np.mean(e[pre] ** 2, axis=0)))) if pre.any() else math.nan
    start = (t > gap_s[0] - 0.5) & (t < gap_s[0])
    err_start = np.mean(e[start], axis=0) if start.any() else np.full(3, math.nan)
    end = (t > gap_s[1] - 0.5) & (t < gap_s[1])
    growth = np.max(np.abs(e[end] - err_start), axis=0) if end.any() else np.full(3, math.nan)
    err_end = np.max(np.abs(e[end]), axis=0) if end.any() else np.full(3, math.nan)
    acc = [a for ta, a in rx.accuracy if t1 - 1e6 < ta < t1]
    sig_end = np.degrees([acc[-1].roll_sigma, acc[-1].pitch_sigma, acc[-1].heading_sigma]) if acc else np.full(3, math.nan)
    thr = max(0.2, 1.5 * pre_rms)
    after = t > gap_s[1]
    bad = np.flatnonzero(np.max(np.abs(e[after]), axis=1) >= thr)
    ta = t[after]
    if len(bad) == 0:
        reconv = 0.0
    elif bad[-1] == len(ta) - 1:
        reconv = math.inf
    else:
        reconv = float(ta[bad[-1] + 1] - gap_s[1])
    return {"coast_at_us": coast[0] if coast else None, "err_end_deg": err_end, "growth_deg": growth, "sigma_end_deg": sig_end,
            "pre_rms_deg": pre_rms, "reconverge_s": reconv, "threshold_deg": thr}
