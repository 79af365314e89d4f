"""The full service: encoder link -> detector -> reaction planner -> PX4 offboard, with the store.

``HILService`` is what runs beside a real drone (``tombo-gs run --serial ... --mavlink ...``) and in
``tombo-gs sim`` against the emulators. The detection -> reaction path stays inside this process: the
event is written to SQLite, the plan is computed (pure), the setpoint target changes, and the 20 Hz
stream carries it to PX4.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import sqlite3
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.config import Config
from groundstation.core.detector import CollisionEvent
from groundstation.core.pipeline import FrameResult
from groundstation.core.reactions import WAYPOINT_ACCEPTANCE_M, Plan, ReactionPlanner, plan_reaction
from groundstation.io.autopilot import AutopilotBridge
from groundstation.io.bus import Bus, BusSink, NullBus
from groundstation.io.link import LinkEvent
from groundstation.io.store import Store
from groundstation.io.viewer import RecordingBus
from groundstation.service import EncoderService, Sink

log = logging.getLogger("tombo.hil")

#: How long after a detection the stored speed window reaches (section 4.3.2.2's sequences span ~0.2 s).
SPEEDS_AFTER_S = 0.5


@dataclass
class ReactionRecord:
    event: CollisionEvent
    x_c: list[float]
    plan: Plan
    mode: str


@dataclass
class HILState:
    step: str = "idle"
    waypoints: list[np.ndarray] = field(default_factory=list)
    goal: np.ndarray | None = None
    reactions: list[ReactionRecord] = field(default_factory=list)
    reached: list[tuple[str, list[float]]] = field(default_factory=list)


class HILService:
    def __init__(
        self,
        cfg: Config,
        bridge: AutopilotBridge,
        planner: ReactionPlanner,
        store: Store,
        mission: list[dict[str, Any]],
        sinks: list[Sink] | None = None,
        acceptance_m: float = WAYPOINT_ACCEPTANCE_M,
        bus: Bus | NullBus | RecordingBus | None = None,
    ) -> None:
        self.cfg = cfg
        self.bridge = bridge
        self.planner = planner
        self.store = store
        self.mission = mission
        self.acceptance_m = acceptance_m
        self.state = HILState()
        self.bus = bus or NullBus()
        # The tap (store + reaction) comes first: an event is in SQLite before anyone hears of it.
        self.encoder = EncoderService(cfg, [_EventTap(self), BusSink(self.bus), *(sinks or [])])
        self.link_recoveries = 0
        #: 20 ms window speeds [t_s, rpm x4] of the last second, for the stored window around a detection
        self.recent_speeds: deque[tuple[float, ...]] = deque(maxlen=50)
        self.flight = store.start_flight(cfg.vehicle_id + "-" + str(id(self)), cfg.vehicle_id, cfg.raw_log)

    # --- reactions (called on the event loop, from the encoder path) --------------------------

    def on_collision(self, event: CollisionEvent) -> None:
        tel = self.bridge.telemetry
        x_c = tel.position_enu.copy()
        before = [list(row) for row in self.recent_speeds]
        event_id = self.store.add_event(self.flight, event, position_enu=[float(v) for v in x_c], speeds=before)
        # The speeds after it arrive over the next half second: the stored window is completed then.
        asyncio.get_running_loop().call_later(
            SPEEDS_AFTER_S, lambda: self._complete_speeds(event_id, event.t_s, before)
        )
        planned = plan_reaction(
            self.planner, self.state.step, x_c, event.propeller, event.t_s, tel.yaw_enu,
            self.state.goal, self.state.waypoints,
        )  # fmt: skip
        if planned is None:
            log.info("collision on propeller %d while %s: no reaction", event.propeller, self.state.step)
            return
        mode, plan = planned
        self.store.add_reaction(
            self.flight, event_id, mode, [[float(v) for v in w] for w in plan.waypoints], plan.hold, plan.reason
        )
        if plan.obstacle is not None:
            ob = plan.obstacle
            self.store.add_obstacle(
                self.flight, ob.t_s, ob.propeller, [float(v) for v in ob.position], ob.confidence, ob.hits
            )
        self.state.reactions.append(ReactionRecord(event, [float(v) for v in x_c], plan, mode))
        self.bus.publish(
            "reaction/setpoint",
            {
                "kind": mode,
                "waypoints": [[float(v) for v in w] for w in plan.waypoints],
                "hold": plan.hold,
                "reason": plan.reason,
                "t_s": event.t_s,
                "propeller": event.propeller,
                "x_c": [float(v) for v in x_c],
                "obstacle": None if plan.obstacle is None else [float(v) for v in plan.obstacle.position],
            },
        )
        if plan.hold:
            log.warning("reaction cannot be made safe (%s): Hold", plan.reason)
            asyncio.get_running_loop().create_task(self.bridge.hold())
            self.state.waypoints = []
            return
        log.info(
            "collision on propeller %d at %s: %s via %s",
            event.propeller,
            np.round(x_c, 3).tolist(),
            mode,
            [np.round(w, 3).tolist() for w in plan.waypoints],
        )
        self.state.waypoints = list(plan.waypoints)
        self.bridge.set_target(self.state.waypoints[0])

    def _complete_speeds(self, event_id: int, t_s: float, before: list[list[float]], tries: int = 30) -> None:
        """Store the window once the board's clock has passed SPEEDS_AFTER_S after the detection (it can
        lag the wall clock); checked again every 0.1 s, and stored with what there is after ``tries``."""
        after = [list(row) for row in self.recent_speeds if row[0] > t_s]
        if (not after or after[-1][0] < t_s + SPEEDS_AFTER_S) and tries > 0:
            with contextlib.suppress(RuntimeError):  # the loop is closing: keep what was stored
                asyncio.get_running_loop().call_later(
                    0.1, lambda: self._complete_speeds(event_id, t_s, before, tries - 1)
                )
                return
        last = before[-1][0] if before else -math.inf
        try:
            self.store.set_event_speeds(event_id, before + [r for r in after if r[0] > last])
        except sqlite3.ProgrammingError:  # the store closed first (service stopping): the before-window stays
            log.debug("store closed before the speeds after event %d were stored", event_id)

    # --- mission ------------------------------------------------------------------------------

    async def _fly_waypoints(self, timeout_s: float = 60.0) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while self.state.waypoints and loop.time() < deadline:
            wp = self.state.waypoints[0]
            self.bridge.set_target(wp)
            if np.linalg.norm(self.bridge.telemetry.position_enu - wp) < self.acceptance_m:
                self.state.reached.append((self.state.step, [float(v) for v in wp]))
                self.state.waypoints.pop(0)
            await asyncio.sleep(0.05)

    async def _take_off(self, alt: float, timeout_s: float = 30.0, tries: int = 3) -> None:
        """Arm and take off, waiting for the altitude; a takeoff that PX4 ended on the ground (a Hold from
        elsewhere, a refused arm) is commanded again, and one that never gets there is an error."""
        b = self.bridge
        loop = asyncio.get_running_loop()
        for attempt in range(1, tries + 1):
            await b.arm()
            await b.takeoff(alt)
            deadline = loop.time() + timeout_s
            started = loop.time()
            while b.telemetry.position_enu[2] < alt - 0.1 and loop.time() < deadline:
                stalled = loop.time() - started > 2.0 and b.telemetry.flight_mode != "TAKEOFF"
                if stalled and b.telemetry.position_enu[2] < 0.2:
                    log.warning("takeoff ended on the ground (mode %s): again (%d/%d)", b.telemetry.flight_mode,
                                attempt, tries)  # fmt: skip
                    break
                await asyncio.sleep(0.05)
            else:
                if b.telemetry.position_enu[2] >= alt - 0.1:
                    return
                raise RuntimeError(f"takeoff to {alt} m did not get there in {timeout_s:.0f} s")
        raise RuntimeError(f"takeoff to {alt} m failed {tries} times")

    async def fly_mission(self) -> None:
        b = self.bridge
        for step in self.mission:
            kind = step["do"]
            self.state.step = kind
            if kind == "takeoff":
                alt = float(step.get("altitude_m", 1.0))
                await self._take_off(alt)
                await b.start_offboard()
            elif kind == "hover":
                end = asyncio.get_running_loop().time() + float(step.get("seconds", 5.0))
                while asyncio.get_running_loop().time() < end:
                    if self.state.waypoints:
                        await self._fly_waypoints(timeout_s=end - asyncio.get_running_loop().time())
                    await asyncio.sleep(0.05)
            elif kind == "goto":
                goal = np.asarray(step["position"], dtype=float)
                self.state.goal = goal
                self.state.waypoints = [goal]
                await self._fly_waypoints()
                self.state.goal = None
            elif kind == "land":
                await b.land()
        self.state.step = "done"
        log.info("mission done (%d steps)", len(self.mission))

    async def _watch_autopilot_link(self, stop: asyncio.Event, stall_s: float = 1.5) -> None:
        """Failsafe: MAVLink silence (telemetry stops) is recorded; when the link returns, command Hold,
        since whatever the vehicle did meanwhile (PX4 leaves offboard after COM_OF_LOSS_T) is unknown."""
        lost_at: float | None = None
        loop = asyncio.get_running_loop()
        while not stop.is_set():
            age = self.bridge.telemetry_age_s()
            if lost_at is None and math.isfinite(age) and age > stall_s:
                lost_at = loop.time()
                log.warning("MAVLink silent for %.1f s: recording, will command Hold when it returns", age)
                self.store.add_link_incident(self.flight, "mavlink", "silence", f"no telemetry for {age:.1f} s")
                self.bus.publish("health", {"ok": False, "link": "mavlink silent"})
            elif lost_at is not None and age < 0.5:
                down = loop.time() - lost_at
                self.link_recoveries += 1
                lost_at = None
                if not self.bridge.offboard_active:
                    # PX4 was flying its own mode (takeoff, land, hold): our setpoints were not in play, and
                    # a Hold now would cut a takeoff short on the ground.
                    mode = self.bridge.telemetry.flight_mode
                    log.warning("MAVLink back after %.1f s; vehicle in %s, not offboard: no action", down, mode)
                    self.store.add_link_incident(
                        self.flight, "mavlink", "restored", f"back after {down:.1f} s; in {mode}, no action"
                    )
                    continue
                log.warning("MAVLink back after %.1f s: commanding Hold", down)
                self.store.add_link_incident(self.flight, "mavlink", "restored", f"back after {down:.1f} s; Hold")
                self.state.waypoints = []
                with contextlib.suppress(Exception):
                    await self.bridge.hold()
            await asyncio.sleep(0.1)

    async def _publish_state(self, stop: asyncio.Event, rate_hz: float = 60.0) -> None:
        """State at ``rate_hz`` on a fixed schedule (sleeping to the next tick, not for a period, so the
        rate holds however long a publish takes). ``t_s`` is the flight clock: the board time of the
        latest encoder frame, so state lines up with the speeds and detections it came with."""
        loop = asyncio.get_running_loop()
        period = 1.0 / rate_hz
        next_tick = loop.time()
        while not stop.is_set():
            target = self.bridge.target_enu
            body = {
                **self.bridge.telemetry.as_dict(),
                "t_s": self._flight_clock_s(),
                "target": None if target is None else [round(float(v), 4) for v in target],
            }
            self.bus.publish("state", body)
            self.bus.publish("link/stats", {**self.encoder.link.stats.as_dict(), "t_s": body["t_s"]})
            next_tick += period
            await asyncio.sleep(max(0.0, next_tick - loop.time()))

    def _flight_clock_s(self) -> float:
        t = self.encoder.pipeline.speed.last_t_s
        return round(t, 4) if t is not None else 0.0

    async def run(self, stop: asyncio.Event, exit_after_mission: bool = True) -> None:
        """Fly the mission while the encoder path runs; with ``exit_after_mission`` False (``tombo-gs run``)
        keep watching after it (or with no mission at all) until ``stop``."""
        encoder = asyncio.create_task(self.encoder.run(stop))
        publisher = asyncio.create_task(self._publish_state(stop))
        watchdog = asyncio.create_task(self._watch_autopilot_link(stop))
        self.bus.serve_status(lambda: ServiceAdapter(self).status())
        mission = asyncio.create_task(self.fly_mission())
        try:
            done, _ = await asyncio.wait({encoder, mission}, return_when=asyncio.FIRST_COMPLETED)
            if mission in done:
                mission.result()
                if not exit_after_mission:
                    await encoder
        finally:
            stop.set()
            with contextlib.suppress(Exception):
                await encoder
            for task in (publisher, watchdog):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            self.store.end_flight(self.flight)


class _EventTap:
    """A sink that hands detections to the reaction path (the only sink with a side effect)."""

    def __init__(self, hil: HILService) -> None:
        self.hil = hil

    def on_frame(self, result: FrameResult) -> None:
        sp = result.speed
        if sp is not None and sp.block_rpm is not None and sp.block_t_s is not None:
            self.hil.recent_speeds.append((round(sp.block_t_s, 4), *(round(v, 1) for v in sp.block_rpm)))

    def on_event(self, event: CollisionEvent) -> None:
        self.hil.on_collision(event)

    def on_link(self, event: LinkEvent) -> None:
        if event.kind != "disconnected":
            return
        hil = self.hil
        action = hil.cfg.on_encoder_loss
        hil.store.add_link_incident(hil.flight, "encoder", event.kind, f"{event.detail}; action {action}")
        if action == "continue":
            log.warning("encoder link lost during flight: keeping the plan, detection is OFF until it returns")
            return
        log.warning("encoder link lost during flight: detection is OFF; commanding %s (on_encoder_loss)", action)
        hil.state.waypoints = []
        command = hil.bridge.hold if action == "hold" else hil.bridge.land
        asyncio.get_running_loop().create_task(command())


class ServiceAdapter:
    """The running HILService as the REST API sees it (``groundstation.io.api.Controlled``)."""

    def __init__(self, hil: HILService) -> None:
        self.hil = hil
        self._mission_task: asyncio.Task[None] | None = None

    def status(self) -> dict[str, Any]:
        h = self.hil
        return {
            "vehicle_id": h.cfg.vehicle_id,
            "flight": h.flight,
            "step": h.state.step,
            "waypoints": [[float(v) for v in w] for w in h.state.waypoints],
            "vehicle": h.bridge.telemetry.as_dict(),
            "telemetry_age_s": h.bridge.telemetry_age_s(),
            "encoder_link": h.encoder.link.stats.as_dict(),
            "decoder": h.encoder.pipeline.decoder.stats.as_dict(),
            "detector": h.encoder.pipeline.detector.name,
            "detections": len(h.encoder.stats.events),
        }

    def events(self, since_id: int, limit: int) -> list[dict[str, Any]]:
        return self.hil.store.events(self.hil.flight, since_id, limit)

    def collision_map(self) -> list[dict[str, Any]]:
        return [ob.as_dict() for ob in self.hil.planner.collision_map.obstacles]

    def detector_config(self) -> dict[str, Any]:
        det = self.hil.encoder.pipeline.detector
        return {"detector": det.name, **det.config()}

    def set_detector_config(self, values: dict[str, float]) -> dict[str, Any]:
        self.hil.encoder.pipeline.detector.reconfigure(**values)
        return self.detector_config()

    def set_mission(self, waypoints_enu: list[list[float]]) -> None:
        self.hil.mission = [{"do": "goto", "position": w} for w in waypoints_enu]

    async def command(self, name: str) -> None:
        b = self.hil.bridge
        if name == "arm":
            await b.arm()
        elif name == "takeoff":
            await b.takeoff(1.0)
        elif name == "land":
            await b.land()
        elif name == "hold":
            await b.hold()
        elif name == "start":
            if not b.offboard_active:
                await b.start_offboard()
            self._mission_task = asyncio.get_running_loop().create_task(self.hil.fly_mission())
        elif name == "abort":
            if self._mission_task is not None:
                self._mission_task.cancel()
            self.hil.state.waypoints = []
            await b.hold()


def _embedded_server_class():  # type: ignore[no-untyped-def]
    import uvicorn

    class _EmbeddedServer(uvicorn.Server):
        """uvicorn inside our service: the service owns SIGINT/SIGTERM and stops the server itself. (A
        plain Server takes the signals over, and re-raises them when it ends, so one Ctrl-C reached
        our handler twice and forced an exit before the store was flushed.)"""

        @contextlib.contextmanager
        def capture_signals(self):  # type: ignore[no-untyped-def,override]
            yield

    return _EmbeddedServer


def embedded_server(config):  # type: ignore[no-untyped-def]
    return _embedded_server_class()(config)


async def serve_api(hil: HILService, geofence=None) -> tuple[object, asyncio.Task[None]] | None:  # type: ignore[no-untyped-def]
    """Start the REST API on cfg.api_host:api_port inside this loop; None (logged) if the port is taken."""
    import socket

    import uvicorn

    from groundstation.io.api import create_app, make_token

    cfg = hil.cfg
    token = cfg.token or make_token()
    if not cfg.token:
        log.warning("no TOMBO_GS_TOKEN set: REST token for this run is %s", token)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.bind((cfg.api_host, cfg.api_port))
    except OSError as exc:
        log.error("REST API not started: %s:%d is taken (%s) — pass --api-port", cfg.api_host, cfg.api_port, exc)
        return None
    app = create_app(ServiceAdapter(hil), token, geofence or hil.planner.geofence)
    server = embedded_server(uvicorn.Config(app, host=cfg.api_host, port=cfg.api_port, log_level="warning"))
    task = asyncio.get_running_loop().create_task(server.serve())
    log.info("REST API on http://%s:%d (docs at /docs)", cfg.api_host, cfg.api_port)
    return server, task


async def stop_api(api: tuple[object, asyncio.Task[None]] | None) -> None:
    """Stop what ``serve_api`` started (nothing if it could not start)."""
    if api is None:
        return
    server, task = api
    server.should_exit = True  # type: ignore[attr-defined]
    await task


def open_bus(cfg: Config) -> Bus | NullBus:
    """The Zenoh session for this service, or the null bus (logged) when it is off or cannot open."""
    from groundstation.core.errors import UnavailableError
    from groundstation.io.bus import BusConfig

    if not cfg.bus:
        return NullBus(cfg.vehicle_id)
    bc = BusConfig(listen=Config.endpoints(cfg.zenoh_listen), connect=Config.endpoints(cfg.zenoh_connect))
    try:
        bus = Bus(cfg.vehicle_id, bc)
    except UnavailableError as exc:
        log.error("%s; running without the bus", exc)
        return NullBus(cfg.vehicle_id)
    log.info("Zenoh bus: tombo/%s/** (listen %s, connect %s)", cfg.vehicle_id, bc.listen, bc.connect)
    return bus


def open_bus_with_view(cfg: Config, rrd_path: Path | None) -> Bus | NullBus | RecordingBus:
    """The bus, with the Rerun view attached when ``cfg.viewer`` asks for one (rrd: written to
    ``rrd_path``). A view that cannot start is logged and the flight goes on without it."""
    from groundstation.io.viewer import FlightView, RecordingBus, open_recording

    bus = open_bus(cfg)
    if cfg.viewer == "none":
        return bus
    try:
        rec = open_recording(cfg.viewer, rrd_path)
    except Exception as exc:  # a viewer binary or port problem must not stop a flight
        log.error("Rerun view (%s) not started: %s", cfg.viewer, exc)
        return bus
    if cfg.viewer == "rrd":
        log.info("Rerun recording: %s (open it with: rerun %s)", rrd_path, rrd_path)
    return RecordingBus(bus, FlightView(rec))
