"""Firmware configuration: one place for every default, loaded from TOML text and validated.

Units are part of the key names (``_hz``, ``_s``, ``_m``, ``_deg``), so a value given without its
unit is an unknown key, not a silent mistake. Degrees exist only here, at the edge: the dataclasses
keep the configured values, and the ``*_rad`` helpers convert.

Parsing takes TOML *text* (``tomllib.loads``); reading the file belongs to the caller (tools/drivers),
which keeps this module free of I/O.
"""
from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any, get_type_hints

from . import n2k, nmea0183
# choice lists and shared bounds: defined once by the modules that implement them
from .alignment_config import DELAY_MAX_S, LEVER_ARM_MAX_M, RATE_SOURCES
from .imu_model import DEFAULT_IMU_GRADE, IMU_GRADE_CHOICES
from .kalman import FILTERS
from .measurements import H_VARIANTS

BUS_INTERFACES = ("socketcan", "virtual", "udp_multicast")   # drivers/bus.py implements these


class ConfigError(ValueError):
    """A configuration value or key is wrong; the message names the key and what is expected."""


# Plausible range of every numeric option, inclusive, in the option's own unit: a value outside is
# a typo or a misunderstanding (aligned_hold_s = 1e9, bitrate = 12), refused by name. One table,
# so the limits are documented and tested in one place (tests/test_config.py checks that every
# numeric field of every section has an entry).
RANGES: dict[tuple[str, str], tuple[float, float]] = {
    ("bus", "bitrate"): (10_000, 1_000_000),                 # classic CAN
    ("rates", "loop_hz"): (10.0, 1000.0),
    ("rates", "imu_hz"): (100.0, 400.0),
    ("rates", "master_hz"): (10.0, 100.0),
    ("rates", "output_hz"): (1.0, 400.0),
    ("rates", "accuracy_hz"): (0.1, 100.0),
    ("rates", "diagnostics_hz"): (0.1, 10.0),
    ("rates", "filter_hz"): (0.1, 100.0),
    ("alignment", "lever_arm_sigma_m"): (0.001, 50.0),
    ("alignment", "mounting_sigma_deg"): (0.001, 45.0),
    ("alignment", "master_vel_sigma_mps"): (1e-4, 10.0),
    ("alignment", "master_att_sigma_deg"): (1e-4, 5.0),
    ("alignment", "master_heading_sigma_deg"): (1e-4, 10.0),
    ("alignment", "delay_s"): (-0.5, 0.5),                   # the loop accepts at most 0.5 s
    ("alignment", "delay_sigma_s"): (1e-4, 0.5),
    ("alignment", "flexure_sigma_arcmin"): (0.01, 60.0),
    ("alignment", "flexure_tau_s"): (0.1, 600.0),
    ("thresholds", "aligned_roll_pitch_sigma_deg"): (0.001, 5.0),
    ("thresholds", "aligned_heading_sigma_deg"): (0.001, 10.0),
    ("thresholds", "aligned_hold_s"): (0.01, 600.0),
    ("thresholds", "master_timeout_periods"): (1.0, 100.0),
    ("thresholds", "imu_timeout_periods"): (1.0, 1000.0),
    ("thresholds", "max_master_age_s"): (0.01, 10.0),
    ("thresholds", "max_future_s"): (0.001, 1.0),
    ("thresholds", "max_master_age_drift_s"): (0.0005, 1.0),
    ("thresholds", "coast_max_s"): (1.0, 86_400.0),
    ("thresholds", "max_attitude_sigma_deg"): (0.01, 90.0),
    ("thresholds", "degraded_sigma_deg"): (0.001, 90.0),
    ("thresholds", "max_extrapolation_s"): (0.001, 1.0),
    ("calibration", "save_interval_s"): (0.1, 86_400.0),
    ("nmea0183", "baud"): (4800, 921_600),
    ("nmea2000", "bitrate"): (250_000, 250_000),             # NMEA 2000 has one bit rate
    ("nmea2000", "address"): (0, 251),
    ("nmea2000", "unique_number"): (0, (1 << 21) - 1),
    ("nmea2000", "manufacturer_code"): (0, (1 << 11) - 1),
    ("nmea2000", "device_instance"): (0, 255),
    ("nmea2000", "system_instance"): (0, 15),
    ("nmea2000", "attitude_hz"): (0.01, n2k.MAX_RATE_HZ),
    ("nmea2000", "heading_hz"): (0.01, n2k.MAX_RATE_HZ),
    ("nmea2000", "rate_of_turn_hz"): (0.01, n2k.MAX_RATE_HZ),
    ("nmea2000", "system_time_hz"): (0.01, n2k.MAX_RATE_HZ),
}


