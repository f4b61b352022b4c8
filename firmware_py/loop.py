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
from dataclasses import replace as dc_replace

from .alignment import HANDOVER_US, MasterMeasurement, TransferAlignment
from .codec import Codec, Rejection
from .config import FirmwareConfig
from .inbound import ReplayGuard
from .frames import (Diagnostics, ImuSample, MasterNav, MasterPosition, Mode, Reject, SternAccuracy,
                     SternOutput, SternStatus)
from .diagnostics import build_diag_sigma, build_diagnostics
from .imu_gate import ImuGate
from .judgement import EstimateJudge
from .learned_calibration import LearnedCalibration
from .loop_stats import FirmwareStats, LoopHealth
from .master_age import MasterAgeMonitor
from .modes import ModeMachine
from .output_schedule import OutputScheduler
from .quat import euler2q, q2euler
from .rate_mounting import RateMounting
from .ship_time import ShipTimeBase, TimeVerdict
from .status_flags import StatusFlags

US = 1_000_000
DEG = math.pi / 180.0
MAX_EVENTS = 1000
# an IMU gap this long: the strapdown cannot bridge it, re-align. Shorter gaps are bridged by the
# mean of the samples on either side (firmware_py/alignment.py, LOST_SAMPLES_RATIO), whose error
# grows with the gap cubed: on a ship rolling 5 deg at 9 s the two cost the same near 0.6 s, and
# after 0.9 s lost the restart is better (ADIS16470 roll 0.135 -> 0.060 deg; docs/consistency.md,
# phase 25)
IMU_RESTART_GAP_US = 600_000
# a stern attitude this far from master x mounting, for this long, is no longer an error the
# filter can correct (its gate rejects every attitude update): align again on the master, which
# is the reference by design. Far beyond any mounting error or the faulty-master steps the gate
# is meant to reject (1 deg).
DIVERGED_ATT = 5.0 * DEG
DIVERGED_HOLD_US = 10_000_000
_ALIGNED, _MASTER_OK, _IMU_OK, _COASTING, _FAULT, _TIME_INVALID, _WARM_START, _INCONSISTENT = (
    int(f) for f in (SternStatus.ALIGNED, SternStatus.MASTER_OK, SternStatus.IMU_OK, SternStatus.COASTING,
                     SternStatus.FAULT, SternStatus.TIME_INVALID, SternStatus.WARM_START,
                     SternStatus.INCONSISTENT))
_SOLUTION_MODES = frozenset((Mode.COARSE, Mode.FINE, Mode.ALIGNED, Mode.COASTING))   # outputs carry the attitude


