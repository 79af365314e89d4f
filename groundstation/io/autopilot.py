"""MAVSDK bridge to PX4 (a real one, SITL, or ``emulators/px4.py``): connect, telemetry, arm, take off,
offboard position setpoints streamed at 20 Hz, waypoint sequences, hold, land.

Flight code reads like the MAVSDK examples: short awaited steps, one log line before each, the
setpoint stream in its own task, every failure ending in a safe state. Positions cross this module's
boundary in ENU (the seed's frame); NED stays inside, converted by ``groundstation.core.frames``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mavsdk.asyncio import Mavsdk

import asyncio
import logging
import math
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.errors import LinkTimeoutError, UnavailableError
from groundstation.core.esc import DSHOT, ESC_PARAMS, EscOutputs
from groundstation.core.esc import choose as choose_esc
from groundstation.core.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from groundstation.core.mission import Setpoint
from groundstation.core.preflight import PARAMS as PREFLIGHT_PARAMS
from groundstation.core.preflight import VehicleFacts, fmt_value, is_int_param

log = logging.getLogger("tombo.autopilot")


#: How long a command may wait for PX4's acknowledgement (MAVSDK's own command timeout is ~0.5 s x 3).
COMMAND_TIMEOUT_S = 5.0
#: The rate the bridge asks PX4 to stream its motor outputs at (ACTUATOR_OUTPUT_STATUS, through
#: SET_MESSAGE_INTERVAL; PX4 streams none of it by default): the detector's command model needs them
#: within a few ms of the encoders (``bench detector`` assumes this rate).
MOTOR_COMMAND_HZ = 100.0
#: How long ``connect`` waits for the landed state after the first position [s]: PX4 streams
#: EXTENDED_SYS_STATE at 1-5 Hz, depending on the MAVLink instance's mode.
LANDED_STATE_WAIT_S = 3.0


@dataclass
class EscTelemetry:
    """PX4's ESC_STATUS as received (MAVLink's ESC telemetry; PX4 streams it at 10 Hz on an onboard link)."""

    rpm: list[int] = field(default_factory=lambda: [0, 0, 0, 0])
    voltage_v: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    current_a: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    time_usec: int = 0  # the autopilot's clock
    received_s: float = 0.0  # monotonic, 0 until the first
    messages: int = 0

    def as_dict(self) -> dict[str, object]:
        return {"rpm": self.rpm, "voltage_v": self.voltage_v, "current_a": self.current_a, "messages": self.messages}


class AutopilotCommandError(Exception):
    """A command the vehicle refused or never acknowledged: carries the call and the autopilot's result."""

    def __init__(self, call: str, result: object) -> None:
        super().__init__(f"{call} refused by the autopilot: {result}")
        self.call = call
        self.result = result


@dataclass
class Telemetry:
    position_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_enu: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    armed: bool = False
    flight_mode: str = "UNKNOWN"
    landed: str = "UNKNOWN"
    battery_v: float = 0.0
    updated_s: float = 0.0  # monotonic time of the last position update

    def as_dict(self) -> dict[str, object]:
        return {
            "position": [round(float(x), 4) for x in self.position_enu],
            "velocity": [round(float(x), 4) for x in self.velocity_enu],
            "attitude": {"roll": self.roll, "pitch": self.pitch, "yaw": self.yaw_enu},
            "armed": self.armed,
            "mode": self.flight_mode,
            "landed": self.landed,
            "battery_v": self.battery_v,
        }


_MAVSDK_LOG = logging.getLogger("tombo.mavsdk")
_mavsdk_logs_routed = False


def route_mavsdk_logs() -> None:
    """MAVSDK's own lines into our logs (stderr, our format, our level): it printed them in colour on
    stdout, which a ``sim --quiet`` or a JSON reader gets instead of the summary alone."""
    global _mavsdk_logs_routed
    if _mavsdk_logs_routed:
        return
    try:
        from mavsdk.logging import LogLevel, log_subscribe
    except ImportError:  # an older MAVSDK: its lines stay where it puts them
        return
    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING}

    def forward(level: LogLevel, message: str, _file: str | None, _line: int) -> bool:
        _MAVSDK_LOG.log(levels.get(level, logging.ERROR), "%s", message)
        return True  # handled: not printed again

    log_subscribe(forward)
    _mavsdk_logs_routed = True


