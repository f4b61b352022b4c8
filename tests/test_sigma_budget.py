"""The sigma budget (bench/sigma_budget.py, docs/consistency.md "Phase 9"): the reported sigma is
exactly its parts, and the case-rotation split takes the gyro triad's rotation out of the error."""
import math

import numpy as np
import pytest

from bench.sigma_budget import budget_job, case_rotation_error, main


def test_case_rotation_error_axes_and_signs():
    # a gyro triad reading w + a x w is turned by -a against the case (module docstring)
    a = np.radians([0.1, 0.2, 0.3])
    A = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    M = np.eye(3) + A + np.diag([1e-3, -2e-3, 3e-3]) + 0.5 * np.array([[0, 1e-3, 0], [1e-3, 0, 0], [0, 0, 0]])
    roll, pitch, heading = np.degrees(case_rotation_error(M))
    # roll about front (-a_y), pitch about right (-a_x), heading clockwise (+a_z); symmetric parts ignored
    assert (roll, pitch, heading) == pytest.approx((-0.2, -0.1, 0.3))


def test_budget_reported_equals_attitude_sigma():
    from bench.accuracy import consistency_config, simulated_case
    from drivers.firmware_host import replay
    from firmware_py.codec import Codec
    from firmware_py.loop import Firmware
    from tools.sim.scenarios import get_scenario

    scn = get_scenario("ship-ss4").with_overrides(duration_s=40.0, imu_grade="adis16470", sensor_model="widened")
    run, frames, lever = simulated_case(scn, 3)
    cfg = consistency_config("default", lever)
    fw = Firmware(cfg, Codec.from_file())
    seen = []

    def sink(t_us, cid, data):
        b = fw.sigma_budget()
        if b is not None and math.isfinite(b.filter_sigma[0]):
            seen.append((b, fw.attitude_sigma()))

    replay(fw, frames, int(round(1e6 / cfg.rates.loop_hz)), sink)
    assert len(seen) > 100
    for b, s in seen[::50]:
        assert b.reported() == pytest.approx(s, rel=1e-12)
    late = seen[-1][0]
    assert late.rotation_var > 0.0 and late.inflation >= 1.0
    # the consider terms are what makes the reported sigma larger than the filter's
    assert all(r > f for r, f in zip(late.reported(), late.filter_sigma))


def test_rotation_dominated_run_remainder_small():
    # ship-ss5, ADIS16470, seed 5, 90 s: the gyro triad is turned ~0.1 deg about right and up; at sea
    # state 5 the filter's own error is ~0.02 deg, so the rotation is most of the error and
    # taking it out leaves the remainder at the filter's scale
    r = budget_job(("ship-ss5", "adis16470", 5, 90.0, 30.0))
    assert r is not None
    assert r.rotation_deg[1] > 0.07 and r.rotation_deg[2] > 0.07
    for ax in (1, 2):
        assert r.remainder_rms_deg[ax] < 0.5 * r.rms_deg[ax]
    assert r.nees_remainder < r.nees


def test_cli_bad_input_one_line(capsys):
    assert main(["--scenarios", "no-such-sea"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scenarios" in err[0] and "no-such-sea" in err[0]
    assert main(["--grades", "tactical"]) == 2
    assert "--grades" in capsys.readouterr().err
