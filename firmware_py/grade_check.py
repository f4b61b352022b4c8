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

**The misalignment evidence** (:func:`misalignment_evidence`, phase 17). The same quiet part with an
ADIS16470's noise is identified as an ADIS16470, whose figures are 2.5-4x wider: its turn-on errors
are then 2.5-3 class sigmas each, inside what single genuine estimates reach. What tells it apart
is that *all* its misalignment elements are three times the class's figure. The class's
misalignment figure is also what the sigma of the unobservable case rotation rests on, so it is the
one to test. Under the class, an estimate the filter has learned is distributed N(0, P0 - P)
(the prior less what is still unknown), so the sum of v^2 / (P0 - P) over the misalignment
elements the filter has learned (P below :data:`OBSERVED` of P0) is chi-square with as many degrees
of freedom. Its survival probability below :data:`FALSE_ALARM` for :data:`HOLD_US` rejects the
class. Genuine units reached 0.013 (60 runs, both simulators); quiet ADIS16470-noise parts 1e-7 to
1e-10, at sea after about 60 s. A unit whose learned elements happen to be small is not caught: its
case rotation cannot be told from the data (docs/consistency.md, "Phase 17").
"""
from __future__ import annotations

import math

from .kalman import chi2_sf
from .state_blocks import BLOCKS

OUTLIER_SIGMA = 6.0         # a turn-on estimate this many class sigmas from zero ...
SIGNIFICANCE = 3.0          # ... and this many of the filter's own sd: the filter is sure of it
HOLD_US = 5_000_000         # ... for this long (a manoeuvre moves an estimate for a few seconds)
# the SensorErrors fields that are the IMU's own turn-on errors and are evidence about its class
# (lever arm, mounting and delay are the installation's, not the class's). Not the gyros'
# g-sensitivity: its only signal is the sideways specific force at the roll period, which is where
# a hull's wave-driven bending lives too. Under bending a quarter period behind the roll (9/13.5/4.5
# arcmin) it reached 6.3 class sigmas on genuine ADIS16470 units and overruled their grade in 4 of
# 4 runs: heading 0.16-0.49 deg RMS on the wide prior, against 0.04-0.14 deg on their own
# (docs/consistency.md, phase 23). The quiet uncalibrated parts are caught by their gyro biases and
# misalignments (phases 15 and 17), never by it.
IMU_ERROR_PARAMS = ("gyro_bias", "accel_bias", "gyro_scale", "accel_scale", "accel_rotation")
# the evidence whose only signal is the motion's rates and specific forces at the wave periods
# (scale factors, misalignments, the triads' rotation), where a hull bending beyond the running
# model lives too. While the flexure level says so (GradeCheck.step's ``bending``) the
# single-estimate rule reads only the biases: a bias is the mean of the signal, which the bending
# does not have (the misalignment evidence, a joint test, stays on). Under bending 8x the
# configured level at the wave period (12/18/6 arcmin) the x gyro scale reached 6.1 class sigmas
# on a genuine ADIS16465 at 152 s, with the flexure mismatch at 6 for the previous 20 s; the wide
# prior's alignment then ended at 0.86 deg heading RMS (docs/consistency.md, phase 27)
RATE_BORNE_PARAMS = ("gyro_scale", "accel_scale", "accel_rotation")
_IMU_BLOCKS = tuple(b for b in BLOCKS if b.param in IMU_ERROR_PARAMS)
# the misalignment elements of the error model, per SensorErrors field: the symmetric off-diagonal
# terms of each triad's scale/misalignment matrix and the accelerometer triad's rotation against
# the gyro triad (firmware_py/state_blocks.py)
MISALIGNMENT_ELEMENTS = {"gyro_scale": (3, 4, 5), "accel_scale": (3, 4, 5), "accel_rotation": (0, 1, 2)}
FALSE_ALARM = 1e-6          # chi-square survival probability of the misalignment estimates ...
OBSERVED = 0.65             # ... over the elements whose variance the filter has cut by a third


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


def _misalignment_plan(plan: list) -> list:
    """The :data:`MISALIGNMENT_ELEMENTS` rows of a :func:`_plan`."""
    return [row for row in plan if row[1] in MISALIGNMENT_ELEMENTS.get(row[0], ())]


def misalignment_evidence(ta, plan: list | None = None) -> tuple[float, int]:
    """(chi-square survival probability, degrees of freedom) of the misalignment estimates of the
    running engine ``ta`` under its class's prior: the sum of v^2 / (P0 - P) over the
    :data:`MISALIGNMENT_ELEMENTS` with P below :data:`OBSERVED` of P0. (1.0, 0) while none is.
    ``plan``: :func:`_misalignment_plan` of ``ta``'s :func:`_plan`, if the caller keeps it."""
    e = ta.errors
    p_diag = ta.kf.P.diagonal().tolist()
    t, n = 0.0, 0
    for param, k, i, var, _ in (plan if plan is not None else _misalignment_plan(_plan(ta))):
        p = p_diag[i]
        if p >= OBSERVED * var:
            continue
        v = float(getattr(e, param)[k])
        t += v * v / (var - p)
        n += 1
    return (chi2_sf(t, n), n) if n else (1.0, 0)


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
        self._since: int | None = None          # the outlier beyond OUTLIER_SIGMA since
        self._since_mis: int | None = None      # the misalignment evidence below FALSE_ALARM since
        # (engine, its _plan, its _misalignment_plan, the _plan's rows not RATE_BORNE_PARAMS)
        self._plan: tuple | None = None

    def restart(self) -> None:
        """A new engine: the holds start again."""
        self._since = self._since_mis = None

    def step(self, t_us: int, ta, agrees: bool = True, bending: bool = False) -> str | None:
        """``agrees``: the step was accepted and the stern attitude near the master's. The
        misalignment evidence counts only then, and its hold starts again otherwise: after an
        upset (the attitude knocked 30 deg off, tests/test_robustness.py) every misalignment
        estimate runs off at once, which is the upset's doing, not the class's, and the divergence
        check answers it. The single-estimate rule stays on: a unit far beyond its class diverges
        for that very reason (a quiet uncalibrated part with an ADIS16465's noise, phase 15).
        ``bending``: the hull bends beyond the running filter's model (its flexure mismatch above
        the bound, firmware_py/flexure_level.py); a single estimate of :data:`RATE_BORNE_PARAMS`
        is then no evidence about the class, and the single-estimate rule reads the biases only.
        The misalignment evidence stays on: the bending drives one or two estimates (the x gyro
        scale, a diagonal term it leaves out), a part beyond its class has all of them beyond it,
        and that joint test is what catches a quiet part with an ADIS16470's noise (under wave
        bending too, where its own misfit raises the same mismatch)."""
        p = self._plan
        if p is None or p[0] is not ta:
            full = _plan(ta)
            p = self._plan = (ta, full, _misalignment_plan(full),
                              [row for row in full if row[0] not in RATE_BORNE_PARAMS])
        r, name = turn_on_outlier(ta, p[3] if bending else p[1])
        if r <= OUTLIER_SIGMA:
            self._since = None
        elif self._since is None:
            self._since = t_us
        if self._since is not None and t_us - self._since >= HOLD_US:
            return f"{name} {r:.1f} sigma of the class's turn-on figure"
        if not agrees:
            self._since_mis = None
            return None
        q, n = misalignment_evidence(ta, p[2])
        if q >= FALSE_ALARM:
            self._since_mis = None
            return None
        if self._since_mis is None:
            self._since_mis = t_us
        if t_us - self._since_mis < HOLD_US:
            return None
        return f"{n} misalignment estimates beyond the class's figure (chi-square probability {q:.1e})"
