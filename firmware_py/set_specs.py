"""The data sets on the wire, keyed by signal name: one place per signal.

For every set, ``ENCODE`` says, message by message, which DBC signal carries what (an expression
over the typed value ``o``; ``pre`` lines may name intermediates), and ``BUILD`` builds the typed
value back from the signals, by name. From these the codec generates straight-line Python: the
encoder returns the packers' argument tuples and the builder unpacks the unpackers' tuples into
locals named like the signals, so no code indexes a signal by position. ``SCHEMA`` (the signal
order of each message's generated packer and unpacker) is derived: the order of ``ENCODE``.

A new signal: its DBC line, one entry in ``ENCODE`` and its use in ``BUILD`` (and the field in
:mod:`firmware_py.frames`), in any order.
"""
from __future__ import annotations

from typing import Callable

from .frames import (Diagnostics, DiagSigma, ImuSample, Integrity, MasterMode, MasterNav, MasterPosition, Mode,
                     Reject, SternAccuracy, SternOutput, SternStatus)

_STATUS = tuple(SternStatus)        # STATUS_* signal i is SternStatus bit i
_MODES = tuple(Mode)
_MASTER_MODES = tuple(MasterMode)
_INTEGRITY = tuple(Integrity)
_STATUS_BITS: dict[int, tuple[int, ...]] = {}        # status word -> its STATUS_* signal values


def status_bits(word: int) -> tuple[int, ...]:
    bits = _STATUS_BITS.get(word)
    if bits is None:            # few distinct status words occur: split each once
        bits = _STATUS_BITS[word] = tuple((word >> i) & 1 for i in range(len(_STATUS)))
    return bits


def status_word(bits) -> SternStatus:
    status = 0
    for i, bit in enumerate(bits):
        if bit:
            status |= 1 << i
    return SternStatus(status)


ERRORS_A = (Reject.UNKNOWN_ID, Reject.DLC, Reject.CRC, Reject.COUNTER, Reject.RANGE)
ERRORS_B = (Reject.INCOMPLETE, Reject.STALE, Reject.TIME)
_STATUS_SIGNALS = {f"STATUS_{f.name}": f"st[{i}]" for i, f in enumerate(_STATUS)}

