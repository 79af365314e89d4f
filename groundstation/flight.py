"""The flight service: detections -> mission sequencer -> autopilot, with failsafes and the store.

``FlightService`` is what flies beside a real drone (``tombo-gs run --serial ... --mavlink ...``) and in
``tombo-gs sim`` against the emulators. The hot path is one synchronous call chain on the event loop:
the detector's event -> ``MissionSequencer.on_collision`` (pure) -> ``AutopilotBridge.send_setpoint``
(MAVLink handed to the transport). Only then is anything stored, published or logged: the encoder
service feeds its sinks (this service's tap among them) on the next turn of the loop.

Every command to the autopilot goes through one ``Commander`` task: serialised, awaited with a
timeout, logged and stored; Hold and Land are retried and their failure raised as an incident.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from groundstation.commander import SAFETY_RETRY_S, SAFETY_TRIES, Commander, CommandRefused, MissionError
from groundstation.config import Config
from groundstation.core.detector import CollisionEvent
from groundstation.core.errors import ConfigError
from groundstation.core.mission import (
    Command,
    MissionSequencer,
    Output,
    Step,
    VehicleView,
    as_steps,
    fence_violations,
    step_table,
)
from groundstation.core.operator import OperatorView, next_steps
from groundstation.core.pipeline import FrameResult, ObstacleBearing
from groundstation.core.preflight import Finding, Limits, judge, settling
from groundstation.core.reactions import WAYPOINT_ACCEPTANCE_M, ReactionPlanner
from groundstation.flight_records import FlightRecords
from groundstation.io.autopilot import AutopilotBridge, AutopilotCommandError
from groundstation.io.bus import BusLike, BusSink, NullBus
from groundstation.io.link import LinkEvent
from groundstation.io.store import Store
from groundstation.recorder import Recorder
from groundstation.service import EncoderService, Sink, StageStamps
from groundstation.supervisor import Supervisor
from groundstation.watchdogs import publish_state, watch_autopilot_link, watch_store

log = logging.getLogger("tombo.flight")


#: The sequencer's tick: arrival checks and the circle's moving setpoint (reactions do not wait for it).
TICK_S = 0.05


#: /health calls the MAVLink link degraded when telemetry is older than this [s].
MAVLINK_STALE_S = 1.5


#: How long an acknowledged arm counts as armed before telemetry reports it [s] (PX4's heartbeat is 1 Hz).
TELEMETRY_LAG_S = 2.0


#: Manual modes: a change to one of them comes from the RC transmitter's mode switch.
RC_MODES = frozenset({"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "RATTITUDE"})


def check_mission_fence(steps: Sequence[Step], planner: ReactionPlanner) -> None:
    """Refuse a mission (before anything is armed) whose steps leave the planner's geofence."""
    if violations := fence_violations(steps, planner.geofence):
        raise ConfigError(
            "the mission leaves the geofence: " + "; ".join(violations) + " (fix the mission, or set "
            "geofence_lower / geofence_upper / min_altitude_m to the arena)"
        )