@dataclass
class BusSection:
    # the one default bus of run, emulate, listen and monitor: a bus other processes can join
    # (python-can's virtual bus is in-process only)
    interface: str = "socketcan"        # socketcan | virtual | udp_multicast
    channel: str = "vcan0"
    bitrate: int = 500000

    def validate(self, where: str) -> None:
        _choice(where, "interface", self.interface, BUS_INTERFACES)
        _positive(where, "bitrate", self.bitrate)
        if not self.channel:
            raise ConfigError(f"{where}.channel: must not be empty")


@dataclass
class RatesSection:
    loop_hz: float = 200.0              # fixed loop period (housekeeping ticks)
    imu_hz: float = 200.0               # expected IMU rate (timeouts are derived from it)
    master_hz: float = 50.0             # expected master rate
    output_hz: float = 100.0            # STERN_ATTITUDE / STERN_TIME / STERN_RATE
    accuracy_hz: float = 10.0           # STERN_ACCURACY
    diagnostics_hz: float = 1.0         # DIAG_*
    filter_hz: float = 10.0             # Kalman update rate (master sets in between are not used)

    def validate(self, where: str) -> None:
        for f in fields(self):
            _positive(where, f.name, getattr(self, f.name))
        _between(where, "imu_hz", self.imu_hz, 100.0, 400.0)
        _between(where, "master_hz", self.master_hz, 10.0, 100.0)
        _between(where, "loop_hz", self.loop_hz, 10.0, 1000.0)
        if self.output_hz > self.imu_hz:
            raise ConfigError(f"{where}.output_hz: {self.output_hz} Hz exceeds imu_hz ({self.imu_hz} Hz); "
                              "outputs are driven by new IMU samples")
        if self.filter_hz > self.master_hz:
            raise ConfigError(f"{where}.filter_hz: {self.filter_hz} Hz exceeds master_hz ({self.master_hz} Hz)")


