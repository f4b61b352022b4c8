"""Simulator runs: scenarios and TOML, determinism, inbound frames (transport), output files."""
import math

import numpy as np
import pytest

from drivers.candump import read_log
from firmware_py.codec import Codec
from firmware_py.frames import ImuSample, MasterNav, MasterPosition
from tools.sim.run import main_sim
from tools.sim.simulation import simulate
from tools.sim.transport import inbound_frames
from tools.sim.writers import TRUTH_COLUMNS, write_outputs
from tools.sim.scenarios import SCENARIOS, Scenario, get_scenario

DEG = math.pi / 180.0
NAMES = ["paper-vehicle-1", "paper-vehicle-2", "ship-ss3", "ship-ss4", "ship-ss5", "ship-ss6",
         "ship-flexure", "ship-dropouts", "ship-quay",
         "ship-ss2", "ship-harbour", "ship-straight", "ship-turns", "ship-consumer-calm",
         "ship-mounting", "ship-thermal", "ship-vibration"]  # issue 13


@pytest.fixture(scope="module")
def codec_factory():
    return lambda: Codec.from_file()


def test_named_scenarios_exist_and_round_trip_through_toml():
    assert sorted(SCENARIOS) == sorted(NAMES)
    for name in NAMES:
        sc = get_scenario(name)
        back = Scenario.from_toml(sc.to_toml("header"))
        assert back == sc, name
    with pytest.raises(ValueError, match="ship-ss5"):
        get_scenario("ship-ss9")


def test_get_scenario_returns_independent_copies():
    a = get_scenario("ship-ss5")
    a.ship.turns.clear()
    assert get_scenario("ship-ss5").ship.turns


def test_overrides_and_validation():
    sc = get_scenario("ship-ss4").with_overrides(duration=12, imu_grade="consumer",
                                                  master__latency_s=0.015)
    assert (sc.duration_s, sc.imu_grade, sc.master.latency_s) == (12.0, "consumer", 0.015)
    with pytest.raises(ValueError, match="no field"):
        sc.with_overrides(master__nonsense=1)
    with pytest.raises(ValueError, match="unknown IMU grade"):
        sc.with_overrides(imu_grade="adis9")
    with pytest.raises(ValueError, match="unknown key"):
        Scenario.from_toml('name = "x"\nspeed = 3\n')
    with pytest.raises(ValueError, match="expected a number"):
        Scenario.from_toml('duration_s = "long"\n')
    # the configuration's rule for scalars (firmware_py.config.coerce_scalar): true is not a number
    with pytest.raises(ValueError, match="duration_s: expected a number, got True"):
        Scenario.from_toml('duration_s = true\n')
    with pytest.raises(ValueError, match="ship.sea_state: expected an integer, got 1.5"):
        Scenario.from_toml('[ship]\nsea_state = 1.5\n')
    assert Scenario.from_toml('duration_s = 12\n').duration_s == 12.0


def test_sea_state_amplitudes_in_the_motion():
    for n, roll_deg in ((3, 3.0), (5, 10.0), (6, 15.0)):
        sc = get_scenario(f"ship-ss{n}").with_overrides(duration=120.0, imu_grade="ideal")
        run = simulate(sc, 1)
        roll = np.degrees(run.truth.bow_att[:, 0])
        assert np.max(np.abs(roll)) == pytest.approx(roll_deg, rel=0.02)
    spec = get_scenario("ship-flexure").with_overrides(duration=600.0, imu_grade="ideal")
    r = np.degrees(simulate(spec, 2).truth.bow_att[:, 0])
    # spectrum model: same RMS as the 10 deg sinusoid, irregular peaks
    assert np.std(r) == pytest.approx(10.0 / math.sqrt(2), rel=0.25)


def test_same_seed_same_run_other_seed_differs():
    sc = get_scenario("ship-dropouts").with_overrides(duration=5.0)
    a, b, c = simulate(sc, 11), simulate(sc, 11), simulate(sc, 12)
    np.testing.assert_array_equal(a.imu_gyro, b.imu_gyro)
    np.testing.assert_array_equal(a.master_att, b.master_att)
    np.testing.assert_array_equal(a.truth.stern_att, b.truth.stern_att)
    assert not np.array_equal(a.imu_gyro, c.imu_gyro)
    assert not np.array_equal(a.truth.stern_att, c.truth.stern_att)


def test_imu_grade_change_keeps_the_motion():
    sc = get_scenario("ship-ss5").with_overrides(duration=3.0)
    a = simulate(sc, 3)
    b = simulate(sc.with_overrides(imu_grade="consumer"), 3)
    np.testing.assert_array_equal(a.truth.stern_att, b.truth.stern_att)
    assert not np.array_equal(a.imu_gyro, b.imu_gyro)


def test_samples_are_typed_and_consistent():
    run = simulate(get_scenario("ship-ss3").with_overrides(duration=2.0), 1)
    imu, m, p = run.imu, run.master, run.positions
    assert len(imu) == 400 and isinstance(imu[0], ImuSample)
    assert imu[0].tov_us == 5000 and imu[-1].tov_us == 2_000_000
    assert isinstance(m[0], MasterNav) and len(m) == 101
    assert isinstance(p[0], MasterPosition) and len(p) == 21
    err = np.degrees([mm.roll for mm in m]) - np.degrees(run.master_true_att[:, 0])
    assert 0.001 < np.std(err) < 0.02


