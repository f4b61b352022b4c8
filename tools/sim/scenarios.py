"""Simulation scenarios: dataclasses serializable to/from TOML, the sea-state table, named runs.

Units in scenarios are SI (rad, m, s), the field names carry the unit. Sea-state amplitudes are
amplitudes of the equivalent sinusoid (RMS = amp / sqrt(2)) in both motion models; see
docs/simulator.md for the table and its sources.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import typing
from dataclasses import dataclass, field

import numpy as np

from firmware_py.imu_model import MID_GRADE
from tools.sim import tomlio
from tools.sim.motion import Pulse, ShipMotion, Sinusoid, VehicleMotion
from tools.sim.sensors import (SENSOR_MODELS, Dropout, MasterParams, ThermalStep, TransportParams,
                               VibrationLine, get_imu_grade, get_widened_grade)
from tools.sim.truth import FlexureParams

DEG = math.pi / 180.0
ARCMIN = DEG / 60.0


@dataclass
class SeaState:
    """Nominal ship response per sea state (amplitude, period) for each degree of freedom."""
    roll: tuple[float, float]      # (rad, s)
    pitch: tuple[float, float]
    yaw: tuple[float, float]
    heave: tuple[float, float]     # (m, s)
    surge: tuple[float, float]
    sway: tuple[float, float]


SEA_STATES: dict[int, SeaState] = {
    2: SeaState((1.5 * DEG, 8.0), (0.5 * DEG, 5.5), (0.3 * DEG, 10.0), (0.15, 5.5), (0.05, 7.0), (0.1, 8.0)),
    3: SeaState((3.0 * DEG, 9.0), (1.0 * DEG, 6.0), (0.5 * DEG, 10.0), (0.3, 6.0), (0.1, 7.0), (0.2, 9.0)),
    4: SeaState((6.0 * DEG, 9.0), (2.0 * DEG, 6.0), (1.0 * DEG, 10.0), (0.6, 6.5), (0.2, 7.0), (0.4, 9.0)),
    5: SeaState((10.0 * DEG, 9.0), (3.0 * DEG, 6.0), (2.0 * DEG, 10.0), (1.0, 7.0), (0.4, 7.5), (0.8, 9.0)),
    6: SeaState((15.0 * DEG, 10.0), (5.0 * DEG, 7.0), (3.0 * DEG, 12.0), (1.8, 8.0), (0.7, 8.0), (1.2, 10.0)),
}

DOFS = ("roll", "pitch", "yaw", "heave", "surge", "sway")

JONSWAP_GAMMA = 3.3


@dataclass
class ShipParams:
    """Ship motion: per degree of freedom an amplitude and a (peak) period.

    ``motion_model``: ``"sinusoids"`` = one sinusoid per DOF with a seeded random phase;
    ``"spectrum"`` = ``n_components`` sinusoids per DOF with frequencies and amplitudes drawn
    from a JONSWAP-shaped spectrum (gamma 3.3) peaked at the DOF's period, scaled to the same RMS.
    """
    sea_state: int = 5
    motion_model: str = "sinusoids"
    n_components: int = 12
    speed_mps: float = 8.0
    course_rad: float = 0.0
    roll_amp_rad: float = 10.0 * DEG
    roll_period_s: float = 9.0
    pitch_amp_rad: float = 3.0 * DEG
    pitch_period_s: float = 6.0
    yaw_amp_rad: float = 2.0 * DEG
    yaw_period_s: float = 10.0
    heave_amp_m: float = 1.0
    heave_period_s: float = 7.0
    surge_amp_m: float = 0.4
    surge_period_s: float = 7.5
    sway_amp_m: float = 0.8
    sway_period_s: float = 9.0
    turns: list[Pulse] = field(default_factory=list)
    speed_changes: list[Pulse] = field(default_factory=list)

    @classmethod
    def for_sea_state(cls, n: int, **kw) -> "ShipParams":
        if n not in SEA_STATES:
            raise ValueError(f"sea state {n} not tabulated; known: {sorted(SEA_STATES)}")
        ss = SEA_STATES[n]
        vals = {}
        for dof in DOFS:
            amp, per = getattr(ss, dof)
            unit = "rad" if dof in ("roll", "pitch", "yaw") else "m"
            vals[f"{dof}_amp_{unit}"] = amp
            vals[f"{dof}_period_s"] = per
        vals.update(kw)
        return cls(sea_state=n, **vals)

    def _amp_period(self, dof: str):
        unit = "rad" if dof in ("roll", "pitch", "yaw") else "m"
        return getattr(self, f"{dof}_amp_{unit}"), getattr(self, f"{dof}_period_s")

    def build(self, rng: np.random.Generator) -> ShipMotion:
        comps = {}
        for dof in DOFS:
            amp, per = self._amp_period(dof)
            if self.motion_model == "sinusoids":
                comps[dof] = [Sinusoid(amp, per, float(rng.uniform(0, 2 * math.pi)))]
            elif self.motion_model == "spectrum":
                comps[dof] = spectrum_components(amp, per, self.n_components, rng)
            else:
                raise ValueError(f"motion_model {self.motion_model!r}: use 'sinusoids' or 'spectrum'")
        return ShipMotion(self.speed_mps, self.course_rad, comps["roll"], comps["pitch"],
                          comps["yaw"], comps["heave"], comps["surge"], comps["sway"],
                          list(self.turns), list(self.speed_changes))


def spectrum_components(amp: float, period_s: float, n: int, rng: np.random.Generator):
    """Sinusoids sampling a JONSWAP-shaped spectrum peaked at 2*pi/period_s, RMS = amp/sqrt(2).

    Bins span 0.6 .. 2.2 peak frequencies; each component's frequency is jittered inside its bin
    so the sum does not repeat with a short period.
    """
    if amp == 0.0:
        return []
    wp = 2.0 * math.pi / period_s
    edges = np.linspace(0.6 * wp, 2.2 * wp, n + 1)
    dw = edges[1] - edges[0]
    w = edges[:-1] + dw * rng.uniform(0.0, 1.0, n)
    sigma = np.where(w <= wp, 0.07, 0.09)
    s = w ** -5 * np.exp(-1.25 * (wp / w) ** 4) * JONSWAP_GAMMA ** np.exp(
        -(w - wp) ** 2 / (2 * sigma ** 2 * wp ** 2))
    a = np.sqrt(2.0 * s * dw)
    a *= amp / math.sqrt(np.sum(a * a))     # sum a_i^2 / 2 = amp^2 / 2
    ph = rng.uniform(0.0, 2 * math.pi, n)
    return [Sinusoid(float(ai), float(2 * math.pi / wi), float(pi)) for ai, wi, pi in zip(a, w, ph)]


@dataclass
class Scenario:
    """One reproducible simulation: motion, geometry, sensors, transport (SI units)."""
    name: str = "custom"
    description: str = ""
    body: str = "ship"                      # "ship" or "vehicle": which motion table is used
    duration_s: float = 600.0
    imu_rate_hz: float = 200.0
    master_rate_hz: float = 50.0
    position_rate_hz: float = 10.0
    lat_rad: float = 31.0 * DEG
    lon_rad: float = 122.0 * DEG
    h_m: float = 10.0
    lever_arm_m: tuple[float, float, float] = (0.0, -24.0, 0.0)   # stern IMU in master body RFU
    mounting_rad: tuple[float, float, float] = (0.3 * DEG, -0.2 * DEG, 0.4 * DEG)
    flexure: FlexureParams = field(default_factory=lambda: FlexureParams(
        static_rad=(2.0 * ARCMIN, 0.5 * ARCMIN, 1.0 * ARCMIN),
        sigma_rad=(1.0 * ARCMIN, 1.5 * ARCMIN, 0.5 * ARCMIN), tau_s=(8.0, 8.0, 12.0)))
    # the mid-class unit (one place: firmware_py.imu_model.MID_GRADE); the firmware's default
    # (imu_grade = "adaptive") identifies whatever grade is simulated
    imu_grade: str = MID_GRADE
    imu_temp_c: float = 25.0                # case temperature at switch-on, degC
    sensor_model: str = "datasheet"         # "datasheet" | "widened" (tools/sim/sensors.py)
    # a change of the surroundings during the run; the widened model warms the case and turns
    # temperature into bias (the datasheet model has neither: its IMU_TEMP stays imu_temp_c)
    thermal_step: ThermalStep = field(default_factory=ThermalStep)
    # the hull's structural vibration at the unit (tools/sim/sensors.py); none by default
    hull_vibration: list[VibrationLine] = field(default_factory=list)
    ship: ShipParams = field(default_factory=ShipParams)
    vehicle: VehicleMotion = field(default_factory=VehicleMotion)
    master: MasterParams = field(default_factory=MasterParams)
    transport: TransportParams = field(default_factory=TransportParams)

    def validate(self) -> None:
        if self.body not in ("ship", "vehicle"):
            raise ValueError(f"body {self.body!r}: use 'ship' or 'vehicle'")
        get_imu_grade(self.imu_grade)
        if self.sensor_model not in SENSOR_MODELS:
            raise ValueError(f"sensor_model {self.sensor_model!r}: use one of {', '.join(SENSOR_MODELS)}")
        if self.sensor_model == "widened":
            get_widened_grade(self.imu_grade)
        self.thermal_step.validate()
        for line in self.hull_vibration:
            line.validate()
        if self.thermal_step.k != 0.0 and self.sensor_model != "widened":
            raise ValueError("thermal_step needs sensor_model = \"widened\" (the datasheet model "
                             "has no temperature dependence)")
        for name in ("imu_rate_hz", "master_rate_hz", "position_rate_hz"):
            r = getattr(self, name)
            if r <= 0 or abs(1e6 / r - round(1e6 / r)) > 1e-9:
                raise ValueError(f"{name}={r}: the period must be a whole number of microseconds")
        if self.duration_s <= 0:
            raise ValueError("duration_s must be positive")

    def build_motion(self, rng: np.random.Generator):
        return self.ship.build(rng) if self.body == "ship" else copy.deepcopy(self.vehicle)

    def to_toml(self, header: str = "") -> str:
        return tomlio.dumps(self, header)

    @classmethod
    def from_toml(cls, text: str) -> "Scenario":
        sc = tomlio.loads(cls, text, ignore=("run",))
        sc.validate()
        return sc

    def with_overrides(self, **kw) -> "Scenario":
        """Copy with fields replaced and validated.

        Keys: field names, nested paths with ``__`` or ``.`` (``master__latency_s=0.02``), or the
        aliases ``duration``, ``grade``/``imu``, ``lever_arm``, ``mounting``.
        """
        out = copy.deepcopy(self)
        aliases = {"duration": "duration_s", "grade": "imu_grade", "imu": "imu_grade",
                   "lever_arm": "lever_arm_m", "mounting": "mounting_rad"}
        for key, value in kw.items():
            path = aliases.get(key, key).replace("__", ".").split(".")
            obj = out
            for p in path[:-1]:
                if not dataclasses.is_dataclass(obj) or not hasattr(obj, p):
                    raise ValueError(f"override {key!r}: no field {p!r}")
                obj = getattr(obj, p)
            last = path[-1]
            if not dataclasses.is_dataclass(obj) or last not in {f.name for f in dataclasses.fields(obj)}:
                raise ValueError(f"override {key!r}: no field {last!r} in {type(obj).__name__}")
            hint = typing.get_type_hints(type(obj))[last]
            if isinstance(value, tuple):
                value = list(value)
            if not dataclasses.is_dataclass(value) and not (isinstance(value, list) and value
                                                            and dataclasses.is_dataclass(value[0])):
                value = tomlio._convert(hint, value, key)
            setattr(obj, last, value)
        out.validate()
        return out


# --------------------------------------------------------------------------- named scenarios

def _paper_vehicle_1() -> Scenario:
    # straight, right 90 deg, straight, braking 15 -> 5 m/s, accelerate, left 90, straight
    turns = [Pulse(60.0, 15.0, 90 * DEG), Pulse(240.0, 15.0, -90 * DEG),
             Pulse(420.0, 20.0, 180 * DEG)]
    speed = [Pulse(20.0, 15.0, 5.0), Pulse(150.0, 5.0, -10.0), Pulse(180.0, 12.0, 10.0),
             Pulse(330.0, 4.0, -12.0), Pulse(345.0, 15.0, 12.0), Pulse(540.0, 6.0, -8.0)]
    veh = VehicleMotion(speed_mps=10.0, course_rad=45 * DEG, turns=turns, speed_changes=speed,
                        grade=[Sinusoid(0.01, 120.0, 0.3), Sinusoid(0.004, 35.0, 1.1)],
                        vibration_roll=[Sinusoid(0.02 * DEG, 0.7, 0.0)],
                        vibration_pitch=[Sinusoid(0.03 * DEG, 0.9, 0.5)])
    return Scenario(name="paper-vehicle-1", description="road test like the paper: master at "
                    "the front, MEMS on a rod 20 m behind; straights, 90 deg turns, braking",
                    body="vehicle", duration_s=600.0, lever_arm_m=(0.0, -20.0, 0.0),
                    flexure=FlexureParams(), vehicle=veh)


def _paper_vehicle_2() -> Scenario:
    # S-curves and repeated stop-and-go, denser manoeuvring
    turns = [Pulse(40.0 + 50.0 * i, 10.0, (60 if i % 2 == 0 else -60) * DEG) for i in range(10)]
    speed = [Pulse(30.0 + 55.0 * i, 4.0, -6.0) for i in range(9)] + \
            [Pulse(36.0 + 55.0 * i, 8.0, 6.0) for i in range(9)]
    veh = VehicleMotion(speed_mps=12.0, course_rad=300 * DEG, turns=turns, speed_changes=speed,
                        grade=[Sinusoid(0.02, 90.0, 2.0)],
                        vibration_roll=[Sinusoid(0.03 * DEG, 0.6, 0.2)],
                        vibration_pitch=[Sinusoid(0.04 * DEG, 0.8, 1.3)])
    return Scenario(name="paper-vehicle-2", description="road test, S-curves and stop-and-go, "
                    "20 m rod", body="vehicle", duration_s=600.0, lever_arm_m=(0.0, -20.0, 0.0),
                    flexure=FlexureParams(), vehicle=veh)


def _ship(n: int) -> Scenario:
    ship = ShipParams.for_sea_state(n, turns=[Pulse(300.0, 60.0, 30 * DEG)])
    return Scenario(name=f"ship-ss{n}", description=f"ship at 8 m/s in sea state {n}, "
                    "one 30 deg course change", ship=ship)


def _ship_flexure() -> Scenario:
    sc = _ship(5)
    sc.name = "ship-flexure"
    sc.description = "sea state 5 with strong hull flexure (static 6', dynamic 3' per axis)"
    sc.flexure = FlexureParams(static_rad=(6.0 * ARCMIN, 2.0 * ARCMIN, 3.0 * ARCMIN),
                               sigma_rad=(3.0 * ARCMIN, 3.0 * ARCMIN, 2.0 * ARCMIN),
                               tau_s=(6.0, 6.0, 10.0))
    sc.ship.motion_model = "spectrum"
    return sc


def _ship_dropouts() -> Scenario:
    sc = _ship(4)
    sc.name = "ship-dropouts"
    sc.description = ("sea state 4; master dropouts (5 s, 30 s, 2 s), 1 % frame loss, 20 ms "
                      "master latency, -3 ms master clock offset")
    sc.master.latency_s = 0.020
    sc.transport = TransportParams(frame_loss=0.01, clock_offset_us=-3000, master_jitter_s=0.002,
                                   dropouts=[Dropout(120.0, 5.0), Dropout(250.0, 30.0),
                                             Dropout(450.0, 2.0)])
    return sc


def _ship_harbour() -> Scenario:
    # moored / manoeuvring in a harbour: almost no excitation, the hard case for observability
    # (tilt against accelerometer bias, heading against gyro bias)
    ship = ShipParams(sea_state=1, speed_mps=1.0, roll_amp_rad=0.4 * DEG, roll_period_s=7.0,
                      pitch_amp_rad=0.15 * DEG, pitch_period_s=5.0, yaw_amp_rad=0.1 * DEG,
                      yaw_period_s=12.0, heave_amp_m=0.05, heave_period_s=5.0, surge_amp_m=0.02,
                      surge_period_s=7.0, sway_amp_m=0.03, sway_period_s=8.0)
    return Scenario(name="ship-harbour", description="calm harbour: 1 m/s, roll 0.4 deg at 7 s, "
                    "no course change", ship=ship)


def _ship_straight() -> Scenario:
    sc = _ship(3)
    sc.name = "ship-straight"
    sc.description = "sea state 3, straight run at 8 m/s due east (no course change)"
    sc.ship.turns = []
    sc.ship.course_rad = 90 * DEG
    return sc


def _ship_consumer_calm() -> Scenario:
    # the issue-13 field case: consumer-grade IMU with the widened sensor model in a calm sea
    sc = _ship(3)
    sc.name = "ship-consumer-calm"
    sc.description = ("issue-13 field case: consumer IMU, widened sensor model (10 mg, 3000 ppm, "
                      "0.3 deg full misalignment), sea state 3, straight")
    sc.ship.turns = []
    sc.imu_grade = "consumer"
    sc.sensor_model = "widened"
    return sc


def _ship_mounting() -> Scenario:
    # a unit installed degrees off the axes it was configured with (the configuration says 0):
    # the coarse attitude starts degrees off, the hard case for the small-angle filter
    # (firmware_py/reanchor.py), in the calm water where nothing hides it
    sc = _ship_harbour()
    sc.name = "ship-mounting"
    sc.description = ("calm harbour as ship-harbour, the unit mounted 3.9 deg off its configured "
                      "axes (mounting rotation (2, -1.5, 3) deg)")
    sc.mounting_rad = (2.0 * DEG, -1.5 * DEG, 3.0 * DEG)
    return sc


def _ship_thermal() -> Scenario:
    # the surroundings change while the ship is at sea: sun on the radome warms the case 20 K on
    # top of its own warm-up. The bias follows the temperature by the unit's tempco, far beyond
    # its in-run instability (an ADIS16465 gyro: 0.02 deg/s against 2 deg/h), and the unit
    # reports the temperature in IMU_TEMP (firmware_py/thermal.py)
    sc = _ship(5)
    sc.name = "ship-thermal"
    sc.description = ("sea state 5, widened sensor model, the case 20 K warmer from 30 s on "
                      "(first order, 60 s): bias drift reported through IMU_TEMP")
    sc.sensor_model = "widened"
    sc.thermal_step = ThermalStep(k=20.0, at_s=30.0, tau_s=60.0)
    return sc


def _ship_vibration() -> Scenario:
    # a hull vibrates at the propeller's blade rate and the engine's firing rate; ISO 6954 allows
    # several mm/s on board. To a variance of second differences such lines were the unit's
    # noise: an ADIS16465 was read as the widest class (firmware_py/grade_id.py)
    sc = _ship(5)
    sc.name = "ship-vibration"
    sc.description = ("sea state 5, the hull vibrating at the unit: 10 Hz (5 mm/s, 0.005 deg) and "
                      "25 Hz (3 mm/s, 0.002 deg) on every axis")
    sc.hull_vibration = [VibrationLine(10.0, 5e-3, 0.005 * DEG), VibrationLine(25.0, 3e-3, 0.002 * DEG)]
    return sc


def _ship_turns() -> Scenario:
    sc = _ship(4)
    sc.name = "ship-turns"
    # the first turn early, so that short Monte Carlo runs (60-180 s) see it
    sc.description = "sea state 4, a +90 deg turn at 20 s, -90 at 100 s, +45 at 300 s, -45 at 450 s"
    sc.ship.turns = [Pulse(20.0, 40.0, 90 * DEG), Pulse(100.0, 40.0, -90 * DEG),
                     Pulse(300.0, 40.0, 45 * DEG), Pulse(450.0, 40.0, -45 * DEG)]
    return sc
def _ship_quay() -> Scenario:
    # moored: no way on, a gentle harbour swell. The IMU sees little more than its own noise, so
    # consecutive frames often quantize to the same bytes (the replay guard must keep them all).
    ship = ShipParams(sea_state=1, speed_mps=0.0, roll_amp_rad=0.3 * DEG, roll_period_s=8.0,
                      pitch_amp_rad=0.1 * DEG, pitch_period_s=6.0, yaw_amp_rad=0.05 * DEG,
                      yaw_period_s=20.0, heave_amp_m=0.05, heave_period_s=6.0, surge_amp_m=0.02,
                      surge_period_s=30.0, sway_amp_m=0.03, sway_period_s=25.0)
    return Scenario(name="ship-quay", description="moored at the quay: no speed, roll 0.3 deg, "
                    "pitch 0.1 deg, heave 5 cm (harbour swell)", ship=ship)


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    _paper_vehicle_1(), _paper_vehicle_2(), _ship(3), _ship(4), _ship(5), _ship(6),
    _ship_flexure(), _ship_dropouts(), _ship_quay(), _ship(2), _ship_harbour(), _ship_straight(), _ship_turns(),
    _ship_consumer_calm(), _ship_mounting(), _ship_thermal(), _ship_vibration())}


def get_scenario(name: str) -> Scenario:
    """A fresh copy of a named scenario."""
    try:
        return copy.deepcopy(SCENARIOS[name])
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
