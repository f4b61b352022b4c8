"""``shipatt run``: the firmware on a live bus until SIGINT/SIGTERM, then a clean shutdown."""
from __future__ import annotations

import argparse
import sys
import time
from tools.args import Parser, bus_options, warn_if_alone_on_virtual


def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="shipatt run", description=__doc__)
    bus_options(ap, default_from_config=True)
    ap.add_argument("--config", help="firmware TOML configuration (default: the built-in one, see shipatt config)")
    ap.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: run until Ctrl-C or SIGTERM)")
    ap.add_argument("--quiet", action="store_true", help="no status line every 10 s")
    args = ap.parse_args(argv)

    import cantools

    import dbc
    from drivers.bus import BusConfig, CanPort
    from drivers.firmware_host import StopFlag, run_live
    from firmware_py.codec import Codec
    from firmware_py.config import ConfigError
    from firmware_py.loop import Firmware
    from tools.configtool import load

    try:
        cfg = load(args.config)
    except ConfigError as exc:
        print(f"shipatt run: {exc}", file=sys.stderr)
        return 2
    bus = BusConfig(interface=args.interface or cfg.bus.interface, channel=args.channel or cfg.bus.channel,
                    bitrate=cfg.bus.bitrate)
    codec = Codec(cantools.database.load_file(dbc.path()), cfg.ids or None)
    cal_path = cfg.calibration.state_file
    loaded = None
    if cal_path:
        from drivers.statefile import load_calibration
        res = load_calibration(cal_path)
        if res.warning:
            print(f"shipatt run: warning: {res.warning}", file=sys.stderr, flush=True)
        loaded = res.calibration
    fw = Firmware(cfg, codec, calibration=loaded)
    stop = StopFlag()
    saver = None
    if cal_path:
        from drivers.statefile import save_calibration

        def saver(cal):
            save_calibration(cal_path, cal, {"mode": fw.mode.name, "saved_unix_s": round(time.time(), 3),
                                             "warm_start": fw.warm_start})
    period_us = int(round(1e6 / cfg.rates.loop_hz))

    def log_events(events):
        for t_us, text in events:
            print(f"{time.strftime('%H:%M:%S')} t={t_us / 1e6:.3f} {text}", file=sys.stderr, flush=True)

    warn_if_alone_on_virtual("shipatt run", bus.interface)
    with CanPort(bus, receive_ids=codec.inbound_ids()) as port:
        print(f"shipatt run: {bus.interface}:{bus.channel}, loop {cfg.rates.loop_hz:.0f} Hz, "
              f"filter {cfg.alignment.filter}; Ctrl-C to stop", file=sys.stderr, flush=True)
        stats = run_live(fw, port, period_us, stop, duration_s=args.duration, on_events=log_events,
                         save_calibration=saver, save_interval_s=cfg.calibration.save_interval_s)
    log_events(fw.drain_events())
    print(f"shipatt run: stopped after {stats.ticks} ticks; {fw.stats.imu_samples} IMU samples, "
          f"{fw.stats.master_sets} master sets, {fw.stats.outputs} outputs, overruns {stats.overruns}, "
          f"late ticks {stats.late_ticks}; final mode {fw.mode.name}; frame errors "
          f"{ {k.name: v for k, v in fw.stats.frame_errors.items() if v} or 'none'}; port {port.stats}"
          + (f"; calibration {'saved to ' + cal_path if fw.calibration() else 'not saved (nothing learned)'}"
             if cal_path else ""),
          file=sys.stderr, flush=True)
    return 0
