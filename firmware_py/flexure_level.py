"""The hull's dynamic flexure level, learned from the flexure states (docs/consistency.md, phase 20).

The flexure states (a 2nd-order Markov per stern body axis, ``flexure_sigma_arcmin``) stand for
the hull bending between the master and the unit. A hull that bends far more than configured
fails silently: the stern gyros sense the bending, the filter corrects the stern attitude towards
master x mounting every step and the robust filter's Sage-Husa raises R on the attitude channels
as if the excess were white master noise. White noise averages away, so the filter books the
bending on the mounting and the gyro scale states and reports a sigma several times below its
error (phase 19: a hull at 6x the configured level, heading 0.18 deg off at 0.055 deg of sigma).

The evidence is in the flexure states themselves. For a stationary state the filter models
correctly, the estimate's own spread and what is left of its variance add up to the model's
variance: ``E[x^2] + P = sigma^2`` (covariance matching on the state, the moment the
variational-Bayes filters of Huang et al. 2018 use for Q). A hull bending more than the model
drives the flexure estimate beyond it: with the configured 1.5' and a hull at 9', the estimate's
RMS is 6-17' over a minute, at the configured hull 0.4-2.3'. Per stern body axis this module
keeps that sum ``v`` (a 1-minute fading mean) and the flexure's process-noise variance scale
``s >= 1`` (the configured level is the floor):

* when ``v`` exceeds ``RISE_RATIO`` times the current level's variance, ``s`` follows ``v``
  up (time constant ``RISE_S``) until the level explains it (``v`` below the level's variance).
  The raised process noise lets the flexure states take more of the bending, which raises ``v``
  again: the loop climbs to the hull's level rather than stopping at its first estimate;
* when ``v`` is below the level's variance, ``s`` follows it down, twenty times slower, never
  below the configured level: the level follows the sea state.

Raising Q does not undo what the filter learned under the wrong model: the mounting and the
gyro scale states keep the bending they took, with a P that says they are known. So two more
things follow the evidence:

* :meth:`mismatch`, the spread over the level the running filter *started* with, goes out with
  every step (``UpdateResult.flexure_mismatch``); beyond ``RISE_RATIO`` the integrity part treats
  it as a model the data contradict (DEGRADED, not ALIGNED, STATUS_INCONSISTENT, the sigma
  widened by ``sqrt(mismatch / RISE_RATIO)``, firmware_py/integrity.py);
* :meth:`restart_due`: once the level is ``RESTART_RATIO`` times (in variance) the one the run
  started with, the engine restarts the filter from the learned mounting on the learned level
  (re-anchoring, firmware_py/reanchor.py; the same bound on restarts). The restarted filter runs
  beside the old one and takes the outputs over once it has converged (make before break,
  ``alignment.HANDOVER_US``; docs/consistency.md, phase 28).

One bound couples the axes: the level about z (the hull's horizontal bending) never exceeds the
larger of the levels about x and y (vertical bending, torsion). The attitude matching sees the z
flexure and the stern's heading error only as their difference; the velocity matching separates
them weakly (through the horizontal specific force), while the tilt is pinned by gravity. So a
z level raised on its own evidence frees the heading, whose wander the z flexure state then
takes, which is more evidence: the loop feeds itself with nothing to stop it. Traced in short
seas with wave bending (phase 24): the z level climbed to 7.8x while the x and y levels stayed
at 1 and the heading wandered +-0.3 deg at a reported 0.06. On every hull of our matrices that
bends more than configured the x and y levels rise first, as the wave loads on a hull girder
drive vertical bending and torsion first. The z evidence still counts in :meth:`mismatch`.

The level learned is part of the stored calibration (``flexure_level``), so the next start
begins at the hull's level. Bounded (``LEVEL_CEILING`` in sigma). While the evidence stays
inside its band nothing moves: the filter is the one without this module, output for output.
"""
from __future__ import annotations

import math