def _decode_all(codec, frames):
    out = []
    for t, cid, data in frames:
        r = codec.decode(cid, data)
        if isinstance(r, (ImuSample, MasterNav, MasterPosition)):
            out.append((t, r))
    return out


def test_inbound_frames_decode_sorted_with_latencies(codec_factory):
    sc = get_scenario("ship-ss5").with_overrides(duration=4.0, master__latency_s=0.012)
    run = simulate(sc, 5)
    frames = list(inbound_frames(run, codec_factory(), 5))
    t = [f[0] for f in frames]
    assert t == sorted(t)
    got = _decode_all(codec_factory(), frames)
    imu = [(a, s) for a, s in got if isinstance(s, ImuSample)]
    nav = [(a, s) for a, s in got if isinstance(s, MasterNav)]
    pos = [s for a, s in got if isinstance(s, MasterPosition)]
    assert len(imu) == len(run.imu_t_us) and len(nav) == len(run.master_t_us)
    assert len(pos) == len(run.pos_t_us)
    lat_imu = np.array([a - s.tov_us for a, s in imu])
    assert 300 <= lat_imu.min() and lat_imu.max() <= 300 + 300 + 2 * 250 + 1
    lat_nav = np.array([a - s.tov_us for a, s in nav])
    assert 12_500 <= lat_nav.min() and lat_nav.max() <= 12_500 + 1000 + 4 * 250 + 1
    # wire values within one LSB of the simulated measurement
    g = np.array([s.gyro for _, s in imu])
    assert np.max(np.abs(g - run.imu_gyro)) <= 0.5 * 0.005 * DEG + 1e-12
    r = np.array([s.roll for _, s in nav])
    assert np.max(np.abs(r - run.master_att[:, 0])) <= 0.5 * 0.0005 * DEG + 1e-12


def test_transport_faults_dropouts_loss_clock_offset(codec_factory):
    sc = get_scenario("ship-dropouts").with_overrides(duration=140.0)
    run = simulate(sc, 9)
    assert np.all(run.master_tov_us - run.master_t_us == -3000)
    frames = list(inbound_frames(run, codec_factory(), 9))
    codec = codec_factory()
    ids = set(codec.ids[n] for n in ("MASTER_TIME", "MASTER_VEL", "MASTER_ATT", "MASTER_HEADING",
                                     "MASTER_RATE", "MASTER_POS_LAT", "MASTER_POS_LON"))
    t_master = np.array([t for t, cid, _ in frames if cid in ids]) * 1e-6
    gap = (t_master > 120.0 + 0.05) & (t_master < 125.0)
    assert not np.any(gap)
    assert np.any((t_master > 126.0) & (t_master < 127.0))
    # 1 % loss over all frames
    expected = 3 * len(run.imu_t_us) + 5 * np.sum(~((run.master_t_us >= 120e6) & (run.master_t_us < 125e6))) \
        + 2 * np.sum(~((run.pos_t_us >= 120e6) & (run.pos_t_us < 125e6)))
    lost = 1.0 - len(frames) / expected
    assert lost == pytest.approx(0.01, abs=0.002)


def test_write_outputs_and_reproduce_from_scenario_file(tmp_path, codec_factory):
    sc = get_scenario("paper-vehicle-1").with_overrides(duration=3.0)
    run = simulate(sc, 21)
    paths = write_outputs(run, tmp_path / "a", codec_factory())
    header = paths["truth_csv"].read_text().splitlines()[0].split(",")
    assert header == [c for c, _ in TRUTH_COLUMNS]
    csv = np.loadtxt(paths["truth_csv"], delimiter=",", skiprows=1)
    assert csv.shape == (601, len(TRUTH_COLUMNS))
    np.testing.assert_allclose(csv[:, 1], np.degrees(run.truth.stern_roll), atol=1e-8)
    npz = np.load(paths["truth_npz"])
    np.testing.assert_array_equal(npz["stern_att"], run.truth.stern_att)
    lines = list(read_log(paths["bus_log"]))
    assert len(lines) > 1800
    # the written scenario + its seed reproduce the log exactly
    assert main_sim([str(paths["scenario"]), "-o", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "bus.log").read_bytes() == paths["bus_log"].read_bytes()
    assert main_sim(["ship-ss9", "-o", str(tmp_path / "c")]) == 2


def test_relative_attitude_truth_and_documented_columns():
    from pathlib import Path
    sc = get_scenario("ship-ss3").with_overrides(duration=1.0)
    sc.flexure.static_rad = (0.0, 0.0, 0.0)
    sc.flexure.sigma_rad = (0.0, 0.0, 0.0)
    tr = simulate(sc, 1).truth
    mx, my, mz = sc.mounting_rad
    # small-angle reading of the rotation vector: roll ~ y, pitch ~ x, heading ~ -z
    np.testing.assert_allclose(tr.relative_att[0], [my, mx, -mz], atol=5e-5)
    doc = (Path(__file__).resolve().parents[1] / "docs" / "simulator.md").read_text()
    for name, _ in TRUTH_COLUMNS:
        assert f"`{name}`" in doc, name
