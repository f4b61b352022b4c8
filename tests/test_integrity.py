"""Integrity rules (firmware_py/integrity.py): per-channel GOOD / DEGRADED / INVALID, the ALIGNED
condition only while consistent, and the v1.0 rules when switched off."""
import math

import pytest

from sigma_reference import reported_sigma
from firmware_py.integrity import AttitudeIntegrity, Channel, IntegrityConfig, IntegrityState, channel_state

D = math.radians


class _Step:
    flexure_mismatch = 1.0          # the hull as modelled
    increment_factor = (1.0, 1.0, 1.0)  # the mounting moves as its variance allows
    drag_var = (0.0, 0.0, 0.0)

    def __init__(self, nis):
        self.nis_vel = self.nis_att = nis


def _started_engine():
    from firmware_py.alignment import AlignmentConfig, MasterMeasurement, TransferAlignment
    ta = TransferAlignment(AlignmentConfig())
    ta.start(1_000_000, MasterMeasurement(1_000_000, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)),
             0.7, 0.1, 0.0)
    return ta


def monitor(nis: float | None = 3.0, **cfg) -> AttitudeIntegrity:
    """A monitor whose NIS window is full of ``nis`` per group (3 = consistent, 3 dof)."""
    m = AttitudeIntegrity(IntegrityConfig(**cfg))
    if nis is not None:
        for _ in range(m.nis.cfg.window):
            m.on_update(_Step(nis))
    return m


def test_channels_are_judged_separately():
    m = monitor()
    st = m.assess((D(0.03), D(0.03), D(0.5)))
    # a heading that has not converged does not cost the receiver its tilt
    assert st.roll_pitch is Channel.GOOD and st.heading is Channel.DEGRADED
    assert st.att_valid and not st.aligned_ok
    st = m.assess((D(0.03), D(3.0), D(0.05)))
    assert st.roll_pitch is Channel.INVALID and st.heading is Channel.GOOD and not st.att_valid
    assert m.assess((math.nan, 0.0, 0.0)).roll_pitch is Channel.INVALID
    st = m.assess(None)       # no estimate: both channels INVALID on the wire
    assert (st.roll_pitch, st.heading, st.att_valid) == (Channel.INVALID, Channel.INVALID, False)


def test_degraded_limit_is_configurable_default_0p2_deg():
    assert IntegrityConfig().degraded_sigma_deg == 0.2
    assert monitor(degraded_sigma_deg=0.1).assess((D(0.15),) * 3).roll_pitch is Channel.DEGRADED
    assert monitor().assess((D(0.15),) * 3).roll_pitch is Channel.GOOD
    with pytest.raises(ValueError):
        IntegrityConfig(degraded_sigma_deg=3.0, invalid_sigma_deg=2.0)


def test_small_sigma_with_inconsistent_innovations_is_never_good_nor_aligned():
    # the failure it prevents: ALIGNED at 0.05 deg while the innovations say the model is wrong
    st = monitor(nis=12.0).assess((D(0.01),) * 3)
    assert not st.aligned_ok and st.inconsistent
    assert st.roll_pitch is Channel.DEGRADED and st.heading is Channel.DEGRADED
    # a window not yet full is not "consistent" either: no ALIGNED on a few steps
    st = monitor(nis=None).assess((D(0.01),) * 3)
    assert not st.aligned_ok and not st.inconsistent
    assert monitor().assess((D(0.01),) * 3).aligned_ok


def test_aligned_thresholds_keep_3_sigma_inside_the_pointing_budget():
    c = IntegrityConfig()
    assert 3 * c.aligned_rp_sigma_deg <= c.degraded_sigma_deg and 3 * c.aligned_heading_sigma_deg <= c.degraded_sigma_deg
    assert not monitor().assess((D(0.07), D(0.01), D(0.01))).aligned_ok


def test_switched_off_applies_the_v1_0_rules():
    m = AttitudeIntegrity(IntegrityConfig(), enabled=False)
    for _ in range(60):
        m.on_update(_Step(50.0))           # wildly inconsistent: v1.0 does not look
    st = m.assess((D(0.01),) * 3)
    assert (st.roll_pitch, st.heading) == (Channel.NOT_REPORTED, Channel.NOT_REPORTED)
    assert st.att_valid and st.aligned_ok and not st.inconsistent
    assert not m.assess((D(2.5), 0.0, 0.0)).att_valid