class AutopilotBridge:
    def __init__(self, url: str = "udpin://0.0.0.0:14540", setpoint_hz: float = 20.0, forward: str = "") -> None:
        self.url = url
        #: a second MAVLink connection that every message is forwarded to and from (QGroundControl)
        self.forward = forward
        self.setpoint_hz = setpoint_hz
        self.telemetry = Telemetry()
        #: the last setpoint handed to the transport (a copy of the sequencer's; the stream repeats it)
        self.target_enu: np.ndarray | None = None
        self.target_yaw_enu: float = 0.0
        self.target_velocity_enu: np.ndarray | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._stream: asyncio.Task[None] | None = None
        self._mavsdk: Mavsdk | None = None
        self.system: Any = None
        self.offboard_active = False
        #: setpoint sends that failed (the keep-alive stream retries within one period)
        self.setpoint_errors = 0
        self.last_setpoint_error: str | None = None
        #: the latest of MAVSDK's health, battery and RC status (None until the autopilot sent one)
        self.health: Any = None  # MAVSDK's telemetry types (the binding has no type information)
        self.battery: Any = None
        self.rc: Any = None
        #: called on the event loop with (monotonic receipt time in s, four motor commands in %) for each
        #: ACTUATOR_OUTPUT_STATUS: the detector's command model (``EncoderService.autopilot_commands``)
        self.on_motor_commands: Callable[[float, list[float]], None] | None = None
        #: how the motor outputs read as throttle (``read_esc_outputs``): DShot unless told or read otherwise
        self.esc_outputs: EscOutputs = DSHOT
        self.esc_outputs_reason = "not read yet: DShot assumed"
        self.motor_commands_rx = 0
        self.motor_commands_error: str | None = None
        self.esc = EscTelemetry()
        #: called on the event loop with (old, new) at each change of PX4's flight mode (MAVSDK's names)
        self.on_mode: Callable[[str, str], None] | None = None
        #: called with (task name, error) when one of the telemetry tasks ends while connected
        self.on_task_died: Callable[[str, BaseException], None] | None = None
        #: PX4's newest STATUSTEXT: (monotonic receipt s, text); its failsafes announce themselves there
        self.last_status_text: tuple[float, str] | None = None
        #: the vehicle was taken over (``release``): a command still under way must not take it back
        self.released = False
        self._closing = False

    async def connect(self, timeout_s: float = 20.0, require_healthy: bool = True) -> None:
        """Connect and wait for the autopilot (and, with ``require_healthy``, for its health checks);
        ``tombo-gs preflight`` connects without waiting, to report what is not healthy."""
        from mavsdk.asyncio import ComponentType, Configuration, ForwardingOption, Mavsdk, MavsdkConnectionError
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.offboard import Offboard

        route_mavsdk_logs()
        log.info("connecting to the autopilot at %s", self.url)
        mavsdk = self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        forwarding = ForwardingOption.ON if self.forward else ForwardingOption.OFF
        for url, what in ((self.url, "MAVLink connection"), (self.forward, "MAVLink forwarding")):
            if not url:
                continue
            try:
                await mavsdk.add_any_connection(url, forwarding)
            except MavsdkConnectionError as exc:
                raise UnavailableError(
                    f"cannot open the {what} {url}: {exc} — URLs look like udpin://0.0.0.0:14540 (listen), "
                    "udpout://HOST:14550 (send to), tcpout://HOST:5760 or serial:///dev/ttyACM0:921600"
                ) from None
            if url == self.forward:
                log.info("forwarding MAVLink between %s and %s", self.url, url)
        self.system = await mavsdk.first_autopilot(timeout_s=timeout_s)
        if self.system is None:
            raise UnavailableError(
                f"no autopilot on {self.url} within {timeout_s:.0f} s — is PX4 (or `tombo-gs emulate drone`) "
                "running and sending to this port?"
            )
        self.action = ActionAsync(self.system)
        # One offboard plugin, used blocking: each plugin instance streams its own last setpoint, so an
        # asyncio one beside it would fight this one. mavsdk's asyncio System wraps the native System and
        # offers no accessor for it; its own OffboardAsync builds the plugin from the same ``_system``
        # (tests/test_px4.py fails if a release renames it).
        self.offboard = Offboard(self.system._system)
        self.tel = TelemetryAsync(self.system)
        self._tasks = [
            asyncio.create_task(watch(), name=watch.__name__.removeprefix("_watch_"))
            for watch in (
                self._watch_position, self._watch_attitude, self._watch_armed, self._watch_mode, self._watch_landed,
                self._watch_health, self._watch_battery, self._watch_rc, self._watch_motor_commands, self._watch_esc,
                self._watch_status_text,
            )
        ]  # fmt: skip
        for task in self._tasks:
            task.add_done_callback(self._telemetry_task_done)
        if not require_healthy:
            return
        log.info("waiting for the autopilot to be healthy")
        deadline = time.monotonic() + timeout_s
        async for ok in self.tel.subscribe_health_all_ok():
            if ok:
                break
            if time.monotonic() > deadline:
                raise LinkTimeoutError("autopilot connected but never healthy (GPS/position estimate?)")
        await self._await_vehicle_state(timeout_s)

    async def _await_vehicle_state(self, timeout_s: float) -> None:
        """Return once the vehicle's position and landed state have arrived. Health comes first on the
        link, position and EXTENDED_SYS_STATE a little later: a service restarted while the vehicle flew
        (after a kill -9) read the defaults there, a vehicle at the origin in an unknown landed state, took
        it for one on the ground and commanded an arm that PX4 refuses in the air (1 run of the crash test
        in ~15). No position is an error; a PX4 that sends no landed state is flown on its position alone."""
        tel = self.telemetry
        deadline = time.monotonic() + timeout_s
        while tel.updated_s == 0.0:
            if time.monotonic() > deadline:
                raise LinkTimeoutError(
                    f"autopilot healthy but it sent no position (LOCAL_POSITION_NED) in {timeout_s:.0f} s — check "
                    "its MAVLink stream rates (PX4: MAV_x_MODE, `mavlink status` in its shell)"
                )
            await asyncio.sleep(0.01)
        deadline = time.monotonic() + LANDED_STATE_WAIT_S
        while tel.landed == "UNKNOWN" and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        if tel.landed == "UNKNOWN":
            log.warning(
                "the autopilot sends no landed state (EXTENDED_SYS_STATE) within %.0f s: a takeoff step decides "
                "from the altitude alone whether the vehicle is already airborne",
                LANDED_STATE_WAIT_S,
            )

    def _telemetry_task_done(self, task: asyncio.Task[None]) -> None:
        """A telemetry stream that ends while connected is no longer watching what it watched: say so with
        its traceback now (not at close), and tell the flight service."""
        if self._closing:
            return
        error: BaseException = (
            RuntimeError("cancelled") if task.cancelled() else task.exception() or RuntimeError("stream ended")
        )
        log.error("autopilot telemetry task %s ended: %r", task.get_name(), error,
                  exc_info=None if task.cancelled() else task.exception())  # fmt: skip
        if self.on_task_died is not None:
            self.on_task_died(task.get_name(), error)

    def release(self) -> None:
        """The vehicle is someone else's now (the pilot's, PX4's failsafe, another ground station's): stop
        the keep-alive setpoints without any command of our own (a mode switch would fight theirs). A
        command still awaiting its acknowledgement stops there (``_still_ours``)."""
        self.released = True
        self.offboard_active = False

    def _still_ours(self, call: str) -> None:
        if self.released:
            raise AutopilotCommandError(call, "the vehicle was taken over meanwhile: not going on")

    async def close(self) -> None:
        self._closing = True
        self.offboard_active = False
        tasks = [*self._tasks, *([self._stream] if self._stream is not None else [])]
        for t in tasks:
            t.cancel()
        for t, result in zip(tasks, await asyncio.gather(*tasks, return_exceptions=True), strict=True):
            if isinstance(result, Exception):
                log.error("autopilot task %s had failed: %r", t.get_name(), result)
        self._tasks, self._stream = [], None
        # The native plugins, then the instance, in that order and now: left to the garbage collector at
        # interpreter exit they were destroyed in any order, and a process that had opened many bridges
        # (the test suite) ended in a native crash after its last test.
        for name in ("tel", "action", "offboard", "param", "mavlink_direct"):
            plugin = self.__dict__.pop(name, None)
            if plugin is not None:
                plugin.destroy()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    # --- telemetry ------------------------------------------------------------------------

    async def _watch_position(self) -> None:
        async for pv in self.tel.subscribe_position_velocity_ned():
            p, v = pv.position, pv.velocity
            self.telemetry.position_enu = ned_to_enu([p.north_m, p.east_m, p.down_m])
            self.telemetry.velocity_enu = ned_to_enu([v.north_m_s, v.east_m_s, v.down_m_s])
            self.telemetry.updated_s = time.monotonic()

    async def _watch_attitude(self) -> None:
        async for e in self.tel.subscribe_attitude_euler():
            self.telemetry.roll = math.radians(e.roll_deg)
            self.telemetry.pitch = math.radians(e.pitch_deg)
            self.telemetry.yaw_enu = yaw_ned_to_enu(math.radians(e.yaw_deg))

    async def _watch_armed(self) -> None:
        async for armed in self.tel.subscribe_armed():
            self.telemetry.armed = bool(armed)

    async def _watch_mode(self) -> None:
        async for mode in self.tel.subscribe_flight_mode():
            old, new = self.telemetry.flight_mode, getattr(mode, "name", str(mode))
            self.telemetry.flight_mode = new
            if new != old and self.on_mode is not None:
                try:
                    self.on_mode(old, new)
                except Exception:  # the mode watch must go on watching: a failed answer is logged, loudly
                    log.exception("answering the mode change %s -> %s failed", old, new)

    async def _watch_status_text(self) -> None:
        async for status in self.tel.subscribe_status_text():
            text = str(getattr(status, "text", status))
            self.last_status_text = (time.monotonic(), text)
            log.info("PX4 says: %s", text)

    async def _watch_landed(self) -> None:
        async for landed in self.tel.subscribe_landed_state():
            self.telemetry.landed = getattr(landed, "name", str(landed))

    async def _watch_motor_commands(self) -> None:
        """The autopilot's motor outputs, asked for at MOTOR_COMMAND_HZ. An autopilot that will not stream
        them leaves the detector on the encoders alone (its status says so); it is no flight failure."""
        from mavsdk.asyncio.plugins.telemetry import TelemetryError

        try:
            await asyncio.wait_for(self.tel.set_rate_actuator_output_status(MOTOR_COMMAND_HZ), COMMAND_TIMEOUT_S)
        except (TelemetryError, TimeoutError) as exc:
            self.motor_commands_error = f"set_rate_actuator_output_status: {getattr(exc, '_result', exc) or exc!r}"
            log.warning(
                "the autopilot did not agree to stream its motor outputs (%s): the detector decides on rotor speeds "
                "alone; on PX4 check that the MAVLink instance is not in a low-bandwidth mode (MAV_x_MODE)",
                self.motor_commands_error,
            )
        async for out in self.tel.subscribe_actuator_output_status():
            t_rx = time.monotonic()
            self.motor_commands_rx += 1
            if self.on_motor_commands is not None and len(out.actuator) >= 4:
                self.on_motor_commands(t_rx, self.esc_outputs.to_pct(out.actuator[:4]))

    async def _watch_esc(self) -> None:
        """ESC_STATUS (rpm, voltage, current per ESC) through MAVSDK's MavlinkDirect on this connection:
        MAVSDK's telemetry plugin has no ESC telemetry, and a second MAVLink connection would be a second
        system to PX4. Kept for status and the bus; the detector's decision does not wait for it."""
        import json

        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        self.mavlink_direct = MavlinkDirectAsync(self.system)
        async for msg in self.mavlink_direct.subscribe_message("ESC_STATUS"):
            try:
                fields = json.loads(msg.fields_json)
                esc = EscTelemetry(
                    rpm=[int(x) for x in fields["rpm"]][:4],
                    voltage_v=[round(float(x), 3) for x in fields["voltage"]][:4],
                    current_a=[round(float(x), 3) for x in fields["current"]][:4],
                    time_usec=int(fields.get("time_usec", 0)),
                    received_s=time.monotonic(),
                    messages=self.esc.messages + 1,
                )
            except (ValueError, KeyError, TypeError) as exc:
                log.warning("ESC_STATUS not understood (%r): %s", exc, msg.fields_json[:200])
                continue
            self.esc = esc

    def telemetry_age_s(self) -> float:
        return time.monotonic() - self.telemetry.updated_s if self.telemetry.updated_s else math.inf

    # --- preflight ------------------------------------------------------------------------

    def _params_plugin(self) -> Any:
        from mavsdk.asyncio.plugins.param import ParamAsync

        if self.__dict__.get("param") is None:
            self.param = ParamAsync(self.system)
        return self.param

    async def read_param(self, name: str, timeout_s: float = 3.0) -> float | None:
        """One PX4 parameter (None when the autopilot does not answer or has no such parameter)."""
        plugin = self._params_plugin()
        try:
            get = plugin.get_param_int(name) if is_int_param(name) else plugin.get_param_float(name)
            return float(await asyncio.wait_for(get, timeout_s))
        except Exception as exc:  # ParamError (no such parameter, wrong type) or a timeout: reported as unread
            log.info("parameter %s not read: %s", name, getattr(exc, "_result", exc) or type(exc).__name__)
            return None

    async def read_esc_outputs(self, setting: str = "auto") -> EscOutputs:
        """Choose how the motor outputs read as throttle (``core.esc.choose``), reading the vehicle's ESC
        parameters unless ``setting`` names the protocol; logged, and kept for the status."""
        names = ESC_PARAMS if setting == "auto" else ESC_PARAMS[1:] if setting == "pwm" else ()
        params = {name: await self.read_param(name) for name in names}
        self.esc_outputs, self.esc_outputs_reason = choose_esc(setting, params)
        log.info("motor outputs read as %s (%s)", self.esc_outputs.protocol, self.esc_outputs_reason)
        return self.esc_outputs

    async def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> None:
        plugin = self._params_plugin()
        if is_int_param(name):
            setter = plugin.set_param_int(name, int(value))
        else:
            setter = plugin.set_param_float(name, float(value))
        await self._call(f"set {name} {fmt_value(name, value)}", setter, timeout_s)

    async def _watch_health(self) -> None:
        async for health in self.tel.subscribe_health():
            self.health = health

    async def _watch_battery(self) -> None:
        async for battery in self.tel.subscribe_battery():
            self.battery = battery

    async def _watch_rc(self) -> None:
        async for rc in self.tel.subscribe_rc_status():
            self.rc = rc

    async def preflight_facts(
        self, wait_s: float = 1.5, params: Mapping[str, float | None] | None = None
    ) -> VehicleFacts:
        """Parameters and state for ``core.preflight.judge``: parameters through MAVSDK's param plugin,
        health, battery and RC from the watchers that run since connect (subscribing anew per check and
        dropping the stream after a timeout stalled MAVSDK's callback thread: a 2.6 s telemetry gap).
        ``params``: the parameters of an earlier call, when only the vehicle's state is asked again (each
        read can wait up to its timeout: a settle loop re-reading them all would ask once in seconds)."""
        if params is None:
            params = {name: await self.read_param(name) for name in PREFLIGHT_PARAMS}
        deadline = time.monotonic() + wait_s
        while (self.health is None or self.battery is None) and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        health, battery, rc = self.health, self.battery, self.rc
        remaining = getattr(battery, "remaining_percent", None)
        if remaining is not None and not math.isfinite(remaining):
            remaining = None
        age = self.telemetry_age_s()
        return VehicleFacts(
            params=params,
            local_position_ok=None if health is None else bool(health.is_local_position_ok),
            armable=None if health is None else bool(health.is_armable),
            sensors_ok=None
            if health is None
            else bool(health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok),
            rc_available=bool(getattr(rc, "is_available", False)),
            battery_remaining=None if remaining is None else float(remaining) / 100.0,
            position_age_s=None if math.isinf(age) else age,
        )

    # --- commands -------------------------------------------------------------------------

    async def _call(self, name: str, coro: Awaitable[Any], timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        log.info("%s", name)
        try:
            await asyncio.wait_for(coro, timeout_s)
        except TimeoutError:
            raise AutopilotCommandError(name, f"no answer in {timeout_s:.1f} s (MAVLink link down?)") from None
        except Exception as exc:  # MAVSDK raises its own ActionError / OffboardError with a result
            raise AutopilotCommandError(name, getattr(exc, "_result", exc)) from exc

    async def arm(self) -> None:
        await self._call("arm", self.action.arm())

    async def disarm(self) -> None:
        await self._call("disarm", self.action.disarm())

    async def takeoff(self, altitude_m: float) -> None:
        await self._call(f"set takeoff altitude {altitude_m} m", self.action.set_takeoff_altitude(altitude_m))
        self._still_ours("takeoff")
        await self._call("takeoff", self.action.takeoff())

    async def land(self) -> None:
        await self.stop_offboard()
        await self._call("land", self.action.land())

    async def hold(self) -> None:
        await self.stop_offboard()
        await self._call("hold", self.action.hold())

    async def rtl(self) -> None:
        await self.stop_offboard()
        await self._call("return to launch", self.action.return_to_launch())

    async def kill(self) -> None:
        """Motors off now, in the air too (MAVSDK's kill: a forced disarm)."""
        self.offboard_active = False
        await self._call("kill", self.action.kill())

    async def start_offboard(self, position_enu: np.ndarray | None = None, yaw_enu: float | None = None) -> None:
        """The documented sequence: a setpoint first, then start; then the stream keeps it alive."""
        here = position_enu if position_enu is not None else self.telemetry.position_enu
        self.send_setpoint(
            Setpoint(np.asarray(here, dtype=float), self.telemetry.yaw_enu if yaw_enu is None else yaw_enu)
        )
        await self._call("start offboard", asyncio.to_thread(self.offboard.start))
        self._still_ours("start offboard")  # taken over while PX4 acknowledged: no stream, no setpoints
        self.offboard_active = True
        if self._stream is None or self._stream.done():
            self._stream = asyncio.create_task(self._stream_setpoints(), name="setpoint keep-alive")

    async def stop_offboard(self) -> None:
        """Leave offboard (before Hold or Land). A refusal is logged and does not stop the Hold or Land
        that follows: that command changes the mode whatever offboard said."""
        if not self.offboard_active:
            return
        self.offboard_active = False
        try:
            await self._call("stop offboard", asyncio.to_thread(self.offboard.stop))
        except AutopilotCommandError as exc:
            log.warning("%s; going on with the next command", exc)

    def send_setpoint(self, sp: Setpoint) -> int:
        """Hand ``sp`` to the transport now; returns the monotonic time (ns) it was handed over. Raises
        AutopilotCommandError if MAVSDK refused it (the keep-alive stream tries again within a period)."""
        from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw

        self.target_enu = np.asarray(sp.position_enu, dtype=float)
        if sp.yaw_enu is not None:
            self.target_yaw_enu = sp.yaw_enu
        self.target_velocity_enu = None if sp.velocity_enu is None else np.asarray(sp.velocity_enu, dtype=float)
        n, e, d = (float(x) for x in enu_to_ned(self.target_enu))
        yaw_deg = math.degrees(yaw_enu_to_ned(self.target_yaw_enu))
        try:
            if self.target_velocity_enu is None:
                self.offboard.set_position_ned(PositionNedYaw(n, e, d, yaw_deg))
            else:
                vn, ve, vd = (float(x) for x in enu_to_ned(self.target_velocity_enu))
                self.offboard.set_position_velocity_ned(
                    PositionNedYaw(n, e, d, yaw_deg), VelocityNedYaw(vn, ve, vd, yaw_deg)
                )
        except Exception as exc:
            self.setpoint_errors += 1
            self.last_setpoint_error = str(exc)
            raise AutopilotCommandError("set offboard setpoint", getattr(exc, "_result", exc)) from exc
        return time.monotonic_ns()

    def set_target(self, position_enu: np.ndarray, yaw_enu: float | None = None) -> None:
        """Send a position setpoint now (REST and tests; the flight service goes through its sequencer)."""
        self.send_setpoint(Setpoint(np.asarray(position_enu, dtype=float), yaw_enu))

    async def _stream_setpoints(self) -> None:
        """PX4 leaves offboard after COM_OF_LOSS_T without setpoints: repeat the last one at setpoint_hz.
        A failed send is counted and logged (once a second at most), never hidden."""
        period = 1.0 / self.setpoint_hz
        last_logged = 0.0
        while self.offboard_active:
            if self.target_enu is not None:
                sp = Setpoint(self.target_enu, self.target_yaw_enu, self.target_velocity_enu)
                try:
                    self.send_setpoint(sp)
                except AutopilotCommandError as exc:
                    if time.monotonic() - last_logged > 1.0:
                        last_logged = time.monotonic()
                        log.error("%s (%d failed sends so far)", exc, self.setpoint_errors)
            await asyncio.sleep(period)

    async def wait_until_at(self, position_enu: np.ndarray, acceptance_m: float = 0.1, timeout_s: float = 30.0) -> bool:
        target = np.asarray(position_enu, dtype=float)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if np.linalg.norm(self.telemetry.position_enu - target) < acceptance_m:
                return True
            await asyncio.sleep(0.05)
        return False
