"""The firmware on a simulator it was not written against, through the integrator's path
(``shipatt import`` of CSV recordings, ``shipatt replay`` with the default configuration; the
recordings: tests/independent_case.py). What the receiver is promised holds there too: the
error stays inside the reported 3 sigma, and what is left of it once the gyro triad's turn
against the case (drawn per unit, invisible to every measurement) is taken out is small."""
from __future__ import annotations

import numpy as np
import pytest

from independent_case import import_and_replay, record, scored

pytestmark = pytest.mark.slow
DURATION_S, CONVERGE_S = 120.0, 60.0


@pytest.mark.parametrize("grade, seed, rates", [
    ("adis16470", 1, {}), ("adis16470", 4, {}), ("adis16465", 3, {}),
    # the car recording's shape: IMU 100 Hz as angle/velocity increments, master 10 Hz
    ("adis16470", 2, {"imu_hz": 100.0, "master_hz": 10.0, "increments": True})])
def test_independent_recording_at_sea_is_covered_by_the_reported_sigma(tmp_path, grade, seed, rates):
    rec = record(tmp_path / f"{grade}_{seed}", seed, grade, DURATION_S, **rates)
    err, sig, valid = scored(rec, import_and_replay(rec), CONVERGE_S)
    assert valid > 0.95 and len(err) > 2500
    inside = np.mean(np.abs(err) <= 3.0 * sig, axis=0)
    assert np.all(inside >= 0.99), inside
    # the error is the case rotation plus a remainder the filter does resolve: smaller than the
    # sigma it reports, which also carries the rotation's consider term
    remainder = np.sqrt(np.mean((err - rec.case_rotation_deg) ** 2, axis=0))
    assert np.all(remainder < np.median(sig, axis=0)), (remainder, np.median(sig, axis=0))
