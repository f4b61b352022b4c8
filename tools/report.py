"""``shipatt report OUT.log [--truth TRUTH.npz] [--inbound IN.log] -o DIR``: sea-trial report.

Reads the unit's output log (every STERN_* and DIAG_* frame, candump -L), optionally the inbound
traffic it received (IMU and master sets) and, for a simulation, the truth (``truth.npz`` of
``shipatt sim``). Writes PNG plots, ``summary.json`` and ``summary.md`` into DIR.

Reading and analysis are :mod:`tools.logdata` (time bases are described there); this module
builds the summary (json, markdown) and holds the command.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from firmware_py.config import ThresholdsSection
from firmware_py.frames import Mode, Reject, SternStatus
from tools import evaluate
from tools.args import Parser, nonneg_float
# the data model lives in tools/logdata.py (shared with the plots and shipatt batch); these names
# are the report's reading steps
from tools.logdata import (TOO_CALM_LEFT, VAR_LEFT_STATES, Analysis, LogScan, analyse, load_truth,
                           master_data, mode_durations, first_time, interp_rows, output_data, read_scan,
                           scan_summary)

G = 9.80665
# pair -> (label, indices into VAR_LEFT_STATES, the attitude it trades off with)
OBS_PAIRS = {"tilt_vs_accel_bias": ("roll/pitch vs accelerometer bias", (0, 1), "roll/pitch"),
             "heading_vs_gyro_bias": ("heading vs gyro bias", (2,), "heading")}

# the unit's default limit (thresholds.max_master_age_drift_s); the log does not carry the configuration
_AGE_DRIFT_LIMIT_MS = 1e3 * ThresholdsSection.max_master_age_drift_s


def _final_vs_truth(a: Analysis) -> dict:
    """Last DIAG estimates against truth at the same time, in engineering units."""
    out, tr = a.out, a.truth
    if not len(out.diag_tov_us):
        return {}
    d = out.diag
    res: dict = {}
    units = {"gyro_bias": ("deg/h", math.degrees(1.0) * 3600.0), "accel_bias": ("mg", 1e3 / 9.80665),
             "lever_arm": ("m", 1.0), "mounting": ("deg", math.degrees(1.0))}
    t_last = out.diag_tov_us[-1:]
    for key, (unit, k) in units.items():
        est = d[key][-1] * k
        entry = {"unit": unit, "estimate": [float(v) for v in est]}
        if out.has_sigma:
            entry["sigma"] = [float(v) for v in out.diag_sigma[key][-1] * k]
        if tr is not None:
            if key == "lever_arm":
                ref = np.asarray(tr.lever_arm, dtype=float) * k
            elif key == "mounting":
                ref = interp_rows(t_last, tr.t_us, tr.relative_att)[0] * k
            else:
                ref = interp_rows(t_last, tr.t_us, getattr(tr, key))[0] * k
            entry["truth"] = [float(v) for v in ref]
            entry["error"] = [float(v) for v in est - ref]
        res[key] = entry
    return res


def _held_below(t: np.ndarray, v: np.ndarray, bound: float) -> float | None:
    """First time from which ``v`` stays at or below ``bound`` to the end (None: not at the end)."""
    bad = np.flatnonzero(v > bound)
    if len(bad) == 0:
        return float(t[0])
    return None if bad[-1] == len(v) - 1 else float(t[bad[-1] + 1])


def observability_summary(a: Analysis) -> dict:
    """Per pair of the DIAG_OBSERVABILITY states: the prior variance left over the run and the
    verdict; ``available`` false for a log without DIAG_SIGMA sets (older firmware)."""
    out = a.out
    if not out.has_sigma:
        return {"available": False, "reason": "the log has no DIAG_SIGMA frames (firmware before protocol "
                                              "v1.1), so the observability is not available"}
    t = (out.sigma_tov_us - out.t0_us) / 1e6
    left = out.var_left
    late = t >= a.converge_s
    short = not np.any(late)
    if short:
        late = t >= t[-1]
    k0 = int(np.argmax(late))
    sig = {k: out.diag_sigma[k][-1] for k in out.diag_sigma}
    res: dict = {"available": True, "threshold_left": TOO_CALM_LEFT, "log_shorter_than_convergence": short,
                 "pairs": {}}
    for key, (label, idx, att) in OBS_PAIRS.items():
        states = {VAR_LEFT_STATES[i]: {"at_convergence": float(left[k0, i]), "final": float(left[-1, i]),
                                       "max_after_convergence": float(left[late, i].max()),
                                       "min_after_convergence": float(left[late, i].min())} for i in idx}
        worst = left[:, list(idx)].max(axis=1)
        final = float(worst[-1])
        too_calm = final > TOO_CALM_LEFT
        entry = {"label": label, "states": states, "final_left": final, "too_calm": too_calm,
                 "separated_from_s": _held_below(t, worst, TOO_CALM_LEFT)}
        entry["verdict"] = _verdict(key, entry, sig, out)
        res["pairs"][key] = entry
    res["too_calm"] = [k for k, e in res["pairs"].items() if e["too_calm"]]
    return res


def _verdict(key: str, e: dict, sig: dict, out) -> str:
    pct = ", ".join(f"{n} {100 * s['final']:.1f} %" for n, s in e["states"].items())
    unit = np.degrees(out.sigma[-1]) if len(out.sigma) else None
    if key == "tilt_vs_accel_bias":
        bx, by = sig["accel_bias"][0], sig["accel_bias"][1]
        what = (f"an accelerometer bias of its sigma ({1e3 * bx / G:.2f} mg x, {1e3 * by / G:.2f} mg y) reads as a "
                f"roll error of {math.degrees(math.atan(bx / G)):.3f} deg and a pitch error of "
                f"{math.degrees(math.atan(by / G)):.3f} deg")
        own = "" if unit is None else f" (the unit's final 1 sigma: roll {unit[0]:.3f}, pitch {unit[1]:.3f} deg)"
    else:
        bz = math.degrees(sig["gyro_bias"][2]) * 3600.0
        what = (f"a gyro bias of its sigma ({bz:.1f} deg/h) turns the heading by {bz / 60.0:.3f} deg per minute "
                f"without a master heading")
        own = "" if unit is None else f" (the unit's final heading 1 sigma: {unit[2]:.3f} deg)"
    if e["too_calm"]:
        return (f"Too calm: the motion did not separate {e['label'].replace(' vs ', ' from the ')} "
                f"({pct} of the prior variance left at the end, more than {100 * TOO_CALM_LEFT:.0f} %). "
                f"The {e['label'].split(' vs ')[0]} error is then bounded only by the prior: {what}; the reported "
                f"sigma includes it{own}.")
    since = e["separated_from_s"]
    return (f"Separated: {pct} of the prior variance left at the end (at most {100 * TOO_CALM_LEFT:.0f} % "
            f"from {since:.0f} s on); {what}{own}.")


def build_summary(a: Analysis, inbound: LogScan | None, outbound: LogScan, plots: list[str]) -> dict:
    out = a.out
    t0 = out.t0_us
    s: dict = {"output_log": outbound.path, "inbound_log": inbound.path if inbound else None,
               "truth": a.truth is not None, "outputs": int(len(out.tov_us)),
               "duration_s": float((out.tov_us[-1] - t0) / 1e6) if len(out.tov_us) else 0.0,
               "converge_s": a.converge_s}
    durations = mode_durations(out.tov_us, out.mode)
    total = sum(durations.values()) or 1.0
    s["time_in_mode_s"] = durations
    s["time_in_mode_percent"] = {k: 100.0 * v / total for k, v in durations.items()}
    s["first_aligned_s"] = first_time(out.tov_us, t0, out.mode == int(Mode.ALIGNED))
    s["first_valid_s"] = first_time(out.tov_us, t0, out.valid)
    s["valid_fraction"] = float(out.valid.mean()) if len(out.valid) else 0.0
    late = out.tov_us >= t0 + a.converge_s * 1e6
    if a.sigma_at_out is not None and np.any(late & out.valid):
        sig = np.degrees(a.sigma_at_out[late & out.valid])
        s["unit_sigma_deg"] = {ax: {"mean": float(sig[:, i].mean()), "max": float(sig[:, i].max()),
                                    "final": float(np.degrees(out.sigma[-1, i]))}
                               for i, ax in enumerate(evaluate.AXES)}
    if a.accuracy is not None:
        acc = a.accuracy.to_dict()
        s["accuracy"] = acc
        s["pass_0p5_deg"] = bool(acc["passes_0p5_deg"])
        s["pass_0p1_deg"] = bool(acc["passes_0p1_deg"])
        if a.sigma_at_out is not None:
            s["within_3sigma_percent"] = evaluate.sigma_consistency(
                out.tov_us / 1e6, a.err, a.sigma_at_out, out.valid, converge_s=a.converge_s)
    s["observability"] = observability_summary(a)
    s["estimates"] = _final_vs_truth(a)
    d = out.diag
    if len(out.diag_tov_us):
        s["health"] = {"rejected_updates": int(d["rejected_updates"][-1]), "overruns": int(d["overruns"][-1]),
                       "late_ticks": int(d["late_ticks"][-1]), "max_loop_load_percent": float(100 * d["loop_load"].max()),
                       "max_tick_time_ms": float(1e3 * d["max_tick_time"].max()),
                       "time_delay_ms_final": float(1e3 * d["time_delay"][-1]),
                       # the master's age on arrival from its reference (firmware_py/master_age.py)
                       "master_age_drift_ms_max": float(1e3 * d["master_age_drift"][np.argmax(np.abs(d["master_age_drift"]))]),
                       "unit_frame_errors": {r.name: int(d[f"err_{r.name}"][-1]) for r in Reject},
                       "unit_lost_frames": int(d["lost_frames"][-1])}
        nis_late = out.diag_tov_us >= t0 + a.converge_s * 1e6
        if np.any(nis_late):
            s["health"]["nis_vel_mean"] = float(np.mean(d["nis_vel"][nis_late]))
            s["health"]["nis_att_mean"] = float(np.mean(d["nis_att"][nis_late]))
    flags = {}
    for f in SternStatus:
        on = (out.status & int(f)) != 0
        flags[f.name] = float(100.0 * on.mean()) if len(on) else 0.0
    s["status_percent"] = flags
    s["frames"] = {"outbound": scan_summary(outbound)}
    if inbound is not None:
        s["frames"]["inbound"] = scan_summary(inbound)
    elif outbound.sets["IMU"].log_us or outbound.master:     # one log of all traffic
        s["frames"] = {"all traffic": s["frames"]["outbound"]}
    s["plots"] = plots
    return s


def _fmt(v, spec: str = ".4f", none: str = "-") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return none
    return format(v, spec)


def _secs(v, spec: str = ".1f") -> str:
    return "never" if v is None else f"{format(v, spec)} s"


def summary_markdown(s: dict) -> str:
    """The summary as a document an engineer reads without the code."""
    L: list[str] = ["# shipatt sea-trial report", ""]
    L.append(f"Output log `{s['output_log']}`" + (f", inbound log `{s['inbound_log']}`" if s["inbound_log"] else "")
             + (", with simulated truth." if s["truth"] else ", no truth (accuracy against truth not available)."))
    L.append(f"{s['outputs']} attitude outputs over {s['duration_s']:.1f} s of ship time. Statistics "
             f"after convergence exclude the first {s['converge_s']:.0f} s and invalid outputs.")
    L.append("")
    if s["truth"] and s["accuracy"]["samples"] == 0:
        L += ["## Verdict", "", f"No valid output after the first {s['converge_s']:.0f} s: no verdict (the log is "
              "shorter than the convergence window, or the unit never gave a valid output).", ""]
    elif s["truth"]:
        acc = s["accuracy"]
        L += ["## Verdict", "",
              f"| bound | result | max error after convergence |", "|---|---|---|",
              f"| 0.5 deg (paper's requirement) | **{'PASS' if s['pass_0p5_deg'] else 'FAIL'}** | {acc['max_deg']:.4f} deg |",
              f"| 0.1 deg (antenna pointing) | **{'PASS' if s['pass_0p1_deg'] else 'FAIL'}** | {acc['max_deg']:.4f} deg |",
              "", "## Attitude error against truth (after convergence)", "",
              "| axis | RMS deg | max deg | mean deg | within unit's 3 sigma |", "|---|---|---|---|---|"]
        w3 = s.get("within_3sigma_percent") or {}
        for ax in evaluate.AXES:
            a = acc[ax]
            L.append(f"| {ax} | {a['rms_deg']:.4f} | {a['max_deg']:.4f} | {a['mean_deg']:+.4f} | "
                     f"{_fmt(w3.get(ax), '.1f')} % |")
        L += ["", f"Error stays below 0.5 deg from {_secs(acc['convergence_s_0p5'])}, "
                  f"below 0.1 deg from {_secs(acc['convergence_s_0p1'])} "
                  f"(since the first output). A consistent filter has about 99.7 % of its errors inside "
                  f"its own 3 sigma.", ""]
    L += ["## Modes", "",
          f"First valid output at {_secs(s['first_valid_s'], '.2f')}, mode ALIGNED first at "
          f"{_secs(s['first_aligned_s'], '.2f')}; {100 * s['valid_fraction']:.1f} % of outputs valid.", "",
          "| mode | time s | % |", "|---|---|---|"]
    for m, v in s["time_in_mode_s"].items():
        L.append(f"| {m} | {v:.1f} | {s['time_in_mode_percent'][m]:.1f} |")
    L += ["", "Status flags (percent of outputs with the flag set): " +
          ", ".join(f"{k} {v:.1f} %" for k, v in s["status_percent"].items() if v > 0) + ".", ""]
    if "unit_sigma_deg" in s:
        L += ["## The unit's own accuracy estimate (1 sigma, after convergence)", "",
              "| axis | mean deg | max deg | final deg |", "|---|---|---|---|"]
        for ax, v in s["unit_sigma_deg"].items():
            L.append(f"| {ax} | {v['mean']:.4f} | {v['max']:.4f} | {v['final']:.4f} |")
        L.append("")
    L += _observability_markdown(s["observability"])
    if s["estimates"]:
        L += ["## Final estimates (last DIAG set)", "",
              "| quantity | unit | estimate x, y, z | 1 sigma | truth | error |", "|---|---|---|---|---|---|"]
        for k, e in s["estimates"].items():
            est = ", ".join(f"{v:+.4g}" for v in e["estimate"])
            sg = ", ".join(f"{v:.3g}" for v in e["sigma"]) if "sigma" in e else "-"
            tru = ", ".join(f"{v:+.4g}" for v in e["truth"]) if "truth" in e else "-"
            err = ", ".join(f"{v:+.4g}" for v in e["error"]) if "error" in e else "-"
            L.append(f"| {k.replace('_', ' ')} | {e['unit']} | {est} | {sg} | {tru} | {err} |")
        L += ["", "Mounting is the stern body against the master body (roll, pitch, heading), including "
                  "flexure; the lever arm is in the master body frame (x right, y forward, z up).", ""]
    if "health" in s:
        h = s["health"]
        L += ["## Health", "",
              f"- rejected filter updates (innovation gate): {h['rejected_updates']}",
              f"- overruns {h['overruns']}, late ticks {h['late_ticks']}, max loop load "
              f"{h['max_loop_load_percent']:.1f} %, max tick time {h['max_tick_time_ms']:.1f} ms",
              f"- estimated master data delay (final): {h['time_delay_ms_final']:.2f} ms",
              f"- the master's age on arrival moved at most {h['master_age_drift_ms_max']:+.2f} ms from its "
              "reference" + ("" if abs(h["master_age_drift_ms_max"]) <= _AGE_DRIFT_LIMIT_MS else
                             f", beyond the default {_AGE_DRIFT_LIMIT_MS:g} ms: the bow and stern time bases part "
                             "(STATUS_TIME_INVALID; a master or IMU clock off the ship's GNSS/PPS time)")]
        if "nis_vel_mean" in h:
            L.append(f"- mean NIS after convergence: velocity {h['nis_vel_mean']:.2f}, attitude "
                     f"{h['nis_att_mean']:.2f} (3 expected for a consistent filter, 3 degrees of freedom each)")
        errs = ", ".join(f"{k} {v}" for k, v in h["unit_frame_errors"].items() if v) or "none"
        L += [f"- frame errors counted by the unit: {errs}; lost frames {h['unit_lost_frames']}", ""]
    L += ["## Frames", ""]
    for direction, fs in s["frames"].items():
        L += [f"### {direction} (`{fs['path']}`)", "",
              f"{fs['frames']} frames over {fs['duration_s']:.1f} s; failed E2E (CRC or alive counter): "
              f"{fs['e2e_failures']}, failed decoding (DLC or range): {fs['decode_failures']}"
              + (f"; rejected by reason: {fs['rejected_frames']}" if fs["rejected_frames"] else "")
              + (f"; ids not in the DBC: {fs['unknown_ids']}" if fs["unknown_ids"] else "")
              + (f"; error frames {fs['error_frames']}" if fs["error_frames"] else "") + ".", "",
              "| set | sets | rate Hz | max gap s | gaps > 3 periods | incomplete | lost frames | "
              "latency p50 / p99 / max ms |", "|---|---|---|---|---|---|---|---|"]
        for name, st in fs["sets"].items():
            lat = st["latency_ms"]
            lat_s = f"{lat['p50']:.2f} / {lat['p99']:.2f} / {lat['max']:.2f}" if lat else "-"
            L.append(f"| {name} | {st['sets']} | {st['rate_hz']:.2f} | {st['max_gap_s']:.3f} | "
                     f"{st['gaps_over_3_periods']} | {st['incomplete']} | {st['lost_frames']} | {lat_s} |")
        if fs.get("imu_flags"):
            L.append("")
            L.append("IMU flags in the inbound samples: " + ", ".join(f"{k} {v}" for k, v in fs["imu_flags"].items()))
        L.append("")
    L += ["Latency is log time minus time of validity (meaningful when the log clock is ship time).", "",
          "## Plots", ""]
    L += [f"- [{p}]({p})" for p in s["plots"]]
    return "\n".join(L) + "\n"


def _observability_markdown(o: dict) -> list[str]:
    L = ["## Observability", ""]
    if not o["available"]:
        return L + [f"Not available: {o['reason']}.", ""]
    L += [f"Fraction of each state's prior variance still left in the filter (DIAG_OBSERVABILITY; 100 % = "
          f"the motion taught the filter nothing about it). A pair is too calm when more than "
          f"{100 * o['threshold_left']:.0f} % is left at the end (its sigma not even halved)."
          + (" The log is shorter than the convergence window: the values after convergence are the last ones."
             if o["log_shorter_than_convergence"] else ""), "",
          "| pair | state | at convergence | at end | max / min after convergence | at most the bound from |",
          "|---|---|---|---|---|---|"]
    for e in o["pairs"].values():
        for n, st in e["states"].items():
            L.append(f"| {e['label']} | {n} | {100 * st['at_convergence']:.1f} % | {100 * st['final']:.1f} % | "
                     f"{100 * st['max_after_convergence']:.1f} / {100 * st['min_after_convergence']:.1f} % | "
                     f"{_secs(e['separated_from_s'], '.0f')} |")
    L.append("")
    L += [f"- **{e['label']}**: {e['verdict']}" for e in o["pairs"].values()]
    return L + [""]


# --------------------------------------------------------------------------- CLI

def make_report(out_log: str, outdir: str, truth: str | None = None, inbound: str | None = None,
                converge_s: float = 60.0, progress: bool | None = None, dbc: str | None = None,
                make_plots: bool = True, strict: bool = True) -> dict:
    """Read the logs, write plots (unless ``make_plots`` is false) and summaries into ``outdir``;
    returns the summary dict."""
    if make_plots:
        try:
            from tools import plots
        except ImportError as exc:      # matplotlib is the "plots" extra
            raise ValueError(f"plots need matplotlib ({exc}): pip install 'shipatt[plots]'") from None
    outdir_p = Path(outdir)
    tr = load_truth(truth) if truth else None      # fail before the (long) log reading
    outbound = read_scan(out_log, progress, dbc, strict)
    out = output_data(outbound)
    if len(out.tov_us) == 0:
        raise ValueError(f"{out_log}: no attitude outputs (STERN_OUTPUT sets) in the log")
    same = inbound is not None and Path(inbound).resolve() == Path(out_log).resolve()
    inbound_scan = None if (inbound is None or same) else read_scan(inbound, progress, dbc, strict)
    # a log of all traffic holds the master sets too: use them without --inbound
    source = inbound_scan if inbound_scan is not None else outbound
    master = master_data(source) if source.master else None
    from drivers.outfiles import OutputFiles
    a = analyse(out, master, tr, converge_s)
    with OutputFiles(inputs=[out_log, truth, inbound, dbc]) as outs:
        written = (plots.all_plots(a, outbound, inbound_scan, outdir_p, progress=progress, place=outs.path)
                   if make_plots else [])
        names = [p.name for p in written]
        s = build_summary(a, inbound_scan, outbound, names)
        outs.path(outdir_p / "summary.json").write_text(json.dumps(s, indent=2, default=_json_default) + "\n")
        outs.path(outdir_p / "summary.md").write_text(summary_markdown(s))
    return s


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    raise TypeError(type(o))


def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="shipatt report", description=__doc__)
    ap.add_argument("output_log", help="the unit's output log (candump -L), e.g. from shipatt replay")
    ap.add_argument("--truth", help="truth.npz or truth.csv of shipatt sim (enables errors against truth; default: none)")
    ap.add_argument("--inbound", help="inbound log (IMU and master traffic) for the master's attitude and frame "
                    "statistics; not needed when OUTPUT_LOG holds all traffic")
    ap.add_argument("-o", "--output", required=True, help="directory for plots, summary.json, summary.md")
    ap.add_argument("--converge", type=nonneg_float, default=60.0, help="seconds excluded from the statistics (default 60)")
    ap.add_argument("--dbc", default=None, help="DBC file (default: protocol v1)")
    ap.add_argument("--progress", action="store_true", default=None, help="force the progress bars (default: only on a terminal)")
    from drivers.candump import add_strict_option
    add_strict_option(ap)
    args = ap.parse_args(argv)

    for label, p in (("output log", args.output_log), ("inbound log", args.inbound), ("truth", args.truth)):
        if p is not None and not Path(p).is_file():
            print(f"shipatt report: {label} {p}: no such file", file=sys.stderr)
            return 2
    try:
        s = make_report(args.output_log, args.output, args.truth, args.inbound, args.converge, args.progress, args.dbc,
                        strict=args.strict)
    except (ValueError, OSError) as exc:
        print(f"shipatt report: {exc}", file=sys.stderr)
        return 2
    if "accuracy" in s and s["accuracy"]["samples"] == 0:
        print(f"no valid outputs after the convergence window ({args.converge:.0f} s): no accuracy verdict "
              f"(a shorter --converge?)")
    elif "accuracy" in s:
        acc = s["accuracy"]
        print(f"max error after {args.converge:.0f} s: {acc['max_deg']:.4f} deg "
              f"(RMS roll {acc['roll']['rms_deg']:.4f}, pitch {acc['pitch']['rms_deg']:.4f}, heading "
              f"{acc['heading']['rms_deg']:.4f} deg); 0.5 deg {'PASS' if s['pass_0p5_deg'] else 'FAIL'}, "
              f"0.1 deg {'PASS' if s['pass_0p1_deg'] else 'FAIL'}")
    for e in s["observability"].get("pairs", {}).values():
        if e["too_calm"]:
            print(f"observability: {e['label']}: too calm ({100 * e['final_left']:.0f} % of the prior variance left)")
    print("time in mode: " + (", ".join(f"{k} {v:.1f} s" for k, v in s["time_in_mode_s"].items() if v) or "-"))
    print(f"report in {args.output}: summary.md, summary.json, {', '.join(s['plots'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