@dataclass
class AlignmentSection:
    filter: str = "robust"              # robust | paper | kf
    h_variant: str = "full"             # full (lever-arm column in H) | paper (literal eq. 8)
    rate_source: str = "master"         # angular rate for the lever-arm term: master | stern
    imu_grade: str = DEFAULT_IMU_GRADE  # adaptive (identified from the samples) | wide | a preset
    lever_arm_m: list[float] = field(default_factory=lambda: [0.0, -24.0, 0.0])   # master body RFU
    lever_arm_sigma_m: float = 1.0
    mounting_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])    # roll, pitch, heading
    mounting_sigma_deg: float = 1.0
    estimate_lever_arm: bool = True
    estimate_mounting: bool = True
    estimate_delay: bool = True
    estimate_flexure: bool = True
    estimate_gyro_scale: bool = True    # gyro scale factors + misalignment (6 states)
    estimate_accel_scale: bool = True   # accelerometer scale factors + misalignment (6 states)
    estimate_accel_rotation: bool = True  # accelerometer triad rotation vs the gyro triad (3 states)
    estimate_gyro_gsens: bool = True    # gyro linear-g, x and y specific force columns (6 states)
    master_vel_sigma_mps: float = 0.02
    master_att_sigma_deg: float = 0.005           # roll, pitch
    master_heading_sigma_deg: float = 0.005
    delay_s: float = 0.0                          # initial master-to-stern delay estimate
    delay_sigma_s: float = 0.02
    flexure_sigma_arcmin: float = 1.5             # dynamic hull flexure, per axis
    flexure_tau_s: float = 8.0                    # its correlation time
    # learn a hull that flexes more than flexure_sigma_arcmin from the flexure states' own
    # spread (the configured level is the floor; docs/consistency.md, phase 20). false: the
    # configured level
    adaptive_flexure: bool = True
    # widen the sigma of a channel whose mounting estimate moves further than its own variance
    # allows: the filter is being dragged by an error it does not model (docs/consistency.md,
    # phase 21). false: no such check
    increment_check: bool = True
    # honest sigma and integrity (issue 13, docs/consistency.md): windowed-NIS sigma inflation,
    # consider terms for what no motion observes, per-channel integrity on the wire (v1.1),
    # ALIGNED only while consistent. false: the v1.0 rules (filter sigma as is)
    integrity_monitor: bool = True

    def validate(self, where: str) -> None:
        _choice(where, "filter", self.filter, FILTERS)
        _choice(where, "h_variant", self.h_variant, H_VARIANTS)
        _choice(where, "rate_source", self.rate_source, RATE_SOURCES)
        _choice(where, "imu_grade", self.imu_grade, IMU_GRADE_CHOICES)
        _vector(where, "lever_arm_m", self.lever_arm_m, LEVER_ARM_MAX_M)
        _vector(where, "mounting_deg", self.mounting_deg, 45.0)
        _positive(where, "lever_arm_sigma_m", self.lever_arm_sigma_m)
        _positive(where, "mounting_sigma_deg", self.mounting_sigma_deg)
        _positive(where, "master_vel_sigma_mps", self.master_vel_sigma_mps)
        _positive(where, "master_att_sigma_deg", self.master_att_sigma_deg)
        _positive(where, "master_heading_sigma_deg", self.master_heading_sigma_deg)
        _positive(where, "delay_sigma_s", self.delay_sigma_s)
        _positive(where, "flexure_sigma_arcmin", self.flexure_sigma_arcmin)
        _positive(where, "flexure_tau_s", self.flexure_tau_s)
        if abs(self.delay_s) > DELAY_MAX_S:
            raise ConfigError(f"{where}.delay_s: {self.delay_s} s is beyond the {DELAY_MAX_S:g} s the loop accepts")

    @property
    def mounting_rad(self) -> tuple[float, float, float]:
        return tuple(math.radians(a) for a in self.mounting_deg)


@dataclass
class ThresholdsSection:
    # ALIGNED when 1-sigma below these (3 sigma inside the 0.2 deg pointing budget) ...
    aligned_roll_pitch_sigma_deg: float = 0.066
    aligned_heading_sigma_deg: float = 0.066
    aligned_hold_s: float = 2.0                   # ... continuously for this long
    master_timeout_periods: float = 2.0           # COASTING after this many missed master periods
    imu_timeout_periods: float = 10.0             # FAULT after this many missed IMU periods
    max_master_age_s: float = 0.5                 # master data older than this on arrival: stale
    max_future_s: float = 0.05                    # time of validity this far ahead of the clock: rejected
    # the master's age on arrival this far from where it started: the bow and stern time bases
    # part (firmware_py/master_age.py); STATUS_TIME_INVALID while it lasts. 5 ms is 0.025 deg at
    # a 5 deg/s roll, half the best sigma the unit reports, and far beyond a CAN bus's floor jitter
    max_master_age_drift_s: float = 0.005
    coast_max_s: float = 600.0                    # beyond this in COASTING the attitude is flagged invalid
    max_attitude_sigma_deg: float = 2.0           # ATT_VALID is cleared above this 1-sigma
    degraded_sigma_deg: float = 0.2               # a channel is DEGRADED above this 1-sigma (v1.1)
    max_extrapolation_s: float = 0.02             # outputs extrapolate at most this far past the newest IMU sample

    def validate(self, where: str) -> None:
        for f in fields(self):
            _positive(where, f.name, getattr(self, f.name))
        if self.degraded_sigma_deg > self.max_attitude_sigma_deg:
            raise ConfigError(f"{where}.degraded_sigma_deg: {self.degraded_sigma_deg} exceeds "
                              f"max_attitude_sigma_deg ({self.max_attitude_sigma_deg})")
        if self.master_timeout_periods < 1.0:
            raise ConfigError(f"{where}.master_timeout_periods: must be >= 1 (got {self.master_timeout_periods})")