def test_nis_verdicts_follow_every_filter_step_and_a_new_start():
    # assess derives the window's verdicts once per filter step: they must still change at the
    # step that changes them, and a new alignment (start) must forget them
    m = monitor()
    sig = (D(0.01),) * 3
    assert m.assess(sig).aligned_ok and m.assess(sig).aligned_ok      # asked twice, one step
    steps = 0
    while not m.assess(sig).inconsistent:       # large innovations, one step at a time
        m.on_update(_Step(12.0))
        steps += 1
        assert steps <= m.nis.cfg.window
    st = m.assess(sig)
    assert not st.aligned_ok and st.roll_pitch is Channel.DEGRADED
    m.start(_started_engine())                                 # a fresh window: not full, so neither verdict
    st = m.assess(sig)
    assert not st.inconsistent and not st.aligned_ok and st.roll_pitch is Channel.GOOD


def test_one_filter_step_renews_the_reported_sigma_and_the_verdicts_together():
    # sigma's inflation and consider terms and assess's verdicts come from one per-step record:
    # the step that changes the NIS window and P must renew every part of it, for every engine
    ta, other = _started_engine(), _started_engine()
    m = AttitudeIntegrity(IntegrityConfig())
    m.start(ta)
    for _ in range(m.nis.cfg.window):
        m.on_update(_Step(3.0))
    small = (D(0.01),) * 3
    before, st = m.sigma(ta), m.assess(small)
    assert st.aligned_ok and m.sigma(ta) == before
    n0 = ta.layout.nabla.start
    p0 = tuple(float(ta.kf.P[i, i]) for i in range(n0, n0 + 3))

    def reference(engine):      # derived afresh, nothing remembered
        return reported_sigma(engine, m.nis.inflation(), p0)

    assert before == reference(ta)
    ta.kf.P[n0, n0] *= 0.25                     # the step observed the accelerometer bias ...
    ta.kf.P[n0 + 1, n0 + 1] *= 0.25
    m.on_update(_Step(60.0))                    # ... and its innovations were too large
    after = m.sigma(ta)
    assert after == reference(ta) and after != before
    assert m.nis.inflation() > 1.0
    st = m.assess(small)
    assert st.inconsistent and not st.aligned_ok and st.roll_pitch is Channel.DEGRADED
    assert m.sigma(other) == reference(other) != after      # another engine, the same step
    assert m.sigma(ta) == after


def _fresh_state(m: AttitudeIntegrity, sigma) -> IntegrityState:
    """The verdict built from the rules directly (nothing shared, nothing remembered)."""
    c, mon = m.cfg, m.nis
    sr, sp, sh = sigma
    consistent, too_large = mon.consistent(), mon.too_large()
    rp = channel_state(max(sr, sp), c.degraded_sigma_deg, c.invalid_sigma_deg, too_large)
    hd = channel_state(sh, c.degraded_sigma_deg, c.invalid_sigma_deg, too_large)
    lim_rp, lim_h = D(c.aligned_rp_sigma_deg), D(c.aligned_heading_sigma_deg)
    tight = sr < lim_rp and sp < lim_rp and sh < lim_h
    return IntegrityState(rp, hd, Channel.INVALID not in (rp, hd),
                          rp is Channel.GOOD and hd is Channel.GOOD and consistent and tight,
                          mon.full() and not consistent)


def test_shared_verdicts_equal_the_rules_applied_afresh():
    # assess hands out one IntegrityState per (channel states, tight, window verdicts): on every
    # side of every limit, with the window filling, consistent, too large and too small, the shared
    # state must be the one the rules build afresh (and built once per such slot, not per call)
    limits = (0.066, 0.2, 2.0)
    values = [D(x) for x in (0.01, 0.1, 0.5, 3.0)]
    values += [D(x) * f for x in limits for f in (1 - 1e-15, 1.0, 1 + 1e-15)]
    values += [math.nan, math.inf]
    sigmas = [(a, b, h) for a in values for b in values[::3] + [math.nan] for h in values[::2]]
    m = AttitudeIntegrity(IntegrityConfig())
    built: dict = {}        # id -> state (kept alive, so an id is never reused)
    for nis in [None, 3.0] + [3.0] * 60 + [12.0] * 60 + [0.2] * 60:
        if nis is not None:
            m.on_update(_Step(nis))
        for s in sigmas:
            st = m.assess(s)
            assert st == _fresh_state(m, s), (nis, s)
            assert m.assess(s) is st
            built[id(st)] = st
    assert len(built) <= 3 * 3 * 2 * 3         # channel states x tight x window verdicts
    kinds = {(st.roll_pitch, st.heading, st.aligned_ok, st.inconsistent) for st in built.values()}
    assert {k[0] for k in kinds} == {Channel.GOOD, Channel.DEGRADED, Channel.INVALID}
    assert any(k[2] for k in kinds) and any(k[3] for k in kinds)
    assert m.assess(None) == IntegrityState(Channel.INVALID, Channel.INVALID, False, False, False)
