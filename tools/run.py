"""``shipatt run``: the firmware on a live bus until SIGINT/SIGTERM, then a clean shutdown.

Logs to stderr through Python logging (journald-aware, drivers/logsetup.py): start and stop,
mode changes and faults, one line each with key=value fields, and a summary every
STATUS_LOG_INTERVAL_S; nothing per frame. Under systemd (Type=notify) it reports READY=1 once
the bus is open and the first tick ran, STATUS= with mode and sigma, WATCHDOG=1 from the loop
and STOPPING=1 (drivers/sdnotify.py). Exit codes: tools/exitcodes.py."""
from __future__ import annotations

import argparse
import logging
import math
import re
import sys
import time
from dataclasses import fields

from tools import exitcodes

log = logging.getLogger("shipatt.run")

STATUS_LOG_INTERVAL_S = 600.0      # one summary line every 10 min: a day is 144 lines, not 8640
DEG = 180.0 / math.pi
_MODE_EVENT = re.compile(r"^mode (\w+) -> (\w+): (.*)$")


def event_line(t_us: int, text: str) -> tuple[int, str]:
    """A firmware event as (level, one key=value line)."""
    m = _MODE_EVENT.match(text)
    if m:
        level = logging.WARNING if m.group(2) == "FAULT" else logging.INFO
        return level, f"mode from={m.group(1)} to={m.group(2)} t={t_us / 1e6:.3f} reason=\"{m.group(3)}\""
    return logging.WARNING, f"event t={t_us / 1e6:.3f} msg=\"{text}\""


EVENT_REPEAT_S = 10.0     # the same kind of fault is logged at most once per this (with a count)


class EventThrottle:
    """Repeats of one kind of event (same text but for its numbers), e.g. a failed send per
    output while the bus is off, are logged once per EVENT_REPEAT_S with ``repeated=N``.
    Mode changes always pass."""

    def __init__(self, repeat_s: float = EVENT_REPEAT_S) -> None:
        self.repeat_s = repeat_s
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def line(self, now_s: float, t_us: int, text: str) -> tuple[int, str] | None:
        level, line = event_line(t_us, text)
        if _MODE_EVENT.match(text):
            return level, line
        kind = re.sub(r"[0-9]+", "#", text)
        last = self._last.get(kind)
        if last is not None and now_s - last < self.repeat_s:
            self._held[kind] = self._held.get(kind, 0) + 1
            return None
        self._last[kind] = now_s
        held = self._held.pop(kind, 0)
        return level, line + (f" repeated={held}" if held else "")


def sigma_deg(fw) -> tuple[float, float, float] | None:
    ta = getattr(fw, "ta", None)
    return None if ta is None else tuple(s * DEG for s in ta.attitude_sigma())


def status_text(fw) -> str:
    """STATUS= and the periodic log line: mode and 1-sigma attitude accuracy (deg)."""
    s = sigma_deg(fw)
    sig = "n/a" if s is None else "/".join(f"{v:.3f}" for v in s)
    return f"mode={fw.mode.name} sigma_deg(r/p/h)={sig}"


def port_stats_text(stats) -> str:
    """PortStats as ``key=value`` (zero counters left out, state always given)."""
    parts = []
    for f in fields(stats):
        v = getattr(stats, f.name)
        if f.name == "state":
            parts.append(f"state={getattr(v, 'value', v)}")
        elif f.name == "last_error_class":
            if v:
                parts.append(f"last_error_class=0x{v:x}")
        elif v:
            parts.append(f"{f.name}={v}")
    return " ".join(parts)


def final_line(fw, stats, port_stats, cal_path: str | None) -> str:
    errors = " ".join(f"{k.name}={v}" for k, v in fw.stats.frame_errors.items() if v) or "none"
    text = (f"stopped ticks={stats.ticks} imu_samples={fw.stats.imu_samples} "
            f"master_sets={fw.stats.master_sets} outputs={fw.stats.outputs} overruns={stats.overruns} "
            f"late_ticks={stats.late_ticks} mode={fw.mode.name} frame_errors=[{errors}] "
            f"port=[{port_stats_text(port_stats) if port_stats is not None else 'not opened'}]")
    if cal_path:
        text += (f" calibration=saved:{cal_path}" if fw.calibration() else " calibration=not_saved(nothing learned)")
    return text