# set -> {"pre": [lines], message -> {signal: expression over o}}
ENCODE: dict[str, dict] = {
    "IMU": {
        "IMU_GYRO": {"GYRO_X": "o.gyro[0]", "GYRO_Y": "o.gyro[1]", "GYRO_Z": "o.gyro[2]"},
        "IMU_ACCEL": {"ACC_X": "o.accel[0]", "ACC_Y": "o.accel[1]", "IMU_TEMP": "o.temp_c"},
        "IMU_TIME": {"ACC_Z": "o.accel[2]", "IMU_TOV": "o.tov_us", "IMU_GYRO_SAT": "o.gyro_sat",
                     "IMU_ACC_SAT": "o.accel_sat", "IMU_FAULT": "o.fault",
                     "IMU_SAMPLE_CNT": "o.sample_count"},
    },
    "MASTER": {
        "MASTER_TIME": {"MASTER_TOV": "o.tov_us", "MASTER_MODE": "o.mode", "ATT_VALID": "o.att_valid",
                        "VEL_VALID": "o.vel_valid", "RATE_VALID": "o.rate_valid", "POS_VALID": "o.pos_valid"},
        "MASTER_VEL": {"VEL_E": "o.vel_enu[0]", "VEL_N": "o.vel_enu[1]", "VEL_U": "o.vel_enu[2]"},
        "MASTER_ATT": {"ROLL": "o.roll", "PITCH": "o.pitch", "ROLL_PITCH_SIGMA": "o.roll_pitch_sigma"},
        "MASTER_HEADING": {"HEADING": "o.heading", "HEADING_SIGMA": "o.heading_sigma",
                           "VEL_SIGMA": "o.vel_sigma"},
        "MASTER_RATE": {"RATE_X": "o.rate_body[0]", "RATE_Y": "o.rate_body[1]", "RATE_Z": "o.rate_body[2]"},
    },
    "MASTER_POS": {
        "MASTER_POS_LAT": {"LATITUDE": "o.lat", "HEIGHT": "o.height"},
        "MASTER_POS_LON": {"LONGITUDE": "o.lon", "POS_SIGMA": "o.pos_sigma"},
    },
    "STERN_OUTPUT": {
        "pre": ["st = status_bits(int(o.status))"],
        "STERN_ATTITUDE": {"ROLL": "o.roll", "PITCH": "o.pitch", "HEADING": "o.heading",
                           "ATT_VALID": "o.att_valid"},
        "STERN_TIME": {"STERN_TOV": "o.tov_us", "MODE": "o.mode", **_STATUS_SIGNALS,
                       "RP_INTEGRITY": "o.rp_integrity", "HEADING_INTEGRITY": "o.heading_integrity"},
        "STERN_RATE": {"RATE_X": "o.rate_body[0]", "RATE_Y": "o.rate_body[1]", "RATE_Z": "o.rate_body[2]"},
    },
    "STERN_ACCURACY": {
        "STERN_ACCURACY": {"ROLL_SIGMA": "o.roll_sigma", "PITCH_SIGMA": "o.pitch_sigma",
                           "HEADING_SIGMA": "o.heading_sigma"},
    },
    "DIAG": {
        "pre": ["err = o.frame_errors"],
        "DIAG_GYRO_BIAS": {"GYRO_BIAS_X": "o.gyro_bias[0]", "GYRO_BIAS_Y": "o.gyro_bias[1]",
                           "GYRO_BIAS_Z": "o.gyro_bias[2]"},
        "DIAG_ACCEL_BIAS": {"ACC_BIAS_X": "o.accel_bias[0]", "ACC_BIAS_Y": "o.accel_bias[1]",
                            "ACC_BIAS_Z": "o.accel_bias[2]"},
        "DIAG_LEVER_ARM": {"LEVER_ARM_X": "o.lever_arm[0]", "LEVER_ARM_Y": "o.lever_arm[1]",
                           "LEVER_ARM_Z": "o.lever_arm[2]"},
        "DIAG_MOUNTING": {"MOUNT_ROLL": "o.mounting[0]", "MOUNT_PITCH": "o.mounting[1]",
                          "MOUNT_HEADING": "o.mounting[2]"},
        "DIAG_INNOVATION": {"NIS_VEL": "o.nis_vel", "NIS_ATT": "o.nis_att",
                            "R_RATIO_VEL_DB": "ratio_db(o.r_ratio_vel)",
                            "R_RATIO_ATT_DB": "ratio_db(o.r_ratio_att)",
                            "REJECTED_UPDATES": "o.rejected_updates"},
        "DIAG_HEALTH": {"OVERRUNS": "o.overruns", "LATE_TICKS": "o.late_ticks", "LOOP_LOAD": "o.loop_load",
                        "MAX_TICK_TIME": "o.max_tick_time", "TIME_DELAY": "o.time_delay"},
        "DIAG_FRAME_ERRORS_A": {f"ERR_{r.name}": f"err.get(Reject.{r.name}, 0)" for r in ERRORS_A},
        "DIAG_FRAME_ERRORS_B": {**{f"ERR_{r.name}": f"err.get(Reject.{r.name}, 0)" for r in ERRORS_B},
                                "ERR_LOST": "o.lost_frames", "MASTER_AGE_DRIFT": "o.master_age_drift"},
    },
    # protocol v1.1: a set of its own, so a v1.0 log's DIAG sets still complete
    "DIAG_SIGMA": {
        "DIAG_GYRO_BIAS_SIGMA": {f"GYRO_BIAS_SIGMA_{a}": f"o.gyro_bias[{i}]" for i, a in enumerate("XYZ")},
        "DIAG_ACCEL_BIAS_SIGMA": {f"ACC_BIAS_SIGMA_{a}": f"o.accel_bias[{i}]" for i, a in enumerate("XYZ")},
        "DIAG_LEVER_ARM_SIGMA": {f"LEVER_ARM_SIGMA_{a}": f"o.lever_arm[{i}]" for i, a in enumerate("XYZ")},
        "DIAG_MOUNTING_SIGMA": {f"MOUNT_{a}_SIGMA": f"o.mounting[{i}]" for i, a in enumerate(("ROLL", "PITCH", "HEADING"))},
        "DIAG_OBSERVABILITY": {"ACC_BIAS_X_VAR_LEFT": "o.accel_bias_left[0]",
                               "ACC_BIAS_Y_VAR_LEFT": "o.accel_bias_left[1]",
                               "GYRO_BIAS_Z_VAR_LEFT": "o.gyro_bias_z_left"},
    },
}

