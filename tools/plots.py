"""Report figures for ``shipatt report`` (matplotlib, headless Agg backend).

Every figure takes the :class:`tools.logdata.Analysis` and log scans, writes one PNG and
returns its path. Times on the x axes are seconds since the first attitude output (ship time, from
the outputs' time of validity) unless labelled as log time.
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from firmware_py.codec import SETS  # noqa: E402
from firmware_py.frames import Mode, Reject, SternStatus  # noqa: E402
from tools.logdata import TOO_CALM_LEFT, VAR_LEFT_STATES  # noqa: E402

if TYPE_CHECKING:
    from tools.logdata import Analysis, LogScan

DEG = 180.0 / math.pi
AXES = ("roll", "pitch", "heading")
XYZ = ("x (right)", "y (forward)", "z (up)")
DPI = 100
MAX_POINTS = 40000          # per line; more points do not show at this resolution
C_OUT, C_MASTER, C_TRUTH, C_SIGMA, C_REJ = "tab:blue", "tab:orange", "k", "tab:red", "tab:red"
NIS_DOF = 3                 # velocity and attitude groups have 3 components each
GATE_PROB = 0.9999          # the filter's chi-square gate probability (AlignmentConfig.gate_prob default)


def _stride(n: int, max_points: int = MAX_POINTS) -> slice:
    return slice(None, None, max(1, math.ceil(n / max_points)))


def _t(a: "Analysis", tov_us) -> np.ndarray:
    return (np.asarray(tov_us, dtype=np.int64) - a.out.t0_us) / 1e6


def _heading_deg(h_rad: np.ndarray, ref_rad: float) -> np.ndarray:
    """Heading in degrees, continuous around ``ref`` (no jumps at 0/360)."""
    return (ref_rad + (np.asarray(h_rad) - ref_rad + math.pi) % (2 * math.pi) - math.pi) * DEG


def _euler_deg(att: np.ndarray, ref_heading: float) -> list[np.ndarray]:
    return [att[:, 0] * DEG, att[:, 1] * DEG, _heading_deg(att[:, 2], ref_heading)]


def _wrap_deg(x: np.ndarray) -> np.ndarray:
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def _finish(fig, path: Path, title: str) -> Path:
    fig.suptitle(title, fontsize=12)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _legend(ax, **kw) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(fontsize=8, loc=kw.pop("loc", "upper right"), framealpha=0.85, **kw)


def _converge_line(ax, a: "Analysis", label: bool = False) -> None:
    ax.axvline(a.converge_s, color="tab:green", lw=0.8, ls="-.",
               label=f"convergence window ({a.converge_s:.0f} s)" if label else None)


def _mode_spans(a: "Analysis", mode: Mode) -> list[tuple[float, float]]:
    """(start, end) seconds of the runs of outputs in ``mode``."""
    t = _t(a, a.out.tov_us)
    on = a.out.mode == int(mode)
    edges = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    return [(float(t[i]), float(t[min(j, len(t) - 1)])) for i, j in zip(starts, ends)]


def _shade_coasting(axes, a: "Analysis") -> None:
    spans = _mode_spans(a, Mode.COASTING)
    for k, ax in enumerate(axes):
        for n, (t0, t1) in enumerate(spans):
            ax.axvspan(t0, t1, color="0.85", zorder=0,
                       label="COASTING (no master updates)" if (k == 0 and n == 0) else None)


# --------------------------------------------------------------------------- attitude

def plot_attitude(a: "Analysis", path: Path) -> Path:
    """Corrected stern attitude against the master's (and the truth), and their differences."""
    out = a.out
    t = _t(a, out.tov_us)
    s = _stride(len(t))
    valid = out.valid
    ref_h = float(out.att[valid][0, 2]) if np.any(valid) else float(out.att[0, 2])
    o = _euler_deg(np.where(valid[:, None], out.att, np.nan), ref_h)
    fig, axes = plt.subplots(3, 2, figsize=(14, 9), sharex=True)
    m = tr = None
    if a.master_at_out is not None:
        m = _euler_deg(a.master_at_out, ref_h)
    if a.truth_at_out is not None:
        tr = _euler_deg(a.truth_at_out, ref_h)
    for i, name in enumerate(AXES):
        ax = axes[i, 0]
        if m is not None:
            ax.plot(t[s], m[i][s], color=C_MASTER, lw=0.7, label="master (bow)")
        if tr is not None:
            ax.plot(t[s], tr[i][s], color=C_TRUTH, lw=0.9, ls="--", label="stern truth")
        ax.plot(t[s], o[i][s], color=C_OUT, lw=0.7, label="unit output (stern)")
        wrapped = i == 2 and np.nanmax(np.abs(o[i] - 180.0)) > 180.0
        ax.set_ylabel(f"{name} (deg" + (", continuous across north)" if wrapped else ")"))
        ax.grid(alpha=0.3)
        ax = axes[i, 1]
        if m is not None:
            ax.plot(t[s], _wrap_deg(o[i] - m[i])[s], color=C_OUT, lw=0.7, label="unit output - master")
            if tr is not None:
                ax.plot(t[s], _wrap_deg(tr[i] - m[i])[s], color=C_TRUTH, lw=0.9, ls="--", label="truth - master")
            ax.set_ylabel(f"{name} stern - bow (deg)")
        elif tr is not None:
            ax.plot(t[s], _wrap_deg(o[i] - tr[i])[s], color=C_OUT, lw=0.7, label="unit output - truth")
            ax.set_ylabel(f"{name} output - truth (deg)")
        else:
            ax.text(0.5, 0.5, "no master (--inbound) or truth given", ha="center", va="center",
                    transform=ax.transAxes)
            ax.set_yticks([])
        ax.grid(alpha=0.3)
        if i == 0:
            _legend(axes[0, 0])
            _legend(axes[0, 1])
    # the difference column: ignore the initial transient for the y range
    late = t >= min(a.converge_s, t[-1] / 2)
    for i in range(3):
        ax = axes[i, 1]
        ys = [line.get_ydata() for line in ax.get_lines()]
        if ys:
            tl = ax.get_lines()[0].get_xdata()
            vals = np.concatenate([np.asarray(y)[np.asarray(tl) >= t[late][0]] for y in ys]) if np.any(late) else None
            if vals is not None and np.any(np.isfinite(vals)):
                lo, hi = np.nanmin(vals), np.nanmax(vals)
                pad = max(0.1 * (hi - lo), 0.02)
                ax.set_ylim(lo - pad, hi + pad)
    for ax in axes[-1]:
        ax.set_xlabel("time since first output (s)")
    axes[0, 1].set_title("stern - bow: mounting + flexure as Euler differences (y range after the transient)",
                         fontsize=9)
    axes[0, 0].set_title("attitude (invalid outputs not drawn)", fontsize=9)
    return _finish(fig, path, "Corrected stern attitude")