class FlightService:
    def __init__(
        self,
        cfg: Config,
        bridge: AutopilotBridge,
        planner: ReactionPlanner,
        store: Store,
        mission: Sequence[dict[str, Any]] | Sequence[Step],
        sinks: list[Sink] | None = None,
        acceptance_m: float = WAYPOINT_ACCEPTANCE_M,
        bus: BusLike | None = None,
        flight_id: str | None = None,
    ) -> None:
        self.cfg = cfg
        self.bridge = bridge
        self.planner = planner
        self.store = store
        steps = as_steps(mission)
        check_mission_fence(steps, planner)
        self.sequencer = MissionSequencer(steps, planner, acceptance_m)
        self.bus = bus or NullBus()
        # The tap (store + bus of detections) comes first among the sinks: an event is in SQLite before
        # anyone hears of it. The reaction itself does not wait for any sink (``_on_detection``).
        self.encoder = EncoderService(
            cfg,
            [_EventTap(self), BusSink(self.bus), *(sinks or [])],
            on_detection=self._on_detection,
            on_link=self._on_encoder_lost,
        )
        self.commander = Commander(bridge, self.incident)
        self.supervisor = Supervisor()
        bridge.on_motor_commands = self.encoder.autopilot_commands
        self.encoder.on_model_change = self._on_command_model
        bridge.on_mode = self._on_mode
        bridge.on_task_died = self._on_bridge_task_died
        #: each takeover: (monotonic s, old mode, new mode, who asked)
        self.takeovers: list[tuple[float, str, str, str]] = []
        #: each failsafe command sent: (monotonic s it was handed to the commander, action, reason)
        self.failsafes: list[tuple[float, str, str]] = []
        self.link_recoveries = 0
        #: the watchdog holds MAVLink silent (set at the silence, cleared once it handled the return)
        self.mavlink_silent = False
        self.flight, self.flight_id, resumed = store.open_flight(
            flight_id or time.strftime("%Y%m%d-%H%M%S"), cfg.vehicle_id, cfg.raw_log
        )
        self.records = Recorder(store, self.flight, on_failure=self.store_failed)
        self.flight_records = FlightRecords(self.records, self.bus, self._start_owned)
        self.reactions = self.flight_records.reactions  # the summaries' and the benches' read
        if resumed:
            log.warning(
                "flight %s was never closed (the service before this one was killed or crashed): recording goes on "
                "in it",
                self.flight_id,
            )
            self.records.add_incident("service", "restarted", "the previous service stopped without closing the flight")
        self._pending: dict[int, tuple[list[float], Output, StageStamps]] = {}  # id(event) -> hot-path result
        #: id(bearing) -> where the vehicle was and what the sequencer made of it
        self._pending_bearings: dict[int, tuple[list[float], Output]] = {}
        self._tasks: set[asyncio.Task[Any]] = set()
        self._mission_task: asyncio.Task[None] | None = None
        self.failure: str | None = None

    # --- state the API and the summary read -------------------------------------------------

    @property
    def mission(self) -> list[dict[str, Any]]:
        return [step_table(s) for s in self.sequencer.steps]

    @property
    def step(self) -> str:
        return self.sequencer.state

    def view(self) -> VehicleView:
        tel = self.bridge.telemetry
        return VehicleView(
            t_s=time.monotonic(),
            position_enu=tel.position_enu.copy(),
            yaw_enu=tel.yaw_enu,
            flight_mode=tel.flight_mode,
            on_ground=tel.landed == "ON_GROUND",
        )

    def incident(self, link: str, kind: str, detail: str) -> None:
        """Recorded after whatever answered it: kept in memory while the store fails, then on the bus."""
        self.records.add_incident(link, kind, detail)
        self.bus.publish("health", {"ok": False, "link": link, "kind": kind, "detail": detail})

    def _on_command_model(self, model: dict[str, Any]) -> None:
        """The detector took a command model identified in flight: kept with the flight (the store's
        incidents, kind ``command_model``) and on the bus (``detector/model``)."""
        self.records.add_incident("detector", "command_model", json.dumps(model))
        self.bus.publish("detector/model", model)

    # --- the hot path -----------------------------------------------------------------------

    def _on_detection(self, result: FrameResult, stamps: StageStamps) -> None:
        """Detection -> plan -> setpoint on the transport, synchronously; bookkeeping goes to the tap. An
        obstacle bearing (a few frames after its detection) takes the same path: the detour it plans is
        on the transport before anything records it."""
        if result.event is not None:
            self._react(result.event, stamps)
        if result.bearing is not None:
            self._on_bearing(result.bearing)

    def _on_bearing(self, bearing: ObstacleBearing) -> None:
        b = bearing
        v = self.view()
        out = self.sequencer.on_bearing(
            b.detected_t_s, b.propeller, (b.bearing_body_rad, b.other_body_rad), b.sigma_rad, b.ambiguous, v
        )
        self._hand_over(out, "bearing detour")
        self._pending_bearings[id(bearing)] = ([float(x) for x in v.position_enu], out)

    def record_bearing(self, bearing: ObstacleBearing) -> None:
        x_now, out = self._pending_bearings.pop(id(bearing), ([], Output()))
        self.flight_records.bearing(bearing, x_now, out)

    def record_detection(self, event: CollisionEvent) -> None:
        x_c, out, stamps = self._pending.pop(id(event), (None, Output(), None))
        self.flight_records.detection(event, x_c, out, stamps)

    def latency_summary(self) -> dict[str, Any]:
        return self.flight_records.latency_summary()

    def _react(self, event: CollisionEvent, stamps: StageStamps) -> None:
        v = self.view()
        out = self.sequencer.on_collision(event.t_s, event.propeller, v)
        stamps.planned_ns = time.monotonic_ns()
        stamps.handed_ns = self._hand_over(out, "reaction")
        self._pending[id(event)] = ([float(x) for x in v.position_enu], out, stamps)

    def _hand_over(self, out: Output, what: str) -> int | None:
        """The sequencer's setpoint to the transport now and its commands to the commander; when the
        setpoint was handed over (monotonic ns), or None. A refused setpoint is a notice: the keep-alive
        stream resends the sequencer's latest within a period."""
        handed = None
        if out.setpoint is not None and self.commander.hands_off is None:
            try:
                handed = self.bridge.send_setpoint(out.setpoint)
            except AutopilotCommandError as exc:
                out.notices.append(f"{what} setpoint not sent: {exc} (the keep-alive stream resends it)")
        self._start_owned(self._commands(out.commands))
        return handed

    def on_collision(self, event: CollisionEvent) -> None:
        """A detection from outside the encoder path (tests, replays): the same hot path, then the tap."""
        now = time.monotonic_ns()
        self._on_detection(FrameResult(frame=None, event=event), StageStamps(now, now, now))  # type: ignore[arg-type]  # no frame
        self.record_detection(event)

    def status(self) -> dict[str, Any]:
        """What /status and the bus's status query answer."""
        h = self
        last = next((r.stages_ms for r in reversed(h.reactions) if r.stages_ms), None)  # a detection's, not a bearing's
        return {
            "vehicle_id": h.cfg.vehicle_id,
            "flight": h.flight,
            "step": h.step,
            "waypoints": [[float(v) for v in w] for w in h.sequencer.waypoints],
            "vehicle": h.bridge.telemetry.as_dict(),
            # JSON has no infinity: before the first telemetry the age is null
            "telemetry_age_s": age if math.isfinite(age := h.bridge.telemetry_age_s()) else None,
            "encoder_link": h.encoder.link.stats.as_dict(),
            "decoder": h.encoder.pipeline.decoder.stats.as_dict(),
            "detector": h.encoder.pipeline.detector.name,
            "detector_status": getattr(h.encoder.pipeline.detector, "status", {"autopilot": "not used"}),
            "motor_identification": None if h.encoder.identified is None else h.encoder.identified.as_dict(),
            "esc": h.bridge.esc.as_dict(),
            "esc_outputs": {"protocol": h.bridge.esc_outputs.protocol, "why": h.bridge.esc_outputs_reason},
            "detections": len(h.encoder.stats.events),
            "latency": {"last_stages_ms": last, "detected_to_handed": h.latency_summary()},
            "command_failures": h.commander.failures,
            "hands_off": h.commander.hands_off,
            "store": h.records.as_dict(),
        }

    # --- tasks ------------------------------------------------------------------------------

    def _start_owned(self, coro: Any) -> None:
        """Start a task that the service keeps, awaits on stop, and whose failure is logged."""
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            exc = task.exception()
            if not isinstance(exc, AutopilotCommandError):  # those are logged and stored by the commander
                log.error("service task failed: %r", exc, exc_info=exc)

    async def _commands(self, commands: list[Command]) -> None:
        for cmd in commands:
            await self.commander.run(cmd)

    async def apply(self, out: Output) -> None:
        """Carry out one sequencer output: the setpoint at once, notices logged and stored, commands in
        order (each result fed back to the sequencer), a failure raised as MissionError. Nothing more once
        the vehicle was taken over."""
        while self.commander.hands_off is None:
            if out.setpoint is not None and self.bridge.offboard_active:
                try:
                    self.bridge.send_setpoint(out.setpoint)
                except AutopilotCommandError as exc:
                    log.error("%s (the keep-alive stream resends it)", exc)
            elif out.setpoint is not None:
                self.bridge.target_enu = np.asarray(out.setpoint.position_enu, dtype=float)
                if out.setpoint.yaw_enu is not None:
                    self.bridge.target_yaw_enu = out.setpoint.yaw_enu
            for notice in out.notices:
                log.info("%s", notice)
            if out.failed is not None:
                raise MissionError(out.failed)
            if not out.commands:
                return
            nxt: Output | None = None
            for cmd in out.commands:
                try:
                    await self.commander.run(cmd)
                except AutopilotCommandError as exc:
                    why = str(exc.result)
                    said = self.bridge.last_status_text
                    if said is not None and time.monotonic() - said[0] < 5.0:
                        why += f" (PX4: {said[1]})"
                    log.error("%s refused: %s", cmd.name, why)
                    nxt = self.sequencer.command_failed(cmd, why, self.view())
                    break
            out = nxt if nxt is not None else self.sequencer.commands_done(self.view())

    async def fly_mission(self, preflight_first: bool = True) -> None:
        """The mission, start to end, through the sequencer; ``abort`` ends it after the current command.
        PX4's preflight first (``cfg.preflight``): a failed check ends the mission before the arm."""
        if self.cfg.preflight and preflight_first:
            failed = [f for f in await preflight(self.bridge, self.cfg) if not f.ok]
            for f in failed:
                log.error("preflight: %s", f.line)
            if failed:
                self.incident("preflight", "failed", "; ".join(f.line for f in failed))
                raise MissionError(
                    f"preflight failed ({len(failed)} check{'s' if len(failed) > 1 else ''}, above): set what they "
                    f"name, or `tombo-gs preflight --mavlink {self.bridge.url} --fix`"
                )
            log.info("preflight: ready to fly")
        seq = self.sequencer
        await self.apply(seq.start(self.view()))
        while seq.flying:
            await asyncio.sleep(TICK_S)
            await self.apply(seq.tick(self.view()))
        if seq.state == "failed":
            raise MissionError(self.failure or "mission failed")

    def start_mission(self, preflight_first: bool = True) -> asyncio.Task[None]:
        """Fly the mission (an operator's ``start``, or the session's own at its start). After a takeover
        this is what hands the vehicle back to the station."""
        if self.sequencer.flying or (self._mission_task is not None and not self._mission_task.done()):
            raise CommandRefused(f"a mission is already flying ({self.sequencer.state}): abort it first")
        if self.commander.hands_off is not None:
            log.warning("the operator's start hands the vehicle back to the station (%s)", self.commander.hands_off)
            self.commander.hands_off = None
        self.bridge.released = False
        self.commander.expect(frozenset({self.bridge.telemetry.flight_mode}))
        self._mission_task = asyncio.get_running_loop().create_task(self.fly_mission(preflight_first), name="mission")
        return self._mission_task

    async def mission_ended(self) -> None:
        """Until the mission's task (if one was started) has ended, however it ended."""
        if self._mission_task is not None:
            await asyncio.gather(self._mission_task, return_exceptions=True)

    def mission_progress(self) -> dict[str, Any]:
        """The mission as the sequencer holds it: every step, which one flies, what is reached."""
        seq = self.sequencer
        return {
            "state": seq.state,
            "flying": seq.flying,
            "step": seq.index + 1 if 0 <= seq.index < len(seq.steps) else None,
            "steps": [step_table(step) for step in seq.steps],
            "reached": len(seq.reached),
            "failure": self.failure,
            "hands_off": self.commander.hands_off,
            "next": next_steps(self.operator_view()).as_dict(),
        }

    def operator_view(self) -> OperatorView:
        tel = self.bridge.telemetry
        acked = self.commander.acked_s
        arm_s, disarm_s = acked.get("arm", -math.inf), acked.get("disarm", -math.inf)
        # an arm PX4 acknowledged counts before the heartbeat that reports it (a takeoff sent right after
        # the arm was refused as "disarmed")
        just_armed = arm_s > disarm_s and time.monotonic() - arm_s < TELEMETRY_LAG_S
        return OperatorView(
            connected=self.bridge.system is not None,
            armed=tel.armed or just_armed,
            landed=tel.landed,
            mode=tel.flight_mode,
            mission_state=self.sequencer.state,
            mission_flying=self.sequencer.flying,
            hands_off=self.commander.hands_off,
        )

    async def abort(self, reason: str = "abort") -> None:
        out = self.sequencer.abort(reason)
        log.warning("%s", out.notices[0])
        try:
            await self.commander.run(out.commands[0])
        finally:
            self.incident("mission", "aborted", reason)

    async def failsafe(self, action: str, reason: str, fault: tuple[str, str, str] | None = None) -> None:
        """The configured action for a lost link or a failing part: hold, land or continue. The command
        goes out first; the fault (``fault``: link, kind, detail) and the failsafe are recorded once it was
        acknowledged or had failed every try. While the vehicle is someone else's (a takeover) the station
        commands nothing: it only records."""
        if action == "continue" or self.commander.hands_off is not None:
            why = "failsafe action continue" if action == "continue" else f"hands off: {self.commander.hands_off}"
            log.warning("%s: keeping the plan (%s)", reason, why)
            if fault is not None:
                self.incident(*fault)
            self.incident("failsafe", "continue" if action == "continue" else "hands_off", f"{reason}; {why}")
            return
        log.warning("%s: commanding %s", reason, action)
        self.failsafes.append((time.monotonic(), action, reason))
        self.sequencer.abort(reason)
        try:
            await self.commander.run(Command(action))
        finally:
            if fault is not None:
                self.incident(*fault)
            self.incident("failsafe", action, reason)

    def run_failsafe(self, action: str, reason: str, fault: tuple[str, str, str] | None = None) -> None:
        """``failsafe`` as an owned task, from a callback (a link event, a task's death)."""
        self._start_owned(self.failsafe_quietly(action, reason, fault))

    async def failsafe_quietly(self, action: str, reason: str, fault: tuple[str, str, str] | None = None) -> None:
        # A command that failed every try is logged and stored by the commander; the task ends there.
        with contextlib.suppress(AutopilotCommandError):
            await self.failsafe(action, reason, fault)

    def _on_encoder_lost(self, event: LinkEvent) -> None:
        """The hot hand-off of a lost or stalled board: the encoder-loss action starts before anything
        records the loss (the failsafe records it after its command)."""
        action = self.cfg.on_encoder_loss
        log.warning("encoder link %s during flight: detection is OFF until it returns (action %s)", event.kind, action)
        fault = ("encoder", event.kind, f"{event.detail}; action {action}")
        self.run_failsafe(action, f"encoder link {event.kind}: {event.detail}", fault)

    def store_failed(self, reason: str) -> None:
        action = self.cfg.on_store_failure
        if action != "continue":
            self.run_failsafe(action, f"the store cannot be written ({reason})")
        self.bus.publish("health", {"ok": False, "link": "store", "kind": "failing", "detail": reason})

    # --- who flies the vehicle --------------------------------------------------------------

    def _on_mode(self, old: str, new: str) -> None:
        """PX4's flight mode changed. A change this station did not command while it flies the vehicle
        (a mission, or offboard) is a takeover: the RC switch, another ground station's SET_MODE or
        DO_SET_MODE, or one of PX4's failsafes. The station then stops commanding at once, ends the
        mission, never switches back to offboard and never arms by itself until an operator's start."""
        ours = self.commander.ours(old, new) or old == "UNKNOWN"  # the first report is no change
        flying = self.sequencer.flying or self.bridge.offboard_active
        if ours or not flying or self.commander.hands_off is not None:
            log.info("flight mode %s -> %s", old, new)
            return
        if self.mavlink_silent:
            # Heard with the first telemetry after a silence, before the watchdog saw the link return:
            # PX4's own offboard-loss failsafe while the station could not talk to it, which the watchdog's
            # Hold on the return answers (it raced that Hold, and one heartbeat in twenty won).
            log.warning("flight mode %s -> %s during a MAVLink silence: PX4's link failsafe", old, new)
            return
        who = self._who_changed_mode(new)
        now = time.monotonic()
        self.commander.hands_off = f"PX4 left {old} for {new}, not at this station's command ({who})"
        self.bridge.release()  # no more setpoints: the vehicle is not ours
        out = self.sequencer.hand_over(self.commander.hands_off)
        self.takeovers.append((now, old, new, who))
        log.warning(
            "%s: the station has stopped commanding and ended the mission; `tombo-gs command start` flies it again",
            self.commander.hands_off,
        )
        for notice in out.notices[1:]:
            log.info("%s", notice)
        self.incident("autopilot", "takeover", f"mode {old} -> {new}; asked by {who}")

    def _who_changed_mode(self, new: str) -> str:
        text = self.bridge.last_status_text
        if text is not None and time.monotonic() - text[0] < 3.0:
            return f"PX4: {text[1]!r}"
        if new in RC_MODES:
            return "the RC transmitter's mode switch"
        if self.bridge.telemetry_age_s() > MAVLINK_STALE_S:
            return "PX4, during a MAVLink silence (its data-link failsafe?)"
        return "another ground station, or a PX4 failsafe that sent no message"

    # --- tasks and watchdogs ----------------------------------------------------------------

    def _on_bridge_task_died(self, name: str, error: BaseException) -> None:
        """A telemetry stream of the bridge ended: what the station sees of the vehicle is incomplete."""
        fault = ("autopilot", "task_died", f"{name}: {error!r}")
        self.run_failsafe("hold", f"the autopilot bridge's {name} stream died ({error!r})", fault)

    def _task_died(self, action: str) -> Callable[[str, BaseException], None]:
        def answer(name: str, error: BaseException) -> None:
            fault = ("service", "task_died", f"{name}: {error!r}")
            if action == "none":
                self.incident(*fault)
                return
            self.run_failsafe(action, f"the service's {name} task died ({error!r})", fault)

        return answer

    async def run(self, stop: asyncio.Event, exit_after_mission: bool = True) -> None:
        """Fly the mission while the encoder path runs; with ``exit_after_mission`` False (``tombo-gs run``)
        keep watching after it (or with no mission at all) until ``stop``. Every long-lived task is the
        supervisor's: one that dies runs the failsafe of what it guarded (the encoder path the
        ``on_encoder_loss`` action, the MAVLink watchdog Hold, the store watch ``on_store_failure``); a
        mission that fails raises MissionError after Hold."""
        sup = self.supervisor
        sup.stop_event = stop
        encoder = sup.start("encoder", self.encoder.run(stop), self._task_died(self.cfg.on_encoder_loss))
        sup.start("state publisher", publish_state(self, stop), self._task_died("none"))
        sup.start("mavlink watchdog", watch_autopilot_link(self, stop), self._task_died("hold"))
        sup.start("store watch", watch_store(self, stop), self._task_died(self.cfg.on_store_failure))
        stopper = asyncio.get_running_loop().create_task(stop.wait(), name="stop")
        self.bus.serve_status(self.status)
        mission = self.start_mission() if self.sequencer.steps else None
        try:
            pending = {encoder, stopper} | ({mission} if mission is not None else set())
            while True:
                done, _ = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
                if encoder in done:
                    # its death ran the encoder-loss action (the supervisor); the flight cannot be watched
                    await asyncio.sleep(0)
                    break
                if stopper in done:
                    break
                if mission is not None and mission in done:
                    pending.discard(mission)
                    if (error := mission.exception()) is not None:
                        raise error
                    if exit_after_mission:
                        break
                    mission = None
        except MissionError as exc:
            self.failure = str(exc)
            self.incident("mission", "failed", str(exc))
            raise
        finally:
            stop.set()
            # What follows (the session's shutdown Hold) is this station's own: no takeover to watch for.
            self.bridge.on_mode = None
            if self.sequencer.flying:
                self.sequencer.abort("the service stops")
            if self._mission_task is not None and not self._mission_task.done():
                self._mission_task.cancel()
            stopper.cancel()
            await sup.stop()
            await asyncio.gather(stopper, return_exceptions=True)
            if self._mission_task is not None:
                await asyncio.gather(self._mission_task, return_exceptions=True)
            self.encoder.drain()
            if self._tasks:  # commands in flight finish; the speed windows are stored with what there is
                await asyncio.wait(set(self._tasks), timeout=2 * SAFETY_TRIES * SAFETY_RETRY_S + 6.0)
            self.records.end_flight()
            if not self.records.flush(batch=None):
                log.error(
                    "the store %s still cannot be written at the end of the flight: %d records are lost (%s)",
                    self.store.path, self.records.pending, self.records.failing,
                )  # fmt: skip


