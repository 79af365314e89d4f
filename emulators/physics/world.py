"""Obstacles and contact: where the world touches the four rotor discs of the emulated drone.

Obstacles are line segments with a radius (a free-hanging foam or carbon bar swings as a pendulum;
a rod is fixed) or a vertical wall plane. Each physics step the world intersects every obstacle with
every rotor's disc (the body x-y plane through the hub) and hands each propeller model the point
where the obstacle crosses its disc, in the propeller's own spin sense. The propeller decides when a
wing strikes it; the impulse goes back to the obstacle (the bar swings away) and to the airframe.

Pure: state in, state out; no I/O.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from emulators.physics import world_kernels
from emulators.physics.params import FITTED, ContactParams, G
from emulators.physics.propeller import PlanarObstacle
from groundstation.core.frames import prop_angle_to_body

BLADE_TIP_M = 0.115  # 9-inch propellers (section 3.1.1)
#: Air at sea level [kg/m^3], and a cylinder's drag coefficient across the flow at the Reynolds numbers of
#: a swinging bar (~1e4 at 3 m/s for 52 mm; textbook, about 1.0-1.2 from 1e3 to 2e5).
AIR_DENSITY_KGM3 = 1.2
CYLINDER_DRAG_COEFF = 1.2

#: Contact of a wing with each material. Foam gives way: a soft spring and a dashpot that yields (in the
#: Maxwell model a small b_c means a large damping ratio, eq. 4.9), so the impact is nearly plastic and
#: passes about half the momentum of an elastic one. The carbon bar is wrapped in a thin foam layer in
#: the seed's experiment (section 3.4.3): stiff and nearly elastic, the seed's own b_c and k_c.
#: A free foam bar also crushes: a blade edge pushed into polyethylene foam meets its plateau stress
#: (~80 kPa) over the edge's ~7 mm x 52 mm, ~30 N; the blade cuts across the bar once it has swept its
#: diameter, or a Tombo wing folded back by that force slips past it.
#: The crush force is fitted to section 4.3.2.2's struck rotor (its first two 20 ms windows, 0.88 and
#: 0.74 of the hover speed; `tombo-gs bench fidelity` prints ours beside them); without it one blade pass
#: took 27 % of the rotor's speed, where the seed's rotor lost 12-16 % per 20 ms window.
FOAM = ContactParams(b_c=1.2, k_c=2500.0, l_c=0.071, crush_n=FITTED["foam_crush_n"].value)
#: A rigid bar under a foam pad (the reaction bench's heavy bar): the pad gives as the foam does, but the
#: blade bottoms out on the core and cannot cut through, so eq. 4.8's pulse runs in full.
PADDED = dataclasses.replace(FOAM, crush_n=None)
CARBON = ContactParams(b_c=200.0, k_c=18000.0, l_c=0.071)
#: A bare rod or pole (section 4.3.2.2's obstacle, section 3.4.4's rod): hard and elastic.
ROD = ContactParams(b_c=2000.0, k_c=60000.0, l_c=0.071)
MATERIALS = {"foam": FOAM, "padded": PADDED, "carbon": CARBON, "rod": ROD}
#: Materials whose bars are foam outside (section 3.4.2's 52 mm foam bar), the others thin rods: a
#: scenario's bar of one gets that bar's radius and mass unless it says otherwise.
FOAM_OUTSIDE = frozenset({"foam", "padded"})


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
    damping: float = 0.3  # 1/s, the suspension's losses (chosen); the air's drag is ``drag_per_rad``
    swing: np.ndarray = field(default_factory=lambda: np.zeros(2))  # angles about north and east axes, rad
    swing_rate: np.ndarray = field(default_factory=lambda: np.zeros(2))

    @property
    def contact(self) -> ContactParams:
        return MATERIALS[self.material]

    def __post_init__(self) -> None:
        # The compiled steps work on these arrays in place: float64, whatever the caller passed.
        self.pivot = np.asarray(self.pivot, dtype=float)
        self.swing = np.array(self.swing, dtype=float)
        self.swing_rate = np.array(self.swing_rate, dtype=float)
        self._end = np.empty(3)  # scratch for the free end, rewritten by every query
        # Size and mass are fixed once the bar hangs: what each physics step needs of them, computed once.
        self._inertia_kgm2 = self.mass_kg * self.length_m**2 / 3.0
        self._neg_g_over_l = -self.mass_kg * G * 0.5 * self.length_m / self._inertia_kgm2
        diameter_m = 2.0 * self.radius_m
        self._drag_per_rad = (
            AIR_DENSITY_KGM3 * CYLINDER_DRAG_COEFF * diameter_m * self.length_m**4 / 8.0 / self._inertia_kgm2
        )

    def endpoints(self) -> tuple[np.ndarray, np.ndarray]:
        """Pivot and free end."""
        end = np.empty(3)
        world_kernels.bar_end(self.pivot, self.swing, self.length_m, end)
        return self.pivot, end

    @property
    def inertia_kgm2(self) -> float:
        """About the pivot: a uniform rod about its end, m L^2 / 3."""
        return self._inertia_kgm2

    def step(self, dt: float) -> None:
        if self.fixed:
            return
        # Small-angle-free pendulum about two axes (a spherical pendulum, decoupled for these swings). The
        # rod's own: gravity's moment m g L/2 over the inertia that ``push`` uses, so omega^2 = 3 g / (2 L)
        # (a point mass at the end would swing 22 % slower and come back into the vehicle's path later).
        world_kernels.pendulum_step(
            self.swing, self.swing_rate, self._neg_g_over_l, self.damping, self._drag_per_rad, dt
        )

    @property
    def drag_per_rad(self) -> float:
        """The air's drag on the swinging rod over its inertia (1/rad): each length ds at s from the pivot
        moves at omega s and feels rho Cd D (omega s)^2 / 2, whose moment integrates to rho Cd D omega^2 L^4 / 8.
        A light foam bar knocked to 3 m/s loses about half its swing to it in one half period (so it comes
        back into the vehicle's path slower and lower); a 2 kg bar hardly notices."""
        return self._drag_per_rad

    def push(self, impulse_ned: np.ndarray, at_distance_m: float) -> None:
        """An impulse at a distance down the bar changes its swing rate (about the pivot)."""
        if self.fixed:
            return
        lever = max(0.05, min(at_distance_m, self.length_m))
        # North impulse swings about the east axis (ay), east impulse about the north axis (-ax).
        self.swing_rate = self.swing_rate + np.array([-impulse_ned[1], impulse_ned[0]]) * lever / self.inertia_kgm2


@dataclass(frozen=True)
class BarKind:
    """What a hanging bar is made of and how big it is; ``hanging`` puts one in the world."""

    name: str
    length_m: float
    radius_m: float
    mass_kg: float
    material: str

    def hanging(self, pivot_ned: np.ndarray | list[float]) -> Bar:
        return Bar(
            pivot=np.asarray(pivot_ned, dtype=float),
            length_m=self.length_m,
            radius_m=self.radius_m,
            mass_kg=self.mass_kg,
            material=self.material,
        )


#: Section 3.4.2's foam bar, 52 mm x 1250 mm; its mass is chosen (polyethylene foam at ~45 kg/m^3). Chapter 5
#: names free-hanging foam bars as the study's soft obstacles, so it is also what section 4.3.2.2's strike in
#: flight is compared on.
FOAM_BAR = BarKind("foam", length_m=1.25, radius_m=0.026, mass_kg=0.12, material="foam")
#: Section 3.4.3's carbon bar, 8 mm x 8 mm x 1000 mm, foam-wrapped where it is hit; mass chosen: a hollow
#: tube with a 1 mm wall (28 mm^2 of carbon at 1.6 g/cm^3) is 45 g, and the wrap.
CARBON_BAR = BarKind("carbon", length_m=1.0, radius_m=0.006, mass_kg=0.05, material="carbon")
#: Chosen, not the seed's: a foam-padded bar 17 times the foam bar's mass, which stays in the rotor's disc
#: for several blade passes and swings back slowly (the reaction bench's hard case).
HEAVY_BAR = BarKind("heavy", length_m=1.6, radius_m=0.026, mass_kg=2.0, material="padded")
BAR_KINDS = {k.name: k for k in (FOAM_BAR, CARBON_BAR, HEAVY_BAR)}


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
#: within 3 cm. Fitted by hand (fitted.json) to the seed's 4.3.2.2 response to a strike in flight (tilt
#: and height lost); a stiffer one lets an arm striking the pole spin the vehicle. `tombo-gs bench
#: fidelity` prints what it gives beside the seed's.
HULL_STIFFNESS_N_PER_M = FITTED["hull_stiffness_n_per_m"].value
HULL_DAMPING_N_S_PER_M = FITTED["hull_damping_n_s_per_m"].value
HULL = np.array([HULL_STIFFNESS_N_PER_M, HULL_DAMPING_N_S_PER_M, HULL_CENTRE_RADIUS_M, HULL_ARM_RADIUS_M])
#: A bar farther than this from the vehicle's centre (beyond its rotors' reach) cannot touch it.
NEAR_REACH_M = 0.45


@dataclass
class HullContact:
    """Force on the airframe (NED) and its moment (body FRD) from obstacles touching it, and the
    impulse-per-second each touched bar receives (for the push back)."""

    force_ned: np.ndarray
    torque_frd: np.ndarray
    on_bars: list[tuple[Bar, np.ndarray, float]]  # (bar, force on the bar NED, distance along it)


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
        self._disc = np.zeros((4, 4))  # scratch of the compiled queries (world_kernels.D_*, world_kernels.H_*)
        self._rows = np.zeros((5, 5))

    def step(self, dt: float) -> None:
        for bar in self.bars:
            bar.step(dt)

    def contacts(
        self, p_ned: np.ndarray, r: np.ndarray, v_ned: np.ndarray, spin: np.ndarray, rotor_pos_frd: np.ndarray
    ) -> tuple[list[DiscHit | None], HullContact | None]:
        """What touches the vehicle this physics step: for each rotor, the obstacle point in its disc (or
        None; the first bar that crosses it, else a wall), and the bars pressing on the airframe (centre
        plate or arms) as a penalty force that keeps the vehicle out of them, so a vehicle knocked sideways
        by a strike bounces off the bar instead of flying through it between its rotors (None when nothing
        touches it). One compiled query per bar within reach; a bar out of reach costs one cheap check."""
        hits: list[DiscHit | None] = [None] * 4
        disc, rows = self._disc, self._rows
        force = torque_ned = None
        on_bars: list[tuple[Bar, np.ndarray, float]] = []
        for n, bar in enumerate(self.bars):
            end = bar._end
            if not world_kernels.bar_near(bar.pivot, bar.swing, bar.length_m, bar.radius_m, p_ned, NEAR_REACH_M, end):
                continue
            if force is None:
                disc[:, world_kernels.D_HIT] = 0.0
                force, torque_ned = np.zeros(3), np.zeros(3)
            world_kernels.bar_contacts(
                bar.pivot, end, bar.length_m, bar.radius_m, p_ned, r, v_ned, rotor_pos_frd, BLADE_TIP_M, HULL,
                force, torque_ned, disc, rows, float(n + 1),
            )  # fmt: skip
            for row in rows:
                if row[world_kernels.H_ON] != 0.0:
                    on_bars.append(
                        (
                            bar,
                            row[world_kernels.H_FX : world_kernels.H_FZ + 1].copy(),
                            float(row[world_kernels.H_ALONG]),
                        )
                    )
        if force is None and not self.walls:
            return hits, None
        for i in range(4):
            mark = int(disc[i, world_kernels.D_HIT]) if force is not None else 0
            if mark:
                bar = self.bars[mark - 1]
                x, y, along = disc[i, world_kernels.D_X : world_kernels.D_ALONG + 1].tolist()
                radius, angle = self._to_prop(x, y, float(spin[i]))
                hits[i] = DiscHit(
                    i, PlanarObstacle(radius, angle, contact=bar.contact, width_m=2.0 * bar.radius_m), bar, along
                )
                continue
            if self.walls:
                hub = p_ned + r @ rotor_pos_frd[i]
                for wall in self.walls:
                    obs = self._wall_in_disc(wall, hub, r, float(spin[i]))
                    if obs is not None:
                        hits[i] = DiscHit(i, obs, wall, 0.0)
                        break
        return hits, (HullContact(force, r.T @ torque_ned, on_bars) if on_bars and force is not None else None)

    def hull_contact(
        self, p_ned: np.ndarray, r: np.ndarray, v_ned: np.ndarray, rotor_pos_frd: np.ndarray
    ) -> HullContact | None:
        """The airframe part of ``contacts``."""
        return self.contacts(p_ned, r, v_ned, np.ones(4), rotor_pos_frd)[1]

    @staticmethod
    def _to_prop(x: float, y: float, spin: float) -> tuple[float, float]:
        """(radius, angle) in the propeller's spin sense of a point (x, y) in the rotor's plane (body FRD)."""
        return math.hypot(x, y), prop_angle_to_body(math.atan2(y, x), spin)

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
        radius, angle = self._to_prop(float(p[0]), float(p[1]), spin)
        return PlanarObstacle(radius, angle, contact=wall.contact)
