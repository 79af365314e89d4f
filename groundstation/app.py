"""The session lifecycle, written once: open store, autopilot link, bus and view, flight service and
REST API; run; then in ``finally`` the shutdown action and every close, whatever ended the run.

``tombo-gs run`` (beside a real drone) and ``tombo-gs sim`` (against the emulators) both fly through
``fly_session``; neither writes its own start-up or shutdown.
"""

from __future__ import annotations

import asyncio
import gc
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation import logs
from groundstation.commander import retry_command
from groundstation.config import Config
from groundstation.core.mission import Step, as_steps
from groundstation.core.reactions import WAYPOINT_ACCEPTANCE_M, ReactionPlanner
from groundstation.flight import FlightService, check_mission_fence
from groundstation.io.autopilot import AutopilotBridge
from groundstation.io.bus import BusLike
from groundstation.io.store import Store
from groundstation.publishing import open_bus_with_view
from groundstation.rest import ServedApi, bind_api, serve_api, stop_api
from groundstation.service import Sink, install_signal_handlers

log = logging.getLogger("tombo.app")


@dataclass
class SessionPlan:
    """What one session flies and where it keeps its records."""

    cfg: Config
    mavlink_url: str
    store_path: Path
    mission: Sequence[Step] | Sequence[dict[str, Any]]
    planner: ReactionPlanner
    rrd_path: Path | None = None
    sinks: Sequence[Sink] = ()
    connect_timeout_s: float = 20.0
    #: stop after this many wall seconds (None: at Ctrl-C, or when the mission ends with exit_after_mission)
    duration_s: float | None = None
    #: the flight's id in the store and the logs (a store's unfinished flight is resumed instead)
    flight_id: str | None = None
    exit_after_mission: bool = True
    acceptance_m: float = WAYPOINT_ACCEPTANCE_M


#: How long a write of the flight's store may wait for another connection's lock [s]: it runs on the
#: event loop, so it fails fast and the row waits in memory (``recorder.Recorder``).
STORE_BUSY_TIMEOUT_S = 0.02


async def shutdown_action(cfg: Config, bridge: AutopilotBridge, hands_off: str | None = None) -> None:
    """Stopping the service must not leave PX4 in offboard with no setpoints: hold (or land) first,
    retried; a failure is logged with what the operator must do, and the stop goes on. A vehicle that
    someone else took over (``hands_off``) is left to them."""
    tel = bridge.telemetry
    if bridge.system is None or cfg.on_shutdown == "none" or not tel.armed or tel.landed == "ON_GROUND":
        return
    if hands_off is not None:
        log.warning("service stopping; the vehicle is not this station's (%s): no %s sent", hands_off, cfg.on_shutdown)
        return
    log.warning("service stopping while the vehicle flies: commanding %s (on_shutdown)", cfg.on_shutdown)
    command = bridge.hold if cfg.on_shutdown == "hold" else bridge.land
    try:  # any error: the link may be what failed; say so, never hide the stop
        await retry_command(command, errors=(Exception,), what=f"could not command {cfg.on_shutdown} on shutdown")
    except Exception as exc:
        log.error("vehicle NOT told to %s (%s): take it over with the RC transmitter", cfg.on_shutdown, exc)


async def fly_session(plan: SessionPlan, on_service: Callable[[FlightService], None] | None = None) -> FlightService:
    """Open everything, fly, close everything. Returns the flight service (for the sim's summary); an
    error (no autopilot, a refused arm) propagates after the shutdown action and the closes ran."""
    cfg = plan.cfg
    check_mission_fence(as_steps(plan.mission), plan.planner)
    stop = asyncio.Event()
    install_signal_handlers(stop)
    store: Store | None = None
    bridge: AutopilotBridge | None = None
    bus: BusLike | None = None
    api: ServedApi | None = None
    api_sock = bind_api(cfg)  # first: a taken port ends the command before the vehicle is touched
    hil: FlightService | None = None
    try:
        store = Store(plan.store_path, busy_timeout_s=STORE_BUSY_TIMEOUT_S)
        unfinished = store.unfinished_flight(cfg.vehicle_id)
        flight_id = unfinished[1] if unfinished else plan.flight_id or logs.get("flight_id")
        if flight_id:
            logs.set_context(flight_id=flight_id)
        bridge = AutopilotBridge(plan.mavlink_url, forward=cfg.forward)
        await bridge.connect(timeout_s=plan.connect_timeout_s)
        await bridge.read_esc_outputs(cfg.esc_protocol)  # before the first motor command reaches the detector
        # Opening Zenoh and Rerun takes seconds: not on the loop, where it starved the MAVLink telemetry
        # (a 2.3 s block read as "MAVLink silent" at every start).
        bus = await asyncio.to_thread(open_bus_with_view, cfg, plan.rrd_path)
        hil = FlightService(
            cfg, bridge, plan.planner, store, plan.mission, list(plan.sinks), plan.acceptance_m, bus, flight_id
        )
        if on_service is not None:
            on_service(hil)
        api = await serve_api(hil, api_sock)
        # Everything opened so far lives as long as the session: out of the collector's reach, a full
        # collection no longer walks it, and one that lands on the reaction path stays short.
        gc.freeze()
        if plan.duration_s is not None:
            asyncio.get_running_loop().call_later(plan.duration_s, stop.set)
        log.info("flying %d mission steps; events go to %s", len(hil.sequencer.steps), plan.store_path)
        await hil.run(stop, exit_after_mission=plan.exit_after_mission)
        return hil
    finally:
        if bridge is not None:
            await shutdown_action(cfg, bridge, None if hil is None else hil.commander.hands_off)
        await stop_api(api)
        api_sock.close()
        if bus is not None:
            bus.close()
        if bridge is not None:
            await bridge.close()
        if store is not None:
            store.close()
