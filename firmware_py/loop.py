"""The stern unit's firmware: frames in, corrected attitude frames out.

Pure and deterministic: the host (live bus, replay, demo) calls

- :meth:`Firmware.on_frame` for every received frame, with the clock time of reception, and
- :meth:`Firmware.on_tick` at every fixed-period deadline (housekeeping: timeouts, mode, low-rate
  outputs),

and sends the frames they return. Time comes in as data (integer microseconds in the ship's time
base), so the same code runs live and on recorded logs with bit-identical results.

Why outputs are driven by IMU samples rather than by the tick: the attitude frame that uses a
sample goes out as soon as that sample is mechanized, so the latency is the processing time, not
up to a tick period. The attitude is extrapolated with the current body rate from the sample's
time of validity to the time of sending, which becomes the frame's time of validity.

Robustness (docs/robustness.md): neither host method raises (an internal error is counted,
flagged and restarts the alignment); every rejected frame is counted by reason; a replay guard
and IMU plausibility checks (range, per-sample jumps) stop what the 8-bit E2E CRC lets through;
long IMU gaps, ship-time jumps and a stern solution far from the master re-align from the master,
keeping the learned calibration; the host passes a stored calibration in (``calibration=``) and
asks for the learned one (:meth:`Firmware.calibration`): the firmware itself does no file I/O.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from dataclasses import replace as dc_replace

from . import calibration as calmod
from .alignment import AlignmentConfig, MasterMeasurement, TransferAlignment
from .codec import Codec, Rejection
from .integrity import IntegrityConfig, IntegrityMonitor, IntegrityState   # issue 13 hook
from .config import FirmwareConfig
from .frames import (Diagnostics, ImuSample, MasterNav, MasterPosition, Mode, Reject, SternAccuracy,
                     SternOutput, SternStatus)

US = 1_000_000
DEG = math.pi / 180.0
MAX_EVENTS = 1000
RECENT_US = 1_000_000    # status flags about events stay set this long after the event
OFFSET_CREEP_US = 1      # per IMU sample: follows a drifting host clock at up to 200 ppm (200 Hz)
# Physical plausibility of IMU samples beyond what the DBC range allows: the wire can carry
# +-163 deg/s, the sensor's specified range is +-150 deg/s; and no ship's rate or specific force
# changes this much between two samples. An 8-bit E2E CRC passes 1 in 256 random frames, so
# garbage that gets through must still be caught by the physics.
GYRO_MAX = 150.0 * DEG          # rad/s
GYRO_STEP_MAX = 0.5             # rad/s between consecutive samples (~29 deg/s)
ACCEL_STEP_MAX = 30.0           # m/s^2 between consecutive samples (~3 g: slamming shocks pass)
IMU_RESTART_GAP_US = 1_000_000  # an IMU gap this long: the strapdown cannot bridge it, re-align
REPLAY_WINDOW_US = 20_000_000  # an inbound frame identical to one accepted this recently is a replay
WARM_SIGMA_SCALE = 0.3
# a stern attitude this far from master x mounting, for this long, is no longer an error the
# filter can correct (its gate rejects every attitude update): align again on the master, which
# is the reference by design. Far beyond any mounting error or the faulty-master steps the gate
# is meant to reject (1 deg).
DIVERGED_ATT = 5.0 * DEG
DIVERGED_HOLD_US = 10_000_000          # warm start: prior sigmas of stored mounting/lever arm scaled by this


@dataclass
class LoopHealth:
    """Figures the host measures and hands in (the firmware has no clock of its own)."""
    overruns: int = 0
    late_ticks: int = 0
    loop_load: float = 0.0          # fraction of one core over the last second
    max_tick_time: float = 0.0      # s, longest processing burst over the last second
    # bus health (from the host's CAN port; cumulative)
    bus_error_frames: int = 0
    bus_off_events: int = 0
    bus_recoveries: int = 0
    tx_full: int = 0
    tx_errors: int = 0
    bus_state: str = "active"


@dataclass
class FirmwareStats:
    frames: int = 0
    imu_samples: int = 0
    master_sets: int = 0
    outputs: int = 0
    late_outputs: int = 0       # outputs whose time of validity was held back (processing lag)
    updates: int = 0
    rejected_updates: int = 0
    imu_gaps: int = 0
    imu_saturated: int = 0
    master_invalid: int = 0
    coasting_entries: int = 0
    resets: int = 0
    realignments: int = 0       # alignment restarted from the master (long IMU gap, time base jump)
    internal_errors: int = 0    # exceptions caught inside the loop (must stay 0; never raised)
    bus_events: int = 0         # bus faults reported by the host (error frames, bus-off, tx full)
    frame_errors: dict[Reject, int] = field(default_factory=lambda: {r: 0 for r in Reject})


class Firmware:
    """Mode machine and scheduling around :class:`TransferAlignment`."""

    def __init__(self, cfg: FirmwareConfig, codec: Codec, calibration: dict | None = None):
        """``calibration``: a stored :meth:`calibration` dict for a warm start (the host loads it;
        an invalid one is an event and a cold start)."""
        self.cfg = cfg
        self.codec = codec
        self.ta: TransferAlignment | None = None
        self.mode = Mode.WAITING
        self.stats = FirmwareStats()
        self.health = LoopHealth()
        self.events: list[tuple[int, str]] = []     # (t_us, text): mode transitions and faults, drained by the host

        rates = cfg.rates
        self._imu_period_us = int(round(US / rates.imu_hz))
        self._master_period_us = int(round(US / rates.master_hz))
        self._output_period_us = int(round(US / rates.output_hz))
        self._accuracy_period_us = int(round(US / rates.accuracy_hz))
        self._diag_period_us = int(round(US / rates.diagnostics_hz))
        th = cfg.thresholds
        self._master_timeout_us = int(th.master_timeout_periods * self._master_period_us)
        self._imu_timeout_us = int(th.imu_timeout_periods * self._imu_period_us)
        self._max_master_age_us = int(th.max_master_age_s * US)
        self._max_future_us = int(th.max_future_s * US)
        self._aligned_hold_us = int(th.aligned_hold_s * US)
        self._aligned_rp = th.aligned_roll_pitch_sigma_deg * DEG
        self._aligned_h = th.aligned_heading_sigma_deg * DEG
        self._max_sigma = th.max_attitude_sigma_deg * DEG
        self._coast_max_us = int(th.coast_max_s * US)
        self._max_extrapolation_us = int(th.max_extrapolation_s * US)

        self._last_imu: ImuSample | None = None
        self._offset_us: int | None = None          # host clock minus ship time (see ship_time)
        self._imu_time_rejects = 0
        self._clock_us = 0
        self._overruns_seen = 0
        self.warm_start = False                     # set when started from stored calibration
        self._calibration: dict | None = None       # values the next alignment starts from
        self._good_cal: dict | None = None          # newest calibration learned in ALIGNED
        self._last_fault_count = 0
        self._last_raw_imu: ImuSample | None = None  # newest sample received (accepted or not)
        self._imu_back_rejects = 0
        self._diverged_since: int | None = None
        # replay guard: the E2E counter only catches an immediate repeat; an old frame replayed
        # passes CRC and counter and would break the set being assembled. A frame identical to
        # one accepted within REPLAY_WINDOW_US is a replay if it is out of counter sequence, or
        # if it is an IMU frame at all: sensor noise makes every IMU frame unique, while slow
        # master signals (longitude, heading) legitimately repeat, in sequence.
        self._seen: dict[int, dict[bytes, int]] = {i: {} for i in codec.inbound_ids()}
        self._next_ctr: dict[int, int] = {i: -1 for i in codec.inbound_ids()}
        imu_names = ("IMU_GYRO", "IMU_ACCEL", "IMU_TIME")
        for i in [codec.ids[n] for n in imu_names if n in codec.ids]:
            self._next_ctr[i] = -2          # never equals a counter: any duplicate is a replay
        self._seen_fifo: deque[tuple[int, int, bytes]] = deque()
        self._recent: dict[SternStatus, int | None] = {
            f: None for f in (SternStatus.OVERRUN, SternStatus.FRAME_ERRORS, SternStatus.IMU_SATURATED,
                              SternStatus.UPDATE_REJECTED, SternStatus.TIME_INVALID)}
        self._imu_relearn = int(rates.imu_hz)        # 1 s of IMU data all "in the future": relearn
        self._last_imu_rx_us: int | None = None
        self._last_master: MasterNav | None = None
        self._last_master_rx_us: int | None = None
        self._position: MasterPosition | None = None
        self._next_output_tov: int | None = None
        self._last_output_us: int | None = None
        self._next_accuracy_us = 0
        self._next_diag_us = 0
        self._aligned_since: int | None = None
        self._integrity: IntegrityMonitor | None = None    # issue 13 hook (integrity_monitor on)
        self.integrity_state: IntegrityState | None = None
        self._coast_since: int | None = None
        self._mode_before_coast = Mode.FINE
        self._last_update_tov: int | None = None
        self._filter_period_us = int(round(US / rates.filter_hz))
        self._last_result = None
        self._imu_rx_of_output: int | None = None   # arrival time of the newest IMU sample in the last output
        self.output_log: list[tuple[int, int]] = []  # (send t_us, newest IMU arrival t_us) for latency stats (bounded)
        self._recent[SternStatus.FAULT] = None      # a filter reset or internal error: invalid outputs for a while
        if calibration is not None:
            try:
                self._calibration = calmod.validate(calibration)
                self._good_cal = self._calibration
                self.warm_start = True
                self._event(0, "warm start from stored calibration")
            except calmod.CalibrationError as exc:
                self._event(0, f"stored calibration ignored ({exc}): cold start")

    # ------------------------------------------------------------------ host interface

    def on_frame(self, now_us: int, can_id: int, data: bytes) -> list[tuple[int, bytes]]:
        """Handle one received frame; returns the frames to send now. Never raises."""
        try:
            return self._on_frame(now_us, can_id, data)
        except Exception as exc:   # noqa: BLE001 - a unit at sea must keep running; counted, flagged
            self._internal_error(now_us, exc)
            return []

    def on_tick(self, now_us: int) -> list[tuple[int, bytes]]:
        """Fixed-period housekeeping; returns the frames to send now. Never raises."""
        try:
            return self._on_tick(now_us)
        except Exception as exc:   # noqa: BLE001
            self._internal_error(now_us, exc)
            return []

    def calibration(self) -> dict | None:
        """What the unit has learned (mounting, lever arm, biases, delay, gyro scale), for the host
        to store: the newest values from ALIGNED, else the values it started from; None when it
        has learned nothing yet (never a half-converged estimate)."""
        return self._good_cal

    def report_host_event(self, t_us: int, text: str) -> None:
        """The host reports something the firmware cannot see (bus faults): logged as an event."""
        self.stats.bus_events += 1
        self._event(t_us, text)

    def _internal_error(self, now_us: int, exc: Exception) -> None:
        self.stats.internal_errors += 1
        self._recent[SternStatus.FAULT] = now_us
        self._event(now_us, f"internal error {type(exc).__name__}: {exc}; alignment restarted")
        try:
            self._restart_alignment(now_us, "internal error")
            self.codec.reset_rx()
        except Exception:   # noqa: BLE001 - the last line of defence must not raise either
            self.ta = None

    def _on_frame(self, now_us: int, can_id: int, data: bytes) -> list[tuple[int, bytes]]:
        self.stats.frames += 1
        # unwrap times of validity against ship time (the clock until the IMU has taught us the offset)
        self._clock_us = now_us
        self.codec.time_ref_us = self.ship_time(now_us)
        seen = self._seen.get(can_id)
        if seen is not None:
            if data in seen and (data[1] & 0x0F) != self._next_ctr[can_id]:
                self._count(Reject.COUNTER)     # a duplicated (replayed) frame
                return []
            fifo = self._seen_fifo
            while fifo and now_us - fifo[0][0] > REPLAY_WINDOW_US:
                _, old_id, old = fifo.popleft()
                self._seen[old_id].pop(old, None)
        result = self.codec.decode(can_id, data)
        if seen is not None and (result is None or not isinstance(result, Rejection)
                                 or result.reason is Reject.INCOMPLETE):
            # accepted by the codec (an INCOMPLETE rejection still accepted this frame)
            seen[data] = now_us
            self._seen_fifo.append((now_us, can_id, data))
            if self._next_ctr[can_id] != -2:
                self._next_ctr[can_id] = (data[1] + 1) & 0x0F
        if result is None:
            return []
        if isinstance(result, Rejection):
            self._count(result.reason)
            return []
        if isinstance(result, ImuSample):
            return self._on_imu(now_us, result)
        if isinstance(result, MasterNav):
            self._on_master(now_us, result)
            return []
        if isinstance(result, MasterPosition):
            self._position = result
            if self.ta is not None:
                self.ta.on_position(result.lat, result.lon, result.height)
            return []
        # our own outputs echoed back, or other data sets: not for us
        return []

    def _on_tick(self, now_us: int) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        self._check_timeouts(now_us)
        self._check_aligned(now_us)
        # keep the receiver informed even when no IMU sample drives the outputs
        # (three periods: one lost IMU sample must not produce an extra, invalid output set)
        if self._last_output_us is None or now_us - self._last_output_us >= 3 * self._output_period_us:
            out += self._emit_output(now_us, imu_driven=False)
        if now_us >= self._next_accuracy_us:
            self._next_accuracy_us = now_us - now_us % self._accuracy_period_us + self._accuracy_period_us
            out += self.codec.encode_accuracy(self._accuracy())
        if now_us >= self._next_diag_us:
            if self.mode is Mode.ALIGNED and self.ta is not None:   # learned values worth keeping
                self._good_cal = self.ta.calibration()
            self._next_diag_us = now_us - now_us % self._diag_period_us + self._diag_period_us
            out += self.codec.encode_diagnostics(self._diagnostics())
        return out

    def ship_time(self, now_us: int) -> int:
        """The host clock mapped to ship time (the IMU's time base).

        The host clock need not be synchronized to ship time: the offset is learned from the IMU
        stream as the smallest (arrival - time of validity) seen, which is the clock offset plus
        the minimum bus latency; it then creeps up slowly so that clock drift is followed.
        """
        return now_us if self._offset_us is None else now_us - self._offset_us

    def drain_events(self) -> list[tuple[int, str]]:
        ev, self.events = self.events, []
        return ev

    # ------------------------------------------------------------------ inbound data

    def _count(self, reason: Reject) -> None:
        self.stats.frame_errors[reason] += 1
        self._recent[SternStatus.FRAME_ERRORS] = self._clock_us
        if reason is Reject.TIME:
            self._recent[SternStatus.TIME_INVALID] = self._clock_us

    def _on_imu(self, now_us: int, s: ImuSample) -> list[tuple[int, bytes]]:
        last = self._last_imu
        lag = now_us - s.tov_us
        if self._offset_us is None:
            self._offset_us = lag
        elif lag < self._offset_us - self._max_future_us:
            # a time of validity in the future of ship time: not used, and it may not teach the offset
            self._count(Reject.TIME)
            self._imu_time_rejects += 1
            if self._imu_time_rejects > self._imu_relearn:
                self._offset_us = lag
                self._imu_time_rejects = 0
                self._event(now_us, "IMU time base jumped: ship-time offset learned again")
            return []
        elif lag < self._offset_us:
            self._offset_us = lag
        else:
            self._offset_us += OFFSET_CREEP_US
        self._imu_time_rejects = 0
        if last is not None and s.tov_us <= last.tov_us:
            # duplicated or reordered: the strapdown cannot integrate backwards
            self._count(Reject.TIME)
            self._imu_back_rejects += 1
            if self._imu_back_rejects > self._imu_relearn:
                # a second of samples all in the past: the IMU's time base was reset, follow it
                self._imu_back_rejects = 0
                self._offset_us = lag
                self._last_imu = None
                self._last_master = None
                self._restart_alignment(now_us, "IMU time base jumped back")
            return []
        self._imu_back_rejects = 0
        if s.fault:
            self._count(Reject.RANGE)
            self._event(now_us, "IMU reports a fault: sample discarded")
            return []
        if not self._imu_plausible(s):
            self._count(Reject.RANGE)
            return []
        if s.gyro_sat or s.accel_sat:
            self.stats.imu_saturated += 1
            self._recent[SternStatus.IMU_SATURATED] = now_us
        if last is not None and s.tov_us - last.tov_us > 2 * self._imu_period_us:
            self.stats.imu_gaps += 1
            if s.tov_us - last.tov_us > IMU_RESTART_GAP_US and self.ta is not None:
                # free integration over one huge step would be garbage with a small sigma
                self._restart_alignment(now_us, f"IMU gap of {(s.tov_us - last.tov_us) / US:.1f} s")
        self._last_imu = s
        self._last_imu_rx_us = now_us
        self.stats.imu_samples += 1
        if self.ta is None:
            return []
        self.ta.on_imu(s.tov_us, s.gyro, s.accel)
        if self.mode is Mode.FAULT and self.ta.healthy:
            self._set_mode(now_us, Mode.COASTING if self._master_lost(now_us) else Mode.FINE, "IMU data back")
        if self._next_output_tov is None:
            self._next_output_tov = s.tov_us
        if s.tov_us >= self._next_output_tov:
            # next grid point after this sample (no burst of catch-up outputs after a gap)
            p = self._output_period_us
            self._next_output_tov = s.tov_us - s.tov_us % p + p
            self._imu_rx_of_output = now_us
            return self._emit_output(now_us, imu_driven=True)
        return []

    def _imu_plausible(self, s: ImuSample) -> bool:
        """Beyond the sensor's range, or a jump no ship makes between two samples: rejected.

        The jump is judged against the newest *received* sample too, so a real shock (two
        consistent samples in a row) passes and a rejected sample cannot lock the stream out.
        """
        g, a = s.gyro, s.accel
        if abs(g[0]) > GYRO_MAX or abs(g[1]) > GYRO_MAX or abs(g[2]) > GYRO_MAX:
            self._last_raw_imu = s
            return False
        ok = True
        for ref in (self._last_imu, self._last_raw_imu):
            if ref is None:
                break
            rg, ra = ref.gyro, ref.accel
            ok = (abs(g[0] - rg[0]) < GYRO_STEP_MAX and abs(g[1] - rg[1]) < GYRO_STEP_MAX
                  and abs(g[2] - rg[2]) < GYRO_STEP_MAX and abs(a[0] - ra[0]) < ACCEL_STEP_MAX
                  and abs(a[1] - ra[1]) < ACCEL_STEP_MAX and abs(a[2] - ra[2]) < ACCEL_STEP_MAX)
            if ok:
                break
        self._last_raw_imu = s
        return ok

    def _restart_alignment(self, now_us: int, why: str, keep_learned: bool = True) -> None:
        """Drop the filter and align again from the next master set, keeping what was learned
        (unless the filter itself is suspect: then the values it started from)."""
        self._diverged_since = None
        if self.ta is not None:
            self.stats.realignments += 1
            if keep_learned and self.ta.healthy:
                try:
                    self._calibration = calmod.validate(self.ta.calibration())
                except calmod.CalibrationError:
                    pass   # keep the values it started from
        self.ta = None
        self._next_output_tov = None
        self._last_update_tov = None
        self._last_fault_count = 0
        self._set_mode(now_us, Mode.WAITING, f"{why}: alignment restarts from the master")

    def _on_master(self, now_us: int, m: MasterNav) -> None:
        ship_now = self.ship_time(now_us)
        if m.tov_us > ship_now + self._max_future_us:
            self._count(Reject.TIME)
            return
        if ship_now - m.tov_us > self._max_master_age_us:
            self._count(Reject.STALE)
            return
        if self._last_master is not None and m.tov_us <= self._last_master.tov_us:
            self._count(Reject.TIME)
            return
        if not (m.att_valid and m.vel_valid):
            self.stats.master_invalid += 1
            return
        self._last_master = m
        self._last_master_rx_us = now_us
        self.stats.master_sets += 1
        meas = MasterMeasurement(
            tov_us=m.tov_us, vel_enu=m.vel_enu, roll=m.roll, pitch=m.pitch, heading=m.heading,
            rate_body=m.rate_body if m.rate_valid else None,
            vel_sigma=m.vel_sigma or None, att_sigma=m.roll_pitch_sigma or None,
            heading_sigma=m.heading_sigma or None)
        if self.ta is None:
            self._try_start(now_us, meas)
            return
        if self.mode is Mode.COASTING:
            # a short master gap (a lost set or two) should not cost the ALIGNED state
            back = Mode.ALIGNED if self._mode_before_coast is Mode.ALIGNED and self._sigma_good() else Mode.FINE
            self._set_mode(now_us, back, "master data back")
        if self._last_update_tov is not None and m.tov_us - self._last_update_tov < self._filter_period_us - self._master_period_us // 2:
            return
        self._last_update_tov = m.tov_us
        result = self.ta.on_master(meas)
        if result is not None:
            self._last_result = result
            self.stats.updates += 1
            if not getattr(result, "accepted", True):
                self.stats.rejected_updates += 1
                self._recent[SternStatus.UPDATE_REJECTED] = now_us
            ix, iy, iz = result.innovation[3:6]
            if ix * ix + iy * iy + iz * iz > DIVERGED_ATT * DIVERGED_ATT:
                if self._diverged_since is None:
                    self._diverged_since = now_us
                elif now_us - self._diverged_since >= DIVERGED_HOLD_US:
                    ang = math.sqrt(ix * ix + iy * iy + iz * iz) / DEG
                    self._restart_alignment(now_us, f"stern attitude {ang:.1f} deg from the master for "
                                                    f"{DIVERGED_HOLD_US / US:.0f} s", keep_learned=False)
                    return
            else:
                self._diverged_since = None
        faults = self.ta.fault_count
        if faults != self._last_fault_count:
            self._last_fault_count = faults
            if not self.ta.healthy:
                self.stats.resets += 1
                self._recent[SternStatus.FAULT] = now_us
                self._event(now_us, f"filter reset: {self.ta.last_fault}")
                if self.mode is Mode.ALIGNED:
                    self._set_mode(now_us, Mode.FINE, "filter reset")
        if self.mode is Mode.COARSE:
            self._set_mode(now_us, Mode.FINE, "first filter update")

    def _try_start(self, now_us: int, meas: MasterMeasurement) -> None:
        if self._last_imu is None or self._position is None:
            return
        cal = self._calibration
        self.ta = TransferAlignment(self._alignment_config(warm=cal is not None))
        if cal is not None:
            try:
                self.ta.load_calibration(cal)
            except ValueError as exc:
                self._event(now_us, f"calibration not usable ({exc}): cold start")
                self.ta = TransferAlignment(self._alignment_config())
        p = self._position
        self.ta.start(self._last_imu.tov_us, meas, p.lat, p.lon, p.height)
        self._last_update_tov = meas.tov_us
        self._set_mode(now_us, Mode.COARSE, "attitude from the master and the configured mounting")

    def _alignment_config(self, warm: bool = False) -> AlignmentConfig:
        c = AlignmentConfig.from_firmware(self.cfg.alignment, self.cfg.rates)
        if warm:
            # stored values are better known than the configured ones; not too tight, so that a
            # unit re-mounted since the save still converges (the innovation gate adapts)
            c = dc_replace(c, mounting_sigma=c.mounting_sigma * WARM_SIGMA_SCALE,
                           lever_arm_sigma=c.lever_arm_sigma * WARM_SIGMA_SCALE)
        return c

    # ------------------------------------------------------------------ modes

    def _event(self, t_us: int, text: str) -> None:
        if len(self.events) < MAX_EVENTS:
            self.events.append((t_us, text))

    def _set_mode(self, t_us: int, mode: Mode, why: str) -> None:
        if mode is self.mode:
            return
        self._event(t_us, f"mode {self.mode.name} -> {mode.name}: {why}")
        if mode is Mode.COASTING:
            self._mode_before_coast = self.mode
            self.stats.coasting_entries += 1
            self._coast_since = t_us
        if mode is not Mode.ALIGNED and mode is not Mode.COASTING:
            self._aligned_since = None
        self.mode = mode

    def _master_lost(self, now_us: int) -> bool:
        return self._last_master_rx_us is None or now_us - self._last_master_rx_us > self._master_timeout_us

    def _check_timeouts(self, now_us: int) -> None:
        if self.ta is None:
            return
        if self._last_imu_rx_us is not None and now_us - self._last_imu_rx_us > self._imu_timeout_us:
            self._set_mode(now_us, Mode.FAULT, "no IMU data")
            return
        if self.mode in (Mode.FINE, Mode.ALIGNED) and self._master_lost(now_us):
            self._set_mode(now_us, Mode.COASTING, "master data lost: free inertial")

    def _sigma_good(self) -> bool:
        sr, sp, sh = self.ta.attitude_sigma()
        return sr < self._aligned_rp and sp < self._aligned_rp and sh < self._aligned_h

    def _check_aligned(self, now_us: int) -> None:
        if self.ta is None or self.mode not in (Mode.FINE, Mode.ALIGNED):
            return
        if self.ta.nis_monitor is not None:     # issue 13 hook (phase 1, off by default)
            self._check_integrity(now_us)
            return
        good = self._sigma_good()
        if self.mode is Mode.FINE:
            if not good:
                self._aligned_since = None
            elif self._aligned_since is None:
                self._aligned_since = now_us
            elif now_us - self._aligned_since >= self._aligned_hold_us:
                self._set_mode(now_us, Mode.ALIGNED, "1-sigma below thresholds")
        elif not good:
            self._set_mode(now_us, Mode.FINE, "1-sigma above thresholds")

    def _check_integrity(self, now_us: int) -> None:
        """ALIGNED only while both channels are GOOD and the windowed NIS is consistent
        (firmware_py/integrity.py); the per-channel state is kept in ``integrity_state``."""
        mon = self.ta.nis_monitor
        if self._integrity is None:
            th = self.cfg.thresholds
            self._integrity = IntegrityMonitor(IntegrityConfig(
                degraded_sigma_deg=th.degraded_sigma_deg, invalid_sigma_deg=th.max_attitude_sigma_deg,
                aligned_rp_sigma_deg=th.aligned_roll_pitch_sigma_deg,
                aligned_heading_sigma_deg=th.aligned_heading_sigma_deg, hold_s=th.aligned_hold_s))
        st = self._integrity.assess(now_us, self.ta.attitude_sigma(), mon.consistent(), mon.too_large())
        self.integrity_state = st
        if self.mode is Mode.FINE and st.aligned:
            self._set_mode(now_us, Mode.ALIGNED, "1-sigma below thresholds and innovations consistent")
        elif self.mode is Mode.ALIGNED and not st.aligned:
            self._set_mode(now_us, Mode.FINE, "1-sigma above thresholds or innovations inconsistent")

    # ------------------------------------------------------------------ outputs

    def _status(self, now_us: int) -> SternStatus:
        st = SternStatus(0)
        if self.mode is Mode.ALIGNED:
            st |= SternStatus.ALIGNED
        if not self._master_lost(now_us):
            st |= SternStatus.MASTER_OK
        if self._last_imu_rx_us is not None and now_us - self._last_imu_rx_us <= self._imu_timeout_us:
            st |= SternStatus.IMU_OK
        if self.mode is Mode.COASTING:
            st |= SternStatus.COASTING
        if self.mode is Mode.FAULT:
            st |= SternStatus.FAULT
        if self.health.overruns != self._overruns_seen:
            self._overruns_seen = self.health.overruns
            self._recent[SternStatus.OVERRUN] = now_us
        if self._offset_us is None:
            st |= SternStatus.TIME_INVALID
        if self.warm_start:
            st |= SternStatus.WARM_START
        for flag, t in self._recent.items():   # "recently": within the last second
            if t is not None and now_us - t <= RECENT_US:
                st |= flag
        return st

    def _emit_output(self, now_us: int, imu_driven: bool) -> list[tuple[int, bytes]]:
        self._last_output_us = now_us
        tov = self.ship_time(now_us)
        if imu_driven and tov - self._last_imu.tov_us > self._max_extrapolation_us:
            # when processing lags (a scheduling hiccup), say when the attitude is really valid
            # rather than extrapolate it far with a rate that no longer holds
            tov = self._last_imu.tov_us + self._max_extrapolation_us
            self.stats.late_outputs += 1
        self.stats.outputs += 1
        ta = self.ta
        valid = False
        roll = pitch = heading = 0.0
        rate = (0.0, 0.0, 0.0)
        if ta is not None and imu_driven and self.mode in (Mode.COARSE, Mode.FINE, Mode.ALIGNED, Mode.COASTING):
            roll, pitch, heading = ta.attitude_at(tov)
            rate = ta.rate_body()
            values = (roll, pitch, heading) + tuple(rate)
            if all(math.isfinite(v) for v in values):
                sig = max(ta.attitude_sigma())
                t_fault = self._recent[SternStatus.FAULT]
                valid = sig < self._max_sigma and not (
                    self.mode is Mode.COASTING and self._coast_since is not None
                    and now_us - self._coast_since > self._coast_max_us) and not (
                    t_fault is not None and now_us - t_fault <= RECENT_US)
            else:  # never let a NaN reach the bus
                roll = pitch = heading = 0.0
                rate = (0.0, 0.0, 0.0)
        if imu_driven and self._imu_rx_of_output is not None and len(self.output_log) < 200_000:
            self.output_log.append((now_us, self._imu_rx_of_output))
        heading = heading % (2.0 * math.pi)
        out = SternOutput(tov_us=tov, roll=roll, pitch=pitch, heading=heading, rate_body=rate,
                          mode=self.mode, status=self._status(now_us), att_valid=valid)
        return self.codec.encode_output(out)

    def _accuracy(self) -> SternAccuracy:
        if self.ta is None:
            big = self._max_sigma * 3
            return SternAccuracy(big, big, big)
        return SternAccuracy(*self.ta.attitude_sigma())

    def _diagnostics(self) -> Diagnostics:
        errors = dict(self.stats.frame_errors)
        zero3 = (0.0, 0.0, 0.0)
        h = self.health
        if self.ta is None:
            return Diagnostics(gyro_bias=zero3, accel_bias=zero3, lever_arm=tuple(self.cfg.alignment.lever_arm_m),
                               mounting=self.cfg.alignment.mounting_rad, nis_vel=0.0, nis_att=0.0,
                               r_ratio_vel=1.0, r_ratio_att=1.0, rejected_updates=self.stats.rejected_updates,
                               overruns=h.overruns, late_ticks=h.late_ticks, loop_load=h.loop_load,
                               max_tick_time=h.max_tick_time, time_delay=0.0, frame_errors=errors,
                               lost_frames=self.codec.stats.lost_total)
        e = self.ta.estimates()
        # diagnostics must always encode: a NaN (or, with the literal `paper` filter, a negative
        # adapted R, whose dB value is NaN) becomes a neutral value instead of an exception
        return Diagnostics(gyro_bias=_finite3(e.gyro_bias), accel_bias=_finite3(e.accel_bias),
                           lever_arm=_finite3(e.lever_arm),
                           mounting=_finite3(math.remainder(a, 2.0 * math.pi) for a in e.mounting),  # small angles: [-pi, pi]
                           nis_vel=_finite(e.nis_vel), nis_att=_finite(e.nis_att),
                           r_ratio_vel=_ratio(e.r_ratio_vel), r_ratio_att=_ratio(e.r_ratio_att),
                           rejected_updates=e.rejected_updates,
                           overruns=h.overruns, late_ticks=h.late_ticks, loop_load=h.loop_load,
                           max_tick_time=h.max_tick_time, time_delay=_finite(e.delay), frame_errors=errors,
                           lost_frames=self.codec.stats.lost_total)


def _finite(x: float, default: float = 0.0) -> float:
    return x if math.isfinite(x) else default


def _finite3(v) -> tuple[float, float, float]:
    return tuple(_finite(x) for x in v)


def _ratio(r: float) -> float:
    """An adapted-R ratio for the wire (dB): positive and finite."""
    return max(r, 1e-6) if math.isfinite(r) else 1.0
