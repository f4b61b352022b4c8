"""Accuracy evaluation of corrected stern attitude against simulated truth (vectorized, offline)."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from firmware_py.attitude import wrap_pi

AXES = ("roll", "pitch", "heading")
REQUIREMENT_DEG = 0.5       # the paper's bound
ANTENNA_DEG = 0.1           # what a satellite antenna needs
PRODUCT_LIMIT_DEG = 0.2     # the product target (issue 5): max attitude error after convergence


@dataclass
class AxisStats:
    rms_deg: float
    max_deg: float
    mean_deg: float


@dataclass
class AccuracySummary:
    samples: int
    converge_s: float
    roll: AxisStats
    pitch: AxisStats
    heading: AxisStats
    convergence_s_0p5: float | None     # first time after which |error| stays below 0.5 deg on all axes
    convergence_s_0p1: float | None
    valid_fraction: float

    @property
    def max_deg(self) -> float:
        return max(self.roll.max_deg, self.pitch.max_deg, self.heading.max_deg)

    @property
    def passes_requirement(self) -> bool:
        return self.samples > 0 and self.max_deg < REQUIREMENT_DEG

    @property
    def passes_antenna(self) -> bool:
        return self.samples > 0 and self.max_deg < ANTENNA_DEG

    def to_dict(self) -> dict:
        d = asdict(self)
        d["max_deg"] = self.max_deg
        d["passes_0p5_deg"] = self.passes_requirement
        d["passes_0p1_deg"] = self.passes_antenna
        return d


def attitude_errors(roll, pitch, heading, truth_roll, truth_pitch, truth_heading) -> np.ndarray:
    """(N, 3) errors in rad: estimate minus truth, heading wrapped to [-pi, pi)."""
    return np.stack([np.asarray(roll) - truth_roll,
                     np.asarray(pitch) - truth_pitch,
                     wrap_pi(np.asarray(heading) - truth_heading)], axis=-1)


def settle_time(t_s: np.ndarray, err_deg: np.ndarray, bound_deg: float) -> float | None:
    """Earliest time after which every sample's |error| (all axes) stays below ``bound_deg``."""
    bad = np.nonzero(np.max(np.abs(err_deg), axis=1) >= bound_deg)[0]
    if len(t_s) == 0:
        return None
    if len(bad) == 0:
        return float(t_s[0])
    if bad[-1] == len(t_s) - 1:
        return None
    return float(t_s[bad[-1] + 1])


def summarize(t_s: np.ndarray, err_rad: np.ndarray, valid: np.ndarray, converge_s: float = 60.0,
              t0_s: float | None = None) -> AccuracySummary:
    """Statistics of valid samples later than ``t0 + converge_s`` (t0: first sample)."""
    t_s = np.asarray(t_s, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    err_deg = np.degrees(np.asarray(err_rad, dtype=float))
    if t0_s is None:
        t0_s = float(t_s[0]) if len(t_s) else 0.0
    sel = valid & (t_s >= t0_s + converge_s)
    e = err_deg[sel]

    def axis(i: int) -> AxisStats:
        if len(e) == 0:
            return AxisStats(math.nan, math.nan, math.nan)
        col = e[:, i]
        return AxisStats(float(np.sqrt(np.mean(col ** 2))), float(np.max(np.abs(col))), float(np.mean(col)))

    tv, ev = t_s[valid] - t0_s, err_deg[valid]
    return AccuracySummary(samples=int(sel.sum()), converge_s=converge_s, roll=axis(0), pitch=axis(1),
                           heading=axis(2), convergence_s_0p5=settle_time(tv, ev, REQUIREMENT_DEG),
                           convergence_s_0p1=settle_time(tv, ev, ANTENNA_DEG),
                           valid_fraction=float(valid.mean()) if len(valid) else 0.0)


def format_summary(s: AccuracySummary, title: str = "Stern attitude error") -> str:
    lines = [f"{title} after {s.converge_s:.0f} s of convergence ({s.samples} samples, "
             f"{100 * s.valid_fraction:.1f} % valid):",
             f"  {'axis':8s} {'RMS deg':>9s} {'max deg':>9s} {'mean deg':>9s}"]
    for name in AXES:
        a: AxisStats = getattr(s, name)
        lines.append(f"  {name:8s} {a.rms_deg:9.4f} {a.max_deg:9.4f} {a.mean_deg:+9.4f}")
    conv5 = "never" if s.convergence_s_0p5 is None else f"{s.convergence_s_0p5:.1f} s"
    conv1 = "never" if s.convergence_s_0p1 is None else f"{s.convergence_s_0p1:.1f} s"
    lines.append(f"  converged below 0.5 deg at {conv5}, below 0.1 deg at {conv1}")
    lines.append(f"  requirement 0.5 deg: {'PASS' if s.passes_requirement else 'FAIL'} "
                 f"(max {s.max_deg:.3f} deg); antenna 0.1 deg: {'PASS' if s.passes_antenna else 'FAIL'}")
    return "\n".join(lines)


def sigma_consistency(t_s: np.ndarray, err_rad: np.ndarray, sigma_rad: np.ndarray, valid: np.ndarray,
                      converge_s: float = 60.0, k: float = 3.0, t0_s: float | None = None) -> dict[str, float]:
    """Percent of valid samples after ``t0 + converge_s`` whose |error| is within ``k`` times the
    unit's own 1-sigma, per axis (about 99.7 % for k = 3 if the filter is consistent)."""
    t_s = np.asarray(t_s, dtype=float)
    if t0_s is None:
        t0_s = float(t_s[0]) if len(t_s) else 0.0
    sel = np.asarray(valid, dtype=bool) & (t_s >= t0_s + converge_s)
    e = np.abs(np.asarray(err_rad, dtype=float)[sel])
    s = np.asarray(sigma_rad, dtype=float)[sel]
    if len(e) == 0:
        return {ax: math.nan for ax in AXES}
    inside = e <= k * s
    return {ax: float(100.0 * inside[:, i].mean()) for i, ax in enumerate(AXES)}
