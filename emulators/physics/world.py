"""Obstacles and contact: where the world touches the four rotor discs of the emulated drone.

Obstacles are line segments with a radius (a free-hanging foam or carbon bar swings as a pendulum;
a rod is fixed) or a vertical wall plane. Each physics step the world intersects every obstacle with
every rotor's disc (the body x-y plane through the hub) and hands each propeller model the point
where the obstacle crosses its disc, in the propeller's own spin sense. The propeller decides when a
wing strikes it; the impulse goes back to the obstacle (the bar swings away) and to the airframe.

Pure: state in, state out; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from emulators.physics.params import ContactParams
from emulators.physics.propeller import PlanarObstacle
from groundstation.core.frames import prop_angle_to_body

BLADE_TIP_M = 0.115  # 9-inch propellers (section 3.1.1)

#: Contact of a wing with each material. Foam gives way: a soft spring and a dashpot that yields (in the
#: Maxwell model a small b_c means a large damping ratio, eq. 4.9), so the impact is nearly plastic and
#: passes about half the momentum of an elastic one. The carbon bar is wrapped in a thin foam layer in
#: the seed's experiment (section 3.4.3): stiff and nearly elastic, the seed's own b_c and k_c.
FOAM = ContactParams(b_c=1.2, k_c=2500.0, l_c=0.071)
CARBON = ContactParams(b_c=200.0, k_c=18000.0, l_c=0.071)
#: A bare rod or pole (section 4.3.2.2's obstacle, section 3.4.4's rod): hard and elastic.
ROD = ContactParams(b_c=2000.0, k_c=60000.0, l_c=0.071)
MATERIALS = {"foam": FOAM, "carbon": CARBON, "rod": ROD}


@dataclass
class Bar:
    """A bar hanging from a pivot (NED), swinging as a pendulum about it; ``fixed`` makes it a rod.

    Section 3.4.2's foam bar: 52 mm diameter, 1250 mm long; section 3.4.3's carbon bar: 8 mm x 8 mm,
    1000 mm long (with a foam wrap where it is hit)."""

    pivot: np.ndarray
    length_m: float = 1.25
    radius_m: float = 0.026
    mass_kg: float = 0.05
    material: str = "foam"
    fixed: bool = False
    damping: float = 0.3  # 1/s, air drag on the swing
    swing: np.ndarray = field(default_factory=lambda: np.zeros(2))  # angles about north and east axes, rad
    swing_rate: np.ndarray = field(default_factory=lambda: np.zeros(2))

    @property
    def contact(self) -> ContactParams:
        return MATERIALS[self.material]

    def direction(self) -> np.ndarray:
        """Unit vector from the pivot along the bar (down when at rest)."""
        ax, ay = float(self.swing[0]), float(self.swing[1])
        sx, cx, sy, cy = math.sin(ax), math.cos(ax), math.sin(ay), math.cos(ay)
        n = math.sqrt(sy * sy + sx * sx * cy * cy + cx * cx * cy * cy)
        return np.array([sy / n, -sx * cy / n, cx * cy / n])

    def endpoints(self) -> tuple[np.ndarray, np.ndarray]:
        """Pivot and free end. Asked for several times per physics step (rotor discs, airframe), so the
        free end is kept until the swing or the pivot changes."""
        key = (float(self.swing[0]), float(self.swing[1]), float(self.pivot[0]), float(self.pivot[1]),
               float(self.pivot[2]), self.length_m)  # fmt: skip
        cached = self.__dict__.get("_ends")
        if cached is None or cached[0] != key:
            cached = (key, self.pivot + self.length_m * self.direction())
            self.__dict__["_ends"] = cached
        return self.pivot, cached[1]

    def step(self, dt: float, g: float = 9.81) -> None:
        if self.fixed:
            return
        # Small-angle-free pendulum about two axes (a spherical pendulum, decoupled for these swings).
        acc = -g / self.length_m * np.sin(self.swing) - self.damping * self.swing_rate
        self.swing_rate = self.swing_rate + acc * dt
        self.swing = self.swing + self.swing_rate * dt

    def push(self, impulse_ned: np.ndarray, at_distance_m: float) -> None:
        """An impulse at a distance down the bar changes its swing rate (rod about its end: I = m L^2 / 3)."""
        if self.fixed:
            return
        inertia = self.mass_kg * self.length_m**2 / 3.0
        lever = max(0.05, min(at_distance_m, self.length_m))
        # North impulse swings about the east axis (ay), east impulse about the north axis (-ax).
        self.swing_rate = self.swing_rate + np.array([-impulse_ned[1], impulse_ned[0]]) * lever / inertia


@dataclass
class Wall:
    """A vertical wall: points p with n . (p - point) < 0 are inside it."""

    point: np.ndarray
    normal: np.ndarray  # unit, pointing out of the wall into free space (horizontal)
    material: str = "carbon"

    @property
    def contact(self) -> ContactParams:
        return MATERIALS[self.material]


#: The airframe as the obstacles meet it (body FRD): a centre plate and four arms out to the motors.
#: Rotor blades are the propeller model's; this is the rigid rest, which a bar cannot pass through.
HULL_CENTRE_RADIUS_M = 0.08
HULL_ARM_RADIUS_M = 0.02
#: Penalty contact of the airframe with a foam-padded bar: stops the vehicle at flight speed (0.5 m/s)
#: within 3 cm. Stiffer (4 kN/m was tried) and an arm striking the pole spun the vehicle hard enough to
#: drop it 0.4 m; this one gave the seed's 4.3.2.2 response to a strike in flight (0.09 m lost, 21 deg
#: tilt, against 0.11 m and 22 deg) while L1 still wound up against the saturated mixer. Since that was
#: fixed the vehicle loses less height with it; `tombo-gs bench fidelity` prints what it gives today.
HULL_STIFFNESS_N_PER_M = 1500.0
HULL_DAMPING_N_S_PER_M = 25.0


@dataclass
class HullContact:
    """Force on the airframe (NED) and its moment (body FRD) from obstacles touching it, and the
    impulse-per-second each touched bar receives (for the push back)."""

    force_ned: np.ndarray
    torque_frd: np.ndarray
    on_bars: list[tuple[Bar, np.ndarray, float]]  # (bar, force on the bar NED, distance along it)


def _closest_segment_points(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> tuple[float, float]:
    """Parameters (s, t) in [0, 1] of the closest points of segments p1-q1 and p2-q2 (Ericson, 5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    if a <= 1e-12 and e <= 1e-12:
        return 0.0, 0.0
    if a <= 1e-12:
        return 0.0, min(1.0, max(0.0, f / e))
    c = float(d1 @ r)
    if e <= 1e-12:
        return min(1.0, max(0.0, -c / a)), 0.0
    b = float(d1 @ d2)
    denom = a * e - b * b
    s = min(1.0, max(0.0, (b * f - c * e) / denom)) if denom > 1e-12 else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, min(1.0, max(0.0, -c / a))
    elif t > 1.0:
        t, s = 1.0, min(1.0, max(0.0, (b - c) / a))
    return s, t


@dataclass
class DiscHit:
    """Where an obstacle crosses rotor ``rotor``'s disc (propeller spin sense), and on what."""

    rotor: int
    obstacle: PlanarObstacle
    source: Bar | Wall
    distance_along_m: float  # along the bar from its pivot (for the push back)


class World:
    def __init__(self, bars: list[Bar] | None = None, walls: list[Wall] | None = None) -> None:
        self.bars = bars or []
        self.walls = walls or []

    def step(self, dt: float) -> None:
        for bar in self.bars:
            bar.step(dt)

    def near_bars(self, p_ned: np.ndarray) -> list[Bar]:
        """Bars that could reach the vehicle at all (one cheap check per step, shared by the two below)."""
        return [bar for bar in self.bars if self._near(bar, p_ned)]

    def disc_hits(
        self,
        hub_ned: np.ndarray,
        r: np.ndarray,
        spin: np.ndarray,
        rotor_pos_frd: np.ndarray,
        near: list[Bar] | None = None,
    ) -> list[DiscHit | None]:
        """For each rotor, the obstacle point in its disc (or None)."""
        out: list[DiscHit | None] = [None] * 4
        near_bars = self.near_bars(hub_ned) if near is None else near
        if not near_bars and not self.walls:
            return out
        for i in range(4):
            hub = hub_ned + r @ rotor_pos_frd[i]
            for bar in near_bars:
                hit = self._bar_in_disc(bar, hub, r, float(spin[i]))
                if hit is not None:
                    obs, along = hit
                    out[i] = DiscHit(i, obs, bar, along)
                    break
            if out[i] is None:
                for wall in self.walls:
                    obs = self._wall_in_disc(wall, hub, r, float(spin[i]))
                    if obs is not None:
                        out[i] = DiscHit(i, obs, wall, 0.0)
                        break
        return out

    def hull_contact(
        self,
        p_ned: np.ndarray,
        r: np.ndarray,
        v_ned: np.ndarray,
        rotor_pos_frd: np.ndarray,
        near: list[Bar] | None = None,
    ) -> HullContact | None:
        """Bars pressing on the airframe (centre plate or arms): a penalty force that keeps the vehicle
        out of them, so a vehicle knocked sideways by a strike bounces off the bar instead of flying
        through it between its rotors. None when nothing touches (the common, cheap case)."""
        if near is None:
            near = self.near_bars(p_ned)
        if not near:
            return None
        hubs = [p_ned + r @ rp for rp in rotor_pos_frd]
        elements = [(p_ned, p_ned, HULL_CENTRE_RADIUS_M)] + [(p_ned, h, HULL_ARM_RADIUS_M) for h in hubs]
        force = np.zeros(3)
        torque_ned = np.zeros(3)
        on_bars: list[tuple[Bar, np.ndarray, float]] = []
        for bar in near:
            a, b = bar.endpoints()
            for e0, e1, radius in elements:
                s_bar, s_el = _closest_segment_points(a, b, e0, e1)
                q_bar = a + s_bar * (b - a)
                q_el = e0 + s_el * (e1 - e0)
                gap = q_el - q_bar
                dist = float(np.linalg.norm(gap))
                depth = bar.radius_m + radius - dist
                if depth <= 0.0 or dist < 1e-9:
                    continue
                n = gap / dist  # from the bar towards the airframe
                closing = -float(v_ned @ n)
                f_n = HULL_STIFFNESS_N_PER_M * depth + HULL_DAMPING_N_S_PER_M * closing
                if f_n <= 0.0:
                    continue
                f = f_n * n
                force += f
                torque_ned += np.cross(q_el - p_ned, f)
                on_bars.append((bar, -f, s_bar * bar.length_m))
        if not on_bars:
            return None
        return HullContact(force, r.T @ torque_ned, on_bars)

    @staticmethod
    def _near(bar: Bar, p: np.ndarray, reach_m: float = 0.45) -> bool:
        """Cheap pre-check: could the bar be within a rotor's reach of the vehicle at all?"""
        a, b = bar.endpoints()
        lo, hi = min(a[2], b[2]) - reach_m, max(a[2], b[2]) + reach_m
        if not lo <= p[2] <= hi:
            return False
        dz = b[2] - a[2]
        u = 0.0 if abs(dz) < 1e-9 else min(1.0, max(0.0, (p[2] - a[2]) / dz))
        q = a + u * (b - a)
        return math.hypot(q[0] - p[0], q[1] - p[1]) < reach_m + bar.radius_m

    @staticmethod
    def _to_prop(rel_body: np.ndarray, spin: float) -> tuple[float, float]:
        """(radius, angle) in the propeller's spin sense: CCW-from-above rotors turn from x towards -y (FRD)."""
        x, y = float(rel_body[0]), float(rel_body[1])
        return math.hypot(x, y), prop_angle_to_body(math.atan2(y, x), spin)

    def _bar_in_disc(
        self, bar: Bar, hub: np.ndarray, r: np.ndarray, spin: float
    ) -> tuple[PlanarObstacle, float] | None:
        a, b = bar.endpoints()
        a_b = r.T @ (a - hub)
        b_b = r.T @ (b - hub)
        za, zb = a_b[2], b_b[2]
        if za * zb > 0.0 or za == zb:
            return None  # the bar does not cross the disc plane
        u = za / (za - zb)
        p = a_b + u * (b_b - a_b)
        radius, angle = self._to_prop(p, spin)
        if radius > BLADE_TIP_M + bar.radius_m or radius < 0.03:
            return None
        # The wing meets the bar's near surface: strike radius is the centre distance (a thin bar).
        return PlanarObstacle(radius, angle, contact=bar.contact), u * bar.length_m

    def _wall_in_disc(self, wall: Wall, hub: np.ndarray, r: np.ndarray, spin: float) -> PlanarObstacle | None:
        dist = float(wall.normal @ (hub - wall.point))
        if dist > BLADE_TIP_M or dist < -BLADE_TIP_M:
            return None
        # The nearest wall point in the disc plane stands at `dist` from the hub, against the normal.
        toward = r.T @ (-wall.normal)
        toward[2] = 0.0
        n = np.linalg.norm(toward)
        if n < 1e-6:
            return None
        p = toward / n * max(dist, 0.03)
        radius, angle = self._to_prop(p, spin)
        return PlanarObstacle(radius, angle, contact=wall.contact)
