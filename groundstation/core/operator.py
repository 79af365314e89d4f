"""The operator's commands as a state machine: what the vehicle can be asked now, and why not.

PX4 refuses a command with a bare COMMAND_DENIED: a takeoff while disarmed, an arm in Land or Return
mode after a landing (the Commander now switches to Hold before such an arm). An operator at the arena
had to read the emulator's source to find the order (hold, arm, takeoff). Here the order is written
once: ``next_steps`` says, from the vehicle's state and the mission's, what it is doing and which
commands make sense (``tombo-gs mission`` and ``GET /mission`` show it), and ``refusal`` says why a
command cannot go now and what to send first, before anything reaches the autopilot. Pure: values
in, values out.
"""

from __future__ import annotations

from dataclasses import dataclass

#: PX4 arms from these modes only (not from Land or Return, the modes a landing leaves it in).
ARMABLE_MODES = frozenset({"HOLD", "READY", "POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO", "OFFBOARD", "TAKEOFF"})
#: Modes in which the vehicle is coming down or going home by itself.
DESCENDING_MODES = frozenset({"LAND", "RETURN_TO_LAUNCH"})


@dataclass(frozen=True)
class OperatorView:
    """What the state machine reads: the autopilot's telemetry and the sequencer's state."""

    connected: bool
    armed: bool
    landed: str  # MAVSDK's LandedState name: ON_GROUND, IN_AIR, TAKING_OFF, LANDING, UNKNOWN
    mode: str  # MAVSDK's FlightMode name
    mission_state: str  # the sequencer's state: idle, a step's name, done, aborted, failed, taken_over
    mission_flying: bool
    hands_off: str | None = None  # who took the vehicle over, while it is theirs

    @property
    def on_ground(self) -> bool:
        return self.landed == "ON_GROUND"


@dataclass(frozen=True)
class NextSteps:
    state: str  # a name for scripts
    says: str  # a sentence for people
    can: tuple[str, ...]  # the operator's commands that make sense now

    def as_dict(self) -> dict[str, object]:
        return {"state": self.state, "says": self.says, "can": list(self.can)}


def next_steps(v: OperatorView) -> NextSteps:
    if not v.connected:
        return NextSteps("no_vehicle", "no telemetry from the autopilot: waiting for its heartbeat", ())
    if v.hands_off is not None:
        return NextSteps(
            "taken_over",
            f"the vehicle is not this station's ({v.hands_off}): start hands it back to the mission; "
            "hold, land and rtl still go out if asked",
            ("start", "hold", "land", "rtl", "kill", "disarm"),
        )
    if v.on_ground and not v.armed:
        if v.mode in DESCENDING_MODES or (v.mode not in ARMABLE_MODES and v.mode != "UNKNOWN"):
            return NextSteps(
                "landed_disarmed",
                f"landed and disarmed in {v.mode}: arm (PX4 does not arm in {v.mode}: the station holds first), "
                "then takeoff (or start: the mission arms and takes off by itself)",
                ("arm", "start"),
            )
        return NextSteps(
            "landed_disarmed",
            "landed and disarmed: arm, then takeoff (or start: the mission arms and takes off by itself)",
            ("arm", "start"),
        )
    if v.on_ground:
        return NextSteps(
            "landed_armed",
            "armed on the ground: takeoff now (PX4 disarms by itself a few seconds after arming), or disarm",
            ("takeoff", "start", "disarm", "kill"),
        )
    if v.mission_flying:
        return NextSteps(
            "flying_mission",
            f"flying the mission ({v.mission_state}): hold pauses it (start resumes it), goto replaces it with one "
            "point, land and rtl end it",
            ("hold", "goto", "land", "rtl", "abort", "kill"),
        )
    if v.mode in DESCENDING_MODES or v.landed == "LANDING":
        return NextSteps(
            "descending",
            f"coming down by itself ({v.mode}): hold stops it where it is, goto flies to a point",
            ("hold", "goto", "land", "rtl", "kill"),
        )
    return NextSteps(
        "in_air",
        f"in the air in {v.mode}, no mission flying ({v.mission_state}): start flies the mission, goto flies to a "
        "point, takeoff climbs to an altitude, land and rtl come down",
        ("start", "goto", "takeoff", "hold", "land", "rtl", "kill"),
    )


def refusal(command: str, v: OperatorView) -> str | None:
    """Why ``command`` cannot go now, with what to send first; None if it may go. Only what PX4 would
    refuse anyway, or what would do nothing; the safety commands (hold, land, rtl, kill) always go."""
    if command in ("hold", "land", "rtl", "kill", "abort"):
        return None
    if not v.connected:
        return "no telemetry from the autopilot yet: wait for its heartbeat"
    if command == "takeoff":
        if not v.armed:
            return "the vehicle is disarmed: arm first, then takeoff (or start: the mission arms by itself)"
        if v.mission_flying:
            return f"a mission is flying ({v.mission_state}): hold or abort it before a takeoff"
        return None
    if command == "goto" and (v.on_ground or not v.armed):
        return "the vehicle is on the ground: takeoff first (or start a mission that begins with one)"
    if command == "disarm" and not v.on_ground and v.armed:
        return "the vehicle is in the air: land first (kill stops the motors in the air)"
    if command == "start" and v.mission_flying:
        return f"a mission is already flying ({v.mission_state}): hold or abort it first"
    return None
