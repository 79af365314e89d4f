"""Scenario files: a world, a vehicle configuration, a mission and noise seeds, in TOML.

Positions are ENU metres (the seed's and ROS's convention; the emulator converts to NED through
``groundstation.core.frames``). Example::

    [scenario]
    name = "hover, then a swinging bar"
    duration_s = 12.0
    seed = 1

    [vehicle]
    propeller = "tombo"      # or "rigid"
    l1 = true
    uncertain = false        # the chapter-3 uncertainties of a hand-made Tombo set
    arena_air = false        # the chapter-3 arena's slow air (and, with Tombo, the set's thrust wander);
                             # or set air_force_n, air_tau_s, k_f_wander, k_f_wander_tau_s yourself
    max_speed_mps = 2.0      # horizontal speed limit; in a HIL session PX4's MPC_XY_VEL_MAX (the
                             # station's preflight wants 0.6 m/s or more: a 0.6 m reaction within 1 s)

    [encoder]
    rate_hz = 1000
    ppr = 2048

    [[bars]]
    pivot = [0.13, 0.17, 2.2]   # ENU, m
    length_m = 1.25
    material = "foam"           # or "padded" (a foam pad on a rigid core), "carbon", "rod"
    fixed = false
    release_deg = [0.0, 25.0]   # initial swing (about north, about east), released at t = release_s
    release_s = 4.0
    release_after_hover = false # true: release_s counts from when the vehicle is first steady in the air

    [[mission]]
    do = "takeoff"
    altitude_m = 1.0
    [[mission]]
    do = "hover"
    seconds = 6.0
    [[mission]]
    do = "goto"
    position = [0.0, 3.0, 1.0]

    [[faults]]                  # the HIL session's vehicle (``tombo-gs sim``) injects these
    kind = "freeze"             # freeze | unplug | downlink | uplink | rc_takeover | battery (FAULT_KINDS)
    at_s = 2.0                  # flight time; with after_hover = true, after the vehicle first hovers
    after_hover = true
    for_s = 0.5                 # how long (default: the rest of the flight)
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from emulators.physics.flight import Flight, Setpoint
from emulators.physics.params import AIRFRAME, S5_AIRFRAME, S5_GAINS, VehicleConfig, arena_noise, uncertain_tombo
from emulators.physics.world import FOAM_OUTSIDE, MATERIALS, Bar, Wall, World
from groundstation.core.errors import ConfigError
from groundstation.core.frames import enu_to_ned, euler_from_rot, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from groundstation.core.mission import Command, MissionSequencer, Output, Step, VehicleView, parse_mission
from groundstation.core.mission import Setpoint as MissionSetpoint
from groundstation.core.pipeline import ObstacleBearing
from groundstation.core.reactions import ReactionPlanner

#: The built-in scenarios are package data (``emulators/scenarios/``): files a lab copies to start its own.
SCENARIO_DIR = resources.files("emulators") / "scenarios"
DEFAULT_SCENARIO = (SCENARIO_DIR / "default.toml").read_text()
DEFAULT_HIL_SCENARIO = (SCENARIO_DIR / "default_hil.toml").read_text()


@dataclass
class BarSpec:
    """A bar and when it is let go: at ``release_s`` of flight time, or, with ``release_after_hover``,
    ``release_s`` after the vehicle is first steady in the air. The second is what a flight through the
    PX4 link needs: there the takeoff starts whenever the ground station gets round to it."""

    bar: Bar
    release_s: float | None = None
    release_swing: np.ndarray = field(default_factory=lambda: np.zeros(2))
    release_rate: np.ndarray = field(default_factory=lambda: np.zeros(2))
    release_after_hover: bool = False
    steady_since_s: float | None = None
    released_at_s: float | None = None

    def update(self, t_s: float, p_ned: np.ndarray, v_ned: np.ndarray) -> None:
        if self.release_s is None or self.released_at_s is not None:
            return
        if self.release_after_hover:
            steady = -p_ned[2] > STEADY_MIN_HEIGHT_M and float(np.linalg.norm(v_ned)) < STEADY_MAX_SPEED_MPS
            if not steady:
                self.steady_since_s = None
                return
            if self.steady_since_s is None:
                self.steady_since_s = t_s
            due = t_s - self.steady_since_s >= self.release_s
        else:
            due = t_s >= self.release_s
        if due:
            self.bar.fixed = False
            self.bar.swing = self.release_swing.copy()
            self.bar.swing_rate = self.release_rate.copy()
            self.released_at_s = t_s


#: "Steady in the air" for ``release_after_hover``: above this height and slower than this.
STEADY_MIN_HEIGHT_M = 0.5
STEADY_MAX_SPEED_MPS = 0.1


def release_bars(specs: list[BarSpec], t_s: float, p_ned: np.ndarray, v_ned: np.ndarray) -> None:
    for spec in specs:
        spec.update(t_s, p_ned, v_ned)


#: Faults a scenario can inject into the emulated vehicle ([[faults]] tables), and what each takes:
#: ``freeze`` the board stops sending with its port open (``for_s``, default the rest of the flight);
#: ``unplug`` the board's pty and path gone for ``for_s``; ``downlink`` / ``uplink`` MAVLink silent one way
#: for ``for_s``; ``rc_takeover`` the pilot's mode switch to ``mode`` (position | altitude); ``battery`` the
#: pack's charge falls to ``remaining`` (0..1: PX4's low-battery failsafe, COM_LOW_BAT_ACT).
FAULT_KINDS = ("freeze", "unplug", "downlink", "uplink", "rc_takeover", "battery")


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    at_s: float  # flight time, or after the vehicle is first steady in the air with after_hover
    for_s: float = math.inf
    mode: str = "position"
    remaining: float = 0.1
    after_hover: bool = False

    def as_command(self) -> dict[str, Any]:
        """The fault as the emulated vehicle's stdin takes it (``emulators.hil``)."""
        return {"fault": self.kind, "for_s": self.for_s, "mode": self.mode, "remaining": self.remaining}


