"""What the filter knows about its parameter estimates: the 1-sigma of each parameter block and the
fraction of its prior variance still left (the DIAG_SIGMA set, protocol v1.1).

The fraction left of a state is ``P / P_prior``: ``P`` the filter's variance, ``P_prior`` the
variance the filter's own model gives the state without any measurement, i.e. its initial
variance propagated through the state's own dynamics (the diagonal of the constant F and of Qc,
firmware_py/error_model.py). For the random constants (lever arm, mounting, delay, scale factors)
``P_prior`` is ``P0``. The biases are first-order Markov states whose variance relaxes toward the
in-run steady state without any measurement (tau >= ``bias_model_tau_s``, 3600 s by default: 3 %
in a minute, 86 % in an hour), so over a long log ``P / P0`` would fall with no information at
all; ``P / P_prior`` moves from 1 only through measurement updates. It is the normalised posterior
variance, the usual measure of the degree of observability of a Kalman-filter state (Ham and
Brown, IEEE TAES 1983).

Why these states tell the attitude's story (docs/diagnostics.md): with a level platform the
velocity match sees the horizontal accelerometer bias and a tilt error the same way (f^n x phi
against C_nb nabla); only a changing attitude (roll, pitch, turns) separates them, so a bias the
motion has not separated leaves a tilt error of up to its prior sigma / g, which the attitude
sigma carries.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .quat import euler_jacobian
from .state_blocks import BLOCKS, block_sigmas, sigmas

# the blocks the DIAG_SIGMA set reports (state block name -> DiagSigma field)
REPORTED = {"eps": "gyro_bias", "nabla": "accel_bias", "lever": "lever_arm", "mount": "mounting"}


@dataclass(frozen=True, slots=True)
class BlockUncertainty:
    """One parameter block: 1-sigma per component (its units; the mounting as roll, pitch,
    heading, rad) and the fraction of the prior variance left per state (1: nothing learned)."""
    sigma: tuple[float, ...]
    left: tuple[float, ...]


def prior_variance(p0: np.ndarray, f: np.ndarray, q: np.ndarray, t_s: float) -> np.ndarray:
    """Variance of decoupled states with ``x' = f x + w`` (``E[w w] = q``) after ``t_s`` without
    measurements, from ``p0``: ``p' = 2 f p + q`` in closed form."""
    p0, f, q = (np.asarray(a, dtype=float) for a in (p0, f, q))
    out = p0 + q * t_s                          # f = 0: random walk (q = 0: random constant)
    m = f < 0.0
    if np.any(m):
        ss = -q[m] / (2.0 * f[m])
        out[m] = ss + (p0[m] - ss) * np.exp(2.0 * f[m] * t_s)
    return out


def prior_uncertainty(cfg) -> dict[str, BlockUncertainty]:
    """Every reported block at its configured prior (a block the filter does not estimate, or
    before the filter starts): sigma from the block's initial variance, nothing learned."""
    by_name = {b.name: b for b in BLOCKS}
    return {n: BlockUncertainty(sigmas(by_name[n].variance(cfg)), (1.0,) * by_name[n].size) for n in REPORTED}


def filter_uncertainty(cfg, layout, P: np.ndarray, p0_diag: np.ndarray, f0_diag: np.ndarray,
                       qc_diag: np.ndarray, elapsed_s: float, q_ms) -> dict[str, BlockUncertainty]:
    """The reported blocks from the filter's covariance ``P`` (``p0_diag``: its diagonal at the
    filter's start, ``elapsed_s`` ago; ``f0_diag``/``qc_diag``: the model's own dynamics)."""
    out = prior_uncertainty(cfg)
    blocks = [(b, s) for b, s in layout.blocks if b.name in REPORTED]
    sig = block_sigmas(blocks, P)
    d = np.maximum(np.diag(P), 0.0)
    for b, s in blocks:
        prior = prior_variance(p0_diag[s], f0_diag[s], qc_diag[s], elapsed_s)
        left = tuple(float(v) for v in d[s] / np.maximum(prior, 1e-300))
        if b.name == "mount":       # the DIAG_MOUNTING angles are Euler angles of the mounting
            J = euler_jacobian(q_ms, right=True)
            out[b.name] = BlockUncertainty(sigmas(np.diag(J @ P[s, s] @ J.T)), left)
        else:
            out[b.name] = BlockUncertainty(sig[b.name], left)
    return out