#: How long preflight waits for the vehicle's state checks to pass by themselves [s]: PX4's estimator
#: converges and its arming checks clear within seconds of boot, and a loaded host can delay the first
#: SYS_STATUS past the first look (seen: a 4-vehicle latency bench failed its preflight on "sensors" and
#: "armable" after a 1 s MAVLink silence at start-up).
PREFLIGHT_SETTLE_S = 10.0


async def preflight(bridge: AutopilotBridge, cfg: Config, settle_s: float = PREFLIGHT_SETTLE_S) -> list[Finding]:
    """The vehicle's parameters and state judged against this station's reaction distances and
    geofence ceiling (``core.preflight``); while only state checks fail, asked again for up to
    ``settle_s``."""
    limits = Limits(reaction_distance_m=max(cfg.d_hover_m, cfg.d_trajectory_m), ceiling_m=cfg.geofence().upper[2])
    deadline = time.monotonic() + settle_s
    params = None  # read once: only the state is waited for
    while True:
        facts = await bridge.preflight_facts(params=params)
        params = facts.params
        findings = judge(facts, limits)
        if not settling(findings) or time.monotonic() >= deadline:
            return findings
        waiting = ", ".join(f.name for f in findings if not f.ok)
        log.info("preflight: waiting up to %.0f s for the vehicle: %s", deadline - time.monotonic(), waiting)
        await asyncio.sleep(0.5)


class _EventTap:
    """The first sink: the recent speeds, each detection's record (after its setpoint left), link loss."""

    def __init__(self, service: FlightService) -> None:
        self.service = service

    def on_frame(self, result: FrameResult) -> None:
        self.service.flight_records.speeds(result)
        if result.bearing is not None:
            self.service.record_bearing(result.bearing)

    def on_event(self, event: CollisionEvent) -> None:
        self.service.record_detection(event)

    def on_link(self, event: LinkEvent) -> None:
        """The board's return; its loss is recorded by the failsafe the hot hand-off started, after its
        command."""
        if event.kind == "resumed":
            self.service.incident("encoder", event.kind, event.detail)
