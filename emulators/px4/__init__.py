"""A MAVLink 2 endpoint over UDP that behaves like PX4 to MAVSDK, MAVProxy and QGroundControl.

It flies ``emulators.physics.flight.Flight`` (real physics, the chapter-3 controller) and speaks the parts of
PX4's MAVLink interface that ground stations rely on: HEARTBEAT with PX4 custom modes (``modes``), SYS_STATUS
health bits, EXTENDED_SYS_STATE, positions, attitude, battery, motor outputs and ESC telemetry (PX4's
onboard-link streams), AUTOPILOT_VERSION, the parameter protocol (``params``), COMMAND_LONG/INT with ACKs,
message intervals and requests, and offboard control with PX4's rules (a setpoint stream before the switch; Hold
when it stops for COM_OF_LOSS_T).

Like PX4 SITL it sends to 127.0.0.1:14540 and answers wherever peers write from. The core (``core.PX4Core``) is
pure: messages and a simulated clock in, messages out; ``endpoint.PX4Emulator`` owns the socket and the
real-time pacing."""

from __future__ import annotations

from emulators.px4.core import OUTPUT_MESSAGES, OffboardTarget, PX4Core, Stream
from emulators.px4.endpoint import CLOCK_REPORT_S, MAX_LAG_S, ClockStats, PX4Emulator
from emulators.px4.modes import (
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MODE_BY_CUSTOM,
    MODES,
    SUB_AUTO_LAND,
    SUB_AUTO_LOITER,
    SUB_AUTO_READY,
    SUB_AUTO_RTL,
    SUB_AUTO_TAKEOFF,
    custom_mode,
)
from emulators.px4.params import PX4_DEFAULTS, TOMBO_ARENA, Param, px4_params, set_params
from emulators.px4.telemetry import EARTH_R, HOME_ALT_M, HOME_LAT, HOME_LON, SENSORS

__all__ = [
    "CLOCK_REPORT_S",
    "EARTH_R",
    "HOME_ALT_M",
    "HOME_LAT",
    "HOME_LON",
    "MAIN_ALTCTL",
    "MAIN_AUTO",
    "MAIN_OFFBOARD",
    "MAIN_POSCTL",
    "MAX_LAG_S",
    "MODES",
    "MODE_BY_CUSTOM",
    "OUTPUT_MESSAGES",
    "PX4_DEFAULTS",
    "SENSORS",
    "SUB_AUTO_LAND",
    "SUB_AUTO_LOITER",
    "SUB_AUTO_READY",
    "SUB_AUTO_RTL",
    "SUB_AUTO_TAKEOFF",
    "TOMBO_ARENA",
    "ClockStats",
    "OffboardTarget",
    "PX4Core",
    "PX4Emulator",
    "Param",
    "Stream",
    "custom_mode",
    "px4_params",
    "set_params",
]
