"""The mission sequencer: typed mission steps and the one owner of the active setpoint.

Pure, like ``pipeline.py``: the vehicle's state and the time come in as values (``VehicleView``), what
to do goes out as values (``Output``: the new setpoint, autopilot commands, notices). The flight
service, ``bench reaction`` and the emulated scenario runner all drive this same object, so every
bench measures the service's own sequencing. Reactions (``reactions.plan_reaction``) are inserted here
too: a collision changes the setpoint in the same call that planned it, and the shell sends it at once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.core.errors import ConfigError
from groundstation.core.frames import ned_to_enu
from groundstation.core.reactions import (
    WAYPOINT_ACCEPTANCE_M,
    Geofence,
    Plan,
    ReactionPlanner,
    bearing_obstacle,
    plan_reaction,
)

# --- steps -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Takeoff:
    altitude_m: float = 1.0
    do: str = "takeoff"


@dataclass(frozen=True)
class Hover:
    seconds: float = 5.0
    do: str = "hover"


@dataclass(frozen=True)
class Goto:
    position_enu: tuple[float, float, float]
    do: str = "goto"


@dataclass(frozen=True)
class Circle:
    center_enu: tuple[float, float, float] = (0.0, 0.0, 1.0)
    radius_m: float = 1.0
    speed_mps: float = 1.0
    laps: float = 1.0
    do: str = "circle"


@dataclass(frozen=True)
class Land:
    do: str = "land"


Step = Takeoff | Hover | Goto | Circle | Land


def as_steps(mission: Sequence[Step] | Sequence[Mapping[str, Any]]) -> list[Step]:
    """A mission as typed steps, whether it came typed or as tables (a file, REST, a scenario)."""
    tables = [s for s in mission if isinstance(s, Mapping)]
    steps = [s for s in mission if not isinstance(s, Mapping)]
    if tables and steps:
        raise ConfigError("a mission is typed steps or tables (a file, REST, a scenario), not both")
    return parse_mission(tables) if tables else steps


def fence_violations(steps: Sequence[Step], fence: Geofence) -> list[str]:
    """Every step of a mission that would take the vehicle out of the geofence or below its minimum
    altitude, one line each: a mission file is held to the same fence as REST and the planner."""
    out: list[str] = []
    for n, step in enumerate(steps, start=1):
        if isinstance(step, Takeoff) and not fence.min_altitude_m <= step.altitude_m <= fence.upper[2]:
            out.append(
                f"step {n}: takeoff to {step.altitude_m} m is outside {fence.min_altitude_m}..{fence.upper[2]} m"
            )
        elif isinstance(step, Goto) and not fence.admits(step.position_enu):
            where = list(step.position_enu)
            out.append(
                f"step {n}: goto {where} is outside the geofence {fence.lower}..{fence.upper}"
                if not fence.contains(where)
                else f"step {n}: goto {where} is below the {fence.min_altitude_m} m minimum altitude"
            )
        elif isinstance(step, Circle):
            cx, cy, cz = step.center_enu
            r = step.radius_m
            if not all(fence.admits((cx + dx, cy + dy, cz)) for dx, dy in ((r, 0), (-r, 0), (0, r), (0, -r))):
                out.append(f"step {n}: circle of {r} m around {list(step.center_enu)} leaves the geofence")
    return out


_KEYS: dict[str, tuple[type, dict[str, str]]] = {
    "takeoff": (Takeoff, {"altitude_m": "altitude_m"}),
    "hover": (Hover, {"seconds": "seconds"}),
    "goto": (Goto, {"position": "position_enu"}),
    "circle": (Circle, {"center": "center_enu", "radius_m": "radius_m", "speed_mps": "speed_mps", "laps": "laps"}),
    "land": (Land, {}),
}


def _number(value: Any, where: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ConfigError(f"{where} must be > 0, got {value!r}")
    return float(value)


def _point(value: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise ConfigError(f"{where} must be three numbers [x, y, z] in metres (ENU), got {value!r}")
    x, y, z = (_number(v, where, positive=False) for v in value)
    return (x, y, z)


def parse_step(raw: Mapping[str, Any], where: str = "mission step") -> Step:
    """One mission step from its TOML/JSON table (``{"do": "goto", "position": [x, y, z]}``)."""
    kind = raw.get("do")
    if kind not in _KEYS:
        raise ConfigError(f"{where}.do must be one of {', '.join(_KEYS)}; got {kind!r}")
    cls, keys = _KEYS[kind]
    unknown = set(raw) - {"do", *keys}
    if unknown:
        raise ConfigError(f"{where} ({kind}): unknown keys {sorted(unknown)}; known: {sorted(keys)}")
    if kind == "goto" and "position" not in raw:
        raise ConfigError(f"{where} (goto) needs position = [x, y, z] (metres, ENU)")
    args: dict[str, Any] = {}
    for key, name in keys.items():
        if key not in raw:
            continue
        value = raw[key]
        args[name] = _point(value, f"{where}.{key}") if name.endswith("_enu") else _number(value, f"{where}.{key}")
    return cls(**args)


def parse_mission(raw: Sequence[Mapping[str, Any]], origin: str = "mission") -> list[Step]:
    """The one parser of missions (scenario files, ``tombo-gs run --mission``, REST): typed steps or a
    ConfigError that names the step and the key."""
    if not isinstance(raw, list | tuple):
        raise ConfigError(f"{origin}: a mission is a list of steps ([[mission]] tables)")
    return [parse_step(step, f"{origin}[{k}]") for k, step in enumerate(raw)]


def step_table(step: Step) -> dict[str, Any]:
    """The step as its file form (what ``parse_step`` reads back)."""
    _, keys = _KEYS[step.do]
    out: dict[str, Any] = {"do": step.do}
    for key, name in keys.items():
        value = getattr(step, name)
        out[key] = list(value) if isinstance(value, tuple) else value
    return out


# --- values in and out ---------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleView:
    """What the sequencer knows of the vehicle at time ``t_s`` (any monotonic clock, seconds)."""

    t_s: float
    position_enu: np.ndarray
    yaw_enu: float = 0.0
    flight_mode: str = "UNKNOWN"
    on_ground: bool = False


@dataclass(frozen=True)
class Setpoint:
    """The active position setpoint (ENU, metres); velocity feed-forward only on a circle."""

    position_enu: np.ndarray
    yaw_enu: float | None = None
    velocity_enu: np.ndarray | None = None
    reason: str = ""


#: What an operator may ask of a running service (REST ``POST /commands/{name}``, ``tombo-gs command``)
#: A takeoff step counts as done when the vehicle is already airborne within this of its altitude [m].
TAKEOFF_ALREADY_M = 0.3

OPERATOR_COMMANDS = ("arm", "disarm", "takeoff", "land", "hold", "rtl", "kill", "goto", "start", "abort")


@dataclass(frozen=True)
class Command:
    """An autopilot command for the shell to await: arm, disarm, takeoff, start_offboard, hold, land,
    rtl, kill (the motors off in the air: the operator's emergency stop)."""

    name: str
    altitude_m: float | None = None

    @property
    def safety(self) -> bool:
        """Commands that make the vehicle safer are retried until they are acknowledged; the others fail
        the step."""
        return self.name in ("hold", "land", "rtl", "kill")


@dataclass
class Output:
    setpoint: Setpoint | None = None  # set when the active setpoint changed: send it now
    commands: list[Command] = field(default_factory=list)
    notices: list[str] = field(default_factory=list)  # for the log and the store's incidents
    reaction: tuple[str, Plan] | None = None
    failed: str | None = None  # the mission cannot go on (shell: failsafe)

    def extend(self, other: Output) -> Output:
        if other.setpoint is not None:
            self.setpoint = other.setpoint
        self.commands += other.commands
        self.notices += other.notices
        self.reaction = other.reaction or self.reaction
        self.failed = other.failed or self.failed
        return self


# --- the sequencer -------------------------------------------------------------------------------

#: Takeoff: the height below the target that counts as there [m], and how long PX4 may take.
TAKEOFF_MARGIN_M = 0.1
TAKEOFF_TIMEOUT_S = 30.0
TAKEOFF_TRIES = 3
#: A refused arm or takeoff is tried again this long after the refusal [s]: PX4's arming checks (the
#: estimator, the sensors, a safety switch) take seconds to change their answer, not milliseconds.
TAKEOFF_RETRY_S = 2.0
#: A takeoff that left PX4's TAKEOFF mode this long after the command, still on the ground, ended there.
TAKEOFF_STALL_S = 2.0
GOTO_TIMEOUT_S = 60.0
LAND_TIMEOUT_S = 30.0


class MissionSequencer:
    """Steps through a mission; the only writer of the active setpoint.

    Life: ``idle`` -> each step's name -> ``done``; ``abort`` -> ``aborted`` (Hold); a step that cannot
    complete -> ``failed``; someone else took the vehicle (the pilot, PX4, another ground station) ->
    ``taken_over``, with no command at all. ``waiting`` is True while the shell has commands in flight: the sequencer
    does not advance until ``commands_done`` (or ``command_failed``) says how they went.
    """

    def __init__(
        self,
        steps: Sequence[Step],
        planner: ReactionPlanner | None = None,
        acceptance_m: float = WAYPOINT_ACCEPTANCE_M,
    ) -> None:
        self.steps: list[Step] = list(steps)
        self.planner = planner or ReactionPlanner()
        self.acceptance_m = acceptance_m
        self.index = -1
        self.state = "idle"
        self.setpoint: Setpoint | None = None
        self.waypoints: list[np.ndarray] = []  # still to fly in this step (a goal, a detour)
        self.goal: np.ndarray | None = None
        self.reached: list[tuple[str, list[float]]] = []
        #: t, propeller, mode, plan, x_c, yaw (ENU) at the detection
        self.reactions: list[tuple[float, int, str, Plan, list[float], float]] = []
        self.offboard = False
        self.waiting = False
        self._step_started_s = 0.0
        self._tries = 0
        self._yaw_enu: float | None = None
        #: a refused takeoff's next try: (when, why), sent by ``tick`` once the time has come
        self._retry_at: tuple[float, str] | None = None
        #: the step (index) an abort or a takeover stopped, where the next start in the air resumes
        self._paused_at: int | None = None

    # --- queries --------------------------------------------------------------------------

    @property
    def flying(self) -> bool:
        return self.state not in ("idle", "done", "aborted", "failed", "taken_over")

    @property
    def step(self) -> Step | None:
        return self.steps[self.index] if 0 <= self.index < len(self.steps) else None

    # --- inputs ---------------------------------------------------------------------------

    def resumes_at(self) -> int | None:
        """The step (1-based) a start in the air flies first after an abort or a takeover; None: the
        first step."""
        return None if self._paused_at is None else self._paused_at + 1

    def start(self, v: VehicleView) -> Output:
        """Fly the mission: from the step an abort or a takeover stopped if the vehicle is still in the
        air (a hold pauses, a start resumes), else from its first step."""
        if self.flying:
            raise RuntimeError(f"a mission is already flying (step {self.index + 1}/{len(self.steps)}, {self.state})")
        first = self._paused_at if self._paused_at is not None and not v.on_ground else 0
        self._paused_at = None
        self.index = first - 1
        if first == 0:
            self.reached = []
        # Offboard is what the vehicle flies now, not what it flew when the last mission ended: a takeoff
        # or a Hold in between left PX4 in another mode, and the new goto's setpoints went nowhere.
        self.offboard = self.offboard and v.flight_mode == "OFFBOARD"
        return self._advance(v)

    def replace_steps(self, steps: Sequence[Step]) -> None:
        if self.flying:
            raise RuntimeError("a mission is flying: abort it before sending another")
        self.steps = list(steps)
        self.index = -1
        self.state = "idle"
        self._paused_at = None

    def _pause(self) -> None:
        if self.flying and 0 <= self.index < len(self.steps):
            self._paused_at = self.index

    def abort(self, reason: str = "abort") -> Output:
        """Stop whatever flies and hold where the vehicle is; no later step runs until a start."""
        was = self.state
        self._pause()
        self.state = "aborted"
        self.waypoints, self.goal = [], None
        self.offboard = False
        self.waiting = False
        self._retry_at = None
        return Output(commands=[Command("hold")], notices=[f"mission aborted during {was}: {reason}"])

    def hand_over(self, reason: str) -> Output:
        """The vehicle is someone else's now: stop, with no command (a Hold would fight the pilot)."""
        was = self.state
        self._pause()
        self.state = "taken_over"
        self.waypoints, self.goal = [], None
        self.offboard = False
        self.waiting = False
        self._retry_at = None
        return Output(notices=[f"mission ended during {was}: {reason}"])

    def commands_done(self, v: VehicleView) -> Output:
        """The shell's commands of the last output were all acknowledged."""
        self.waiting = False
        if self.state == "takeoff" and self.offboard:
            return self._next(v)
        return Output()

    def command_failed(self, command: Command, error: str, v: VehicleView) -> Output:
        """A command was refused or timed out (safety commands already retried by the shell)."""
        self.waiting = False
        if self.state == "taken_over":  # refused because the vehicle is someone else's now: nothing failed
            return Output()
        if self.state == "takeoff" and command.name in ("arm", "takeoff"):
            return self._retry_takeoff(v, f"{command.name} failed: {error}")
        self.state = "failed"
        return Output(failed=f"{command.name} failed during {self.step.do if self.step else 'mission'}: {error}")

    def tick(self, v: VehicleView) -> Output:
        """Time passes: arrival, timeouts, the circle's moving setpoint."""
        if not self.flying or self.waiting:
            return Output()
        step = self.step
        elapsed = v.t_s - self._step_started_s
        if self._retry_at is not None:
            if v.t_s < self._retry_at[0]:
                return Output()
            _, why = self._retry_at
            self._retry_at = None
            assert isinstance(step, Takeoff)
            self._step_started_s = v.t_s
            self.waiting = True
            return Output(
                commands=[Command("arm"), Command("takeoff", step.altitude_m)],
                notices=[f"{why}: trying again ({self._tries}/{TAKEOFF_TRIES})"],
            )
        if isinstance(step, Takeoff):
            return self._tick_takeoff(step, v, elapsed)
        if isinstance(step, Hover):
            out = self._fly_waypoints(v)
            return out.extend(self._next(v)) if elapsed >= step.seconds else out
        if isinstance(step, Goto):
            out = self._fly_waypoints(v)
            if not self.waypoints:
                self.goal = None
                return out.extend(self._next(v))
            if elapsed > GOTO_TIMEOUT_S:
                out.notices.append(f"goto {list(step.position_enu)} not reached in {GOTO_TIMEOUT_S:.0f} s: next step")
                self.waypoints, self.goal = [], None
                return out.extend(self._next(v))
            return out
        if isinstance(step, Circle):
            return self._tick_circle(step, v, elapsed)
        if isinstance(step, Land):
            if v.on_ground and elapsed > 1.0:
                return self._next(v)
            if elapsed > LAND_TIMEOUT_S:
                return Output(notices=[f"not on the ground {LAND_TIMEOUT_S:.0f} s after land"]).extend(self._next(v))
        return Output()

    def on_collision(self, t_s: float, propeller: int, v: VehicleView) -> Output:
        """A detected collision: the reaction of the step being flown becomes the setpoint, now."""
        kind = self.step.do if self.flying and self.step is not None and self.offboard else self.state
        planned = plan_reaction(
            self.planner, kind, v.position_enu, propeller, t_s, v.yaw_enu, self.goal, self.waypoints
        )  # fmt: skip
        if planned is None:
            return Output(notices=[f"collision on propeller {propeller} while {kind}: no reaction"])
        mode, plan = planned
        self.reactions.append((t_s, propeller, mode, plan, [float(x) for x in v.position_enu], v.yaw_enu))
        if plan.hold:
            self.waypoints = []
            self.offboard = False
            out = Output(commands=[Command("hold")], reaction=planned)
            out.notices.append(f"reaction cannot be made safe ({plan.reason}): Hold")
            return out
        self.waypoints = [np.asarray(w, dtype=float) for w in plan.waypoints]
        if not self.waypoints and self.goal is not None:
            self.waypoints = [self.goal]  # the obstacle is behind: carry on to the goal
        out = Output(reaction=planned)
        if self.waypoints:
            out.setpoint = self._set(self.waypoints[0], f"{mode} reaction to propeller {propeller}")
        return out

    def on_bearing(
        self,
        detected_t_s: float,
        propeller: int,
        candidates_body_rad: tuple[float, float],
        sigma_rad: float,
        ambiguous: bool,
        v: VehicleView,
    ) -> Output:
        """The obstacle bearing of a detection this sequencer reacted to (it comes a few frames after the
        detection: the onset is timed from the frames around it), with the estimator's choice of wing first.
        The obstacle is located from the pose at the detection; a trajectory reaction still being flown is
        planned again round it, now. A bearing for an older reaction only locates its obstacle.

        Which wing: an obstacle this one merged into that a bearing already located decides (a second
        strike from inside the airframe's outline, between two rotors, is where the estimator's prior --
        the arm's outward half -- is wrong); else the estimator's choice, unless it could not tell, when
        the hub rule stays."""
        found = next(
            (r for r in reversed(self.reactions) if r[0] == detected_t_s and r[1] == propeller), None
        )  # fmt: skip
        ob = None if found is None else found[3].obstacle
        if found is None or ob is None or not self.planner.use_bearings:
            return Output()
        _, _, mode, _, x_c, yaw = found
        located = [bearing_obstacle(x_c, propeller, c, sigma_rad, yaw, self.planner.l_a_m) for c in candidates_body_rad]
        if ob.sigma_m is not None:
            position, sigma_m = min(located, key=lambda c: float(np.linalg.norm(c[0][:2] - ob.position[:2])))
        elif ambiguous:
            return Output(notices=[f"bearing of propeller {propeller}'s obstacle ambiguous: the hub rule stays"])
        else:
            position, sigma_m = located[0]
        latest = found is self.reactions[-1]
        flying_it = mode == "trajectory" and latest and self.flying and isinstance(self.step, Goto) and self.offboard
        refined = self.planner.refine(ob, position, sigma_m, v.position_enu, self.goal if flying_it else None)
        if not flying_it:
            return Output(notices=[f"obstacle of propeller {propeller} located from its bearing"])
        if refined.hold or not refined.waypoints:
            return Output(
                notices=[f"bearing detour for propeller {propeller} not safe ({refined.reason}): kept the first"]
            )
        self.reactions.append((v.t_s, propeller, "bearing", refined, [float(x) for x in v.position_enu], v.yaw_enu))
        self.waypoints = [np.asarray(w, dtype=float) for w in refined.waypoints]
        out = Output(reaction=("bearing", refined))
        out.setpoint = self._set(self.waypoints[0], f"detour round propeller {propeller}'s obstacle from its bearing")
        return out

    # --- steps ----------------------------------------------------------------------------

    def _set(self, position_enu: np.ndarray, reason: str, velocity_enu: np.ndarray | None = None) -> Setpoint:
        self.setpoint = Setpoint(np.asarray(position_enu, dtype=float).copy(), self._yaw_enu, velocity_enu, reason)
        return self.setpoint

    def _next(self, v: VehicleView) -> Output:
        if self.state in ("aborted", "failed"):
            return Output()
        return self._advance(v)

    def _advance(self, v: VehicleView) -> Output:
        self.index += 1
        self._step_started_s = v.t_s
        self.waypoints = []
        step = self.step
        if step is None:
            self.state = "done"
            return Output(notices=[f"mission done ({len(self.steps)} steps)"])
        self.state = step.do
        if isinstance(step, Takeoff) and not v.on_ground and v.position_enu[2] >= step.altitude_m - TAKEOFF_ALREADY_M:
            # A service restarted in flight (after a crash or kill -9) finds the vehicle in the air: taking
            # off again would be refused (PX4 will not arm an armed vehicle); the mission goes on from here.
            n = self.index + 1
            out = self._advance(v)
            out.notices.insert(0, f"already airborne at {v.position_enu[2]:.2f} m: takeoff step {n} skipped")
            return out
        if isinstance(step, Takeoff):
            self._tries = 1
            self.offboard = False
            self.waiting = True
            return Output(commands=[Command("arm"), Command("takeoff", step.altitude_m)])
        if isinstance(step, Land):
            self.offboard = False
            self.waiting = True
            return Output(commands=[Command("land")])
        if not self.offboard:  # after a land or from the REST start: offboard from where it is
            self._yaw_enu = v.yaw_enu
            sp = self._set(v.position_enu, "offboard start")
            self.offboard = True
            self.waiting = True
            out = Output(setpoint=sp, commands=[Command("start_offboard")])
        else:
            out = Output()
        if isinstance(step, Goto):
            self.goal = np.asarray(step.position_enu, dtype=float)
            self.waypoints = [self.goal]
            out.setpoint = self._set(self.goal, f"goto {list(step.position_enu)}")
        elif isinstance(step, Circle):
            out.extend(self._tick_circle(step, v, 0.0))
        return out

    def _tick_takeoff(self, step: Takeoff, v: VehicleView, elapsed: float) -> Output:
        if v.position_enu[2] >= step.altitude_m - TAKEOFF_MARGIN_M:
            self._yaw_enu = v.yaw_enu
            self.offboard = True
            self.waiting = True
            here = np.array([v.position_enu[0], v.position_enu[1], step.altitude_m])  # hold the takeoff's target
            return Output(setpoint=self._set(here, "takeoff done"), commands=[Command("start_offboard")])
        stalled = elapsed > TAKEOFF_STALL_S and v.flight_mode != "TAKEOFF" and v.position_enu[2] < 0.2
        if stalled:
            return self._retry_takeoff(v, f"takeoff ended on the ground (mode {v.flight_mode})")
        if elapsed > TAKEOFF_TIMEOUT_S:
            self.state = "failed"
            return Output(failed=f"takeoff to {step.altitude_m} m did not get there in {TAKEOFF_TIMEOUT_S:.0f} s")
        return Output()

    def _retry_takeoff(self, v: VehicleView, why: str) -> Output:
        step = self.step
        assert isinstance(step, Takeoff)
        if self._tries >= TAKEOFF_TRIES:
            self.state = "failed"
            fix = (
                " — PX4 refused to arm: a preflight check failed (its reason is in QGroundControl's messages, or"
                " run `commander check` in the PX4 shell)"
                if why.startswith("arm failed")
                else ""
            )
            return Output(failed=f"takeoff to {step.altitude_m} m failed {self._tries} times ({why}){fix}")
        self._tries += 1
        self._step_started_s = v.t_s
        self._retry_at = (v.t_s + TAKEOFF_RETRY_S, why)
        return Output(notices=[f"{why}: trying again in {TAKEOFF_RETRY_S:.0f} s ({self._tries}/{TAKEOFF_TRIES})"])

    def _fly_waypoints(self, v: VehicleView) -> Output:
        out = Output()
        while self.waypoints and np.linalg.norm(v.position_enu - self.waypoints[0]) < self.acceptance_m:
            self.reached.append((self.state, [float(x) for x in self.waypoints.pop(0)]))
            if self.waypoints:
                out.setpoint = self._set(self.waypoints[0], "next waypoint")
        return out

    def _tick_circle(self, step: Circle, v: VehicleView, elapsed: float) -> Output:
        if self.waypoints:  # a reaction interrupts the circle until it is flown
            return self._fly_waypoints(v)
        w = step.speed_mps / step.radius_m
        if elapsed >= step.laps * 2 * math.pi / w:
            return self._next(v)
        # The circle is drawn in the NED plane (north, east), as the scenario files always described it.
        offset = ned_to_enu(step.radius_m * np.array([math.cos(w * elapsed), math.sin(w * elapsed), 0.0]))
        vel = ned_to_enu(step.radius_m * w * np.array([-math.sin(w * elapsed), math.cos(w * elapsed), 0.0]))
        return Output(setpoint=self._set(np.asarray(step.center_enu) + offset, "circle", vel))
