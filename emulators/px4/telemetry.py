"""The emulated PX4's telemetry: each message it streams or answers with, encoded from the flight's state."""

from __future__ import annotations

import math
import os
import time
from typing import TYPE_CHECKING, Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from emulators.mavlink_esc import (
    ESC_CONNECTION_TYPE_DSHOT,
    ESC_CONNECTION_TYPE_PPM,
    MAVLINK_MSG_ID_ESC_INFO,
    MAVLINK_MSG_ID_ESC_STATUS,
    TEMPERATURE_UNKNOWN,
    EscInfo,
    EscStatus,
)
from emulators.px4.modes import custom_mode
from groundstation.core.frames import euler_from_rot, quat_from_rot

if TYPE_CHECKING:
    from emulators.px4.core import PX4Core

HOME_LAT = 47.397742  # PX4 SITL's default home (Zurich)
HOME_LON = 8.545594
HOME_ALT_M = 488.0
EARTH_R = 6_378_137.0


# Sensors that MAVSDK's health and PX4's pre-flight checks look at, all present, enabled and healthy.
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)


def heartbeat(core: PX4Core) -> Any:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if core.mode in ("HOLD", "TAKEOFF", "LAND", "RTL", "OFFBOARD"):
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if core.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    status = mavlink.MAV_STATE_ACTIVE if core.armed else mavlink.MAV_STATE_STANDBY
    return core.mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom_mode(core.mode), status
    )


def message(core: PX4Core, msg_id: int) -> Any | None:
    """The message ``msg_id`` as PX4 would send it now; None for one it does not send."""
    s = core.flight.state
    m = core.mav
    if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
        return heartbeat(core)
    if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
        remaining = round(100 * core.battery_remaining())
        return m.sys_status_encode(
            SENSORS,
            SENSORS,
            SENSORS,
            250,
            int(s.voltage * 1000),
            int(s.current_a * 100),
            remaining,
            0,
            0,
            0,
            0,
            0,
            0,
        )
    if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        return m.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, core.landed_state())
    if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        return m.local_position_ned_encode(core.boot_ms, *s.p.tolist(), *s.v.tolist())
    if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
        roll, pitch, yaw = euler_from_rot(s.r)
        return m.attitude_encode(core.boot_ms, roll, pitch, yaw, *s.omega.tolist())
    if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
        return m.attitude_quaternion_encode(core.boot_ms, *quat_from_rot(s.r), *s.omega.tolist())
    if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        lat, lon, alt = core.global_position()
        yaw = euler_from_rot(s.r)[2]
        hdg = int((math.degrees(yaw) % 360.0) * 100)
        v = (s.v * 100).astype(int).tolist()
        return m.global_position_int_encode(
            core.boot_ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(-s.p[2] * 1000), *v, hdg
        )
    if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
        lat, lon, alt = core.global_position()
        return m.gps_raw_int_encode(
            int(core.t_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
            80, 120, int(np.linalg.norm(s.v[:2]) * 100), 65535, 12,
        )  # fmt: skip
    if msg_id == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
        cells = [int(s.voltage * 1000 / 4)] * 4 + [65535] * 6
        remaining = round(100 * core.battery_remaining())
        return m.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 2500, cells,
            int(s.current_a * 100), int(s.charge_used_ah * 1000), -1, remaining,
        )  # fmt: skip
    if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
        return m.home_position_encode(
            int(HOME_LAT * 1e7), int(HOME_LON * 1e7), int(HOME_ALT_M * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, int(core.t_s * 1e6),
        )  # fmt: skip
    if msg_id == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
        return m.gps_global_origin_encode(int(HOME_LAT * 1e7), int(HOME_LON * 1e7), int(HOME_ALT_M * 1000), 0)
    if msg_id == mavlink.MAVLINK_MSG_ID_ALTITUDE:
        alt = HOME_ALT_M - s.p[2]
        return m.altitude_encode(int(core.t_s * 1e6), alt, alt, -s.p[2], -s.p[2], -s.p[2], 10.0)
    if msg_id == mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
        outputs = [float(o) for o in core.motor_outputs()] + [0.0] * 28
        return m.actuator_output_status_encode(int(core.t_s * 1e6), 0b1111, outputs)
    if msg_id == mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
        return m.servo_output_raw_encode(int(core.t_s * 1e6) & 0xFFFFFFFF, 0, *core.motor_outputs(), 0, 0, 0, 0)
    if msg_id == MAVLINK_MSG_ID_ESC_STATUS:
        rpm = [round(x) for x in s.rotor_rpm.tolist()]
        return EscStatus(0, int(core.t_s * 1e6), rpm, [float(s.voltage)] * 4, core.flight.vehicle.esc_currents_a())
    if msg_id == MAVLINK_MSG_ID_ESC_INFO:
        core._esc_packets = (core._esc_packets + 1) & 0xFFFF
        return EscInfo(
            0, int(core.t_s * 1e6), core._esc_packets, 4,
            ESC_CONNECTION_TYPE_DSHOT if core.esc_outputs().protocol == "dshot" else ESC_CONNECTION_TYPE_PPM,
            0b1111, [0] * 4, [0] * 4,
            [TEMPERATURE_UNKNOWN] * 4,
        )  # fmt: skip
    if msg_id == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
        return m.system_time_encode(int(time.time() * 1e6), core.boot_ms)
    if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        )
        flight_sw = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release, like the seed's PX4
        return m.autopilot_version_encode(
            caps, flight_sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0001, 0x5450_4D42_4F4D_4F54, [0] * 18
        )
    if msg_id == mavlink.MAVLINK_MSG_ID_PROTOCOL_VERSION:
        return m.protocol_version_encode(200, 100, 200, [0] * 8, [0] * 8)
    return None
