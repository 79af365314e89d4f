"""The one path of commands to the autopilot: serialised, awaited with a timeout, logged and stored; Hold and
Land retried; which mode changes are the station's own and which a takeover."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable

from groundstation.core.errors import GroundStationError
from groundstation.core.mission import Command
from groundstation.core.operator import DESCENDING_MODES
from groundstation.io.autopilot import AutopilotBridge, AutopilotCommandError

#: Commands the station does not send while the vehicle is someone else's (the pilot's, PX4's, another
#: ground station's), until an operator's ``start`` hands it back.
TAKES_THE_VEHICLE = frozenset({"arm", "takeoff", "start_offboard"})

log = logging.getLogger("tombo.flight")


#: Hold / Land: tries before the failure is raised as an incident, and the pause between them.
SAFETY_TRIES = 3
SAFETY_RETRY_S = 0.3


async def retry_command(
    send: Callable[[], Awaitable[None]],
    tries: int = SAFETY_TRIES,
    errors: tuple[type[BaseException], ...] = (AutopilotCommandError,),
    on_error: Callable[[BaseException], None] | None = None,
    what: str = "",
) -> int:
    """The one retry loop of safety commands (the Commander's Hold and Land, the stop's hold or land):
    ``send`` awaited up to ``tries`` times, ``SAFETY_RETRY_S`` apart, each failure logged with its try.
    Returns the try that was acknowledged; the last failure is raised."""
    for attempt in range(1, tries + 1):
        try:
            await send()
            return attempt
        except errors as exc:
            if on_error is not None:
                on_error(exc)
            log.error("%s%s (try %d/%d)", f"{what}: " if what else "", exc, attempt, tries)
            if attempt == tries:
                raise
            await asyncio.sleep(SAFETY_RETRY_S)
    raise ValueError(f"tries must be at least 1, not {tries}")


#: The flight modes (MAVSDK's names) each command of this station leads to, PX4's own next steps
#: included (a takeover is a change to any other mode): Takeoff ends in Hold, Return in Land, and
#: MAVSDK's offboard stop (before Hold, Land, Return) switches to Hold.
MODES_AFTER: dict[str, frozenset[str]] = {
    "takeoff": frozenset({"TAKEOFF", "HOLD", "READY"}),
    "start_offboard": frozenset({"OFFBOARD"}),
    "hold": frozenset({"HOLD", "READY"}),
    "land": frozenset({"HOLD", "READY", "LAND"}),
    "rtl": frozenset({"HOLD", "READY", "RETURN_TO_LAUNCH", "LAND"}),
}


#: After a new mode command, a change to a mode the one before led to still counts as ours for this long
#: [s]: PX4's Takeoff -> Hold heartbeat can reach MAVSDK after the offboard start the station sent when
#: it saw the takeoff altitude in the position stream (both happen at the same height).
MODES_GRACE_S = 1.0


class MissionError(GroundStationError):
    """The mission cannot go on (a refused arm, a takeoff that never got there)."""


class CommandRefused(GroundStationError):
    """A command that makes no sense in this state (a second start): the REST API answers 409."""


class Commander:
    """The one path of commands to the autopilot: one at a time, each awaited with a timeout, its result
    logged and stored; Hold and Land retried ``SAFETY_TRIES`` times, then stored as an incident."""

    def __init__(self, bridge: AutopilotBridge, incident: Callable[[str, str, str], None]) -> None:
        self.bridge = bridge
        self.incident = incident
        self._lock = asyncio.Lock()
        self.failures = 0
        #: the modes this station's last mode command leads to (None: it has commanded none), and the ones
        #: of the command before it, until a monotonic time (``MODES_GRACE_S``)
        self.expected_modes: frozenset[str] | None = None
        self._previous_modes: tuple[frozenset[str], float] = (frozenset(), 0.0)
        #: why the vehicle is not this station's to command (a takeover), until an operator's start
        self.hands_off: str | None = None
        #: monotonic time of each command's last acknowledgement (telemetry says "armed" a heartbeat later)
        self.acked_s: dict[str, float] = {}

    async def run(self, cmd: Command) -> None:
        if self.hands_off is not None and cmd.name in TAKES_THE_VEHICLE:
            raise AutopilotCommandError(
                cmd.name, f"not sent: {self.hands_off}; an operator's start (tombo-gs command start) hands it back"
            )
        async with self._lock:
            if self.hands_off is not None and cmd.name in TAKES_THE_VEHICLE:
                raise AutopilotCommandError(cmd.name, f"not sent: {self.hands_off}")
            if cmd.name in MODES_AFTER:
                self.expect(MODES_AFTER[cmd.name])
            tries = SAFETY_TRIES if cmd.safety else 1
            try:
                attempt = await retry_command(lambda: self._send(cmd), tries, on_error=self._failed)
            except AutopilotCommandError as exc:
                self.incident("autopilot", "command_failed", f"{exc} after {tries} tries")
                raise
            self.acked_s[cmd.name] = time.monotonic()
            self._grace_from_now()
            if attempt > 1:
                self.incident("autopilot", "command_retried", f"{cmd.name} acknowledged on try {attempt}")

    def _failed(self, exc: BaseException) -> None:
        self.failures += 1

    def expect(self, modes: frozenset[str]) -> None:
        if self.expected_modes is not None:
            self._previous_modes = (self.expected_modes, time.monotonic() + MODES_GRACE_S)
        self.expected_modes = modes

    def _grace_from_now(self) -> None:
        """The late reports of the command before count from its successor's acknowledgement (a loaded
        host can take a second to acknowledge an offboard start)."""
        previous, until = self._previous_modes
        if previous and until > 0.0:
            self._previous_modes = (previous, max(until, time.monotonic() + MODES_GRACE_S))

    def ours(self, old: str, new: str) -> bool:
        """Whether a change from ``old`` to ``new`` follows from this station's own commands: a mode its
        last command leads to, or a late report of a step within the command before (Takeoff -> Hold
        heard after the offboard start)."""
        previous, until = self._previous_modes
        return (self.expected_modes is not None and new in self.expected_modes) or (
            old in previous and new in previous and time.monotonic() < until
        )

    async def _send(self, cmd: Command) -> None:
        b = self.bridge
        if cmd.name == "arm":
            tel = b.telemetry
            if not tel.armed and tel.landed == "ON_GROUND" and tel.flight_mode in DESCENDING_MODES:
                # a landing leaves PX4 in Land or Return, from which it does not arm (COMMAND_DENIED)
                log.info("PX4 does not arm in %s: holding first", tel.flight_mode)
                self.expect(MODES_AFTER["hold"])
                await b.hold()
            await b.arm()
        elif cmd.name == "disarm":
            await b.disarm()
        elif cmd.name == "takeoff":
            await b.takeoff(cmd.altitude_m if cmd.altitude_m is not None else 1.0)
        elif cmd.name == "start_offboard":
            await b.start_offboard(b.target_enu, b.target_yaw_enu)
        elif cmd.name == "hold":
            await b.hold()
        elif cmd.name == "land":
            await b.land()
        elif cmd.name == "rtl":
            await b.rtl()
        elif cmd.name == "kill":
            await b.kill()
        else:
            raise AutopilotCommandError(cmd.name, "unknown command")
