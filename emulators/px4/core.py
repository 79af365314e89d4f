"""The emulated PX4, pure: MAVLink messages and a simulated clock in, messages out; it flies the physics and
answers as PX4 does."""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from emulators.mavlink_esc import (
    MAVLINK_MSG_ID_ESC_INFO,
    MAVLINK_MSG_ID_ESC_STATUS,
)
from emulators.physics.flight import Flight, Setpoint
from emulators.physics.kernels import expm_so3
from emulators.px4 import telemetry
from emulators.px4.modes import mode_from_custom
from emulators.px4.params import Param, nan_to, param_from_wire, param_to_wire, px4_params
from emulators.px4.telemetry import EARTH_R, HOME_ALT_M, HOME_LAT, HOME_LON
from groundstation.core.esc import ESC_PARAMS, EscOutputs
from groundstation.core.esc import choose as choose_esc
from groundstation.core.frames import rot_from_quat
from groundstation.core.preflight import offboard_loss_action

log = logging.getLogger("tombo.emulator.px4")


@dataclass
class Stream:
    msg_id: int
    default_hz: float
    hz: float = -1.0
    next_t: float = 0.0

    def __post_init__(self) -> None:
        if self.hz < 0:
            self.hz = self.default_hz


@dataclass
class OffboardTarget:
    p: np.ndarray | None = None
    v: np.ndarray | None = None
    yaw: float | None = None
    attitude: np.ndarray | None = None
    thrust: float = 0.0
    t_s: float = -1e9


#: The motor outputs' messages (what ``max_output_hz`` limits).
OUTPUT_MESSAGES = (mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)