def _bus_wait(text: str) -> float:
    from drivers.busretry import parse_wait
    try:
        return parse_wait(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0 or 'inf', not {text!r}") from None


class _ReportedByBusWatch(logging.Filter):
    """CanPort logs state changes and failed sends itself; in ``run`` the host's BusWatch reports
    the same faults as firmware events (one line each, and counted): drop the port's copy."""

    FUNCS = frozenset({"_set_state", "send"})

    def filter(self, record: logging.LogRecord) -> bool:
        return record.funcName not in self.FUNCS


def build_parser() -> argparse.ArgumentParser:
    from drivers.logsetup import LEVELS

    from tools.args import Parser, bus_options, positive_float

    ap = Parser(prog="shipatt run", description=__doc__)
    bus_options(ap, default_from_config=True)
    ap.add_argument("--config", help="firmware TOML configuration (default: built-in defaults)")
    ap.add_argument("--duration", type=positive_float, default=None, help="stop after this many seconds (default: run until SIGTERM/SIGINT)")
    ap.add_argument("--log-level", choices=LEVELS, default="info",
                    help="least severe messages logged (default info: start/stop, mode changes, faults)")
    ap.add_argument("--quiet", action="store_true", help="same as --log-level warning (faults only)")
    ap.add_argument("--bus-wait", type=_bus_wait, default=0.0, metavar="SECONDS",
                    help="keep retrying to open the bus this long, with backoff ('inf': forever; "
                         "the service uses it because can0 may come up after us; default 0: one try)")
    ap.add_argument("--selftest", action="store_true",
                    help="run `shipatt selftest` on the bus before the loop (results logged; the loop starts anyway)")
    ap.add_argument("--nmea0183", action="append", default=[], metavar="TARGET",
                    help="NMEA 0183 output, repeatable: serial:/dev/ttyUSB0:38400, udp:HOST:PORT, file:PATH")
    ap.add_argument("--n2k-interface", default=None, help="NMEA 2000 node's CAN interface: socketcan | virtual")
    ap.add_argument("--n2k-channel", default=None, help="NMEA 2000 node's CAN channel, e.g. can1 (default: config)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from drivers import logsetup

    logsetup.configure("warning" if args.quiet else args.log_level)
    bus_log = logging.getLogger("drivers.bus")
    if not any(isinstance(f, _ReportedByBusWatch) for f in bus_log.filters):
        bus_log.addFilter(_ReportedByBusWatch())
    try:
        return _run(args)
    except Exception as exc:   # noqa: BLE001 - one line (and the traceback at debug), a documented code
        log.critical("internal error %s: %s (exit %d)", type(exc).__name__, exc, exitcodes.INTERNAL)
        log.debug("traceback", exc_info=True)
        return exitcodes.INTERNAL


def _run(args) -> int:
    from drivers.bus import BusConfig, BusConfigError, CanPort
    from drivers.busretry import TRANSIENT, BusLostWatch, open_with_retry
    from drivers.firmware_host import StopFlag, run_live
    from drivers.outfiles import refuse_outputs
    from drivers.sdnotify import Notifier, ServiceHeartbeat
    from firmware_py.codec import Codec
    from firmware_py.config import ConfigError
    from firmware_py.loop import Firmware
    from tools.configtool import load
    from tools.replay import nmea_file_targets

    try:
        cfg = load(args.config)
        bus = BusConfig(interface=args.interface or cfg.bus.interface, channel=args.channel or cfg.bus.channel,
                        bitrate=cfg.bus.bitrate)
        codec = Codec.from_file(None, cfg.ids or None)
        # a file: NMEA target is written in place: never over a file the unit reads
        refuse_outputs(nmea_file_targets(cfg, args.nmea0183),
                       [args.config, cfg.calibration.state_file or None, cfg.nmea2000.address_file or None])
    except (ConfigError, BusConfigError, ValueError) as exc:
        log.error("configuration error: %s (exit %d)", exc, exitcodes.CONFIG)
        return exitcodes.CONFIG
    from tools.args import warn_if_alone_on_virtual
    warn_if_alone_on_virtual("shipatt run", bus.interface, log.warning)
    cal_path = cfg.calibration.state_file
    loaded = None
    if cal_path:
        from drivers.statefile import load_calibration
        loaded = load_calibration(cal_path).calibration    # a problem is logged there, once
    fw = Firmware(cfg, codec, calibration=loaded)
    stop = StopFlag()
    heartbeat = ServiceHeartbeat(Notifier())
    where = f"{bus.interface}:{bus.channel}"

    def open_port(receive_ids):
        def wait(msg, delay_s):
            heartbeat.waiting(f"waiting for {where}", extend_s=delay_s + 30.0)
        try:
            return open_with_retry(lambda: CanPort(bus, receive_ids=receive_ids), where, args.bus_wait,
                                   should_stop=lambda: stop.stop, on_wait=wait)
        except (BusConfigError, RuntimeError) as exc:   # bad bus configuration / netns guard
            raise _ConfigProblem(str(exc)) from None

    try:
        if args.selftest:
            from tools.selftest import run_selftest
            port = open_port(None)
            if port is None:
                return _stopped(heartbeat)
            with port:
                heartbeat.waiting("selftest", extend_s=30.0)
                for check in run_selftest(port, cfg):
                    log.log(logging.INFO if check.ok else logging.WARNING, "selftest %s", check.line())
        port = open_port(codec.inbound_ids())
    except _ConfigProblem as exc:
        log.error("configuration error: %s (exit %d)", exc, exitcodes.CONFIG)
        return exitcodes.CONFIG
    except TRANSIENT as exc:    # still not there after --bus-wait
        log.error("bus=%s cannot be opened: %s (exit %d)", where, exc, exitcodes.BUS)
        return exitcodes.BUS
    if port is None:
        return _stopped(heartbeat)

    saver = None
    if cal_path:
        from drivers.statefile import save_calibration

        def saver(cal):
            save_calibration(cal_path, cal, {"mode": fw.mode.name, "saved_unix_s": round(time.time(), 3),
                                             "warm_start": fw.warm_start})
    period_us = int(round(1e6 / cfg.rates.loop_hz))

    throttle = EventThrottle()

    def log_events(events):
        now = time.monotonic()
        for t_us, text in events:
            out = throttle.line(now, t_us, text)
            if out is not None:
                log.log(out[0], "%s", out[1])

    next_summary = [time.monotonic() + STATUS_LOG_INTERVAL_S]
    bus_watch = BusLostWatch()
    bus_lost = []

    def after_tick():
        now = time.monotonic()
        if bus_watch.lost(now, port.stats.rx, port.stats.rx_errors) and not bus_lost:
            bus_lost.append(now)
            stop.stop = True
            log.error("bus=%s lost: receive failing for %.0f s (rx_errors=%d); exit %d for a restart",
                      where, bus_watch.after_s, port.stats.rx_errors, exitcodes.BUS)
        heartbeat.tick(now, fw.mode.name, lambda: status_text(fw))
        if now >= next_summary[0]:
            next_summary[0] = now + STATUS_LOG_INTERVAL_S
            log.info("status %s imu_samples=%d master_sets=%d outputs=%d frame_errors=%d", status_text(fw),
                     fw.stats.imu_samples, fw.stats.master_sets, fw.stats.outputs,
                     sum(fw.stats.frame_errors.values()))

    try:
        outputs = _outputs(cfg, codec, args)
    except (ValueError, OSError) as exc:
        port.close()
        log.error("configuration error: %s (exit %d)", exc, exitcodes.CONFIG)
        return exitcodes.CONFIG
    log.info("start bus=%s loop_hz=%g filter=%s config=%s calibration=%s", where, cfg.rates.loop_hz,
             cfg.alignment.filter, args.config or "defaults", cal_path or "none")
    try:
        with port:
            stats = run_live(fw, port, period_us, stop, duration_s=args.duration, on_events=log_events,
                             save_calibration=saver, save_interval_s=cfg.calibration.save_interval_s,
                             outputs=outputs or None, after_tick=after_tick)
            heartbeat.stopping(f"stopping, {status_text(fw)}")
    finally:
        outputs.close()
    log_events(fw.drain_events())
    if outputs:
        log.info("outputs %s", outputs.summary())
    log.info("%s", final_line(fw, stats, port.stats, cal_path))
    return exitcodes.BUS if bus_lost else exitcodes.OK


class _ConfigProblem(Exception):
    pass


def _stopped(heartbeat) -> int:
    heartbeat.stopping("stopped while waiting for the bus")
    log.info("stopped while waiting for the bus")
    return exitcodes.OK


def _outputs(cfg, codec, args):
    """NMEA 0183 targets and the NMEA 2000 node (config plus command line); raises ValueError/OSError."""
    import can

    from drivers import outputs
    from drivers.bus import BusConfig, BusConfigError, CanPort
    from firmware_py.codec import Codec

    n2 = cfg.nmea2000
    interface = args.n2k_interface or n2.interface
    port = None
    if interface:
        channel = args.n2k_channel or n2.channel
        try:
            port = CanPort(BusConfig(interface=interface, channel=channel, bitrate=n2.bitrate))
        except (BusConfigError, can.CanError, OSError) as exc:
            raise ValueError(f"NMEA 2000 port {interface}:{channel}: {exc}") from None
    try:
        return outputs.build(cfg, lambda: Codec.from_file(None, cfg.ids or None), args.nmea0183, n2k_port=port)
    except BaseException:
        if port is not None:
            port.close()
        raise