class Firmware:
    """Wiring of the parts around :class:`TransferAlignment`: the inbound replay guard
    (:class:`ReplayGuard`), the ship-time base (:class:`ShipTimeBase`, sole owner of the time
    reference), IMU and master gating, the IMU model and what is said about the estimate
    (:class:`EstimateJudge`: grade identification, reported sigma and integrity), the mode machine
    (:class:`ModeMachine`), the status flags (:class:`StatusFlags`), the output scheduler
    (:class:`OutputScheduler`) and the calibration lifecycle (:class:`LearnedCalibration`)."""

    def __init__(self, cfg: FirmwareConfig, codec: Codec, calibration: dict | None = None):
        """``calibration``: a stored :meth:`calibration` dict for a warm start (the host loads it;
        an invalid one is an event and a cold start)."""
        self.cfg = cfg
        self.codec = codec
        self.ta: TransferAlignment | None = None
        self.stats = FirmwareStats()
        self.health = LoopHealth()
        self.events: list[tuple[int, str]] = []     # (t_us, text): mode transitions and faults, drained by the host

        rates = cfg.rates
        self._imu_period_us = int(round(US / rates.imu_hz))
        self._master_period_us = int(round(US / rates.master_hz))
        self.schedule = OutputScheduler(int(round(US / rates.output_hz)), int(round(US / rates.accuracy_hz)),
                                        int(round(US / rates.diagnostics_hz)))
        th = cfg.thresholds
        self._master_timeout_us = int(th.master_timeout_periods * self._master_period_us)
        self._imu_timeout_us = int(th.imu_timeout_periods * self._imu_period_us)
        self._max_master_age_us = int(th.max_master_age_s * US)
        self._max_future_us = int(th.max_future_s * US)
        self.modes = ModeMachine(self._event, int(th.aligned_hold_s * US))
        self.judge = EstimateJudge(cfg)
        self.integrity = self.judge.integrity       # the parts, for the host and tests to look at
        self.grade_id = self.judge.grade_id
        self._max_sigma = th.max_attitude_sigma_deg * DEG
        self._coast_max_us = int(th.coast_max_s * US)
        self._max_extrapolation_us = int(th.max_extrapolation_s * US)

        self._last_imu: ImuSample | None = None
        # 1 s of IMU data all "in the future" (or all in the past): the IMU's time base jumped
        self._imu_relearn = int(rates.imu_hz)
        self.time = ShipTimeBase(self._max_future_us, self._imu_relearn)
        # the master's age on arrival: a time base drifting apart (firmware_py/master_age.py)
        self.master_age = MasterAgeMonitor(int(th.max_master_age_drift_s * US))
        self._age_beyond = False
        self._clock_us = 0
        self._overruns_seen = 0
        self._last_fault_count = 0
        self._last_reanchors = 0
        self._successor_told: TransferAlignment | None = None   # the restart told as begun
        self.imu_gate = ImuGate()
        self._imu_back_rejects = 0
        self._diverged_since: int | None = None
        # the mounting from the angular rates (a unit installed far off its configured axes) and,
        # once it has restarted the alignment, the mounting the engines start from
        self.rate_mounting = RateMounting()
        self._start_q_ms: tuple | None = None
        self._inbound = ReplayGuard(codec)           # replayed frames out, genuine repeats in (inbound.py)
        self.flags = StatusFlags()      # FAULT: a filter reset or internal error: invalid outputs for a while
        self._last_imu_rx_us: int | None = None
        self._last_master: MasterNav | None = None
        self._last_master_rx_us: int | None = None
        self._position: MasterPosition | None = None
        # send time of the first IMU-driven output (where a live latency measurement starts);
        # the host measures the latencies themselves (LiveStats.latencies_us)
        self.first_output_us: int | None = None
        self.cal = LearnedCalibration(calibration, self._event)

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    @property
    def warm_start(self) -> bool:
        """Started from a stored calibration."""
        return self.cal.warm_start

    # ------------------------------------------------------------------ host interface

    # The two entry points take what a host may hand over (a numpy integer time, a bytearray or
    # memoryview payload) and make it exact once: the compiled build (setup.py) checks the types
    # of every internal call, where the interpreted one would have taken them as they came.

    def on_frame(self, now_us, can_id, data) -> list[tuple[int, bytes]]:
        """Handle one received frame (``now_us``: host time, us; ``can_id``; ``data``: the
        payload); returns the frames to send now. Never raises."""
        try:
            t: int = now_us if type(now_us) is int else int(now_us)
            cid: int = can_id if type(can_id) is int else int(can_id)
            d: bytes = data if type(data) is bytes else bytes(data)
            # the common case inline (one call fewer per frame): a frame the guard lets through alone
            self.stats.frames += 1
            self._clock_us = t
            admitted = self._inbound.admit(t, cid, d)
            if admitted is None:
                off = self.time.offset_us       # ShipTimeBase.now, inlined
                return self._decode(t, cid, d, t if off is None else t - off)
            return self._on_admitted(t, admitted)
        except Exception as exc:   # noqa: BLE001 - a unit at sea must keep running; counted, flagged
            self._internal_error(self._clock_us, exc)
            return []

    def on_tick(self, now_us) -> list[tuple[int, bytes]]:
        """Fixed-period housekeeping at host time ``now_us`` (us); returns the frames to send
        now. Never raises."""
        t = self._clock_us          # if even the time is unusable, the last frame's
        try:
            t = now_us if type(now_us) is int else int(now_us)
            return self._on_tick(t)
        except Exception as exc:   # noqa: BLE001
            self._internal_error(t, exc)
            return []

    def calibration(self) -> dict | None:
        """What the unit has learned (mounting, lever arm, biases, delay, gyro scale), for the host
        to store: the newest values from a converged filter (:meth:`AttitudeIntegrity.converged`),
        else the values it started from; None when it has learned nothing yet (never a
        half-converged estimate)."""
        return self.cal.learned

    def report_host_event(self, t_us: int, text: str) -> None:
        """The host reports something the firmware cannot see (bus faults): logged as an event."""
        self.stats.bus_events += 1
        self._event(t_us, text)

    def _internal_error(self, now_us: int, exc: Exception) -> None:
        self.stats.internal_errors += 1
        self.flags.mark(SternStatus.FAULT, now_us)
        self._event(now_us, f"internal error {type(exc).__name__}: {exc}; alignment restarted")
        try:
            self._restart_alignment(now_us, "internal error")
            self.codec.reset_rx()
            self._inbound.reset()
        except Exception:   # noqa: BLE001 - the last line of defence must not raise either
            self.ta = None

    def _on_admitted(self, now_us: int, admitted: list) -> list[tuple[int, bytes]]:
        """The frames the replay guard released (held-back ones first), and its replays counted."""
        # unwrap times of validity against ship time (the clock until the IMU has taught us the offset)
        ship_now = self.time.now(now_us)
        for _ in self._inbound.drain_replays():
            self._count(Reject.COUNTER)     # a replayed frame
        out: list[tuple[int, bytes]] = []
        for _t, i, d in admitted:
            out += self._decode(now_us, i, d, ship_now)
        return out

    def _decode(self, now_us: int, can_id: int, data: bytes, ship_now: int) -> list[tuple[int, bytes]]:
        result = self.codec.decode(can_id, data, ship_now)
        if result is None:          # accepted, its set not complete yet (most frames)
            self._inbound.accepted(now_us, can_id, data)
            return []
        if isinstance(result, Rejection):
            if result.reason is Reject.INCOMPLETE:      # an INCOMPLETE rejection still accepted this frame
                self._inbound.accepted(now_us, can_id, data)
            self._count(result.reason)
            return []
        self._inbound.accepted(now_us, can_id, data)
        return self.on_data_set(now_us, result)

    def on_data_set(self, now_us: int, result: object) -> list[tuple[int, bytes]]:
        """A data set the codec completed at host time ``now_us``: what :meth:`on_frame` does with
        it once the frame that completed it is accepted (firmware_py/inbound_columns.py hands
        over the sets it decoded column-wise here)."""
        if isinstance(result, ImuSample):
            return self._on_imu(now_us, result)
        if isinstance(result, MasterNav):
            self._on_master(now_us, result)
            return []
        if isinstance(result, MasterPosition):
            self._position = result
            if self.ta is not None:     # the judgement stands: sigma does not depend on the position
                self.ta.on_position(result.lat, result.lon, result.height)
            return []
        # our own outputs echoed back, or other data sets: not for us
        return []

    def _reset_master_age(self) -> None:
        """Ship time was learned again: the ages before belong to another offset."""
        self.master_age.reset()
        self._age_beyond = False

    def _watch_master_age(self, now_us: int, tov_us: int) -> None:
        """The master's age on arrival, every set, also those about to be rejected as stale or
        from the future: a drifting time base ends there."""
        mon = self.master_age
        mon.on_master(now_us, tov_us)
        if self.ta is not None and mon.drift_us is not None:
            self.ta.follow_master_timing(mon.drift_us * 1e-6)
        beyond = mon.beyond
        if beyond != self._age_beyond:
            self._age_beyond = beyond
            rate = mon.rate_ppm
            drift = mon.drift_us if mon.drift_us is not None else 0
            how = f"{drift / 1000.0:+.1f} ms since the reference" + (
                "" if rate is None else f", {rate:+.0f} ppm")
            self._event(now_us, ("master's age on arrival drifts: the bow and stern time bases "
                                 f"part ({how}); TIME_INVALID set") if beyond else
                        f"master's age on arrival back within the limit ({how}); TIME_INVALID clear")

    def _on_tick(self, now_us: int) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        self._check_timeouts(now_us)
        self._check_aligned(now_us)
        # keep the receiver informed even when no IMU sample drives the outputs
        sched = self.schedule
        if sched.fallback_due(now_us):
            out += self._emit_output(now_us, imu_driven=False)
        if sched.accuracy_due(now_us):
            out += self.codec.encode_accuracy(self._accuracy())
        if sched.diag_due(now_us):
            if (self.ta is not None and self.modes.mode in (Mode.FINE, Mode.ALIGNED)
                    and self.judge.converged(self.ta)):       # learned values worth keeping
                self.cal.converged(self.ta)
            out += self.codec.encode_diagnostics(self._diagnostics())
            out += self.codec.encode_diag_sigma(build_diag_sigma(self.ta.uncertainty() if self.ta is not None else None))
        return out

    def ship_time(self, now_us: int) -> int:
        """The host clock mapped to ship time (the IMU's time base; see :class:`ShipTimeBase`)."""
        return self.time.now(now_us)

    def drain_events(self) -> list[tuple[int, str]]:
        ev, self.events = self.events, []
        return ev

    # ------------------------------------------------------------------ inbound data

    def _count(self, reason: Reject) -> None:
        self.stats.frame_errors[reason] += 1
        self.flags.mark(SternStatus.FRAME_ERRORS, self._clock_us)
        if reason is Reject.TIME:
            self.flags.mark(SternStatus.TIME_INVALID, self._clock_us)

    def _on_imu(self, now_us: int, s: ImuSample) -> list[tuple[int, bytes]]:
        last = self._last_imu
        verdict = self.time.learn(now_us, s.tov_us)
        if verdict is not TimeVerdict.OK:
            # a time of validity in the future of ship time: not used, and it may not teach the offset
            self._count(Reject.TIME)
            if verdict is TimeVerdict.RELEARNED:
                self._event(now_us, "IMU time base jumped: ship-time offset learned again")
                self._reset_master_age()
            return []
        if last is not None and s.tov_us <= last.tov_us:
            # duplicated or reordered: the strapdown cannot integrate backwards
            self._count(Reject.TIME)
            self._imu_back_rejects += 1
            if self._imu_back_rejects > self._imu_relearn:
                # a second of samples all in the past: the IMU's time base was reset, follow it
                self._imu_back_rejects = 0
                self.time.follow(now_us, s.tov_us)
                self._reset_master_age()
                self._last_imu = None
                self._last_master = None
                self._restart_alignment(now_us, "IMU time base jumped back")
            return []
        self._imu_back_rejects = 0
        self.master_age.on_imu(now_us, s.tov_us)      # the IMU's lag: the age's other half
        if s.fault:
            self._count(Reject.RANGE)
            self._event(now_us, "IMU reports a fault: sample discarded")
            return []
        if not self.imu_gate.plausible(s, self._last_imu):
            self._count(Reject.RANGE)
            return []
        if s.gyro_sat or s.accel_sat:
            self.stats.imu_saturated += 1
            self.flags.mark(SternStatus.IMU_SATURATED, now_us)
        if last is not None and s.tov_us - last.tov_us > 2 * self._imu_period_us:
            self.stats.imu_gaps += 1
            if s.tov_us - last.tov_us > IMU_RESTART_GAP_US and self.ta is not None:
                # free integration over one huge step would be garbage with a small sigma
                self._restart_alignment(now_us, f"IMU gap of {(s.tov_us - last.tov_us) / US:.1f} s")
        self._last_imu = s
        self._last_imu_rx_us = now_us
        self.stats.imu_samples += 1
        self.judge.on_imu(s.tov_us, s.gyro, s.accel)
        if self.ta is not None:
            self.judge.changed()
            self.ta.on_imu(s.tov_us, s.gyro, s.accel)
            if self.modes.mode is Mode.FAULT and self.ta.healthy:
                self._set_mode(now_us, Mode.COASTING if self._master_lost(now_us) else Mode.FINE, "IMU data back")
        # driven by the IMU while waiting as well (WAITING lasts while the grade is identified)
        if self.schedule.imu_due(s.tov_us):
            if self.first_output_us is None:
                self.first_output_us = now_us
            return self._emit_output(now_us, imu_driven=True)
        return []

    def _restart_alignment(self, now_us: int, why: str, keep_learned: bool = True) -> None:
        """Drop the filter and align again from the next master set, keeping what was learned
        (unless the filter itself is suspect: then the values it started from)."""
        self._diverged_since = None
        if self.ta is not None:
            self.stats.realignments += 1
            if keep_learned and self.ta.healthy:
                self.cal.keep(self.ta)
        self.ta = None
        self.schedule.restart()
        self._last_fault_count = 0
        self._last_reanchors = 0
        self._set_mode(now_us, Mode.WAITING, f"{why}: alignment restarts from the master")

    def _on_master(self, now_us: int, m: MasterNav) -> None:
        ship_now = self.time.now(now_us)
        self._watch_master_age(now_us, m.tov_us)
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
        if m.rate_valid and self._last_imu is not None and not self.rate_mounting.done:
            if self._rate_mounting(now_us, m):
                return
        if self.ta is None:
            self._try_start(now_us, meas)
            return
        if self.modes.mode is Mode.COASTING:
            # a short master gap (a lost set or two) should not cost the ALIGNED state
            self.modes.master_back(now_us, self._sigma_good())
        if self._last_imu is not None:       # the temperature moves slowly: per set is plenty
            self.ta.on_temperature(self._last_imu.temp_c)
        result = self.ta.on_master(meas)     # the engine owns the filter-period throttle
        if not self.ta.offered:              # skipped before the filter: nothing to follow up
            return                           # (nor any change to the estimate: the judgement stands)
        self.judge.changed()
        if result is not None:
            self.stats.updates += 1
            self.judge.on_update(result)
            accepted = getattr(result, "accepted", True)
            if not accepted:
                self.stats.rejected_updates += 1
                self.flags.mark(SternStatus.UPDATE_REJECTED, now_us)
            ix, iy, iz = result.innovation[3:6]
            diverging = ix * ix + iy * iy + iz * iz > DIVERGED_ATT * DIVERGED_ATT
            overruled = self.judge.check_grade(now_us, self.ta, accepted and not diverging)
            if overruled is not None:
                self._event(now_us, overruled)
                self._restart_alignment(now_us, "IMU grade overruled", keep_learned=False)
                return
            if diverging:
                if self._diverged_since is None:
                    self._diverged_since = now_us
                elif now_us - self._diverged_since >= DIVERGED_HOLD_US:
                    ang = math.sqrt(ix * ix + iy * iy + iz * iz) / DEG
                    self._restart_alignment(now_us, f"stern attitude {ang:.1f} deg from the master for "
                                                    f"{DIVERGED_HOLD_US / US:.0f} s", keep_learned=False)
                    return
            else:
                self._diverged_since = None
        if self.ta.handover_ready:
            # a restart on a learned flexure level has converged beside the running filter:
            # it takes the outputs over now (its re-anchor is told below, as an in-place one)
            self.ta = self.ta.take_successor()
            self.judge.changed()
        nxt = self.ta.successor
        if nxt is not None and nxt is not self._successor_told:
            self._successor_told = nxt
            self._event(now_us, f"{nxt.reanchor_reason}: a new filter on that level converges beside "
                                f"the running one and takes over in {HANDOVER_US / US:.0f} s")
        faults = self.ta.fault_count
        if faults != self._last_fault_count:
            self._last_fault_count = faults
            if not self.ta.healthy:
                self.stats.resets += 1
                self.flags.mark(SternStatus.FAULT, now_us)
                self._event(now_us, f"filter reset: {self.ta.last_fault}")
                if self.modes.mode is Mode.ALIGNED:
                    self._set_mode(now_us, Mode.FINE, "filter reset")
        if self.ta.reanchors != self._last_reanchors:
            self._last_reanchors = self.ta.reanchors
            r, p, h = (math.degrees(a) for a in self.ta.errors.mounting_signed)
            self._event(now_us, f"{self.ta.reanchor_reason}: filter restarted from the learned "
                                f"mounting_deg = [{r:.2f}, {p:.2f}, {h:.2f}]")
            if self.modes.mode is Mode.ALIGNED:
                self._set_mode(now_us, Mode.FINE, "restarted from the learned mounting")
        if self.modes.mode is Mode.COARSE:
            self._set_mode(now_us, Mode.FINE, "first filter update")

    def _rate_mounting(self, now_us: int, m: MasterNav) -> bool:
        """Feed the rate-mounting check one pair; True if its answer restarted the alignment."""
        rm = self.rate_mounting
        assert self._last_imu is not None
        rm.add(m.tov_us, m.rate_body, self._last_imu.gyro)
        if not rm.done or rm.q_ms is None:
            return False
        running = self.ta.errors.q_ms if self.ta is not None else euler2q(*self.cfg.alignment.mounting_rad)
        off = rm.gross_offset(running)
        if off is None:
            return False
        self._start_q_ms = rm.q_ms
        r, p, h = (math.degrees(a) for a in q2euler(rm.q_ms))
        self._event(now_us, f"mounting from the angular rates {math.degrees(off):.0f} deg from the one the filter runs: "
                            f"aligning again from mounting_deg = [{r:.1f}, {p:.1f}, {(h + 180.0) % 360.0 - 180.0:.1f}]")
        self._restart_alignment(now_us, "installation far from the configured mounting", keep_learned=False)
        return True

    def _try_start(self, now_us: int, meas: MasterMeasurement) -> None:
        if self._last_imu is None or self._position is None:
            return
        if not self.judge.may_start:               # a few seconds of samples first (adaptive grade)
            return
        self.ta = self.cal.engine(now_us, self.judge.alignment_config())
        if self._start_q_ms is not None:
            self.ta.errors = dc_replace(self.ta.errors, q_ms=self._start_q_ms)
        p = self._position
        self.ta.start(self._last_imu.tov_us, meas, p.lat, p.lon, p.height)
        self.judge.start(self.ta)
        self._set_mode(now_us, Mode.COARSE, "attitude from the master and the "
                       + ("configured mounting" if self._start_q_ms is None else "mounting from the angular rates"))

    # ------------------------------------------------------------------ modes

    def _event(self, t_us: int, text: str) -> None:
        if len(self.events) < MAX_EVENTS:
            self.events.append((t_us, text))

    def _set_mode(self, t_us: int, mode: Mode, why: str) -> None:
        if self.modes.set(t_us, mode, why) and mode is Mode.COASTING:
            self.stats.coasting_entries += 1

    def _master_lost(self, now_us: int) -> bool:
        return self._last_master_rx_us is None or now_us - self._last_master_rx_us > self._master_timeout_us

    def _check_timeouts(self, now_us: int) -> None:
        if self.ta is None:
            return
        if self._last_imu_rx_us is not None and now_us - self._last_imu_rx_us > self._imu_timeout_us:
            self._set_mode(now_us, Mode.FAULT, "no IMU data")
            return
        if self.modes.mode in (Mode.FINE, Mode.ALIGNED) and self._master_lost(now_us):
            self._set_mode(now_us, Mode.COASTING, "master data lost: free inertial")

    def _verdict(self):
        """The :class:`IntegrityState` of the running engine's estimate now (memoized by
        :meth:`EstimateJudge.verdict`)."""
        return self.judge.verdict(self.ta)

    def _reported_sigma(self):
        """The reported sigma of the running engine's estimate now (:meth:`EstimateJudge.sigma`)."""
        return self.judge.sigma(self.ta)

    def _sigma_good(self) -> bool:
        return self._verdict().aligned_ok

    def _check_aligned(self, now_us: int) -> None:
        if self.ta is None or self.modes.mode not in (Mode.FINE, Mode.ALIGNED):
            return
        self.modes.check_aligned(now_us, self._sigma_good())

    # ------------------------------------------------------------------ outputs

    def _status(self, now_us: int, st: int = 0) -> SternStatus:
        """The status word: ``st`` (bits decided by the caller) plus the state and event flags."""
        # plain int bit operations (an IntFlag "|" costs a microsecond each), one SternStatus at the end
        mode = self.modes.mode
        if mode is Mode.ALIGNED:
            st |= _ALIGNED
        if not self._master_lost(now_us):
            st |= _MASTER_OK
        if self._last_imu_rx_us is not None and now_us - self._last_imu_rx_us <= self._imu_timeout_us:
            st |= _IMU_OK
        if mode is Mode.COASTING:
            st |= _COASTING
        elif mode is Mode.FAULT:
            st |= _FAULT
        if self.health.overruns != self._overruns_seen:
            self._overruns_seen = self.health.overruns
            self.flags.mark(SternStatus.OVERRUN, now_us)
        if not self.time.valid or self._age_beyond:
            st |= _TIME_INVALID
        if self.cal.warm_start:
            st |= _WARM_START
        return self.flags.word(now_us, st)     # plus the event flags raised within the last second

    def _emit_output(self, now_us: int, imu_driven: bool) -> list[tuple[int, bytes]]:
        self.schedule.sent(now_us)
        tov = self.time.now(now_us)
        last = self._last_imu           # an IMU-driven output follows an accepted sample
        if imu_driven and last is not None and tov - last.tov_us > self._max_extrapolation_us:
            # when processing lags (a scheduling hiccup), say when the attitude is really valid
            # rather than extrapolate it far with a rate that no longer holds
            tov = last.tov_us + self._max_extrapolation_us
            self.stats.late_outputs += 1
        self.stats.outputs += 1
        ta = self.ta
        valid = False
        roll = pitch = heading = 0.0
        rate = (0.0, 0.0, 0.0)
        judged = None
        if ta is not None and imu_driven and self.modes.mode in _SOLUTION_MODES:
            roll, pitch, heading = ta.attitude_at(tov)
            rate = ta.rate_body()
            fin = math.isfinite
            if fin(roll) and fin(pitch) and fin(heading) and fin(rate[0]) and fin(rate[1]) and fin(rate[2]):
                judged = self._verdict()
                valid = (judged.att_valid
                         and not self.modes.coasted_longer_than(now_us, self._coast_max_us)
                         and not self.flags.recent(SternStatus.FAULT, now_us))
            else:  # never let a NaN reach the bus
                roll = pitch = heading = 0.0
                rate = (0.0, 0.0, 0.0)
        if judged is None:
            judged = self.judge.no_estimate()
        heading = heading % (2.0 * math.pi)
        status = self._status(now_us, _INCONSISTENT if judged.inconsistent else 0)
        out = SternOutput(tov_us=tov, roll=roll, pitch=pitch, heading=heading, rate_body=rate,
                          mode=self.modes.mode, status=status, att_valid=valid,
                          rp_integrity=judged.roll_pitch, heading_integrity=judged.heading)
        return self.codec.encode_output(out)

    def _accuracy(self) -> SternAccuracy:
        if self.ta is None:
            big = self._max_sigma * 3
            return SternAccuracy(big, big, big)
        return SternAccuracy(*self._reported_sigma())

    def attitude_sigma(self) -> tuple[float, float, float]:
        """The (roll, pitch, heading) 1-sigma the unit reports now (rad; nan before alignment)."""
        return self._reported_sigma() if self.ta is not None else (math.nan,) * 3

    def sigma_budget(self):
        """What :meth:`attitude_sigma` is made of now (:class:`firmware_py.integrity.SigmaBudget`;
        None before alignment): a diagnostic for bench/sigma_budget.py, not part of an output."""
        return self.judge.integrity.budget(self.ta) if self.ta is not None else None

    def _diagnostics(self) -> Diagnostics:
        return build_diagnostics(self.ta.estimates() if self.ta is not None else None, self.stats,
                                 self.health, self.codec.stats.lost_total, self.cfg.alignment,
                                 self._master_age_drift())

    def _master_age_drift(self) -> float:
        """DIAG_FRAME_ERRORS_B.MASTER_AGE_DRIFT, s: 0 until a reference exists."""
        d = self.master_age.drift_us
        return 0.0 if d is None else d * 1e-6
