"""PX4 parameters the simulated vehicle honours, with PX4's names, types and defaults.

Values are PX4 v1.16 defaults (commander_params.yaml, mc_pos_control, navigator, land_detector,
battery) except where PX4's SITL startup scripts override them (noted). On the wire PX4 uses
the *bytewise* encoding: an INT32 value's bits travel in PARAM_VALUE's float field.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

from duss.errors import ConfigError


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values PX4 uses."""

    INT32 = 6
    REAL32 = 9


@dataclass(frozen=True)
class ParamDef:
    name: str
    type: ParamType
    default: float
    min: float = -math.inf
    max: float = math.inf


def _f(name: str, default: float, lo: float = -math.inf, hi: float = math.inf) -> ParamDef:
    return ParamDef(name, ParamType.REAL32, default, lo, hi)


def _i(name: str, default: int, lo: float = -(2**31), hi: float = 2**31 - 1) -> ParamDef:
    return ParamDef(name, ParamType.INT32, default, lo, hi)


PARAM_DEFS: tuple[ParamDef, ...] = (
    # battery (battery_params.c, battery_simulator)
    _f("BAT_CRIT_THR", 0.07, 0.05, 0.5),
    _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.5),
    _f("BAT_LOW_THR", 0.15, 0.12, 0.5),
    _i("BAT1_N_CELLS", 4, 1, 16),
    _f("BAT1_CAPACITY", 5000.0, -1, 100000),
    # commander
    _i("COM_ARMABLE", 1, 0, 1),
    _i("COM_ARM_WO_GPS", 1, 0, 2),
    _f("COM_ARM_BAT_MIN", -1.0, -1, 0.8),
    _f("COM_DISARM_LAND", 2.0, -1, 20),
    _f("COM_DISARM_PRFLT", 10.0, -1, 20),
    _i("COM_DL_LOSS_T", 10, 5, 300),
    _i("COM_DLL_EXCEPT", 0, 0, 7),
    _f("COM_FAIL_ACT_T", 5.0, 0, 25),
    _i("COM_HOME_EN", 1, 0, 1),
    _i("COM_LOW_BAT_ACT", 3, 0, 3),
    _i("COM_OBL_RC_ACT", 0, 0, 7),
    _f("COM_OF_LOSS_T", 1.0, 0, 60),
    _f("COM_RC_LOSS_T", 0.5, 0, 35),
    _i("COM_RC_IN_MODE", 1, 0, 4),  # SITL rcS: 1 (MAVLink only)
    _i("COM_RCL_EXCEPT", 0, 0, 7),
    _f("COM_SPOOLUP_TIME", 1.0, 0, 30),
    _i("COM_TAKEOFF_ACT", 0, 0, 1),
    # geofence
    _i("GF_ACTION", 1, 0, 5),
    _f("GF_MAX_HOR_DIST", 0.0, 0, 10000),
    _f("GF_MAX_VER_DIST", 0.0, 0, 10000),
    # land detector
    _f("LNDMC_ROT_MAX", 20.0, 0, 180),
    _f("LNDMC_TRIG_TIME", 1.0, 0.1, 10),
    _f("LNDMC_XY_VEL_MAX", 1.5, 0, 10),
    _f("LNDMC_Z_VEL_MAX", 0.25, 0, 10),
    # mavlink / system
    _i("MAV_SYS_ID", 1, 1, 250),
    _i("MAV_COMP_ID", 1, 1, 250),
    _i("MAV_TYPE", 2, 0, 22),
    _i("MAV_FWDEXTSP", 1, 0, 1),
    # mission / navigator
    _f("MIS_TAKEOFF_ALT", 2.5, 0, 80),
    _f("NAV_ACC_RAD", 2.0, 0.05, 200),
    _i("NAV_DLL_ACT", 0, 0, 6),
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200),
    _i("NAV_RCL_ACT", 2, 0, 6),
    # multicopter position control
    _f("MPC_ACC_DOWN_MAX", 3.0, 2, 15),
    _f("MPC_ACC_HOR", 3.0, 2, 15),
    _f("MPC_ACC_HOR_MAX", 5.0, 2, 15),
    _f("MPC_ACC_UP_MAX", 4.0, 2, 15),
    _f("MPC_JERK_AUTO", 4.0, 1, 80),
    _f("MPC_JERK_MAX", 8.0, 0.5, 500),
    _f("MPC_LAND_ALT1", 10.0, 0, 122),
    _f("MPC_LAND_ALT2", 5.0, 0, 122),
    _f("MPC_LAND_ALT3", 1.0, 0, 122),
    _f("MPC_LAND_CRWL", 0.3, 0.1, 10),
    _f("MPC_LAND_SPEED", 0.7, 0.6, 10),
    _f("MPC_TILTMAX_AIR", 45.0, 20, 89),
    _f("MPC_TILTMAX_LND", 12.0, 0, 89),
    _f("MPC_TKO_RAMP_T", 3.0, 0, 5),
    _f("MPC_TKO_SPEED", 1.5, 1, 5),
    _f("MPC_XY_CRUISE", 5.0, 3, 20),
    _f("MPC_XY_ERR_MAX", 2.0, 0.1, 10),
    _f("MPC_XY_P", 0.95, 0, 2),
    _f("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2),
    _f("MPC_XY_VEL_I_ACC", 0.4, 0, 60),
    _f("MPC_XY_VEL_MAX", 12.0, 0, 20),
    _f("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5),
    _f("MPC_YAWRAUTO_MAX", 45.0, 5, 360),
    _f("MPC_Z_P", 1.0, 0, 1.5),
    _f("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4),
    _f("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8),
    _f("MPC_Z_VEL_D_ACC", 0.0, 0, 2),
    _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3),
    _f("MPC_Z_VEL_P_ACC", 4.0, 2, 15),
    # multicopter attitude control
    _f("MC_YAW_P", 2.8, 0, 5),
    _f("MC_YAWRATE_MAX", 200.0, 0, 1800),
    # return mode
    _f("RTL_CONE_ANG", 45.0, 0, 90),  # PX4 stores it as INT32 degrees; see docs/sitl.md
    _f("RTL_DESCEND_ALT", 10.0, 2, 100),
    _f("RTL_LAND_DELAY", 0.0, -1, 300),
    _f("RTL_MIN_DIST", 10.0, 0.5, 100),
    _f("RTL_RETURN_ALT", 30.0, 0, 150),
    # simulator battery (battery_simulator)
    _f("SIM_BAT_DRAIN", 60.0, 1, 86400),
    _f("SIM_BAT_MIN_PCT", 50.0, 0, 100),
    _i("SYS_AUTOSTART", 10040, 0, 9999999),  # SIH quadrotor airframe
    _i("SYS_HITL", 0, -1, 2),
)

PARAM_DEFS = tuple(sorted(PARAM_DEFS, key=lambda d: d.name))
# RTL_CONE_ANG is INT32 in PX4; keep the real type.
PARAM_DEFS = tuple(
    ParamDef(d.name, ParamType.INT32, d.default, d.min, d.max) if d.name == "RTL_CONE_ANG" else d
    for d in PARAM_DEFS
)
_BY_NAME = {d.name: i for i, d in enumerate(PARAM_DEFS)}


def encode_value(value: float, ptype: ParamType) -> float:
    """PX4's bytewise encoding: INT32 bits reinterpreted as the float on the wire."""
    if ptype == ParamType.INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(wire: float, ptype: ParamType) -> float:
    """Inverse of encode_value."""
    if ptype == ParamType.INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class ParamLookup(Protocol):
    """What the controllers read parameters through (a ParamStore, or a plain dict in tests)."""

    def __getitem__(self, name: str, /) -> float: ...


class ParamStore:
    """One vehicle's parameter values; reads are plain attribute-like lookups."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self.version = 0  # bumped on every change so users can cache derived values
        self.values: list[float] = [float(d.default) for d in PARAM_DEFS]
        for name, value in (overrides or {}).items():
            if name not in _BY_NAME:
                raise ConfigError(f"unknown PX4 parameter {name!r}")
            self.values[_BY_NAME[name]] = float(value)

    def __getitem__(self, name: str) -> float:
        return self.values[_BY_NAME[name]]

    def __setitem__(self, name: str, value: float) -> None:
        self.values[_BY_NAME[name]] = float(value)
        self.version += 1

    @staticmethod
    def index(name: str) -> int:
        """Index of a parameter, -1 if unknown."""
        return _BY_NAME.get(name, -1)

    @staticmethod
    def count() -> int:
        return len(PARAM_DEFS)

    def set_wire(self, name: str, wire: float, ptype: int) -> str | None:
        """Apply a PARAM_SET; returns an error text (value unchanged) or None."""
        idx = _BY_NAME.get(name)
        if idx is None:
            return f"Param {name} not found"
        d = PARAM_DEFS[idx]
        if int(ptype) != int(d.type):
            return f"Param {name}: type mismatch"
        value = decode_value(wire, d.type)
        if not math.isfinite(value):
            return f"Param {name}: invalid value"
        self.values[idx] = value
        self.version += 1
        return None
