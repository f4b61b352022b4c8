"""Checking the identified IMU grade against what the filter learns (``imu_grade = "adaptive"``,
issue 13; docs/consistency.md, phase 15).

The grade identification (firmware_py/grade_id.py) reads the class from the samples' white noise,
because the turn-on errors cannot be measured before the filter runs. Noise and calibration do not
always go together: a quiet consumer part (an ADIS16465's noise, a consumer part's turn-on errors:
0.5 deg/s gyro biases, 10 mg, 0.3 deg per misalignment element) is identified as an ADIS16465, and
the filter then runs that class's priors. Measured on the independent simulator, 4 seeds x 180 s:
heading 0.44 deg off while reporting 0.043 deg, valid and beyond 3 sigma for the whole run. Nothing
in the sigma can see it: the case rotation that makes the heading error is unobservable, and
the consider terms use the identified class's figures.

What the filter does see, once it runs, is the turn-on errors it can observe. A gyro bias is
observable within seconds, even in a harbour. When such an estimate is many times the class's
1-sigma figure, and the filter is sure of it, the unit is not of that class. Then nothing the
class's priors say about the unobservable directions can be trusted either. The unit takes the
widest preset and aligns again (firmware_py/loop.py).

The rule is :func:`turn_on_outlier` beyond :data:`OUTLIER_SIGMA` for :data:`HOLD_US`:

* **Against the class's prior, not the engine's P0.** A warm start from a learned calibration
  starts narrower, but the question is about the unit's class.
* **The accelerometer bias is measured against its field figure where the grade has one**
  (firmware_py/imu_model.py: real units of the class have been seen beyond the data sheet).
* **The estimate must also be :data:`SIGNIFICANCE` of the filter's own sd from zero**, so a value
  the filter has not yet pinned down, a swing of the first steps, does not count.

Thresholds: our widened simulator draws genuine units' turn-on errors up to 3x the class's 1-sigma
figure (ADIS16465 gyro biases 0.1-0.15 deg/s against the preset's 0.05). The largest outlier of
genuine ADIS units was 3.3 sigma over 9 scenarios x 3 seeds x 180 s (``python -m
bench.turn_on_outliers``; docs/consistency.md). 6 sigma leaves nearly twice that. The quiet
consumer part's gyro biases (0.5 deg/s, 10 sigma of the ADIS16465) cross it 8-13 s after the start.
"""
from __future__ import annotations

import math

from .state_blocks import BLOCKS

OUTLIER_SIGMA = 6.0         # a turn-on estimate this many class sigmas from zero ...
SIGNIFICANCE = 3.0          # ... and this many of the filter's own sd: the filter is sure of it
HOLD_US = 5_000_000         # ... for this long (a manoeuvre moves an estimate for a few seconds)
# the SensorErrors fields that are the IMU's own turn-on errors (lever arm, mounting and delay are
# the installation's, not the class's)
IMU_ERROR_PARAMS = ("gyro_bias", "accel_bias", "gyro_scale", "accel_scale", "accel_rotation",
                    "gyro_gsens")
_IMU_BLOCKS = tuple(b for b in BLOCKS if b.param in IMU_ERROR_PARAMS)


def _plan(ta) -> list[tuple[str, int, int, float, str]]:
    """Per IMU turn-on state of ``ta``'s layout: (SensorErrors field, element, index in P, the
    class's prior variance, name). Fixed for an engine (its configuration and layout are)."""
    cfg, L = ta.cfg, ta.layout
    excess = cfg.imu.accel_bias_excess_var
    plan = []
    for b in _IMU_BLOCKS:
        s = getattr(L, b.name)
        if s is None:
            continue
        for k, var in enumerate(b.variance(cfg)):
            var = var + (excess if b.name == "nabla" else 0.0)
            if var > 0.0:
                plan.append((b.param, k, s.start + k, var, f"{b.param}[{k}]"))
    return plan


def turn_on_outlier(ta, plan: list | None = None) -> tuple[float, str]:
    """(ratio, state name) of the IMU turn-on estimate of the running engine ``ta`` that is
    farthest from zero in its class's prior sigmas, among those more than :data:`SIGNIFICANCE` of
    the filter's own sd from zero; (0.0, "") if none is. ``plan``: :func:`_plan` of ``ta``, if the
    caller keeps it."""
    e = ta.errors
    p_diag = ta.kf.P.diagonal().tolist()
    best, name = 0.0, ""
    sig2 = SIGNIFICANCE * SIGNIFICANCE
    for param, k, i, var, label in (plan if plan is not None else _plan(ta)):
        v = float(getattr(e, param)[k])
        v2 = v * v
        if v2 <= sig2 * p_diag[i] or v2 <= best * best * var:
            continue
        best, name = math.sqrt(v2 / var), label
    return best, name


class GradeCheck:
    """Feed every filter step; :meth:`step` returns why the grade is rejected, once it is."""

    def __init__(self) -> None:
        self._since: int | None = None
        self._plan: tuple | None = None     # (engine, its _plan)

    def restart(self) -> None:
        """A new engine: the hold starts again."""
        self._since = None

    def step(self, t_us: int, ta) -> str | None:
        p = self._plan
        if p is None or p[0] is not ta:
            p = self._plan = (ta, _plan(ta))
        r, name = turn_on_outlier(ta, p[1])
        if r <= OUTLIER_SIGMA:
            self._since = None
            return None
        if self._since is None:
            self._since = t_us
        if t_us - self._since < HOLD_US:
            return None
        return f"{name} {r:.1f} sigma of the class's turn-on figure"