# the evidence's fading memory: the flexure's correlation time is ~8 s, so a minute holds ~7
# independent looks at it
WINDOW_S = 60.0
# start following the evidence up when the flexure states' spread is this many times what the
# level allows (at the configured hull it stays below ~2.6 over 60 s, phase 20), stop once the
# level explains it (ratio 1); follow it down, twenty times slower, while the level is above
# what the spread shows
RISE_RATIO = 3.0
RISE_S = 10.0
FALL_S = 200.0
SNAP_LOG = 1e-3         # a level within 0.1 % of the configured one is the configured one
# a level this many times the variance a filter run started with restarts it (2x in sigma)
RESTART_RATIO = 4.0
# the largest level learned, in sigma times the configured level (1.5' -> 15'): beyond it the
# hull is not the flexing beam the model describes, and the sigma says so by other means
LEVEL_CEILING = 10.0
# the axis whose level is bounded by the others' (z, horizontal bending: see the module docstring)
HORIZONTAL_AXIS = 2


class FlexureLevel:
    """The flexure's process-noise variance scale per stern body axis (x right, y front, z up)."""

    __slots__ = ("scale", "_var", "_rising", "_sigma2", "_max_scale")

    def __init__(self, sigma: float) -> None:
        self.scale = [1.0, 1.0, 1.0]
        self._sigma2 = sigma * sigma            # the configured level's variance (rad^2)
        self._var = [self._sigma2] * 3          # E[x^2] + P, faded: at the start P is the level
        self._rising = [False, False, False]
        self._max_scale = LEVEL_CEILING * LEVEL_CEILING

    def preset(self, factors) -> None:
        """Start from a level learned before (sigma over the configured one per axis, a stored
        calibration; below 1 is the configured level)."""
        for j, f in enumerate(factors):
            self.scale[j] = min(max(float(f), 1.0), LEVEL_CEILING) ** 2
            self._rising[j] = False
        self._bound_horizontal()
        for j in range(3):          # the evidence starts at the level kept, as at a fresh start
            self._var[j] = self.scale[j] * self._sigma2

    def sigma_factor(self) -> tuple[float, float, float]:
        """The learned level over the configured one, in sigma, per body axis."""
        s = self.scale
        return (math.sqrt(s[0]), math.sqrt(s[1]), math.sqrt(s[2]))

    def restart_due(self, start_scale) -> bool:
        """True once the level is more than RESTART_RATIO times the variance a filter run started
        with on some axis: the parameters that run learned (mounting, scale factors) were
        learned against a hull it did not model."""
        return any(s > RESTART_RATIO * s0 for s, s0 in zip(self.scale, start_scale))

    def mismatch(self, start_scale) -> float:
        """The flexure's spread over the level a filter run started with, the largest axis (1: as
        modelled). Above RISE_RATIO the run's P, and so the reported sigma, rests on a hull model
        the data contradict (firmware_py/integrity.py widens the sigma by its square root)."""
        s2 = self._sigma2
        return max(v / (s0 * s2) for v, s0 in zip(self._var, start_scale))

    def observe(self, x, p, dt: float) -> bool:
        """One filter step: ``x`` the flexure estimate (rad), ``p`` its variance (rad^2) per body
        axis, ``dt`` the step (s). True when the scale moved."""
        if not dt > 0.0:
            return False
        w = dt / WINDOW_S if dt < WINDOW_S else 1.0
        moved = False
        for j in range(3):
            v = self._var[j] + w * (x[j] * x[j] + p[j] - self._var[j])
            self._var[j] = v
            s = self.scale[j]
            r = v / (s * self._sigma2)
            if r > RISE_RATIO:
                self._rising[j] = True
            elif r < 1.0:
                self._rising[j] = False
            if self._rising[j]:
                k = dt / RISE_S
            elif r < 1.0 and s > 1.0:
                k = dt / FALL_S
            else:
                continue
            # first order in log space, towards the evidence, within [1, ceiling]
            t = min(max(v / self._sigma2, 1.0), self._max_scale)
            ls = math.log(s)
            ls += min(k, 1.0) * (math.log(t) - ls)
            new = math.exp(ls) if ls > SNAP_LOG else 1.0      # back at the configured level: exactly
            if new != s:
                self.scale[j] = new
                moved = True
        return self._bound_horizontal() or moved

    def _bound_horizontal(self) -> bool:
        """Hold the z level at or below the larger of the x and y levels; True when it moved."""
        sc = self.scale
        cap = max(sc[0], sc[1])
        if sc[HORIZONTAL_AXIS] > cap:
            sc[HORIZONTAL_AXIS] = cap
            return True
        return False
