"""The flight service's watchdogs, each a task its supervisor owns: the store watch (records kept while the store
failed written when it works again, a raw log that cannot be written reported), the MAVLink watchdog (silence,
return, Land after long silence: the command first, the record after) and the state publisher."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from groundstation.flight import FlightService

log = logging.getLogger("tombo.flight")

#: How often the store watch writes records kept while the store failed, and looks at the raw log [s].
STORE_WATCH_S = 0.5
#: PX4's COM_OF_LOSS_T default [s]: after a silence this long the vehicle has left offboard.
OFFBOARD_LOSS_S = 1.0


async def watch_store(service: FlightService, stop: asyncio.Event) -> None:
    """Writes the records kept while the store failed, and reports a raw log that cannot be written
    (logged once per few seconds with what it is losing)."""
    raw = service.encoder.link.raw_log
    reported: tuple[float, int] = (0.0, 0)
    while not stop.is_set():
        if service.records.pending:
            service.records.flush()
        if raw is not None and raw.failing is not None:
            now = time.monotonic()
            if reported[0] == 0.0:
                service.store_failed(f"raw log {raw.path}: {raw.failing}")
                service.incident("raw_log", "failing", f"{raw.path}: {raw.failing}")
            if now - reported[0] >= 5.0:
                log.error(
                    "the raw log %s cannot be written (%s): %d chunks (%d bytes) missing from it; detection goes "
                    "on — free the disk (df -h %s)",
                    raw.path, raw.failing, raw.chunks_lost, raw.bytes_lost, raw.path.parent,
                )  # fmt: skip
                reported = (now, raw.chunks_lost)
        elif raw is not None and reported[0] != 0.0:
            log.warning("the raw log %s is written again; %d chunks are missing from it", raw.path, raw.chunks_lost)
            service.incident("raw_log", "restored", f"{raw.path}: {raw.chunks_lost} chunks missing")
            reported = (0.0, 0)
        await asyncio.sleep(STORE_WATCH_S)


async def watch_autopilot_link(service: FlightService, stop: asyncio.Event) -> None:
    """Failsafe: MAVLink silence (telemetry stops) is recorded after ``mavlink_silence_s``; when the link
    returns after more than PX4's offboard-loss time, command Hold, since whatever the vehicle did
    meanwhile (PX4 left offboard) is unknown; a silence of ``mavlink_land_after_s`` commands Land. The
    commands go out before anything is recorded; a vehicle someone else flies is left to them."""
    silence_s, land_after_s = service.cfg.mavlink_silence_s, service.cfg.mavlink_land_after_s
    lost_at: float | None = None
    landing = False
    loop = asyncio.get_running_loop()
    while not stop.is_set():
        age = service.bridge.telemetry_age_s()
        if lost_at is None and math.isfinite(age) and age > silence_s:
            lost_at = loop.time() - age
            landing = False
            service.mavlink_silent = True
            log.warning("MAVLink silent for %.2f s: recording, will command Hold when it returns", age)
            service.records.add_incident("mavlink", "silence", f"no telemetry for {age:.2f} s")
            service.bus.publish("health", {"ok": False, "link": "mavlink silent"})
        elif lost_at is not None and not landing and loop.time() - lost_at >= land_after_s:
            landing = True
            log.error("MAVLink silent for %.0f s: commanding Land (mavlink_land_after_s)", land_after_s)
            service.run_failsafe("land", f"MAVLink silent for {land_after_s:.0f} s")
        elif lost_at is not None and age < silence_s / 2:
            down = loop.time() - lost_at
            service.link_recoveries += 1
            lost_at = None
            service.mavlink_silent = False
            hands_off = service.commander.hands_off is not None
            if landing or down < OFFBOARD_LOSS_S or not service.bridge.offboard_active or hands_off:
                # A short gap (PX4 still flew our setpoints), a landing under way, PX4 in a mode of its
                # own (takeoff, land, hold), or a vehicle someone else flies: a Hold now would cut a
                # takeoff or a landing short, or fight the pilot.
                why = (
                    "landing" if landing else "short" if down < OFFBOARD_LOSS_S else
                    "hands off" if hands_off else "not offboard"
                )  # fmt: skip
                log.warning("MAVLink back after %.2f s (%s): no action", down, why)
                service.records.add_incident("mavlink", "restored", f"back after {down:.2f} s; {why}, no action")
                continue
            log.warning("MAVLink back after %.1f s: commanding Hold", down)
            await service.failsafe_quietly("hold", f"MAVLink link lost for {down:.1f} s and back")
            service.records.add_incident("mavlink", "restored", f"back after {down:.1f} s; Hold")
        await asyncio.sleep(0.05)


async def publish_state(service: FlightService, stop: asyncio.Event, rate_hz: float = 60.0) -> None:
    """State at ``rate_hz`` on a fixed schedule (sleeping to the next tick, not for a period, so the
    rate holds however long a publish takes). ``t_s`` is the flight clock: the board time of the
    latest encoder frame, so state lines up with the speeds and detections it came with."""
    loop = asyncio.get_running_loop()
    period = 1.0 / rate_hz
    next_tick = loop.time()
    while not stop.is_set():
        target = service.bridge.target_enu
        body = {
            **service.bridge.telemetry.as_dict(),
            "t_s": flight_clock_s(service),
            "target": None if target is None else [round(float(v), 4) for v in target],
        }
        service.bus.publish("state", body)
        service.bus.publish("link/stats", {**service.encoder.link.stats.as_dict(), "t_s": body["t_s"]})
        next_tick += period
        await asyncio.sleep(max(0.0, next_tick - loop.time()))


def flight_clock_s(service: FlightService) -> float:
    t = service.encoder.pipeline.speed.last_t_s
    return round(t, 4) if t is not None else 0.0
