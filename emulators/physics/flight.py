"""Lock-step flight: vehicle physics and flight controller on one simulated clock, no I/O.

The controller runs at T_s (400 Hz, Table 3.4) and the physics at the same rate
by default (``physics_substeps`` raises it; collisions will want more).
``tombo-gs emulate drone`` wraps this in MAVLink and paces it in real time; tests
and benchmarks step it as fast as the CPU allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emulators.physics.control import FlightController, Reference
from emulators.physics.params import VehicleConfig
from emulators.physics.vehicle import Vehicle, VehicleState
from emulators.physics.world import Bar, World
from groundstation.core.frames import SPIN, euler_from_rot


@dataclass
class Setpoint:
    """What the flight controller tracks: a position and/or velocity (NED) and yaw, or an attitude."""

    p: np.ndarray | None = None
    v: np.ndarray | None = None
    yaw: float = 0.0
    attitude: np.ndarray | None = None  # body->NED rotation, with thrust_n
    thrust_n: float = 0.0
    reference: Reference | None = None  # a full trajectory point (p, v, a) bypassing the smoother


@dataclass
class FlightLog:
    t: list[float] = field(default_factory=list)
    p: list[np.ndarray] = field(default_factory=list)
    p_ref: list[np.ndarray] = field(default_factory=list)
    rpm: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.t), np.array(self.p), np.array(self.p_ref)


class Flight:
    def __init__(
        self,
        config: VehicleConfig | None = None,
        physics_substeps: int = 1,
        log: bool = False,
        world: World | None = None,
    ) -> None:
        self.config = config or VehicleConfig()
        self.world = world
        self.vehicle = Vehicle(self.config)
        self.controller = FlightController(self.config)
        self.ts = self.config.gains.ts_s
        self.substeps = physics_substeps
        self.armed = False
        self.setpoint = Setpoint()
        self.log = FlightLog() if log else None
        self.t_s = 0.0
        #: the motor commands (throttle %, per rotor) of the last step: what the autopilot's outputs say
        self.throttle = np.zeros(4)

    @property
    def state(self) -> VehicleState:
        return self.vehicle.state

    @property
    def yaw(self) -> float:
        return euler_from_rot(self.state.r)[2]

    def arm(self) -> None:
        if not self.armed:
            self.armed = True
            self.controller.reset(self.state.p.copy(), self.yaw)
            self.setpoint = Setpoint(p=self.state.p.copy(), yaw=self.yaw)

    def disarm(self) -> None:
        self.armed = False

    def hold_here(self) -> None:
        self.setpoint = Setpoint(p=self.state.p.copy(), yaw=self.yaw)

    def step(self) -> VehicleState:
        s = self.state
        sp = self.setpoint
        if not self.armed:
            throttle = np.zeros(4)
        elif sp.attitude is not None:
            throttle = self.controller.attitude_step(s.v, s.r, s.omega, sp.attitude, sp.thrust_n)
        else:
            throttle = self.controller.position_step(s.p, s.v, s.r, s.omega, sp.p, sp.v, sp.yaw, sp.reference)
            if s.on_ground and self._stays_down(sp):
                throttle = np.full(4, 8.0)  # idle spin on the ground (PX4's MPC_IDLE-like)
        self.throttle = throttle
        if s.in_contact:
            # No adaptation on the ground: the ground's reaction is not an uncertainty to cancel, and an
            # L1 estimate wound up against it would launch the vehicle (L1Quad does the same).
            self.controller.l1.reset()
        dt = self.ts / self.substeps
        for _ in range(self.substeps):
            hull = None
            if self.world is not None:
                self.vehicle.disc_hits, hull = self.world.contacts(s.p, s.r, s.v, SPIN, self.vehicle.rotor_pos)
                if hull is not None:
                    self.vehicle.hull_force_ned, self.vehicle.hull_torque_frd = hull.force_ned, hull.torque_frd
                elif self.vehicle.hull_force_ned.any():
                    self.vehicle.hull_force_ned, self.vehicle.hull_torque_frd = np.zeros(3), np.zeros(3)
            self.vehicle.step(dt, throttle)
            if self.world is not None:
                for hit, impulse in self.vehicle.contact_impulses:
                    if isinstance(hit.source, Bar):
                        hit.source.push(impulse, hit.distance_along_m)
                if hull is not None:
                    for bar, f_bar, along in hull.on_bars:
                        bar.push(f_bar * dt, along)
                self.world.step(dt)
        self.t_s += self.ts
        if self.log is not None:
            ref = self.controller.smoother.ref if sp.reference is None else sp.reference
            self.log.t.append(self.t_s)
            self.log.p.append(s.p.copy())
            self.log.p_ref.append(ref.p.copy())
            self.log.rpm.append(s.rotor_rpm.copy())
        return s

    def _stays_down(self, sp: Setpoint) -> bool:
        """A vehicle on the ground told to stay there (a position at or below it) or to keep descending (a
        landing's downward velocity with no height): PX4's land detector puts the motors at idle. Without
        it a vehicle landed in Land mode kept flying its descent, its rotor thrust crept from 2 N to 12 N
        within 0.9 s and it hopped off the ground every 30 ms, so the emulated PX4 never disarmed it."""
        if sp.v is None:
            return sp.p is not None and sp.p[2] >= self.state.p[2] - 0.02
        return sp.v[2] > 0.0 and (sp.p is None or math.isnan(sp.p[2]))

    def run(self, seconds: float) -> VehicleState:
        for _ in range(round(seconds / self.ts)):
            self.step()
        return self.state


def circle_reference(t: float, radius_m: float, speed_mps: float, altitude_m: float, center=(0.0, 0.0)) -> Reference:
    """A horizontal circle in NED at constant speed (section 3.4.1's trajectory)."""
    w = speed_mps / radius_m
    c, s = math.cos(w * t), math.sin(w * t)
    return Reference(
        p=np.array([center[0] + radius_m * c, center[1] + radius_m * s, -altitude_m]),
        v=np.array([-radius_m * w * s, radius_m * w * c, 0.0]),
        a=np.array([-radius_m * w * w * c, -radius_m * w * w * s, 0.0]),
        yaw=0.0,
    )


def lemniscate_reference(t: float, size_m: float, max_speed_mps: float, altitude_m: float) -> Reference:
    """Gerono lemniscate x = a sin(wt), y = a/2 sin(2wt); the fastest point (the crossing) at max_speed."""
    w = max_speed_mps / (size_m * math.sqrt(2.0))
    a = size_m
    s1, c1 = math.sin(w * t), math.cos(w * t)
    s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
    return Reference(
        p=np.array([a * s1, 0.5 * a * s2, -altitude_m]),
        v=np.array([a * w * c1, a * w * c2, 0.0]),
        a=np.array([-a * w * w * s1, -2.0 * a * w * w * s2, 0.0]),
        yaw=0.0,
    )
