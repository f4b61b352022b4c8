"""Integrity rules (firmware_py/integrity.py): per-channel GOOD / DEGRADED / INVALID and ALIGNED
only while consistent."""
import math

import pytest

from firmware_py.integrity import Channel, IntegrityConfig, IntegrityMonitor

D = math.radians


def test_channels_are_judged_separately():
    m = IntegrityMonitor()
    st = m.assess(0, (D(0.03), D(0.03), D(0.5)), True, False)
    # a heading that has not converged does not cost the receiver its tilt
    assert st.roll_pitch is Channel.GOOD and st.heading is Channel.DEGRADED
    assert st.att_valid and not st.aligned
    st = m.assess(0, (D(0.03), D(3.0), D(0.05)), True, False)
    assert st.roll_pitch is Channel.INVALID and st.heading is Channel.GOOD and not st.att_valid
    st = m.assess(0, (math.nan, 0.0, 0.0), True, False)
    assert st.roll_pitch is Channel.INVALID


def test_degraded_limit_is_configurable_default_0p2_deg():
    assert IntegrityConfig().degraded_sigma_deg == 0.2
    m = IntegrityMonitor(IntegrityConfig(degraded_sigma_deg=0.1))
    assert m.assess(0, (D(0.15),) * 3, True, False).roll_pitch is Channel.DEGRADED
    with pytest.raises(ValueError):
        IntegrityConfig(degraded_sigma_deg=3.0, invalid_sigma_deg=2.0)


def test_small_sigma_with_inconsistent_innovations_is_never_good_nor_aligned():
    # the failure it prevents: ALIGNED at 0.05 deg while the innovations say the model is wrong
    m = IntegrityMonitor()
    for k in range(100):
        st = m.assess(k * 100_000, (D(0.01),) * 3, False, True)
        assert not st.aligned
        assert st.roll_pitch is Channel.DEGRADED and st.heading is Channel.DEGRADED


def test_aligned_after_hold_and_dropped_at_once():
    m = IntegrityMonitor(IntegrityConfig(hold_s=2.0))
    good = (D(0.01), D(0.01), D(0.02))
    assert not m.assess(0, good, True, False).aligned
    assert not m.assess(1_900_000, good, True, False).aligned
    assert m.assess(2_000_000, good, True, False).aligned
    # consistency lost for one step: out of ALIGNED at once, and the hold starts again
    assert not m.assess(2_100_000, good, False, False).aligned
    assert not m.assess(2_200_000, good, True, False).aligned
    assert m.assess(4_200_000, good, True, False).aligned
    assert not m.assess(4_300_000, good, True, False, have_estimate=False).aligned