def parse_fault(raw: Any, where: str) -> FaultSpec:
    if not isinstance(raw, dict) or raw.get("kind") not in FAULT_KINDS:
        raise ConfigError(f"{where}.kind must be one of {', '.join(FAULT_KINDS)}; got {raw!r}")
    known = {"kind", "at_s", "for_s", "mode", "remaining", "after_hover"}
    if unknown := set(raw) - known:
        raise ConfigError(f"{where}: unknown keys {sorted(unknown)}; known: {sorted(known)}")
    numbers = {}
    for key in ("at_s", "for_s", "remaining"):
        if key in raw:
            v = raw[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not v >= 0 or (key != "for_s" and v > 1e6):
                raise ConfigError(f"{where}.{key} must be a number >= 0, got {v!r}")
            numbers[key] = float(v)
    if "at_s" not in numbers:
        raise ConfigError(f"{where} needs at_s (seconds of flight when it happens)")
    mode = raw.get("mode", "position")
    if mode not in ("position", "altitude"):
        raise ConfigError(f"{where}.mode must be position or altitude, got {mode!r}")
    if numbers.get("remaining", 0.1) > 1.0:
        raise ConfigError(f"{where}.remaining is the charge left, 0..1; got {numbers['remaining']!r}")
    return FaultSpec(raw["kind"], mode=mode, after_hover=bool(raw.get("after_hover", False)), **numbers)


@dataclass
class Scenario:
    name: str
    duration_s: float
    seed: int
    vehicle: VehicleConfig
    rate_hz: int
    ppr: int
    bars: list[BarSpec]
    walls: list[Wall]
    mission: list[dict[str, Any]]
    max_speed_mps: float = 2.0
    faults: list[FaultSpec] = field(default_factory=list)

    def make_flight(self) -> Flight:
        f = Flight(self.vehicle, world=self.make_world())
        f.controller.smoother.v_max_xy = self.max_speed_mps
        return f

    def make_world(self) -> World:
        for spec in self.bars:
            if spec.release_s is not None:
                spec.bar.fixed = True  # held until released
        return World(bars=[s.bar for s in self.bars], walls=self.walls)


def _vec(value: Any, name: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected [x, y, z] in metres, got {value!r}") from None
    if v.shape != (3,):
        raise ConfigError(f"{name}: expected three numbers [x, y, z], got {value!r}")
    return v


def parse(text: str, origin: str = "scenario") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: {exc}") from None
    sc = data.get("scenario", {})
    veh = data.get("vehicle", {})
    enc = data.get("encoder", {})
    prop = veh.get("propeller", "tombo")
    if prop not in ("tombo", "rigid"):
        raise ConfigError(f"{origin}: vehicle.propeller must be tombo or rigid, got {prop!r}")
    l1 = bool(veh.get("l1", True))
    base = uncertain_tombo(l1) if veh.get("uncertain", False) else VehicleConfig(l1=l1)
    airframe = {"s5": S5_AIRFRAME, "qav": AIRFRAME}.get(str(veh.get("airframe", "s5")).lower())
    if airframe is None:
        raise ConfigError(f"{origin}: vehicle.airframe must be s5 (chapter 4, default) or qav (chapter 3)")
    gains = S5_GAINS if airframe is S5_AIRFRAME else base.gains
    # The chapter-3 arena's slow air and the hand-made Tombo set's thrust wander: off unless asked for.
    noise: dict[str, float | int] = arena_noise(prop, int(sc.get("seed", 0)))
    if not veh.get("arena_air", False):
        noise.update(air_force_n=0.0, k_f_wander=0.0)
    for key in ("air_force_n", "air_tau_s", "k_f_wander", "k_f_wander_tau_s"):
        if key in veh:
            value = veh[key]
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not number or value < 0 or (key.endswith("tau_s") and value <= 0):
                raise ConfigError(f"{origin}: vehicle.{key} must be a number >= 0 (a time > 0), got {value!r}")
            noise[key] = float(value)
    vehicle = VehicleConfig(
        **{
            **base.__dict__,
            "propeller": prop,
            "rotor_model": "bldc",
            "airframe": airframe,
            "gains": gains,
            **noise,
        }
    )
    bars = []
    for k, b in enumerate(data.get("bars", [])):
        material = b.get("material", "foam")
        if material not in MATERIALS:
            raise ConfigError(f"{origin}: bars[{k}].material must be one of {sorted(MATERIALS)}")
        foam = material in FOAM_OUTSIDE
        bar = Bar(
            pivot=enu_to_ned(_vec(b.get("pivot"), f"{origin}: bars[{k}].pivot")),
            length_m=float(b.get("length_m", 1.25)),
            radius_m=float(b.get("radius_m", 0.026 if foam else 0.006)),
            mass_kg=float(b.get("mass_kg", 0.15 if foam else 0.08)),
            material=material,
            fixed=bool(b.get("fixed", False)),
        )
        # ENU swing (about north/east) -> our (about north, about east) in NED keeps the same axes.
        release = np.radians(np.asarray(b.get("release_deg", [0.0, 0.0]), dtype=float))
        rate = np.radians(np.asarray(b.get("swing_rate_dps", [0.0, 0.0]), dtype=float))
        bars.append(BarSpec(bar, b.get("release_s"), release, rate, bool(b.get("release_after_hover", False))))
    walls = [
        Wall(
            point=enu_to_ned(_vec(w.get("point"), f"{origin}: walls[{k}].point")),
            normal=enu_to_ned(_vec(w.get("normal"), f"{origin}: walls[{k}].normal")),
            material=w.get("material", "carbon"),
        )
        for k, w in enumerate(data.get("walls", []))
    ]
    mission = list(data.get("mission", []))
    parse_mission(mission, f"{origin}: mission")  # the core's one parser: a bad step fails here, named
    return Scenario(
        name=str(sc.get("name", origin)),
        duration_s=float(sc.get("duration_s", 15.0)),
        seed=int(sc.get("seed", 0)),
        vehicle=vehicle,
        rate_hz=int(enc.get("rate_hz", 1000)),
        ppr=int(enc.get("ppr", 2048)),
        bars=bars,
        walls=walls,
        mission=mission,
        max_speed_mps=float(veh.get("max_speed_mps", 2.0)),
        faults=[parse_fault(f, f"{origin}: faults[{k}]") for k, f in enumerate(data.get("faults", []))],
    )


def load(path: str | Path | None, hil: bool = False) -> Scenario:
    if path is None:
        if hil:
            return parse(DEFAULT_HIL_SCENARIO, "built-in default HIL scenario")
        return parse(DEFAULT_SCENARIO, "built-in default scenario")
    p = Path(path)
    try:
        return parse(p.read_text(), str(p))
    except FileNotFoundError:
        raise ConfigError(f"scenario file {p} not found") from None


class MissionRunner:
    """The service's own mission sequencer, flown in lock-step on the emulator's flight clock (called
    before every control step). Autopilot commands act on the flight directly, as PX4 would carry them
    out: arm, takeoff (climb to the altitude above where it stands), offboard (the sequencer's
    setpoints), hold (stay here), land (descend at 0.7 m/s, disarm on the ground).

    ``link_delay_s`` holds back every setpoint and command that long (the MAVLink hop of a session);
    ``tick_s`` ticks the sequencer at the service's rate instead of every step. ``on_collision`` hands
    the runner a detection, as the flight service's hot path does."""

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        steps: list[Step] | None = None,
        planner: ReactionPlanner | None = None,
        link_delay_s: float = 0.0,
        tick_s: float = 0.0,
    ) -> None:
        self.bars = scenario.bars if scenario is not None else []
        mission = parse_mission(scenario.mission, "scenario mission") if scenario is not None else list(steps or [])
        self.sequencer = MissionSequencer(mission, planner)
        self.link_delay_s = link_delay_s
        self.tick_s = tick_s
        self.done = False
        self._started = False
        self._mode = "STANDBY"
        self._next_tick_s = -math.inf
        self._in_flight: list[tuple[float, MissionSetpoint | Command]] = []  # (due time, what), in order

    @property
    def index(self) -> int:
        return self.sequencer.index

    @property
    def mode(self) -> str:
        return self._mode

    def _view(self, f: Flight) -> VehicleView:
        return VehicleView(
            t_s=f.t_s,
            position_enu=ned_to_enu(f.state.p),
            yaw_enu=yaw_ned_to_enu(euler_from_rot(f.state.r)[2]),
            flight_mode=self._mode,
            on_ground=bool(f.state.in_contact),
        )

    def on_collision(self, f: Flight, t_s: float, propeller: int) -> Output:
        out = self.sequencer.on_collision(t_s, propeller, self._view(f))
        self._apply(f, out)
        return out

    def on_bearing(self, f: Flight, bearing: ObstacleBearing) -> Output:
        """The obstacle bearing of a detection, as the flight service hands it on."""
        out = self.sequencer.on_bearing(
            bearing.detected_t_s,
            bearing.propeller,
            (bearing.bearing_body_rad, bearing.other_body_rad),
            bearing.sigma_rad,
            bearing.ambiguous,
            self._view(f),
        )
        self._apply(f, out)
        return out

    def _apply(self, f: Flight, out: Output) -> None:
        while True:
            if out.setpoint is not None:
                self._send(f, out.setpoint)
            for cmd in out.commands:
                self._send(f, cmd)
            if not out.commands:
                return
            out = self.sequencer.commands_done(self._view(f))

    def _send(self, f: Flight, what: MissionSetpoint | Command) -> None:
        if self.link_delay_s > 0.0 or self._in_flight:
            self._in_flight.append((f.t_s + self.link_delay_s, what))
        else:
            self._arrive(f, what)

    def _arrive(self, f: Flight, what: MissionSetpoint | Command) -> None:
        if isinstance(what, Command):
            self._command(f, what)
        elif self._mode == "OFFBOARD":
            self._track(f, what)

    def _track(self, f: Flight, sp: MissionSetpoint) -> None:
        yaw = f.setpoint.yaw if sp.yaw_enu is None else yaw_enu_to_ned(sp.yaw_enu)
        v = None if sp.velocity_enu is None else enu_to_ned(sp.velocity_enu)
        f.setpoint = Setpoint(p=enu_to_ned(sp.position_enu), v=v, yaw=yaw)

    def _command(self, f: Flight, cmd: Command) -> None:
        if cmd.name == "arm":
            f.arm()
        elif cmd.name == "takeoff":
            self._mode = "TAKEOFF"
            alt = cmd.altitude_m if cmd.altitude_m is not None else 1.0
            f.setpoint = Setpoint(p=np.array([f.state.p[0], f.state.p[1], -alt]), yaw=f.setpoint.yaw)
        elif cmd.name == "start_offboard":
            self._mode = "OFFBOARD"
            if self.sequencer.setpoint is not None:
                self._track(f, self.sequencer.setpoint)
        elif cmd.name == "hold":
            self._mode = "HOLD"
            f.setpoint = Setpoint(p=f.state.p.copy(), yaw=f.setpoint.yaw)
        elif cmd.name == "land":
            self._mode = "LAND"
            f.setpoint = Setpoint(p=np.array([f.state.p[0], f.state.p[1], math.nan]), v=np.array([0.0, 0.0, 0.7]))

    def __call__(self, f: Flight) -> None:
        release_bars(self.bars, f.t_s, f.state.p, f.state.v)
        while self._in_flight and self._in_flight[0][0] <= f.t_s:
            self._arrive(f, self._in_flight.pop(0)[1])
        if self.done:
            return
        if not self._started:
            self._started = True
            self._apply(f, self.sequencer.start(self._view(f)))
        elif f.t_s >= self._next_tick_s:
            self._apply(f, self.sequencer.tick(self._view(f)))
        if self.tick_s > 0.0 and f.t_s >= self._next_tick_s:
            self._next_tick_s = f.t_s + self.tick_s
        if not self.sequencer.flying:
            self.done = True
            if self._mode == "LAND":
                f.disarm()


def collisions(flight: Flight, merge_s: float = 0.5) -> list[tuple[float, int]]:
    """Ground truth: (flight time, propeller 1..4) of each collision. One collision is one contact episode:
    strikes closer than ``merge_s`` (both wings of a rotor, a wing twice, the next rotor meeting the
    same obstacle as the vehicle is knocked round, or the vehicle bouncing back into it before it is
    clear) count once, for the rotor struck first."""
    strikes = sorted((t, i + 1) for i, prop in enumerate(flight.vehicle.props) for t in prop.impact_times)
    out: list[tuple[float, int]] = []
    last = -1e9
    for t, prop in strikes:
        if t - last > merge_s:
            out.append((t, prop))
        last = t
    return out
