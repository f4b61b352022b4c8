"""The mounting's estimate-increment check: is the filter being dragged? (docs/consistency.md, phase 21)

The mounting between the master and the unit is a constant the filter estimates. For a constant
the model describes, the successive estimates differ by martingale increments: each step's
correction ``dx`` has the variance the step took off the state's variance,
``E[dx^2] = P_before - P_after``, and increments of different steps are uncorrelated. Over a
window the summed corrections squared, divided by the summed drops of the variance,

    c = (sum dx)^2 / sum (P_before - P_after)

is chi-square with one degree of freedom under the model (mean 1, median 0.45). It needs no
truth and no innovation: it asks whether the estimate moved as far as its own variance said it
could.

A slow error the model leaves out (a hull bending with the waves, a hull bending far more than
``flexure_sigma_arcmin``) pushes the attitude innovations the same way for seconds; the filter
books it on the mounting, and the mounting walks many times further than its variance allows,
while the NIS of each step, normalised by a P that keeps shrinking, stays unremarkable. Measured
(phase 20 probe; ADIS16465, the independent simulator): the window statistic's median per axis is
0.13-0.44 on calm and harbour runs, 4.8-5.7 under wave-driven bending of 9/13.5/4.5 arcmin and
1.8-3.3 on a hull at 6x the configured flexure.

Per stern body axis (x right, y front, z up: the pitch, roll and heading channels of the small
mounting rotation) this module keeps two things, per window of ``WINDOW_S``:

* the window statistic's mean over ``FADE_WINDOWS`` windows (a running mean over a start's
  first windows, a fading one after). Above ``BOUND`` (three times its expected value) the
  reported sigma of that channel is multiplied by ``sqrt(mean / BOUND)``. This catches a drag
  that is steady and moderate: a hull at 6x the configured flexure, where every window is a
  few times too large;
* the displacement beyond 3 sigma of what the variance allowed,
  ``max(0, (sum dx)^2 - DRAG_GATE * sum drop)``, as a fading sum over the same windows (rad^2). It is added to that channel's reported variance.
  This catches a drag that is fast and large, like a restart under wave-driven bending: the
  heading mounting was dragged 1.1 deg in 6 s while its sigma was 0.1 deg. A factor on a sigma
  that small cannot cover an error that size; the distance the estimate was dragged can.

A window with no drop of the variance (every update gated out) carries no information
and is skipped. A filter (re)start starts the check afresh.
"""
from __future__ import annotations

import math

from .alignment_types import NO_DRAG, NO_WIDENING

# one window: a few master sets at 10-20 Hz, short against the wave periods (5-12 s) whose
# bending drags the mounting one way for half a period
WINDOW_S = 2.0
# the fading mean's memory in windows (~10 s), a running mean until then
FADE_WINDOWS = 5
# the mean the model allows before the sigma is widened: three times chi-square(1)'s mean
# (calm and harbour runs at the configured hull stay at factor 1 at the 95th percentile)
BOUND = 3.0
# the added variance counts a window's displacement beyond 3 sigma of what its variance allowed
# (a window statistic above 9: 0.27 % of windows under the model; the largest window of a calm
# start was 7.3), so a start's large first corrections add nothing; the restart under wave
# bending had windows of 26-48
DRAG_GATE = 9.0


class IncrementCheck:
    """Window statistic per stern body axis; ``factor_rph`` (the sigma factors) and
    ``drag_var_rph`` (the variances added, rad^2) in (roll, pitch, heading) order, the attitude
    channels they widen."""

    __slots__ = ("factor_rph", "drag_var_rph", "_sdx", "_sdp", "_elapsed", "_mean", "_n", "_drag")

    def __init__(self) -> None:
        self.factor_rph = NO_WIDENING
        self.drag_var_rph = NO_DRAG
        self._sdx = [0.0, 0.0, 0.0]
        self._sdp = [0.0, 0.0, 0.0]
        self._elapsed = 0.0
        self._mean = [0.0, 0.0, 0.0]
        self._n = 0
        self._drag = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        """A filter (re)start: the increments of a new run."""
        self.__init__()

    def drag(self) -> tuple[float, float, float]:
        """The faded sum of the squared excess displacements per body axis x, y, z (rad^2)."""
        d = self._drag
        return (d[0], d[1], d[2])

    def mean(self) -> tuple[float, float, float]:
        """The fading mean of the window statistic per body axis x, y, z (1: as modelled)."""
        m = self._mean
        return (m[0], m[1], m[2])

    def observe(self, dx, p_before, p_after, dt: float) -> None:
        """One filter step: ``dx`` the mounting's correction (rad), ``p_before``/``p_after`` its
        variance before and after the update (rad^2) per body axis, ``dt`` the step (s)."""
        sdx, sdp = self._sdx, self._sdp
        for j in range(3):
            sdx[j] += dx[j]
            sdp[j] += p_before[j] - p_after[j]
        self._elapsed += dt
        if self._elapsed < WINDOW_S:
            return
        m, drag = self._mean, self._drag
        # a running mean over the first windows, a fading one after: a (re)start's first
        # windows count in full (a drag right after a start is what a restart suffers from)
        n = self._n = self._n + 1
        k = 1.0 / n if n < FADE_WINDOWS else 1.0 / FADE_WINDOWS
        for j in range(3):
            if sdp[j] > 0.0:
                d2 = sdx[j] * sdx[j]
                m[j] += k * (d2 / sdp[j] - m[j])
                # the displacement beyond 3 sigma of what the variance allowed, squared, summed
                # over the last windows (a fading sum: FADE_WINDOWS windows' worth in steady state)
                drag[j] = drag[j] * (1.0 - 1.0 / FADE_WINDOWS) + max(0.0, d2 - DRAG_GATE * sdp[j])
            sdx[j] = 0.0
            sdp[j] = 0.0
        self._elapsed = 0.0
        # body x -> pitch, y -> roll, z -> heading
        f = (_factor(m[1]), _factor(m[0]), _factor(m[2]))
        self.factor_rph = f if max(f) > 1.0 else NO_WIDENING
        v = (drag[1], drag[0], drag[2])
        self.drag_var_rph = v if max(v) > 0.0 else NO_DRAG


def _factor(mean: float) -> float:
    return math.sqrt(mean / BOUND) if mean > BOUND else 1.0