# set -> expression building the typed value from the signals (locals named like them); `self`
# is the codec (time-of-validity unwrapping)
BUILD: dict[str, str] = {
    "IMU": "ImuSample(self._unwrap(IMU_TOV, self._bits_imu), (GYRO_X, GYRO_Y, GYRO_Z), "
           "(ACC_X, ACC_Y, ACC_Z), IMU_TEMP, IMU_GYRO_SAT, IMU_ACC_SAT, IMU_FAULT, IMU_SAMPLE_CNT)",
    "MASTER": "MasterNav(self._unwrap(MASTER_TOV, self._bits_master), (VEL_E, VEL_N, VEL_U), ROLL, "
              "PITCH, HEADING, (RATE_X, RATE_Y, RATE_Z), _MASTER_MODES[MASTER_MODE], ATT_VALID, "
              "VEL_VALID, RATE_VALID, POS_VALID, ROLL_PITCH_SIGMA, HEADING_SIGMA, VEL_SIGMA)",
    "MASTER_POS": "MasterPosition(LATITUDE, LONGITUDE, HEIGHT, POS_SIGMA)",
    "STERN_OUTPUT": "SternOutput(self._unwrap(STERN_TOV, self._bits_stern), ROLL, PITCH, HEADING, "
                    "(RATE_X, RATE_Y, RATE_Z), _MODES[MODE], status_word(("
                    + ", ".join(_STATUS_SIGNALS) + ")), ATT_VALID, _INTEGRITY[RP_INTEGRITY], "
                    "_INTEGRITY[HEADING_INTEGRITY])",
    "STERN_ACCURACY": "SternAccuracy(ROLL_SIGMA, PITCH_SIGMA, HEADING_SIGMA)",
    "DIAG": "Diagnostics((GYRO_BIAS_X, GYRO_BIAS_Y, GYRO_BIAS_Z), (ACC_BIAS_X, ACC_BIAS_Y, ACC_BIAS_Z), "
            "(LEVER_ARM_X, LEVER_ARM_Y, LEVER_ARM_Z), (MOUNT_ROLL, MOUNT_PITCH, MOUNT_HEADING), "
            "NIS_VEL, NIS_ATT, 10.0 ** (R_RATIO_VEL_DB / 10.0), 10.0 ** (R_RATIO_ATT_DB / 10.0), "
            "REJECTED_UPDATES, OVERRUNS, LATE_TICKS, LOOP_LOAD, MAX_TICK_TIME, TIME_DELAY, {"
            + ", ".join(f"Reject.{r.name}: ERR_{r.name}" for r in ERRORS_A + ERRORS_B) + "}, ERR_LOST, MASTER_AGE_DRIFT)",
    "DIAG_SIGMA": "DiagSigma((GYRO_BIAS_SIGMA_X, GYRO_BIAS_SIGMA_Y, GYRO_BIAS_SIGMA_Z), "
                  "(ACC_BIAS_SIGMA_X, ACC_BIAS_SIGMA_Y, ACC_BIAS_SIGMA_Z), "
                  "(LEVER_ARM_SIGMA_X, LEVER_ARM_SIGMA_Y, LEVER_ARM_SIGMA_Z), "
                  "(MOUNT_ROLL_SIGMA, MOUNT_PITCH_SIGMA, MOUNT_HEADING_SIGMA), "
                  "(ACC_BIAS_X_VAR_LEFT, ACC_BIAS_Y_VAR_LEFT), GYRO_BIAS_Z_VAR_LEFT)",
}

# Data sets: frames sent together once per epoch with one alive counter value (the set tag).
SETS: dict[str, tuple[str, ...]] = {s: tuple(m for m in spec if m != "pre") for s, spec in ENCODE.items()}
# Data signals of every message in the order of its generated packer and unpacker.
SCHEMA: dict[str, tuple[str, ...]] = {m: tuple(sig) for spec in ENCODE.values()
                                      for m, sig in spec.items() if m != "pre"}


def _scope(ratio_db: Callable[[float], float]) -> dict:
    return {"ImuSample": ImuSample, "MasterNav": MasterNav, "MasterPosition": MasterPosition,
            "SternOutput": SternOutput, "SternAccuracy": SternAccuracy, "Diagnostics": Diagnostics, "DiagSigma": DiagSigma,
            "Reject": Reject, "_MODES": _MODES, "_MASTER_MODES": _MASTER_MODES, "_INTEGRITY": _INTEGRITY,
            "status_bits": status_bits, "status_word": status_word, "ratio_db": ratio_db}


def compile_sets(ratio_db: Callable[[float], float]) -> tuple[dict, dict]:
    """(encoders, builders): ``encoders[set](o)`` -> per message the packer's argument tuple;
    ``builders[set](codec, parts)`` -> the typed value from the unpackers' tuples."""
    scope = _scope(ratio_db)
    enc, build = {}, {}
    for name, spec in ENCODE.items():
        msgs = [m for m in spec if m != "pre"]
        seen: set[str] = set()
        for m in msgs:
            dup = seen & set(spec[m])
            if dup:
                raise ValueError(f"set {name}: signal names {sorted(dup)} occur twice")
            seen |= set(spec[m])
        fn = name.lower()
        lines = [f"def enc_{fn}(o):"] + [f"    {p}" for p in spec.get("pre", ())]
        tuples = ["(" + ", ".join(spec[m].values()) + ("," if len(spec[m]) == 1 else "") + ")" for m in msgs]
        lines.append("    return (" + ", ".join(tuples) + ("," if len(tuples) == 1 else "") + ")")
        lines += [f"def build_{fn}(self, p):"]
        lines += [f"    {', '.join(spec[m])}{',' if len(spec[m]) == 1 else ''} = p[{i}]"
                  for i, m in enumerate(msgs)]
        lines.append(f"    return {BUILD[name]}")
        ns: dict = {}
        exec(compile("\n".join(lines) + "\n", f"<set_specs:{name}>", "exec"), scope, ns)
        enc[name], build[name] = ns[f"enc_{fn}"], ns[f"build_{fn}"]
    return enc, build