@dataclass
class CalibrationSection:
    state_file: str = ""                 # empty: no persistence
    save_interval_s: float = 60.0

    def validate(self, where: str) -> None:
        _positive(where, "save_interval_s", self.save_interval_s)


@dataclass
class Nmea0183Section:
    """NMEA 0183 output (docs/nmea.md); ``shipatt run --nmea0183 TARGET`` adds targets."""
    target: str = ""                    # "" none | serial:/dev/ttyUSB0:38400 | udp:HOST:PORT | file:PATH
    baud: int = 38400                   # serial line rate when the target names none
    sentences: list[str] = field(default_factory=lambda: list(nmea0183.DEFAULT_SENTENCES))
    rates: dict[str, float] = field(default_factory=dict)   # Hz per sentence, e.g. {HDT = 5}; others 10 Hz
    talker: str = nmea0183.DEFAULT_TALKER

    def rates_hz(self) -> dict[str, float]:
        """Every configured sentence with its rate (Hz)."""
        return {n: float(self.rates.get(n, nmea0183.DEFAULT_RATE_HZ)) for n in self.sentences}

    def validate(self, where: str) -> None:
        for n in self.sentences:
            _choice(where, "sentences", n, tuple(nmea0183.SENTENCES))
        if len(set(self.sentences)) != len(self.sentences):
            raise ConfigError(f"{where}.sentences: a sentence is listed twice")
        for n, hz in self.rates.items():
            if n not in self.sentences:
                raise ConfigError(f"{where}.rates.{n}: not one of the configured sentences "
                                  f"({', '.join(self.sentences)})")
            _positive(f"{where}.rates", n, hz)
            _between(f"{where}.rates", n, hz, 0.0, nmea0183.MAX_RATE_HZ)
        if len(self.talker) != 2 or not self.talker.isascii() or not self.talker.isupper():
            raise ConfigError(f"{where}.talker: '{self.talker}' is not a two-letter talker id (e.g. HE, GP, II)")
        if self.baud not in nmea0183.BAUD_RATES:
            raise ConfigError(f"{where}.baud: {self.baud} is not one of {', '.join(map(str, nmea0183.BAUD_RATES))}")
        if self.target:
            try:
                nmea0183.check_target(nmea0183.parse_target(self.target, self.baud), self.rates_hz())
            except ValueError as exc:
                raise ConfigError(f"{where}.target: {exc}") from None


@dataclass
class Nmea2000Section:
    """The NMEA 2000 node on a second CAN port (docs/nmea.md)."""
    interface: str = ""                 # "" none | socketcan | virtual
    channel: str = "can1"
    bitrate: int = 250000
    address: int = 35                   # preferred source address (a stored claimed one wins)
    address_file: str = ""              # where the claimed address is kept across restarts
    unique_number: int = 1              # NAME: 21 bits, unique per unit of one manufacturer
    manufacturer_code: int = 2046       # NAME: 11 bits (2046: none assigned; set yours)
    device_instance: int = 0
    system_instance: int = 0
    attitude_hz: float = 10.0           # PGN 127257
    heading_hz: float = 10.0            # PGN 127250
    rate_of_turn_hz: float = 10.0       # PGN 127251
    system_time_hz: float = 10.0        # PGN 126992

    def validate(self, where: str) -> None:
        if self.interface:
            _choice(where, "interface", self.interface, ("socketcan", "virtual"))
        if self.bitrate != 250000:
            raise ConfigError(f"{where}.bitrate: NMEA 2000 runs at 250000 bit/s (got {self.bitrate})")
        _between(where, "address", self.address, 0, 251)
        _between(where, "unique_number", self.unique_number, 0, (1 << 21) - 1)
        _between(where, "manufacturer_code", self.manufacturer_code, 0, (1 << 11) - 1)
        _between(where, "device_instance", self.device_instance, 0, 255)
        _between(where, "system_instance", self.system_instance, 0, 15)
        for key in _N2K_RATE_KEYS:
            _positive(where, key, getattr(self, key))
            _between(where, key, getattr(self, key), 0.0, n2k.MAX_RATE_HZ)
        from .n2k_node import NodeConfig   # the node's own checks (rates, bus load): one place
        try:
            NodeConfig.from_section(self)
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from None

    def rates_hz(self) -> dict[int, float]:
        """PGN -> rate (Hz) of the cyclic PGNs."""
        return {pgn: getattr(self, key) for key, pgn in _N2K_RATE_KEYS.items()}


