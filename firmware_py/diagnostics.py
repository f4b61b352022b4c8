"""The DIAG_* data sets: DIAG from the engine's estimates and the loop's counters, DIAG_SIGMA
(protocol v1.1) from the engine's uncertainty (firmware_py/observability.py).

Diagnostics must always encode: a NaN (or, with the literal `paper` filter, a negative adapted R,
whose dB value is NaN) becomes a neutral value instead of an exception.
"""
from __future__ import annotations

import math

from .alignment_types import Estimates
from .frames import Diagnostics, DiagSigma
from .observability import REPORTED, BlockUncertainty


def build_diagnostics(e: Estimates | None, stats, health, lost_frames: int, alignment_section,
                      master_age_drift: float = 0.0) -> Diagnostics:
    """``e``: the engine's estimates (None before an alignment started: the configured values);
    ``stats``/``health``: FirmwareStats and LoopHealth; ``master_age_drift``: s
    (firmware_py/master_age.py)."""
    errors = dict(stats.frame_errors)
    zero3 = (0.0, 0.0, 0.0)
    h = health
    if e is None:
        return Diagnostics(gyro_bias=zero3, accel_bias=zero3, lever_arm=tuple(alignment_section.lever_arm_m),
                           mounting=alignment_section.mounting_rad, nis_vel=0.0, nis_att=0.0,
                           r_ratio_vel=1.0, r_ratio_att=1.0, rejected_updates=stats.rejected_updates,
                           overruns=h.overruns, late_ticks=h.late_ticks, loop_load=h.loop_load,
                           max_tick_time=h.max_tick_time, time_delay=0.0, frame_errors=errors,
                           lost_frames=lost_frames, master_age_drift=master_age_drift)
    return Diagnostics(gyro_bias=_finite3(e.gyro_bias), accel_bias=_finite3(e.accel_bias),
                       lever_arm=_finite3(e.lever_arm),
                       mounting=_finite3(math.remainder(a, 2.0 * math.pi) for a in e.mounting),  # small angles: [-pi, pi]
                       nis_vel=_finite(e.nis_vel), nis_att=_finite(e.nis_att),
                       r_ratio_vel=_ratio(e.r_ratio_vel), r_ratio_att=_ratio(e.r_ratio_att),
                       rejected_updates=e.rejected_updates,
                       overruns=h.overruns, late_ticks=h.late_ticks, loop_load=h.loop_load,
                       max_tick_time=h.max_tick_time, time_delay=_finite(e.delay), frame_errors=errors,
                       lost_frames=lost_frames, master_age_drift=master_age_drift)


def build_diag_sigma(u: dict[str, BlockUncertainty] | None) -> DiagSigma:
    """``u``: the engine's :meth:`~firmware_py.alignment.TransferAlignment.uncertainty` (None
    before an alignment started: nothing is known yet, every sigma is sent saturated, "at least
    that", and the whole prior is left)."""
    if u is None:
        unknown = (UNKNOWN_SIGMA,) * 3
        return DiagSigma(unknown, unknown, unknown, unknown, (1.0, 1.0), 1.0)
    sig = {field: _sigma3(u[block].sigma) for block, field in REPORTED.items()}
    nabla, eps = u["nabla"].left, u["eps"].left
    return DiagSigma(**sig, accel_bias_left=(_left(nabla[0]), _left(nabla[1])), gyro_bias_z_left=_left(eps[2]))


# a sigma larger than every DIAG_*_SIGMA range: the encoder saturates it ("at least that")
UNKNOWN_SIGMA = 1e6


def _sigma3(v) -> tuple[float, float, float]:
    return tuple(x if math.isfinite(x) else UNKNOWN_SIGMA for x in v)


def _left(r: float) -> float:
    return r if math.isfinite(r) else 1.0


def _finite(x: float, default: float = 0.0) -> float:
    return x if math.isfinite(x) else default


def _finite3(v) -> tuple[float, float, float]:
    return tuple(_finite(x) for x in v)


def _ratio(r: float) -> float:
    """An adapted-R ratio for the wire (dB): positive and finite."""
    return max(r, 1e-6) if math.isfinite(r) else 1.0
