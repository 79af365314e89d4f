"""The emulated PX4's parameter table: stock PX4 defaults, the Tombo arena airframe's values, and how each
travels in the parameter protocol."""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from groundstation.core.preflight import PARAMS as PREFLIGHT_PARAMS


@dataclass
class Param:
    value: float
    kind: int  # MAV_PARAM_TYPE_REAL32 or _INT32


#: PX4's own defaults (v1.14+ parameter reference: commander, navigator/RTL, multicopter position
#: control) for every parameter the emulation serves: what a freshly flashed Pixhawk answers. Those the
#: station's preflight judges come from its table (``core.preflight.PARAMS``), one place for the fact.
PX4_DEFAULTS: dict[str, tuple[float, bool]] = {  # name: (value, is INT32)
    **{name: (default, is_int) for name, (is_int, default) in PREFLIGHT_PARAMS.items()},
    "COM_DISARM_LAND": (2.0, False),
    "COM_DISARM_PRFLT": (10.0, False),
    "COM_DL_LOSS_T": (10, True),
    # battery failsafe (PX4 v1.14+: battery_status / commander): warn at low, act per COM_LOW_BAT_ACT
    "BAT_LOW_THR": (0.15, False),
    "BAT_CRIT_THR": (0.07, False),
    "BAT_EMERGEN_THR": (0.05, False),
    "COM_LOW_BAT_ACT": (0, True),
    "MAV_SYS_ID": (1, True),
    "MIS_TAKEOFF_ALT": (2.5, False),
    "MPC_LAND_SPEED": (0.7, False),
    "MPC_Z_VEL_MAX_DN": (1.5, False),
    "MPC_Z_VEL_MAX_UP": (3.0, False),
    "NAV_ACC_RAD": (10.0, False),
    "SYS_AUTOSTART": (4001, True),
    "TOMBO_L1_EN": (1, True),  # ours: the chapter-3 L1 augmentation on/off
    # the ESC outputs (PX4's DShot driver and the PWM outputs' ranges): DShot600 unless --esc pwm
    "DSHOT_CONFIG": (600, True),
    **{f"PWM_MAIN_{k}{n}": (v, True) for n in range(1, 5) for k, v in (("MIN", 1000), ("MAX", 2000), ("DIS", 900))},
}


#: The Tombo arena airframe, as a lab sets it once with `tombo-gs preflight --fix` (README, "Beside a
#: real drone"), and what `tombo-gs emulate drone` serves unless told --px4-defaults: Hold when the
#: station goes silent, no stick input, and the speeds the chapter-3/5 arena flights use.
TOMBO_ARENA: dict[str, float] = {
    "COM_OBL_RC_ACT": 5,
    "COM_RC_IN_MODE": 4,
    "MPC_XY_VEL_MAX": 2.0,
    "MPC_Z_VEL_MAX_DN": 1.0,
    "MPC_Z_VEL_MAX_UP": 1.0,
    "NAV_ACC_RAD": 0.3,
    "RTL_RETURN_ALT": 1.0,
}


def px4_params(airframe: dict[str, float] | None = None) -> dict[str, Param]:
    f, i = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
    values = {name: v for name, (v, _) in PX4_DEFAULTS.items()} | (TOMBO_ARENA if airframe is None else airframe)
    return {name: Param(values[name], i if is_int else f) for name, (_, is_int) in PX4_DEFAULTS.items()}


def set_params(params: dict[str, Param], assignments: list[str]) -> None:
    """``NAME=VALUE`` assignments (``emulate drone --px4-param``); an unknown name or a bad value is a
    ValueError that lists what there is."""
    for item in assignments:
        name, sep, text = item.partition("=")
        name = name.strip().upper()
        if not sep or name not in params:
            raise ValueError(f"--px4-param {item!r}: expected NAME=VALUE with NAME one of {', '.join(sorted(params))}")
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"--px4-param {item!r}: {text!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"--px4-param {item!r}: the value must be finite")
        params[name].value = float(int(value)) if params[name].kind == mavlink.MAV_PARAM_TYPE_INT32 else value


def param_to_wire(p: Param) -> float:
    """INT32 parameters travel bit-packed in the float field (PX4's and MAVSDK's convention)."""
    if p.kind == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
    return float(p.value)


def param_from_wire(value: float, kind: int) -> float:
    if kind == mavlink.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


def nan_to(value: float, default: float) -> float:
    return default if value is None or math.isnan(value) else float(value)