def plot_attitude_error(a: "Analysis", path: Path) -> Path:
    """Error per axis against truth with the unit's own +-3 sigma: whole run (log scale) and after convergence."""
    out = a.out
    t = _t(a, out.tov_us)
    ta = _t(a, out.acc_tov_us)
    sig = out.sigma * DEG
    fig, axes = plt.subplots(3, 2, figsize=(14, 9), sharex="col")
    _shade_coasting(axes[:, 1], a)
    late = t >= a.converge_s
    lata = ta >= a.converge_s
    for i, name in enumerate(AXES):
        ax_log, ax_lin = axes[i, 0], axes[i, 1]
        if a.err is not None:
            e = np.where(out.valid, a.err[:, i] * DEG, np.nan)
            s = _stride(len(t))
            ax_log.semilogy(t[s], np.abs(e[s]), color=C_OUT, lw=0.6, label="|error|")
            ls = _stride(int(late.sum()))
            ax_lin.plot(t[late][ls], e[late][ls], color=C_OUT, lw=0.6, label="error (output - truth)")
        if len(ta):
            ax_log.semilogy(ta, 3 * sig[:, i], color=C_SIGMA, lw=0.9, ls="--", label="unit's 3 sigma")
            ax_lin.plot(ta[lata], 3 * sig[lata, i], color=C_SIGMA, lw=0.9, ls="--", label="unit's +-3 sigma")
            ax_lin.plot(ta[lata], -3 * sig[lata, i], color=C_SIGMA, lw=0.9, ls="--")
        for b, st in ((0.5, ":"), (0.1, "-.")):
            ax_log.axhline(b, color="0.4", lw=0.7, ls=st, label=f"{b} deg" if i == 0 else None)
        _converge_line(ax_log, a, label=(i == 0))
        ax_log.set_ylim(1e-3, None)     # dips to zero (sign changes) say nothing; keep the decades that matter
        what = "error" if a.err is not None else "3 sigma"
        ax_log.set_ylabel(f"|{name} {what}| (deg)")
        ax_lin.set_ylabel(f"{name} {what} (deg)")
        # linear panel: fit the post-convergence errors and envelope
        vals = []
        if a.err is not None and np.any(late & out.valid):
            vals.append(np.abs(a.err[late & out.valid, i] * DEG))
        if np.any(lata):
            vals.append(3 * sig[lata, i])
        if vals:
            lim = 1.4 * max(float(np.nanmax(v)) for v in vals if len(v))     # headroom for the legend
            ax_lin.set_ylim(-lim, lim)
        if a.err is None:
            ax_lin.set_title("no truth given: the unit's envelope only", fontsize=9)
        for ax in (ax_log, ax_lin):
            ax.grid(alpha=0.3)
        if i == 0:
            _legend(ax_log, ncol=2)
            _legend(ax_lin, ncol=3, loc="upper center")
    if np.any(late):
        axes[0, 1].set_xlim(a.converge_s, float(t[-1]))     # the shading must not widen it
    else:
        for ax in axes[:, 1]:
            ax.cla()
            ax.text(0.5, 0.5, f"no outputs after t = {a.converge_s:.0f} s (log shorter than --converge)",
                    ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks([])
            ax.set_yticks([])
    axes[-1, 0].set_xlabel("time since first output (s)")
    axes[-1, 1].set_xlabel("time since first output (s)")
    axes[0, 0].set_title("whole run, log scale", fontsize=9)
    if a.err is not None:
        axes[0, 1].set_title(f"after convergence (t >= {a.converge_s:.0f} s)", fontsize=9)
    title = ("Stern attitude error against truth, with the unit's own 3-sigma envelope" if a.err is not None
             else "The unit's own 3-sigma attitude accuracy (no truth given)")
    return _finish(fig, path, title)


# --------------------------------------------------------------------------- estimates

SIGMA_BAND = 3              # estimates.png: the band is the estimate +- this many of the unit's sigmas
ESTIMATE_ROWS = (("gyro_bias", "gyro bias (deg/h)", DEG * 3600.0),
                 ("accel_bias", "accel bias (mg)", 1e3 / 9.80665),
                 ("lever_arm", "lever arm (m)", 1.0),
                 ("mounting", "mounting (deg)", DEG))
MIN_PAD = {"gyro_bias": 2.0, "accel_bias": 0.05, "lever_arm": 0.02, "mounting": 0.005}


def plot_estimates(a: "Analysis", path: Path) -> Path:
    """Gyro and accelerometer biases, lever arm and mounting: the unit's estimate with its +-3 sigma
    band (DIAG_SIGMA, protocol v1.1) against truth; a last row with the prior variance left."""
    out, tr = a.out, a.truth
    t = _t(a, out.diag_tov_us)
    fig, axes = plt.subplots(5 if out.has_sigma else 4, 3, figsize=(14, 13.5 if out.has_sigma else 11),
                             sharex=True)
    tt = _t(a, tr.t_us) if tr is not None else None
    ts = _stride(len(tt)) if tt is not None else None
    late = t >= min(a.converge_s / 2, t[-1] / 2) if len(t) else None
    for r, (key, label, k) in enumerate(ESTIMATE_ROWS):
        est = out.diag[key] * k
        sig = out.sigma_at_diag(key)
        sig = sig * k if sig is not None else None
        for c in range(3):
            ax = axes[r, c]
            ax.plot(t, est[:, c], color=C_OUT, lw=1.0, marker=".", ms=2, label="unit estimate")
            vals = [est[late, c]] if late is not None and np.any(late) else []
            if sig is not None:
                lo_b, hi_b = est[:, c] - SIGMA_BAND * sig[:, c], est[:, c] + SIGMA_BAND * sig[:, c]
                ax.fill_between(t, lo_b, hi_b, color=C_OUT, alpha=0.18, lw=0,
                                label=f"unit's +-{SIGMA_BAND} sigma (DIAG_SIGMA)")
                if vals:
                    vals += [lo_b[late], hi_b[late]]
            if tr is not None:
                if key == "lever_arm":
                    ref = float(tr.lever_arm[c]) * k
                    ax.axhline(ref, color=C_TRUTH, lw=0.9, ls="--", label="truth")
                    truth_late = np.array([ref])
                else:
                    src = tr.relative_att if key == "mounting" else getattr(tr, key)
                    ax.plot(tt[ts], src[ts, c] * k, color=C_TRUTH, lw=0.9, ls="--", label="truth")
                    truth_late = src[tt >= t[late][0], c] * k if vals else None
                if vals:
                    vals.append(truth_late)
            comp = ("roll", "pitch", "heading")[c] if key == "mounting" else XYZ[c]
            ax.set_title(f"{label.split(' (')[0]} {comp}", fontsize=9)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            # y range after the initial transient (estimate, band, truth), so the converged agreement is visible
            if vals:
                v = np.concatenate(vals)
                v = v[np.isfinite(v)]
                lo, hi = float(np.min(v)), float(np.max(v))
                pad = max(0.15 * (hi - lo), 1e-3 * max(abs(lo), abs(hi)), MIN_PAD[key])
                ax.set_ylim(lo - pad, hi + pad)
            if r == 0 and c == 0:
                _legend(ax)
    if out.has_sigma:
        ts_ = _t(a, out.sigma_tov_us)
        pairs = ("roll against it", "pitch against it", "heading against it")
        for c, name in enumerate(VAR_LEFT_STATES):
            ax = axes[4, c]
            ax.semilogy(ts_, np.maximum(100 * out.var_left[:, c], 0.01), color=C_OUT, lw=1.0, marker=".", ms=2,
                        label="prior variance left")
            ax.axhline(100 * TOO_CALM_LEFT, color=C_SIGMA, lw=0.9, ls="--",
                       label=f"too calm above {100 * TOO_CALM_LEFT:.0f} % (report)")
            ax.set_ylim(0.01, 200)          # the wire LSB is 0.05 %: 0 is drawn at the floor
            ax.set_title(f"observability of {name} ({pairs[c]})", fontsize=9)
            ax.set_ylabel("P / P_prior (%)")
            ax.grid(alpha=0.3)
            if c == 0:
                _legend(ax, loc="lower left")
    for ax in axes[-1]:
        ax.set_xlabel("time since first output (s)")
    note = "" if tr is not None else " (no truth given)"
    band = (f"band: +-{SIGMA_BAND} sigma" if out.has_sigma
            else "no sigma in the log (DIAG_SIGMA, protocol v1.1)")
    return _finish(fig, path, "Estimated sensor errors, lever arm and mounting (+ flexure) against truth" + note +
                   f"; {band}; y range after the initial transient")


# --------------------------------------------------------------------------- innovations

def plot_innovations(a: "Analysis", path: Path) -> Path:
    """NIS of the velocity and attitude updates, the adaptive R ratio, rejected updates."""
    from scipy.stats import chi2
    out = a.out
    d = out.diag
    t = _t(a, out.diag_tov_us)
    gate = float(chi2.ppf(GATE_PROB, NIS_DOF))
    rej = d["rejected_updates"]
    new_rej = np.nonzero(np.diff(rej) > 0)[0] + 1 if len(rej) > 1 else np.array([], dtype=int)
    to = _t(a, out.tov_us)
    flag = (out.status & int(SternStatus.UPDATE_REJECTED)) != 0
    fig, axes = plt.subplots(4, 1, figsize=(12, 11), sharex=True)
    _shade_coasting(axes, a)
    for ax, key, label in ((axes[0], "nis_vel", "velocity NIS"), (axes[1], "nis_att", "attitude NIS")):
        v = np.where(d[key] > 0, d[key], np.nan)      # 0 before the first update
        ax.semilogy(t, v, color=C_OUT, lw=0.8, marker=".", ms=3, label=f"{label} (last update of each second)")
        ax.axhline(NIS_DOF, color="tab:green", lw=0.8, ls="--", label=f"expected mean ({NIS_DOF})")
        ax.axhline(gate, color=C_REJ, lw=0.8, ls=":", label=f"gate, chi-square {100 * GATE_PROB:g} % ({gate:.1f})")
        ax.set_ylabel(f"{label} (-)")
        finite = v[np.isfinite(v)]
        if len(finite):     # decades above the data and the gate for the legend
            ax.set_ylim(max(float(finite.min()) / 2, 1e-3), max(float(finite.max()), gate) * 30)
        ax.grid(alpha=0.3)
        _legend(ax, ncol=3, loc="upper right")
    ax = axes[2]
    ax.plot(t, 10 * np.log10(np.maximum(d["r_ratio_vel"], 1e-12)), color=C_OUT, lw=0.9, label="velocity R / configured R")
    ax.plot(t, 10 * np.log10(np.maximum(d["r_ratio_att"], 1e-12)), color=C_MASTER, lw=0.9, label="attitude R / configured R")
    ax.axhline(0.0, color="0.4", lw=0.6)
    ax.set_ylabel("adaptive R ratio (dB)")
    ax.grid(alpha=0.3)
    _legend(ax)
    ax = axes[3]
    ax.step(t, rej, where="post", color=C_REJ, lw=1.0, label="rejected updates (cumulative)")
    if np.any(flag):
        ax.plot(to[flag], np.zeros(int(flag.sum())), "|", color="tab:purple", ms=8,
                label="outputs with STATUS_UPDATE_REJECTED")
    ax.set_ylabel("rejected updates (count)")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylim(bottom=-0.5, top=max(1.0, float(rej.max()) * 1.15) if len(rej) else 1.0)
    ax.grid(alpha=0.3)
    _legend(ax, loc="upper left")
    for i in new_rej:
        for ax in axes:
            ax.axvline(t[i], color=C_REJ, lw=0.6, alpha=0.5)
    axes[-1].set_xlabel("time since first output (s)")
    title = "Innovations (NIS) and adaptive measurement noise"
    if len(new_rej):
        title += "; red lines: seconds with rejected updates"
    return _finish(fig, path, title)


# --------------------------------------------------------------------------- modes

def plot_modes(a: "Analysis", path: Path) -> Path:
    """Mode timeline and status flags."""
    out = a.out
    t = _t(a, out.tov_us)
    fig, (ax_m, ax_f) = plt.subplots(2, 1, figsize=(12, 7), sharex=True, gridspec_kw={"height_ratios": [1, 1.6]})
    ax_m.step(t, out.mode, where="post", color=C_OUT, lw=1.2)
    ax_m.set_yticks([int(m) for m in Mode])
    ax_m.set_yticklabels([m.name for m in Mode])
    ax_m.set_ylim(-0.5, len(Mode) - 0.5)
    ax_m.set_ylabel("mode")
    ax_m.grid(alpha=0.3)
    flags = list(SternStatus) + ["ATT_VALID"]
    dt = np.append(np.diff(t), np.median(np.diff(t)) if len(t) > 1 else 0.01)
    for row, f in enumerate(flags):
        on = out.valid if f == "ATT_VALID" else (out.status & int(f)) != 0
        edges = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
        starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
        spans = [(t[s], t[e - 1] + dt[e - 1] - t[s]) for s, e in zip(starts, ends)]
        color = "tab:green" if f in (SternStatus.ALIGNED, SternStatus.MASTER_OK, SternStatus.IMU_OK, "ATT_VALID") \
            else "tab:red"
        ax_f.broken_barh(spans, (row - 0.4, 0.8), color=color)
    ax_f.set_yticks(range(len(flags)))
    ax_f.set_yticklabels([f if isinstance(f, str) else f"STATUS_{f.name}" for f in flags], fontsize=8)
    ax_f.set_ylim(-0.6, len(flags) - 0.4)
    ax_f.invert_yaxis()
    ax_f.set_xlabel("time since first output (s)")
    ax_f.set_ylabel("flag set")
    ax_f.grid(alpha=0.3, axis="x")
    return _finish(fig, path, "Mode timeline and status flags (green: good when set, red: problem when set)")


# --------------------------------------------------------------------------- frames

def _set_rows(scan: "LogScan") -> list[str]:
    return [s for s in SETS if len(scan.sets[s].log_us)]


def plot_frames(a: "Analysis", scans: dict[str, "LogScan"], path: Path) -> Path:
    """Per data set: rate over time, gaps, latency (log time - TOV), rejected frames over time."""
    fig, axes = plt.subplots(2, 2, figsize=(14, 9))
    ax_rate, ax_gap, ax_lat, ax_rej = axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]
    t0 = min(s.first_us for s in scans.values() if s.first_us is not None)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    k = 0
    lat_all = []
    for direction, scan in scans.items():
        ls = "--" if direction == "outbound" else "-"
        for name in _set_rows(scan):
            c = colors[k % len(colors)]
            k += 1
            log = np.frombuffer(scan.sets[name].log_us, dtype=np.int64)
            tl = (log - t0) / 1e6
            if len(tl) > 1:
                bins = np.arange(math.floor(tl[0]), math.floor(tl[-1]) + 1.0, 1.0)   # whole seconds only
                if len(bins) > 1:
                    h, e = np.histogram(tl, bins)
                    ax_rate.step(e[:-1], h, where="post", color=c, lw=1.0, ls=ls, label=f"{name} ({direction})")
                gaps = np.diff(log) / 1e3
                ax_gap.hist(gaps, bins=np.logspace(np.log10(max(gaps.min(), 1e-3) * 0.8),
                                                   np.log10(gaps.max() * 1.25 + 1e-3), 60),
                            histtype="step", color=c, lw=1.0, ls=ls, label=f"{name} (max {gaps.max():.1f} ms)")
            tov = scan.sets[name].tov_us
            if len(tov):
                lat_all.append((name, c, ls, (log - np.frombuffer(tov, dtype=np.int64)) / 1e3))
        rej = scan.rejections
        if rej:
            by_reason: dict[str, list[float]] = {}
            for tr_us, reason, _ in rej:
                by_reason.setdefault(reason, []).append((tr_us - t0) / 1e6)
            for reason, ts in by_reason.items():
                ax_rej.step(ts, np.arange(1, len(ts) + 1), where="post", lw=1.0,
                            label=f"{direction} {reason} (decoded here)")
    if lat_all:
        lo = min(float(x.min()) for *_, x in lat_all)
        hi = max(float(x.max()) for *_, x in lat_all)
        log_x = lo > 0 and hi / lo > 5     # clocks agree: latencies positive, spread over decades
        if log_x:
            bins = np.logspace(np.log10(lo * 0.9), np.log10(hi * 1.1), 80)
            ax_lat.set_xscale("log")
        else:
            bins = np.linspace(lo, hi + 1e-3, 80)
        for name, c, ls, lat in lat_all:
            ax_lat.hist(lat, bins=bins, histtype="step", color=c, lw=1.0, ls=ls,
                        label=f"{name} (median {np.median(lat):.2f} ms)")
    d = a.out.diag
    td = (a.out.log_us[0] - t0) / 1e6 if len(a.out.log_us) else 0.0
    dl = None
    if len(a.out.diag_tov_us):
        # DIAG counters as the unit counted them, placed at their log time via the outputs
        dl = td + _t(a, a.out.diag_tov_us)
        for r in Reject:
            v = d[f"err_{r.name}"]
            if v.max() > 0:
                ax_rej.step(dl, v, where="post", lw=1.0, ls="--", label=f"unit's {r.name} counter")
        if d["lost_frames"].max() > 0:
            ax_rej.step(dl, d["lost_frames"], where="post", lw=1.0, ls="--", label="unit's lost frames")
    ax_rate.set_xlabel("log time since first frame (s)")
    ax_rate.set_ylabel("sets per 1-s bin (1/s)")
    ax_rate.set_yscale("symlog", linthresh=1.0)     # empty seconds (dropouts) stay visible at 0
    ax_rate.set_ylim(bottom=0)
    ax_rate.set_title("data-set rate", fontsize=9)
    ax_gap.set_xscale("log")
    ax_gap.set_yscale("log")
    ax_gap.set_xlabel("gap between consecutive sets (ms)")
    ax_gap.set_ylabel("count")
    ax_gap.set_title("gaps (log time)", fontsize=9)
    ax_lat.set_xlabel("latency: log time - time of validity (ms)")
    ax_lat.set_ylabel("count")
    ax_lat.set_yscale("log")
    ax_lat.set_title("latency of the sets with a time of validity", fontsize=9)
    ax_rej.set_xlabel("log time since first frame (s)")
    ax_rej.set_ylabel("rejected frames (cumulative count)")
    ax_rej.set_title("frame errors", fontsize=9)
    if ax_rej.get_lines():
        ax_rej.set_yscale("symlog", linthresh=10.0)     # a few CRC errors next to thousands of lost sets
        ax_rej.set_ylim(bottom=0)
    else:
        ax_rej.text(0.5, 0.5, "no rejected frames, no frame errors counted by the unit", ha="center",
                    va="center", transform=ax_rej.transAxes)
        ax_rej.set_ylim(0, 1)
        if dl is not None and len(dl):
            ax_rej.set_xlim(0, max(float(dl[-1]), 1.0))
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        _legend(ax, loc="best")
    return _finish(fig, path, "Frame statistics (" + " and ".join(f"{k}: {Path(s.path).name}" for k, s in scans.items()) + ")")