_N2K_RATE_KEYS = {"attitude_hz": n2k.ATTITUDE, "heading_hz": n2k.VESSEL_HEADING,
                  "rate_of_turn_hz": n2k.RATE_OF_TURN, "system_time_hz": n2k.SYSTEM_TIME}


@dataclass
class FirmwareConfig:
    bus: BusSection = field(default_factory=BusSection)
    ids: dict[str, int] = field(default_factory=dict)   # message name -> CAN ID override
    rates: RatesSection = field(default_factory=RatesSection)
    alignment: AlignmentSection = field(default_factory=AlignmentSection)
    thresholds: ThresholdsSection = field(default_factory=ThresholdsSection)
    calibration: CalibrationSection = field(default_factory=CalibrationSection)
    nmea0183: Nmea0183Section = field(default_factory=Nmea0183Section)
    nmea2000: Nmea2000Section = field(default_factory=Nmea2000Section)

    def validate(self) -> "FirmwareConfig":
        for f in fields(self):
            section = getattr(self, f.name)
            if is_dataclass(section):
                section.validate(f.name)
                _check_ranges(f.name, section)
        for name, can_id in self.ids.items():
            if not isinstance(can_id, int) or isinstance(can_id, bool) or not 0 <= can_id <= 0x7FF:
                raise ConfigError(f"ids.{name}: must be an 11-bit CAN ID 0..0x7FF (got {can_id!r})")
        if len(set(self.ids.values())) != len(self.ids):
            raise ConfigError("ids: two messages were given the same CAN ID")
        return self


def check_ids(overrides: dict[str, int], protocol_ids: dict[str, int], source: str = "<config>") -> dict[str, int]:
    """The effective CAN ID table (``protocol_ids``: the DBC's, which the caller reads) with the
    ``[ids]`` overrides applied; raises ConfigError for an unknown message or two messages on one
    ID (e.g. STERN_ATTITUDE moved onto IMU_GYRO's 0x0A0)."""
    for name in overrides:
        if name not in protocol_ids:
            close = difflib.get_close_matches(name, list(protocol_ids), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"{source}: ids.{name}: no such message in the protocol{hint}")
    table = {**protocol_ids, **overrides}
    owner: dict[int, str] = {}
    for name, can_id in table.items():
        if can_id in owner:
            first, second = (owner[can_id], name) if name in overrides else (name, owner[can_id])
            raise ConfigError(f"{source}: ids.{second if second in overrides else first} = {can_id:#05x} "
                              f"is also the CAN ID of {first if second in overrides else second}")
        owner[can_id] = name
    return table


