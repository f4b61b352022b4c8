"""The issue-13 field case end to end (consumer IMU, widened sensor model, calm sea, default
configuration otherwise): today's filter reports a sigma several times too small; with the
phase-1 prototype (grade-free prior + honest sigma + integrity rules) no output is claimed good
while its error exceeds 3 sigma."""
from bench.accuracy import run_consistency_job


def test_consumer_calm_sea_ends_with_an_honest_sigma():
    before, after = run_consistency_job(("ship-consumer-calm", "consumer", 1, 60.0, 20.0,
                                         ("default", "wide+integrity"), "widened"))
    # the failure: pitch error far outside the reported 3 sigma while flagged valid
    assert before.axes[1].inside_3sigma < 0.5 and before.axes[1].longest_bad_s > 10.0
    for a in after.axes:
        assert a.inside_3sigma >= 0.99
        assert a.longest_bad_s <= 1.0
    # honest, not merely silent: the outputs stay valid (sigma < 2 deg), they are not ALIGNED
    assert after.valid_frac > 0.99 and after.aligned_frac == 0.0
