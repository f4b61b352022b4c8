import math

import pytest

from firmware_py.config import ConfigError, default_config, parse_config, to_toml, with_overrides


def test_defaults_round_trip_through_toml():
    cfg = default_config()
    again = parse_config(to_toml(cfg))
    assert again == cfg
    assert cfg.rates.imu_hz == 200 and cfg.rates.master_hz == 50 and cfg.rates.output_hz == 100
    assert cfg.alignment.lever_arm_m == [0.0, -24.0, 0.0]


def test_values_are_read_and_converted():
    cfg = parse_config("""
[bus]
interface = "socketcan"
channel = "can0"
[rates]
imu_hz = 400
master_hz = 10
[alignment]
mounting_deg = [0.1, -0.2, 0.3]
filter = "paper"
[ids]
STERN_ATTITUDE = 0x0C8
""")
    assert cfg.bus.channel == "can0"
    assert cfg.rates.imu_hz == 400.0 and isinstance(cfg.rates.imu_hz, float)
    assert cfg.alignment.filter == "paper"
    assert cfg.ids == {"STERN_ATTITUDE": 0x0C8}
    assert cfg.alignment.mounting_rad[2] == pytest.approx(math.radians(0.3))


@pytest.mark.parametrize("text, fragment", [
    ("[rates]\nimu = 200\n", "unknown key 'rates.imu'"),                      # unit missing from the key
    ("[alignment]\nlever_arm = [0, -24, 0]\n", "did you mean 'lever_arm_m'"),
    ("[nonsense]\n", "unknown key 'nonsense'"),
    ("[rates]\nimu_hz = 1000\n", "outside the supported range"),
    ("[rates]\nmaster_hz = -5\n", "must be a positive number"),
    ("[rates]\nimu_hz = \"fast\"\n", "expected a number"),
    ("[alignment]\nfilter = \"ukf\"\n", "not one of robust, paper, kf"),
    ("[alignment]\nlever_arm_m = [0, 24]\n", "expected 3 values"),
    ("[bus]\ninterface = \"serial\"\n", "not one of socketcan"),
    ("[ids]\nSTERN_ATTITUDE = 4096\n", "11-bit"),
    ("[rates\n", "not valid TOML"),
    ("[rates]\noutput_hz = 300\n", "exceeds imu_hz"),
])
def test_bad_configs_give_clear_errors(text, fragment):
    with pytest.raises(ConfigError) as exc:
        parse_config(text, source="unit.toml")
    assert fragment in str(exc.value)
    assert str(exc.value).startswith("unit.toml:")


def test_with_overrides_validates():
    cfg = with_overrides(default_config(), "rates", imu_hz=100.0)
    assert cfg.rates.imu_hz == 100.0
    with pytest.raises(ConfigError):
        with_overrides(default_config(), "rates", imu_hz=50.0)


def test_every_numeric_option_has_a_plausible_range_and_the_defaults_are_inside():
    from dataclasses import fields, is_dataclass

    from firmware_py.config import RANGES
    cfg = default_config()
    numeric = set()
    for f in fields(cfg):
        section = getattr(cfg, f.name)
        if not is_dataclass(section):
            continue
        for g in fields(section):
            v = getattr(section, g.name)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                numeric.add((f.name, g.name))
                lo, hi = RANGES[(f.name, g.name)]
                assert lo <= v <= hi, (f.name, g.name)
    assert numeric == set(RANGES)


@pytest.mark.parametrize("text,match", [
    ("[thresholds]\naligned_hold_s = 1e9\n", "thresholds.aligned_hold_s: 1000000000.0 is outside the plausible range"),
    ("[bus]\nbitrate = 12\n", "bus.bitrate: 12 is outside the plausible range"),
])
def test_implausible_values_are_refused_by_name(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_config(text, "x.toml")


def test_can_ids_must_be_unique_against_the_protocol_table():
    from firmware_py.codec import SCHEMA, load_database
    from firmware_py.config import check_ids
    db = load_database()
    protocol = {n: db.get_message_by_name(n).frame_id for n in SCHEMA}
    with pytest.raises(ConfigError, match="ids.STERN_ATTITUDE = 0x0a0 is also the CAN ID of IMU_GYRO"):
        check_ids({"STERN_ATTITUDE": 0x0A0}, protocol, "x.toml")
    with pytest.raises(ConfigError, match="ids.STERN_ATTITUDEX: no such message"):
        check_ids({"STERN_ATTITUDEX": 0x123}, protocol, "x.toml")
    assert check_ids({"STERN_ATTITUDE": 0x123}, protocol)["STERN_ATTITUDE"] == 0x123


def test_a_file_saved_with_a_byte_order_mark_loads_as_without(tmp_path):
    """Windows editors may start a UTF-8 file with a byte-order mark: not TOML, but not the
    integrator's content either (before: "not valid TOML ... line 1, column 1")."""
    from tools.configtool import load
    text = "[alignment]\nlever_arm_m = [0.5, -20.0, 1.0]\n"
    (tmp_path / "a.toml").write_text(text, encoding="utf-8")
    (tmp_path / "b.toml").write_bytes(b"\xef\xbb\xbf" + text.encode())
    a, b = load(str(tmp_path / "a.toml")), load(str(tmp_path / "b.toml"))
    assert a == b and a.alignment.lever_arm_m == [0.5, -20.0, 1.0]
