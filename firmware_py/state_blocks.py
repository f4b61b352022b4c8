"""The error-state blocks, each declared once.

A :class:`Block` says everything about a state block that is not a coupling: its name and size,
the :class:`~firmware_py.alignment_config.AlignmentConfig` switch that turns it on, its initial
variance and its plausibility bound (both from the configuration), and how its estimate is fed
back (which :class:`~firmware_py.sensor_errors.SensorErrors` field absorbs it, and how). The
state layout, the initial covariance, the plausibility check, the feedback, the per-block sigmas,
the state names, the calibration and the diagnostics all loop over :data:`BLOCKS`.

What stays explicit, where it belongs: the couplings, i.e. the F terms (firmware_py/error_model.py),
the H columns (firmware_py/measurements.py) and the phi-mu-theta initial correlation
(:meth:`firmware_py.alignment.TransferAlignment._initial_P`). ``dv`` and ``phi`` feed back into
the strapdown solution and its history, not into a parameter (``param=None``, ``feed=None``);
the flexure states are zero-mean stochastic states and stay in the filter (``feed=None``).

Adding a block (see docs/architecture.md): one :class:`Block` here; a :class:`SensorErrors`
field if it feeds back; its F terms and H columns.
"""
from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np

from .flexure_level import LEVEL_CEILING
from .quat import qmul, qnormalize, rv2q


def add_vector(value: tuple, dx) -> tuple:
    """Additive feedback of a vector parameter (``dx``: floats)."""
    return tuple(map(operator.add, value, dx))


def add_scalar(value: float, dx) -> float:
    return value + dx[0]


def rotate_right(q: tuple, dx) -> tuple:
    """C_true = C_hat (I + [mu x]): the small rotation multiplies on the right."""
    return qnormalize(qmul(q, rv2q(dx[0], dx[1], dx[2])))


@dataclass(frozen=True)
class Block:
    name: str                                   # attribute of StateLayout, prefix of state names
    size: int
    switch: str | None                          # AlignmentConfig bool that enables it (None: always)
    variance: Callable[[Any], list]             # cfg -> initial variances (diagonal of P0 block)
    bound: Callable[[Any], float] | None        # cfg -> largest plausible |correction| in one step
    param: str | None = None                    # SensorErrors field the estimate feeds into
    feed: Callable[[Any, list], Any] | None = None   # (value, the block's floats) -> corrected value


def _imu(cfg):
    return cfg.imu


BLOCKS: tuple[Block, ...] = (
    Block("dv", 3, None,
          lambda c: [c.init_vel_sigma ** 2 + (0.3 * c.lever_arm_sigma) ** 2] * 3,
          lambda c: 20.0),
    # the mounting/flexure part of phi's variance is a coupling (TransferAlignment._initial_P)
    Block("phi", 3, None,
          lambda c: [c.master_att_sigma ** 2, c.master_att_sigma ** 2, c.master_heading_sigma ** 2],
          lambda c: 0.2),
    Block("eps", 3, None, lambda c: [_imu(c).gyro_bias_sigma ** 2] * 3,
          lambda c: 5 * _imu(c).gyro_bias_sigma + 1e-4, "gyro_bias", add_vector),
    Block("nabla", 3, None, lambda c: [_imu(c).accel_bias_sigma ** 2] * 3,
          lambda c: 5 * _imu(c).accel_bias_sigma + 0.01, "accel_bias", add_vector),
    Block("lever", 3, "estimate_lever_arm", lambda c: [c.lever_arm_sigma ** 2] * 3,
          lambda c: 10 * c.lever_arm_sigma + 1.0, "lever_arm", add_vector),
    Block("mount", 3, "estimate_mounting", lambda c: [c.mounting_sigma ** 2] * 3,
          lambda c: 10 * c.mounting_sigma + 0.05, "q_ms", rotate_right),
    Block("delay", 1, "estimate_delay", lambda c: [c.delay_sigma ** 2],
          lambda c: c.max_master_age_s, "delay", add_scalar),
    # its bound allows the highest level firmware_py/flexure_level.py may learn
    Block("flex", 3, "estimate_flexure", lambda c: [c.flexure_sigma ** 2] * 3,
          lambda c: 20 * c.flexure_sigma * (LEVEL_CEILING if c.adaptive_flexure else 1.0) + 0.01),
    Block("flex_rate", 3, "estimate_flexure",
          lambda c: [(c.flexure_sigma * c.flexure_beta) ** 2] * 3, None),
    Block("gscale", 6, "estimate_gyro_scale",
          lambda c: [_imu(c).gyro_scale_sigma ** 2] * 3 + [_imu(c).gyro_misalign_sigma ** 2] * 3,
          lambda c: 10 * max(_imu(c).gyro_scale_sigma, _imu(c).gyro_misalign_sigma),
          "gyro_scale", add_vector),
    Block("ascale", 6, "estimate_accel_scale",
          lambda c: [_imu(c).accel_scale_sigma ** 2] * 3 + [_imu(c).accel_misalign_sigma ** 2] * 3,
          lambda c: 10 * max(_imu(c).accel_scale_sigma, _imu(c).accel_misalign_sigma),
          "accel_scale", add_vector),
    # the accelerometer triad's rotation against the gyro triad (the strapdown frame): it moves
    # the specific force like an attitude error (u x f), and calm motion cannot tell them apart
    Block("arot", 3, "estimate_accel_rotation",
          lambda c: [_imu(c).accel_rotation_sigma ** 2] * 3,
          lambda c: 10 * _imu(c).accel_rotation_sigma, "accel_rotation", add_vector),
    # the gyros' linear-g sensitivity to the body's sideways and fore-aft specific force (the
    # x and y columns of the 3x3 matrix; the z column times gravity is a constant, a bias): a
    # turn's or a roll's specific force times it is a rate error that the bias states cannot
    # follow, and the filter otherwise books the attitude error it leaves on the mounting and
    # the accelerometer bias (docs/consistency.md, phase 10)
    Block("gsens", 6, "estimate_gyro_gsens",
          lambda c: [_imu(c).gyro_g_sensitivity ** 2] * 6,
          lambda c: 10 * _imu(c).gyro_g_sensitivity + 1e-6, "gyro_gsens", add_vector),
)
BLOCK_NAMES: tuple[str, ...] = tuple(b.name for b in BLOCKS)
# the configuration switches (AlignmentConfig and config.AlignmentSection use these names)
BLOCK_SWITCHES: tuple[str, ...] = tuple(dict.fromkeys(b.switch for b in BLOCKS if b.switch))


def sigmas(variances) -> tuple[float, ...]:
    """1-sigma of each variance (a negative one, round-off of a covariance, counts as 0)."""
    return tuple(math.sqrt(max(float(v), 0.0)) for v in variances)


def block_sigmas(blocks: Iterable[tuple[Block, slice]], P: np.ndarray) -> dict[str, tuple[float, ...]]:
    """1-sigma per named block from the covariance ``P`` (``blocks``: a layout's (block, slice)
    pairs, :attr:`firmware_py.error_model.StateLayout.blocks`); the one place both the engine's
    :meth:`~firmware_py.alignment.TransferAlignment.state_sigma` and the DIAG_SIGMA set take it."""
    d = np.diag(P)
    return {b.name: sigmas(d[s]) for b, s in blocks}
