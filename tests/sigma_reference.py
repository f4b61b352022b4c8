"""The reported sigma derived afresh from an engine's P by the rules themselves (no per-step
record, no memo): the reference tests/test_loop_memo.py and tests/test_integrity.py compare
firmware_py.integrity's cached result with."""
from __future__ import annotations

from firmware_py import consistency


def reported_sigma(engine, inflation: float, p0_nabla: tuple, increment=None) -> tuple:
    """(roll, pitch, heading) 1-sigma as :meth:`AttitudeIntegrity.sigma` reports it for
    ``engine``, with the NIS ``inflation`` and the three accelerometer-bias variances the engine
    started from; ``increment``: the newest step's (increment_factor, drag_var) of the mounting's
    increment check and the NIS monitor's max_inflation that caps the factors (None: none)."""
    P, imu = engine.kf.P, engine.cfg.imu
    n0, ph = engine.layout.nabla.start, engine.layout.phi.start
    tilt = consistency.consider_tilt_variance((float(P[n0, n0]), float(P[n0 + 1, n0 + 1])), p0_nabla[:2],
                                              imu.accel_misalign_sigma)
    tail = consistency.consider_bias_tail_variance(P[ph:ph + 3, n0:n0 + 3].tolist(), p0_nabla,
                                                   imu.accel_bias_sigma ** 2, imu.accel_bias_excess_var,
                                                   engine.attitude_jacobian())
    widen = drag = None
    if increment is not None:
        f, d, cap = increment
        widen = tuple(min(x, cap) for x in f) if max(f) > 1.0 else None
        drag = d if max(d) > 0.0 else None
    return consistency.honest_sigma(engine.attitude_sigma(), inflation, tilt,
                                    consistency.case_rotation_variance(imu.gyro_misalign_sigma), tail,
                                    engine.master_att_var, widen, drag)