def plot_health(a: "Analysis", path: Path) -> Path:
    """The unit's loop health and estimated master data delay (DIAG_HEALTH)."""
    out = a.out
    d = out.diag
    t = _t(a, out.diag_tov_us)
    fig, axes = plt.subplots(2, 2, figsize=(13, 7.5), sharex=True)
    ax = axes[0, 0]
    ax.step(t, d["overruns"], where="post", lw=2.0, label="overruns")
    ax.step(t, d["late_ticks"], where="post", lw=1.0, ls="--", label="late ticks")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("count (cumulative)")
    ax.set_ylim(bottom=-0.5, top=max(1.0, float(max(d["overruns"].max(), d["late_ticks"].max())) * 1.15))
    _legend(ax, loc="upper left")
    ax = axes[0, 1]
    ax.plot(t, 100 * d["loop_load"], marker=".", ms=3, lw=0.8)
    ax.set_ylabel("loop load (% of one core)")
    ax.set_ylim(0, max(1.0, 110 * float(d["loop_load"].max())))
    ax = axes[1, 0]
    ax.plot(t, 1e3 * d["max_tick_time"], marker=".", ms=3, lw=0.8)
    ax.set_ylabel("max tick time (ms)")
    ax.set_ylim(0, max(1.0, 1.1e3 * float(d["max_tick_time"].max())))
    ax = axes[1, 1]
    ax.plot(t, 1e3 * d["time_delay"], marker=".", ms=3, lw=0.8)
    ax.set_ylabel("estimated master data delay (ms)")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time since first output (s)")
    note = "" if d["loop_load"].max() > 0 else "; load and tick time are 0 in a log-time replay (no wall clock)"
    return _finish(fig, path, "Unit health (DIAG_HEALTH, 1 Hz)" + note)