@dataclass
class PX4Core:
    """PX4's behaviour on a simulated clock: ``handle(msg)`` and ``tick()`` return messages to send."""

    flight: Flight
    sysid: int = 1
    compid: int = 1
    params: dict[str, Param] = field(default_factory=px4_params)
    mode: str = "HOLD"
    landed_since_s: float | None = None
    offboard: OffboardTarget = field(default_factory=OffboardTarget)
    streams: dict[int, Stream] = field(default_factory=dict)
    outbox: list[Any] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    offboard_lost_t_s: float | None = None
    commands_rx: list[tuple[float, int, float, float]] = field(default_factory=list)  # (wall time, id, p2, p3)
    #: fault injection: MAV_CMD id -> how many more of them to deny (-1: all), as PX4 denies an arm whose
    #: preflight checks fail or a mode switch it cannot make
    deny_commands: dict[int, int] = field(default_factory=dict)
    #: when a list: (flight time received, the sender's time_boot_ms) of every position setpoint, so a
    #: test can check that none was lost or reordered when the emulator was starved
    setpoint_trace: list[tuple[float, int]] | None = None
    #: the pack's capacity [Ah] (the physics' battery model drains charge from it): fault injection lowers it
    #: to run PX4's low-battery failsafe mid-flight
    battery_capacity_ah: float = 1.5
    #: the battery warning level reached: 0 none, 1 low, 2 critical, 3 emergency (PX4's battery_status)
    battery_warning: int = 0
    #: fault injection: charge taken off the state of charge at once (0..1)
    battery_drained: float = 0.0
    #: the highest rate PX4 streams the motor outputs at on this link (0: as asked), e.g. 50 on a radio
    max_output_hz: float = 0.0
    _takeoff_alt: float = 0.0
    _heartbeat_now: bool = False
    _esc_packets: int = 0  # ESC_INFO's counter of telemetry packets

    def __post_init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        #: messages made outside ``handle`` (STATUSTEXT from a failsafe in ``step``), sent with the next ``due``
        self.outbox_later: list[Any] = []
        #: the RC transmitter has taken over (a manual mode): the station's setpoints no longer fly it
        self.rc_in_control = False
        #: every mode change (monotonic s, mode) and every arm request received (monotonic s)
        self.mode_log: list[tuple[float, str]] = []
        self.arm_requests: list[float] = []
        self.params["TOMBO_L1_EN"].value = 1 if self.flight.controller.l1_enabled else 0
        for msg_id, hz in (
            (mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0),
            (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
            (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0),
            (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0),
            (mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0),
            (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50.0),
            (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 20.0),
            (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 5.0),
            (mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0),
            (mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5),
            (mavlink.MAVLINK_MSG_ID_ALTITUDE, 10.0),
            (mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 10.0),
            (MAVLINK_MSG_ID_ESC_INFO, 10.0),
            (MAVLINK_MSG_ID_ESC_STATUS, 10.0),
            (mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, 0.0),
            (mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 1.0),
        ):
            self.streams[msg_id] = Stream(msg_id, hz)

    # --- state helpers -------------------------------------------------------------

    @property
    def t_s(self) -> float:
        return self.flight.t_s

    @property
    def boot_ms(self) -> int:
        return int(self.t_s * 1000) & 0xFFFFFFFF

    @property
    def armed(self) -> bool:
        return self.flight.armed

    def set_mode(self, name: str) -> None:
        if name != self.mode:
            log.info("mode %s -> %s", self.mode, name)
            self.events.append(f"mode {name}")
            self.mode_log.append((time.monotonic(), name))
            self.mode = name
            self._heartbeat_now = True

    def landed_state(self) -> int:
        s = self.flight.state
        if not self.armed or (s.on_ground and self.mode != "TAKEOFF"):
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == "TAKEOFF":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == "LAND":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    # --- outgoing messages -------------------------------------------------------------

    def heartbeat(self) -> Any:
        return telemetry.heartbeat(self)

    def message(self, msg_id: int) -> Any | None:
        """The telemetry message ``msg_id`` of this moment (``telemetry.message``), or None if not sent."""
        return telemetry.message(self, msg_id)

    def battery_remaining(self) -> float:
        """State of charge, 0..1, from the charge the physics drew out of ``battery_capacity_ah``."""
        used = self.flight.state.charge_used_ah / self.battery_capacity_ah + self.battery_drained
        return max(0.0, min(1.0, 1.0 - used))

    def status_text(self, text: str, severity: int = mavlink.MAV_SEVERITY_WARNING) -> None:
        """A STATUSTEXT as PX4 sends its failsafe and arming messages (the station reads who acted there)."""
        self.events.append(f"says {text}")
        self.outbox_later.append(self.mav.statustext_encode(severity, text.encode()[:50]))

    def rc_takeover(self, mode: str = "POSCTL") -> None:
        """The pilot flips the RC transmitter's mode switch: PX4 leaves whatever it flies for a manual
        mode and holds where it is (sticks centred), whatever the ground station streams."""
        if mode not in ("POSCTL", "ALTCTL"):
            raise ValueError(f"RC takeover mode {mode!r}: choose POSCTL or ALTCTL")
        self.rc_in_control = True
        self.events.append(f"rc takeover {mode}")
        self.set_mode(mode)
        self.flight.hold_here()

    def _check_battery(self) -> None:
        """PX4's battery failsafe: at BAT_LOW_THR a warning, and COM_LOW_BAT_ACT's action (1 Return, 2 Land,
        3 Return at critical and Land at emergency; 0 warns only); only in the air, once per level."""
        remaining = self.battery_remaining()
        p = self.params
        level = 0
        for n, name in ((1, "BAT_LOW_THR"), (2, "BAT_CRIT_THR"), (3, "BAT_EMERGEN_THR")):
            if remaining <= p[name].value:
                level = n
        if level <= self.battery_warning:
            return
        self.battery_warning = level
        act = int(p["COM_LOW_BAT_ACT"].value)
        if not self.armed or self.flight.state.on_ground:
            self.status_text(f"Low battery level! ({remaining:.0%})")
            return
        if (act == 1 and level >= 1) or (act == 3 and level == 2):
            self.status_text("Low battery level! Returning to land")
            self._start_rtl()
        elif (act == 2 and level >= 1) or (act == 3 and level >= 3):
            self.status_text("Critical battery level! Landing")
            self._start_land()
        else:
            self.status_text(f"Low battery level! ({remaining:.0%})")

    def esc_outputs(self) -> EscOutputs:
        """The ESC protocol and range the parameters set (DSHOT_CONFIG 0: PWM, PWM_MAIN_*1's range)."""
        return choose_esc("auto", {name: self.params[name].value for name in ESC_PARAMS})[0]

    def motor_outputs(self) -> list[int]:
        """The four motor outputs as PX4 reports them (actuator_outputs): for DShot ESCs 0 disarmed, else
        the throttle on DShot's range 1..1999 (PX4 sends DShot values 48..2047 for it); for PWM ESCs the
        pulse in µs, PWM_MAIN_DIS when disarmed."""
        return self.esc_outputs().from_pct([float(x) for x in self.flight.throttle], armed=self.armed)

    def global_position(self) -> tuple[float, float, float]:
        p = self.flight.state.p
        lat = HOME_LAT + math.degrees(p[0] / EARTH_R)
        lon = HOME_LON + math.degrees(p[1] / (EARTH_R * math.cos(math.radians(HOME_LAT))))
        return lat, lon, HOME_ALT_M - p[2]

    def param_value(self, name: str) -> Any:
        names = sorted(self.params)
        p = self.params[name]
        return self.mav.param_value_encode(name.encode(), param_to_wire(p), p.kind, len(names), names.index(name))

    def _hash_check(self) -> Any:
        crc = 0
        for name in sorted(self.params):
            crc = (crc * 31 + hash((name, self.params[name].value))) & 0x7FFFFFFF
        return self.mav.param_value_encode(
            b"_HASH_CHECK", param_to_wire(Param(crc, mavlink.MAV_PARAM_TYPE_INT32)), mavlink.MAV_PARAM_TYPE_INT32,
            len(self.params), 65535,
        )  # fmt: skip

    # --- incoming messages ----------------------------------------------------------------

    def _ack(self, command: int, result: int) -> None:
        self.outbox.append(self.mav.command_ack_encode(command, result, 0, 0, 0, 0))

    def handle(self, msg: Any) -> list[Any]:
        """React to one received message; returns what to send back (ACK before the heartbeat it causes)."""
        self.outbox = []
        kind = msg.get_type()
        target = getattr(msg, "target_system", self.sysid)
        if target not in (0, self.sysid):
            return []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg, kind)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target(msg)
        elif kind == "SET_ATTITUDE_TARGET":
            self._attitude_target(msg)
        elif kind == "PARAM_REQUEST_LIST":
            self.outbox.append(self._hash_check())
            self.outbox.extend(self.param_value(n) for n in sorted(self.params))
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
            if msg.param_index == -1 and name in self.params:
                self.outbox.append(self.param_value(name))
            elif msg.param_index == 65535 or name == "_HASH_CHECK":
                self.outbox.append(self._hash_check())
            elif 0 <= msg.param_index < len(self.params):
                self.outbox.append(self.param_value(sorted(self.params)[msg.param_index]))
        elif kind == "PARAM_SET":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.params:
                p = self.params[name]
                p.value = param_from_wire(msg.param_value, p.kind)
                self._param_changed(name)
                self.outbox.append(self.param_value(name))
        elif kind == "SET_MODE":
            # PX4 obeys SET_MODE from any system on the link, as DO_SET_MODE (another ground station too)
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            self.commands_rx.append((time.monotonic(), int(mavlink.MAV_CMD_DO_SET_MODE), float(main), float(sub)))
            self._set_mode_custom(msg.custom_mode, mavlink.MAV_CMD_DO_SET_MODE, ack=False)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.outbox.append(self.mav.timesync_encode(int(self.t_s * 1e9), msg.ts1))
        elif kind == "PING" and msg.target_system == 0:
            self.outbox.append(self.mav.ping_encode(msg.time_usec, msg.seq, 0, 0))
        self._flush_heartbeat()
        return self.outbox

    def _flush_heartbeat(self) -> None:
        if self._heartbeat_now:
            self._heartbeat_now = False
            self.outbox.append(self.heartbeat())

    def load_params(self, params: dict[str, Param]) -> None:
        """Serve ``params`` from now on, applied to the physics as a PARAM_SET of each would be."""
        params["TOMBO_L1_EN"].value = 1 if self.flight.controller.l1_enabled else 0
        self.params = params
        for name in params:
            self._param_changed(name)

    def _param_changed(self, name: str) -> None:
        if name == "TOMBO_L1_EN":
            self.flight.controller.l1_enabled = bool(self.params[name].value)
        elif name in ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP"):
            self.flight.controller.smoother.v_max_xy = self.params["MPC_XY_VEL_MAX"].value
            self.flight.controller.smoother.v_max_z = self.params["MPC_Z_VEL_MAX_UP"].value

    def _command(self, msg: Any, kind: str) -> None:
        cmd = msg.command
        self.commands_rx.append(
            (time.monotonic(), int(cmd), float(nan_to(msg.param2, 0.0)), float(nan_to(msg.param3, 0.0)))
        )
        log.debug("command %s %s", cmd, msg)
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        p7 = msg.param7 if kind == "COMMAND_LONG" else msg.z
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and nan_to(p[0], 0.0) >= 0.5:
            self.arm_requests.append(time.monotonic())  # refused or not
        accepted = mavlink.MAV_RESULT_ACCEPTED
        left = self.deny_commands.get(int(cmd), 0)
        if left != 0:
            self.deny_commands[int(cmd)] = left - 1 if left > 0 else left
            self.events.append(f"denied command {int(cmd)}")
            self._ack(cmd, mavlink.MAV_RESULT_DENIED)
            return
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = nan_to(p[0], 0.0) >= 0.5
            force = int(nan_to(p[1], 0.0)) == 21196
            if arm:
                if self.mode not in ("HOLD", "POSCTL", "OFFBOARD", "TAKEOFF") or (
                    not self.flight.state.on_ground and not force
                ):
                    self._ack(cmd, mavlink.MAV_RESULT_DENIED)
                    return
                self._ack(cmd, accepted)
                self.flight.arm()
                self.landed_since_s = None
                self._arm_t = self.t_s
                self.events.append("armed")
            else:
                if not self.flight.state.on_ground and not force:
                    self._ack(cmd, mavlink.MAV_RESULT_DENIED)
                    return
                self._ack(cmd, accepted)
                self.flight.disarm()
                self.events.append("disarmed")
            self._heartbeat_now = True
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                self._ack(cmd, mavlink.MAV_RESULT_DENIED)
                return
            alt = nan_to(p7, self.params["MIS_TAKEOFF_ALT"].value)
            if kind == "COMMAND_LONG" and not math.isnan(p7 if p7 is not None else math.nan):
                alt = alt - HOME_ALT_M if alt > HOME_ALT_M * 0.5 else alt  # AMSL from a GCS, relative from scripts
            self._ack(cmd, accepted)
            self._takeoff_alt = max(0.5, alt)
            s = self.flight.state
            self.flight.setpoint = Setpoint(p=np.array([s.p[0], s.p[1], -self._takeoff_alt]), yaw=self.flight.yaw)
            self.set_mode("TAKEOFF")
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            self._ack(cmd, accepted)
            self._start_land()
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._ack(cmd, accepted)
            self._start_rtl()
        elif cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            self._ack(cmd, accepted)
            self._hold()
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            base = int(nan_to(p[0], 0))
            if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED)
                return
            main, sub = int(nan_to(p[1], 0)), int(nan_to(p[2], 0))
            self._set_mode_custom((main << 16) | (sub << 24), cmd, ack=True)
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = int(nan_to(p[0], 0)), nan_to(p[1], 0.0)
            stream = self.streams.get(msg_id)
            if stream is None:
                if self.message(msg_id) is None:
                    self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED)
                    return
                stream = self.streams[msg_id] = Stream(msg_id, 0.0)
            stream.hz = stream.default_hz if interval == 0 else (0.0 if interval < 0 else 1e6 / interval)
            if msg_id in OUTPUT_MESSAGES and self.max_output_hz > 0.0:
                stream.hz = min(stream.hz, self.max_output_hz)  # what the link's bandwidth lets PX4 send
            stream.next_t = self.t_s
            self._ack(cmd, accepted)
        elif cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = (
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
                else int(nan_to(p[0], 0))
            )
            reply = self.message(msg_id)
            self._ack(cmd, accepted if reply is not None else mavlink.MAV_RESULT_UNSUPPORTED)
            if reply is not None:
                self.outbox.append(reply)
        elif cmd == mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self._ack(cmd, accepted)
            self.outbox.append(self.message(mavlink.MAVLINK_MSG_ID_PROTOCOL_VERSION))
        elif cmd in (mavlink.MAV_CMD_DO_SET_HOME, mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN):
            self._ack(cmd, accepted)
        else:
            self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED)

    def _set_mode_custom(self, custom: int, cmd: int, ack: bool) -> None:
        main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        name = mode_from_custom(main, sub)
        result = mavlink.MAV_RESULT_ACCEPTED
        if name is None:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        elif name == "OFFBOARD":
            if self.t_s - self.offboard.t_s > self.params["COM_OF_LOSS_T"].value:
                result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # PX4: no setpoint stream yet
        elif name == "TAKEOFF" and not self.armed:
            result = mavlink.MAV_RESULT_DENIED
        if ack:
            self._ack(cmd, result)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            return
        if name == "HOLD":
            self._hold()
        elif name == "LAND":
            self._start_land()
        elif name == "OFFBOARD":
            self.set_mode("OFFBOARD")
            self._apply_offboard()
        elif name == "RTL":  # MAVSDK's return_to_launch is this mode switch, not MAV_CMD_NAV_RETURN_TO_LAUNCH
            self._start_rtl()
        elif name in ("POSCTL", "ALTCTL"):
            self.set_mode(name)
            self.flight.hold_here()
        elif name is not None:
            self.set_mode(name)

    def _hold(self) -> None:
        self.set_mode("HOLD")
        self.flight.hold_here()

    def _start_rtl(self) -> None:
        """Return: at RTL_RETURN_ALT or the current height, whichever is higher, over home, then land
        (PX4's cone that lowers the return altitude near home is not modelled)."""
        self.set_mode("RTL")
        alt = max(-self.flight.state.p[2], self.params["RTL_RETURN_ALT"].value, 1.0)
        self.flight.setpoint = Setpoint(p=np.array([0.0, 0.0, -alt]), yaw=self.flight.yaw)

    def _offboard_lost(self) -> None:
        """PX4's offboard-loss failsafe, the action read from the parameters as the station's preflight
        reads it (no RC in this emulation)."""
        values = {name: p.value for name, p in self.params.items()}
        action = offboard_loss_action(values, rc_available=False)
        log.warning("offboard setpoints stopped for more than COM_OF_LOSS_T: %s", action)
        self.events.append("offboard lost")
        self.offboard_lost_t_s = self.t_s
        if action == "Land":
            self._start_land()
        elif action == "Return":
            self._start_rtl()
        elif action in ("Terminate", "Disarm"):
            self.flight.disarm()
            self.events.append("disarmed in the air")
            self._heartbeat_now = True
        else:
            self._hold()

    def _start_land(self) -> None:
        self.set_mode("LAND")
        s = self.flight.state
        speed = self.params["MPC_LAND_SPEED"].value
        self.flight.setpoint = Setpoint(
            p=np.array([s.p[0], s.p[1], math.nan]), v=np.array([0.0, 0.0, speed]), yaw=self.flight.yaw
        )

    def _position_target(self, msg: Any) -> None:
        mask = msg.type_mask
        frame = msg.coordinate_frame
        t = self.offboard
        pos = np.array([msg.x, msg.y, msg.z], dtype=float)
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        pos_ignored = [bool(mask & b) for b in (1, 2, 4)]
        vel_ignored = [bool(mask & b) for b in (8, 16, 32)]
        if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_BODY_FRD):
            yaw = self.flight.yaw
            c, s = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            vel = rot @ vel
            if frame == mavlink.MAV_FRAME_BODY_OFFSET_NED:
                pos = self.flight.state.p + rot @ pos
        t.p = None if all(pos_ignored) else np.where(pos_ignored, math.nan, pos)
        t.v = None if all(vel_ignored) else np.where(vel_ignored, 0.0, vel)
        t.yaw = None if mask & 1024 else float(msg.yaw)
        t.attitude = None
        t.t_s = self.t_s
        if self.setpoint_trace is not None:
            self.setpoint_trace.append((self.t_s, int(msg.time_boot_ms)))
        if self.mode == "OFFBOARD":
            self._apply_offboard()

    def _attitude_target(self, msg: Any) -> None:
        t = self.offboard
        if not msg.type_mask & 128:
            t.attitude = rot_from_quat(msg.q)
        elif t.attitude is None:
            t.attitude = self.flight.state.r.copy()
        if not msg.type_mask & 7:
            # Body rates only: integrate the attitude target from them over one stream period.
            dt = 0.02
            rates = (msg.body_roll_rate * dt, msg.body_pitch_rate * dt, msg.body_yaw_rate * dt)
            t.attitude = t.attitude @ expm_so3(*rates)
        if not msg.type_mask & 64:
            t.thrust = float(np.clip(msg.thrust, 0.0, 1.0))
        t.p = t.v = None
        t.t_s = self.t_s
        if self.mode == "OFFBOARD":
            self._apply_offboard()

    def _apply_offboard(self) -> None:
        t = self.offboard
        fl = self.flight
        if t.attitude is not None:
            f_max = fl.controller.allocator.f_max
            fl.setpoint = Setpoint(attitude=t.attitude, thrust_n=4.0 * f_max * t.thrust)
            return
        yaw = fl.yaw if t.yaw is None or math.isnan(t.yaw) else t.yaw
        fl.setpoint = Setpoint(p=None if t.p is None else t.p.copy(), v=None if t.v is None else t.v.copy(), yaw=yaw)

    # --- clock ---------------------------------------------------------------------------------

    def step(self) -> None:
        """One controller period of physics and PX4 logic."""
        self.flight.step()
        s = self.flight.state
        if self.mode == "TAKEOFF" and -s.p[2] >= self._takeoff_alt - 0.1:
            # PX4 switches to Hold when the takeoff altitude is near and loiters at the takeoff's waypoint
            # (holding where it was then stopped 0.1 m short: 1.39 m of an asked 1.5 m)
            self.set_mode("HOLD")
        if self.mode == "RTL" and np.linalg.norm(s.p[:2]) < 0.3 and np.linalg.norm(s.v) < 0.3:
            self._start_land()
        if self.mode == "OFFBOARD" and self.t_s - self.offboard.t_s > self.params["COM_OF_LOSS_T"].value:
            self._offboard_lost()
        if self.armed:
            self._check_battery()
        if self.armed and s.in_contact and self.mode in ("LAND", "HOLD", "POSCTL", "ALTCTL", "RTL"):
            if self.landed_since_s is None:
                self.landed_since_s = self.t_s
            limit = (
                self.params["COM_DISARM_LAND"].value if self.mode == "LAND" else self.params["COM_DISARM_PRFLT"].value
            )
            if self.t_s - self.landed_since_s >= limit and self.t_s - getattr(self, "_arm_t", 0.0) >= limit:
                self.flight.disarm()
                self.events.append("auto-disarmed")
                self._heartbeat_now = True
        else:
            self.landed_since_s = None

    def due(self) -> list[Any]:
        """Streamed messages due at the current simulated time (and a heartbeat after any change)."""
        out = []
        if self.outbox_later:
            out, self.outbox_later = self.outbox_later, []
        if self._heartbeat_now:
            self._heartbeat_now = False
            out.append(self.heartbeat())
            self.streams[mavlink.MAVLINK_MSG_ID_HEARTBEAT].next_t = self.t_s + 1.0
        for stream in self.streams.values():
            if stream.hz <= 0.0 or self.t_s < stream.next_t:
                continue
            stream.next_t = max(stream.next_t + 1.0 / stream.hz, self.t_s)
            m = self.message(stream.msg_id)
            if m is not None:
                out.append(m)
        return out
