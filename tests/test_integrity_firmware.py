"""The issue-13 field case end to end (consumer IMU, widened sensor model, calm sea): the
configuration before issue 13 (v1.0 rules, ADIS16470 preset) reports a sigma several times too
small while flagging the output valid; the default configuration (grade identified from the
samples, honest sigma, integrity rules) ends with an honest sigma, never ALIGNED at 0.05 deg."""
import math

from bench.accuracy import run_consistency_job
from firmware_py.frames import Integrity, Mode

from tools.sim.harness import run_firmware, sim_frames


def test_consumer_calm_sea_ends_with_an_honest_sigma():
    before, after = run_consistency_job(("ship-consumer-calm", "consumer", 1, 60.0, 20.0,
                                         ("v1.0", "default"), "widened"))
    # the failure: pitch error far outside the reported 3 sigma while flagged valid (the v1.0
    # configuration's preset now allows the warm-up drift, which softens but does not fix it)
    assert before.axes[1].inside_3sigma < 0.7 and before.axes[1].longest_bad_s > 10.0
    for a in after.axes:
        assert a.inside_3sigma >= 0.99
        assert a.longest_bad_s <= 1.0
    # honest, not merely silent: the outputs stay valid (sigma < 2 deg), they are not ALIGNED
    assert after.valid_frac > 0.99 and after.aligned_frac == 0.0


def test_consumer_calm_sea_says_degraded_on_the_wire():
    _, frames = sim_frames("ship-consumer-calm", duration=40.0, seed=1, sensor_model="widened")
    fw, rx, _ = run_firmware(frames)
    late = [o for _, o in rx.outputs if o.tov_us > 30e6]
    assert late and all(o.mode is not Mode.ALIGNED for o in late)
    # a consumer part's tilt is not good to 0.2 deg in calm water, and the unit says so per channel
    assert all(o.rp_integrity is Integrity.DEGRADED and o.att_valid for o in late)
    assert math.degrees(max(fw.attitude_sigma()[:2])) > 0.2


def test_adis16465_unit_whose_honest_3_sigma_is_inside_the_budget_reaches_aligned():
    # the failure it prevents: an honest sigma that can never reach ALIGNED (the phase-1
    # prototype's widest-class consider term and 0.05 deg threshold kept every unit in FINE)
    [res] = run_consistency_job(("ship-ss5", "adis16465", 1, 60.0, 20.0, ("default",), "widened"))
    assert res.aligned_frac > 0.2
    assert all(a.inside_3sigma >= 0.99 and a.longest_bad_s <= 1.0 for a in res.axes)