def all_plots(a: "Analysis", outbound: "LogScan", inbound: "LogScan | None", outdir: Path,
              progress: bool | None = None, place=None) -> list[Path]:
    """Every plot into ``outdir``; ``place(final) -> path to write`` (e.g. ``OutputFiles.path``, for
    a temporary name renamed at the end). Returns the final paths."""
    import sys
    jobs = [("attitude.png", lambda p: plot_attitude(a, p)),
            ("attitude_error.png", lambda p: plot_attitude_error(a, p))]
    if len(a.out.diag_tov_us):
        jobs += [("estimates.png", lambda p: plot_estimates(a, p)),
                 ("innovations.png", lambda p: plot_innovations(a, p)),
                 ("health.png", lambda p: plot_health(a, p))]
    jobs.append(("modes.png", lambda p: plot_modes(a, p)))
    if inbound is not None:
        scans = {"inbound": inbound, "outbound": outbound}
    elif len(outbound.sets["IMU"].log_us) or outbound.master:
        scans = {"all": outbound}
    else:
        scans = {"outbound": outbound}
    jobs.append(("frames.png", lambda p: plot_frames(a, scans, p)))
    show = sys.stderr.isatty() if progress is None else progress
    paths = []
    for k, (name, fn) in enumerate(jobs, 1):
        if show:
            sys.stderr.write(f"\rplot {k}/{len(jobs)}: {name:<22s}")
            sys.stderr.flush()
        # short or invalid stretches give empty/NaN slices: the panel stays empty, no warning spam
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            final = outdir / name
            fn(place(final) if place is not None else final)
            paths.append(final)
    if show:
        sys.stderr.write("\n")
    return paths