def parse_config(text: str, source: str = "<config>") -> FirmwareConfig:
    """Parse and validate TOML text; raises ConfigError naming the file, key and problem."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    try:
        cfg = _build(FirmwareConfig, raw, "")
        return cfg.validate()
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def default_config() -> FirmwareConfig:
    return FirmwareConfig().validate()


def with_overrides(cfg: FirmwareConfig, section: str, **values: Any) -> FirmwareConfig:
    """Copy of ``cfg`` with some values of one section replaced (validated)."""
    new = replace(cfg, **{section: replace(getattr(cfg, section), **values)})
    return new.validate()


def to_toml(cfg: FirmwareConfig) -> str:
    """Render a configuration (e.g. the defaults) as TOML, one section per table."""
    lines: list[str] = []
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        lines.append(f"[{f.name}]")
        items = value.items() if isinstance(value, dict) else ((g.name, getattr(value, g.name)) for g in fields(value))
        for key, v in items:
            lines.append(f"{key} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- helpers

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _build(cls, raw: Any, where: str):
    if not isinstance(raw, dict):
        raise ConfigError(f"{where or 'top level'}: expected a table, got {type(raw).__name__}")
    hints = get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        path = f"{where}.{key}" if where else key
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1, cutoff=0.5)
            hint = f" (did you mean '{close[0]}'? units are part of the key names)" if close else ""
            raise ConfigError(f"unknown key '{path}'{hint}; known keys: {', '.join(names)}")
        hint = hints[key]
        if isinstance(hint, type) and is_dataclass(hint):
            kwargs[key] = _build(hint, value, path)
        elif key == "ids":
            if not isinstance(value, dict):
                raise ConfigError(f"{path}: expected a table of MESSAGE_NAME = id")
            kwargs[key] = dict(value)
        elif getattr(hint, "__origin__", None) is dict:     # a table of NAME = value
            if not isinstance(value, dict):
                raise ConfigError(f"{path}: expected a table of NAME = value")
            kwargs[key] = {k: _coerce(f"{path}.{k}", v, hint.__args__[1]) for k, v in value.items()}
        else:
            kwargs[key] = _coerce(path, value, hint)
    return cls(**kwargs)


# what a TOML value of a scalar field must be (TOML's true is not a number here, though Python's is)
SCALAR_EXPECTED: dict[type, str] = {bool: "true or false", float: "a number", int: "an integer", str: "a string"}


def coerce_scalar(path: str, value: Any, hint: type, error: type[Exception] = ConfigError) -> Any:
    """``value`` for a field of scalar type ``hint`` (a key of :data:`SCALAR_EXPECTED`), an int
    widened for a float; anything else raises ``error`` naming ``path`` (the configuration's and
    the simulator's scenario files share this rule)."""
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is str:
        ok = isinstance(value, str)
    else:
        ok = not isinstance(value, bool) and isinstance(value, (int, float) if hint is float else int)
    if not ok:
        raise error(f"{path}: expected {SCALAR_EXPECTED[hint]}, got {value!r}")
    return float(value) if hint is float else value


def _coerce(path: str, value: Any, hint: Any) -> Any:
    origin = getattr(hint, "__origin__", None)
    if hint in SCALAR_EXPECTED:
        return coerce_scalar(path, value, hint)
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        return [_coerce(f"{path}[{i}]", v, hint.__args__[0]) for i, v in enumerate(value)]
    raise ConfigError(f"{path}: unsupported value {value!r}")


def _check_ranges(where: str, section) -> None:
    for f in fields(section):
        value = getattr(section, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        lo, hi = RANGES[(where, f.name)]
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ConfigError(f"{where}.{f.name}: {value!r} is outside the plausible range {lo:g}..{hi:g}")


def _positive(where: str, key: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{where}.{key}: must be a positive number (got {value!r})")


def _between(where: str, key: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise ConfigError(f"{where}.{key}: {value} is outside the supported range {lo}..{hi}")


def _choice(where: str, key: str, value: str, options: tuple[str, ...]) -> None:
    if value not in options:
        raise ConfigError(f"{where}.{key}: '{value}' is not one of {', '.join(options)}")


def _vector(where: str, key: str, value: list[float], limit: float) -> None:
    if len(value) != 3:
        raise ConfigError(f"{where}.{key}: expected 3 values [x, y, z], got {len(value)}")
    for v in value:
        if not math.isfinite(v) or abs(v) > limit:
            raise ConfigError(f"{where}.{key}: {v} is not a plausible value (|v| <= {limit})")
