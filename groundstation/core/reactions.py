"""Collision reactions of seed section 4.3: where to go after a propeller is struck. Pure functions.

Frames are the seed's: world ENU, body x forward; ``yaw`` is the body x axis's ENU heading (0 = east,
the seed's "body-fixed frame aligned with the global frame"); ``heading`` is the ENU direction of
flight (pi/2 = +y, the seed's trajectory experiments).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from groundstation.core.frames import ARM_LENGTH_M, body_direction_enu, propeller_direction_enu, rotate_z, wrap_pi

#: Section 4.3.1.1: recovery offsets per propeller in the body frame (d = 1), before rotation by yaw.
HOVER_OFFSETS = {1: (-1.0, 1.0), 2: (1.0, -1.0), 3: (-1.0, -1.0), 4: (1.0, 1.0)}


def _check_propeller(propeller: int) -> None:
    if propeller not in (1, 2, 3, 4):
        raise ValueError(f"propeller must be 1..4 (PX4 quad-X), got {propeller!r}")


def hover_reaction(x_c: Sequence[float] | np.ndarray, propeller: int, d: float = 0.5, yaw: float = 0.0) -> np.ndarray:
    """Section 4.3.1.1: the recovery position x_r = x_c + offset(propeller) * d, rotated by the vehicle yaw.

    Propeller 1 +[-d, d, 0], 2 +[d, -d, 0], 3 +[-d, -d, 0], 4 +[d, d, 0] (ENU, metres): a step of d along
    each body axis away from the struck propeller's side.
    """
    _check_propeller(propeller)
    ox, oy = HOVER_OFFSETS[propeller]
    return np.asarray(x_c, dtype=float) + rotate_z((ox * d, oy * d, 0.0), yaw)


#: Sides an obstacle can be on, relative to the direction of flight.
AHEAD, RIGHT, BEHIND, LEFT = "ahead", "right", "behind", "left"


def obstacle_side(propeller: int, heading: float = math.pi / 2, yaw: float = 0.0) -> str:
    """Which side of the flight path the obstacle is on, from where the struck propeller sits.

    Eqs. 4.42-4.47 read, for flight along +y with body yaw 0: propeller 2 (rear-left in PX4 numbering,
    here the side facing +y) -> obstacle ahead; 3 -> on the right (+x); 4 -> on the left (-x); 1 -> behind,
    nothing to avoid. That is the struck propeller's bearing from the flight direction, turned 45 degrees
    clockwise, rounded to the nearest quarter. The same rule gives the side for any heading and yaw.
    """
    _check_propeller(propeller)
    v = propeller_direction_enu(propeller, yaw)
    bearing = wrap_pi(math.atan2(v[1], v[0]) - heading - math.pi / 4)  # 0 = ahead, -pi/2 = right
    quarter = round(bearing / (math.pi / 2)) % 4
    return {0: AHEAD, 1: LEFT, 2: BEHIND, 3: RIGHT}[quarter]


def _axes(heading: float) -> tuple[np.ndarray, np.ndarray]:
    along = np.array([math.cos(heading), math.sin(heading), 0.0])
    right = np.array([math.sin(heading), -math.cos(heading), 0.0])
    return along, right


def obstacle_estimate(
    x_c: Sequence[float] | np.ndarray,
    propeller: int,
    l_a: float = ARM_LENGTH_M,
    heading: float = math.pi / 2,
    yaw: float = 0.0,
) -> np.ndarray | None:
    """Eqs. 4.42, 4.44, 4.46: x_co = x_c + l_a towards the obstacle's side; None when it is behind."""
    side = obstacle_side(propeller, heading, yaw)
    along, right = _axes(heading)
    x = np.asarray(x_c, dtype=float)
    return {AHEAD: x + l_a * along, RIGHT: x + l_a * right, LEFT: x - l_a * right, BEHIND: None}[side]


def trajectory_reaction(
    x_c: Sequence[float] | np.ndarray,
    propeller: int,
    d: float,
    l_a: float,
    heading: float = math.pi / 2,
    yaw: float = 0.0,
) -> list[np.ndarray]:
    """Section 4.3.2.1: detour waypoints around the estimated obstacle, then the planned path continues.

    With the defaults (flight along ENU +y, yaw 0) these are exactly eqs. 4.43, 4.45 and 4.47:
    propeller 2: x_c + [0, -d, 0], x_c + [d, l_a, 0], x_c + [0, d + l_a, 0];
    propeller 3: x_c + [-d, 0, 0], x_c + [0, d, 0];
    propeller 4: x_c + [d, 0, 0], x_c + [0, d, 0];
    propeller 1: [] (struck at the rear: keep flying).
    """
    side = obstacle_side(propeller, heading, yaw)
    along, right = _axes(heading)
    x = np.asarray(x_c, dtype=float)
    if side == BEHIND:
        return []
    if side == AHEAD:
        return [x - d * along, x + d * right + l_a * along, x + (d + l_a) * along]
    away = -right if side == RIGHT else right
    return [x + d * away, x + d * along]


# --- where the obstacle is: the hub rule or the blade's bearing -------------------------------------

#: Table 4.2: the Tombo blade's tip is 0.115 m from the hub, its root (the hub's half-length) 0.029 m.
BLADE_TIP_M = 0.115
BLADE_ROOT_M = 0.029
#: Where along the wing an obstacle met from outside is taken to be (the blade's outer two thirds, where
#: an obstacle entering the disc from its edge meets it), and the spread of that guess [m]: the bearing
#: gives the direction from the hub, not the distance along the wing.
CONTACT_RADIUS_M = 0.08
CONTACT_RADIUS_SIGMA_M = 0.03


def bearing_obstacle(
    x_c: Sequence[float] | np.ndarray,
    propeller: int,
    bearing_body_rad: float,
    sigma_rad: float,
    yaw: float = 0.0,
    l_a: float = ARM_LENGTH_M,
) -> tuple[np.ndarray, float]:
    """The obstacle's position (ENU) and its 1-sigma horizontal uncertainty [m] from the bearing of the
    blade that met it (``core.bearing``; body FRD, from the struck rotor's hub): on that bearing from the
    hub, at ``CONTACT_RADIUS_M`` along the wing. The hub rule (``MapObstacle.sigma_m`` None) knows only
    the rotor: anywhere in its disc's outer half."""
    hub = np.asarray(x_c, dtype=float) + l_a * propeller_direction_enu(propeller, yaw)
    position = hub + CONTACT_RADIUS_M * body_direction_enu(bearing_body_rad, yaw)
    return position, math.hypot(CONTACT_RADIUS_SIGMA_M, CONTACT_RADIUS_M * sigma_rad)


# --- collision map, geofence and the planner ---------------------------------------------------


@dataclass
class MapObstacle:
    """An obstacle the vehicle has felt: where, when, with which propeller, and how sure."""

    position: np.ndarray  # ENU, m
    t_s: float
    propeller: int
    confidence: float = 1.0
    hits: int = 1
    #: 1-sigma horizontal uncertainty of ``position`` from a blade bearing [m]; None: the hub rule (the
    #: obstacle is put at the struck rotor's hub and the planner keeps its fixed clearance from it)
    sigma_m: float | None = None

    def as_dict(self) -> dict[str, object]:
        return {
            "position": [round(float(x), 4) for x in self.position],
            "t_s": self.t_s,
            "propeller": self.propeller,
            "confidence": self.confidence,
            "hits": self.hits,
            "sigma_m": None if self.sigma_m is None else round(self.sigma_m, 4),
        }

    def locate(self, position: np.ndarray, sigma_m: float) -> None:
        """A blade bearing for this obstacle: it replaces the hub rule's guess, and is averaged (inverse
        variance) with earlier bearings."""
        p = np.asarray(position, dtype=float)
        if self.sigma_m is None:
            self.position, self.sigma_m = p, sigma_m
            return
        w_old, w_new = 1.0 / self.sigma_m**2, 1.0 / sigma_m**2
        self.position = (self.position * w_old + p * w_new) / (w_old + w_new)
        self.sigma_m = math.sqrt(1.0 / (w_old + w_new))


@dataclass
class CollisionMap:
    """Every obstacle estimate is kept; estimates closer than ``merge_m`` are one obstacle (averaged)."""

    merge_m: float = 0.45
    obstacles: list[MapObstacle] = field(default_factory=list)

    def add(self, position: np.ndarray, t_s: float, propeller: int, confidence: float = 1.0) -> MapObstacle:
        p = np.asarray(position, dtype=float)
        ob = self.near(p)
        if ob is not None:
            w = ob.hits
            if ob.sigma_m is None:  # a located obstacle keeps its bearing's position: the hub is a worse guess
                ob.position = (ob.position * w + p) / (w + 1)
            ob.hits += 1
            ob.t_s = t_s
            ob.confidence = max(ob.confidence, confidence)
            return ob
        ob = MapObstacle(p, t_s, propeller, confidence)
        self.obstacles.append(ob)
        return ob

    def near(self, position: np.ndarray) -> MapObstacle | None:
        """The obstacle an estimate at ``position`` merges into (the first within ``merge_m``), if any.
        (Plain floats: this runs on the reaction's hot path, where numpy's per-call cost dominates.)"""
        x, y = float(position[0]), float(position[1])
        for ob in self.obstacles:
            if math.hypot(float(ob.position[0]) - x, float(ob.position[1]) - y) < self.merge_m:
                return ob
        return None

    def clearance_violations(
        self, a: np.ndarray, b: np.ndarray, clearance_m: float | Callable[[MapObstacle], float]
    ) -> list[MapObstacle]:
        """Known obstacles within ``clearance_m`` (horizontally; one figure, or one per obstacle) of the
        segment a -> b."""
        out = []
        a2, b2 = np.asarray(a, dtype=float)[:2], np.asarray(b, dtype=float)[:2]
        ab = b2 - a2
        n2 = float(ab @ ab)
        for ob in self.obstacles:
            q = ob.position[:2]
            u = 0.0 if n2 < 1e-12 else min(1.0, max(0.0, float((q - a2) @ ab) / n2))
            keep = clearance_m(ob) if callable(clearance_m) else clearance_m
            if np.linalg.norm(a2 + u * ab - q) < keep:
                out.append(ob)
        return out


@dataclass(frozen=True)
class Geofence:
    """A box in ENU metres and a minimum altitude; the seed's arena was 5.7 m x 4.0 m x 2.2 m."""

    lower: tuple[float, float, float] = (-2.85, -2.0, 0.0)
    upper: tuple[float, float, float] = (2.85, 2.0, 2.2)
    min_altitude_m: float = 0.3
    margin_m: float = 0.3

    def contains(self, p: Sequence[float] | np.ndarray) -> bool:
        x = np.asarray(p, dtype=float)
        return bool(np.all(x >= np.asarray(self.lower)) and np.all(x <= np.asarray(self.upper)))

    def admits(self, p: Sequence[float] | np.ndarray) -> bool:
        """Inside the box and above the minimum altitude: what every waypoint, from anyone, must be."""
        return self.contains(p) and float(p[2]) >= self.min_altitude_m

    def clamp(self, p: Sequence[float] | np.ndarray) -> np.ndarray:
        m = self.margin_m
        lo = [self.lower[0] + m, self.lower[1] + m, max(self.lower[2] + m, self.min_altitude_m)]
        hi = [u - m for u in self.upper]
        return np.array([min(max(float(p[k]), lo[k]), hi[k]) for k in range(3)])


@dataclass
class Plan:
    """What to do after a collision: fly these waypoints (ENU), or hold, and why."""

    waypoints: list[np.ndarray]
    hold: bool = False
    reason: str = ""
    obstacle: MapObstacle | None = None


#: Via points the planner may add to one leg to get round known obstacles.
MAX_VIAS_PER_LEG = 2
#: A waypoint counts as reached within this distance [m] (the HIL service's default, and its benches').
WAYPOINT_ACCEPTANCE_M = 0.1


@dataclass
class ReactionPlanner:
    """Seed section 4.3 made safe: clamps every waypoint into the geofence, keeps a collision map, routes
    later waypoints around known obstacles, and plans again on a second collision during a detour."""

    d_hover_m: float = 0.5
    d_trajectory_m: float = 0.6
    l_a_m: float = ARM_LENGTH_M
    #: centre-to-obstacle distance a planned leg keeps: the blade tips reach 0.35 m (233 mm arm + 115 mm
    #: blade), plus margin for the estimate and for tracking error
    clearance_m: float = 0.6
    #: an obstacle located by a blade bearing is kept at the reach (arm + blade tip), this margin for the
    #: tracking error of a struck vehicle, and ``sigma_k`` of its uncertainty -- never more than the hub
    #: rule's ``clearance_m``
    tracking_margin_m: float = 0.1
    sigma_k: float = 2.0
    #: False: every obstacle stays where the hub rule puts it, bearings or not
    use_bearings: bool = True
    geofence: Geofence = field(default_factory=Geofence)
    max_clamp_m: float = 0.3  # a reaction moved further than this by the fence is no longer the reaction
    #: a strike on a mapped obstacle this soon after its last one is the same contact (the vehicle carried
    #: on into it, or was knocked round against it) [s]
    same_contact_s: float = 1.0
    collision_map: CollisionMap = field(default_factory=CollisionMap)
    #: the obstacle the last fresh detour backs away from, and its back-off waypoint (x_r1)
    _backing_off: tuple[MapObstacle, np.ndarray] | None = field(default=None, init=False, repr=False)

    def clearance_for(self, ob: MapObstacle) -> float:
        """How far a planned leg keeps from this obstacle: the hub rule's fixed clearance, or what a located
        obstacle's uncertainty needs."""
        if ob.sigma_m is None:
            return self.clearance_m
        need = self.l_a_m + BLADE_TIP_M + self.tracking_margin_m + self.sigma_k * ob.sigma_m
        return min(self.clearance_m, need)

    def refine(
        self,
        ob: MapObstacle,
        position: np.ndarray,
        sigma_m: float,
        x_now: np.ndarray,
        target: np.ndarray | None,
    ) -> Plan:
        """A blade bearing for the obstacle a trajectory reaction goes round: put it where the bearing says
        and plan that detour again from where the vehicle is now -- straight away from the obstacle by the
        seed's reaction distance d (``d_trajectory_m``, as its x_r1 backs d from x_c) and at least to its
        clearance, then round it to the target -- in place of the seed's fixed one, which had to allow for
        anywhere in the struck rotor's quadrant. ``target`` None (hovering): locate only.

        Backing off only to the clearance (0.25 m from a strike on a 0.35 m reach) left the vehicle beside
        a bar it had flung: in 180 pass flights past the heavy bar Algorithm 4.1's reactions crashed 4 times
        and touched it again twice, and a foam bar swinging back struck a third of the flights again
        (``tombo-gs bench bearing``, ``bench fidelity``); backing d, none and 1 in 30."""
        ob.locate(position, sigma_m)
        if target is None:
            return Plan([], reason="located", obstacle=ob)
        x = np.asarray(x_now, dtype=float)
        tgt = np.asarray(target, dtype=float)
        keep = self.clearance_for(ob) + 0.05
        away = x[:2] - ob.position[:2]
        dist = math.hypot(float(away[0]), float(away[1]))
        waypoints = []
        back = max(keep, dist + self.d_trajectory_m)
        if dist < back:
            if dist < 1e-6:  # on top of it (cannot be, the reach is larger): back away from the target
                away, dist = x[:2] - tgt[:2], max(1e-6, float(np.linalg.norm(x[:2] - tgt[:2])))
            waypoints.append(np.array([*(ob.position[:2] + away / dist * back), x[2]]))
        plan = self._safe(self._route_around([*waypoints, tgt], x), ob)
        if plan.waypoints:
            self._backing_off = (ob, plan.waypoints[0])
        return plan

    def hover(self, x_c: np.ndarray, propeller: int, t_s: float, yaw: float = 0.0, confidence: float = 1.0) -> Plan:
        x = np.asarray(x_c, dtype=float)
        x_r = hover_reaction(x, propeller, self.d_hover_m, yaw)
        # In hover the obstacle is on the struck propeller's side: at l_a from x_c, opposite to x_r.
        step = x_r - x
        away = step / math.sqrt(float(step[0]) ** 2 + float(step[1]) ** 2 + float(step[2]) ** 2)
        ob = self.collision_map.add(x - self.l_a_m * away, t_s, propeller, confidence)
        return self._safe([x_r], ob)

    def trajectory(
        self,
        x_c: np.ndarray,
        propeller: int,
        t_s: float,
        target: np.ndarray,
        heading: float | None = None,
        yaw: float = 0.0,
        confidence: float = 1.0,
        rest: list[np.ndarray] | None = None,
    ) -> Plan:
        """``rest``: what the vehicle was still to fly (a detour in progress, ending at the target). A strike
        on the rear rotor (nothing to avoid) keeps it, rather than cutting back through the obstacle the
        detour goes round."""
        x = np.asarray(x_c, dtype=float)
        tgt = np.asarray(target, dtype=float)
        if heading is None:
            heading = math.atan2(tgt[1] - x[1], tgt[0] - x[0])
        detour = trajectory_reaction(x, propeller, self.d_trajectory_m, self.l_a_m, heading, yaw)
        # The map keeps the obstacle where the struck rotor was (its hub, l_a from x_c towards it): the
        # seed's estimate (obstacle_estimate) snaps it to the flight axis, a quarter of the rotor spacing
        # off when the body is yawed against the path (nose along the path puts propeller 3 at 45 deg).
        # Struck at the rear there is nothing in the way: no detour, nothing to map.
        hub = x + self.l_a_m * propeller_direction_enu(propeller, yaw)
        known = self.collision_map.near(hub)
        recent = known is not None and t_s - known.t_s < self.same_contact_s
        # Still on the way to a back-off point (x_r1 not reached), however long ago the strike: struck again
        # by the obstacle it backs away from (held against it, or knocked back into it), or struck anywhere
        # while still inside that obstacle's clearance. A fresh detour from inside it picks its side from
        # the rotor that reported last and can cross the obstacle being left: a default HIL sim (Algorithm
        # 4.1, which flags the yaw correction's rotor 1 s after a strike) went from 0.44 m beside a located
        # bar to 0.29 m past it that way, and the bar, swinging back, struck two more rotors.
        leaving = (
            self._backing_off[0]
            if rest and self._backing_off is not None and np.allclose(rest[0], self._backing_off[1])
            else None
        )
        backing = leaving is not None and (
            known is leaving or float(np.linalg.norm(x[:2] - leaving.position[:2])) < self.clearance_for(leaving)
        )
        ob = self.collision_map.add(hub, t_s, propeller, confidence) if detour else None
        if rest and detour and (recent or backing):
            # Struck again by the obstacle this detour is already backing away from (the vehicle's momentum
            # or the knock of the first strike carried it on): keep backing away. A fresh detour from here
            # would pick its side from whichever rotor touched last, and can lead through the obstacle.
            return self._safe(self._route_around([np.asarray(w, dtype=float) for w in rest], x), ob)
        # Struck at the rear (nothing to avoid): keep flying what was planned. Otherwise the new detour
        # replaces the rest of an old one and rejoins the straight path to the target.
        path = [np.asarray(w, dtype=float) for w in rest] if rest and not detour else [tgt]
        waypoints = self._route_around([*detour, *path], x)
        plan = self._safe(waypoints, ob)
        if detour and ob is not None and plan.waypoints:
            self._backing_off = (ob, plan.waypoints[0])
        return plan

    def _route_around(self, waypoints: list[np.ndarray], start: np.ndarray) -> list[np.ndarray]:
        """Add via points beside any known obstacle a leg would pass within ``clearance_m`` of.

        Obstacles near the one a leg hits are taken as one cluster (a pole struck twice leaves two
        estimates a few decimetres apart), and the via point clears the whole cluster on the side the
        leg is heading for; at most ``MAX_VIAS_PER_LEG`` per leg, and none that would sit on another
        obstacle, so the plan stays short and never ping-pongs between estimates."""
        out: list[np.ndarray] = []
        prev = np.asarray(start, dtype=float)
        for k, wp in enumerate(waypoints):
            w = np.array(wp, dtype=float)
            if k < len(waypoints) - 1:  # a waypoint on the way (not the target) must not sit on an obstacle
                pushed = self._push_out(w)
                if pushed is None:
                    continue
                w = pushed
            for _ in range(MAX_VIAS_PER_LEG):
                hits = [
                    ob
                    for ob in self.collision_map.clearance_violations(prev, w, self.clearance_for)
                    if not self._leaving(ob, prev, w)
                ]
                if not hits:
                    break
                via = self._via(hits, prev, w)
                if via is None:
                    break
                out.append(via)
                prev = via
            out.append(w)
            prev = w
        return out

    def _push_out(self, w: np.ndarray) -> np.ndarray | None:
        """Move a waypoint radially out of the clearance of the obstacles it sits near; None if it
        cannot be (boxed in), and then it is dropped."""
        for _ in range(3):
            near = [
                ob
                for ob in self.collision_map.obstacles
                if np.linalg.norm(ob.position[:2] - w[:2]) < self.clearance_for(ob)
            ]
            if not near:
                return w
            ob = min(near, key=lambda o: float(np.linalg.norm(o.position[:2] - w[:2])))
            away = w[:2] - ob.position[:2]
            dist = float(np.linalg.norm(away))
            away = away / dist if dist > 1e-6 else np.array([1.0, 0.0])
            w = np.array([*(ob.position[:2] + away * (self.clearance_for(ob) + 0.05)), w[2]])
        return None

    def _leaving(self, ob: MapObstacle, a: np.ndarray, b: np.ndarray) -> bool:
        """A leg that starts next to an obstacle and moves away from it is what a detour is for."""
        d_a = float(np.linalg.norm(ob.position[:2] - a[:2]))
        return d_a < self.clearance_for(ob) and float(np.linalg.norm(ob.position[:2] - b[:2])) >= d_a

    def _via(self, hits: list[MapObstacle], a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        cluster = [
            ob
            for ob in self.collision_map.obstacles
            if min(np.linalg.norm(ob.position[:2] - h.position[:2]) for h in hits) < 2.0 * self.clearance_m
        ]
        centre = np.mean([ob.position[:2] for ob in cluster], axis=0)
        spread = max(float(np.linalg.norm(ob.position[:2] - centre)) for ob in cluster)
        leg = b[:2] - a[:2]
        n = np.array([-leg[1], leg[0]]) / max(float(np.linalg.norm(leg)), 1e-9)
        prefer = 1.0 if float((b[:2] - centre) @ n) >= 0.0 else -1.0
        radius = max(self.clearance_for(ob) for ob in cluster) + spread + 0.05
        # A located obstacle's clearance is tight: the leg to the via point must keep it too (the chord from
        # a point just outside it to one beside it cuts in), so the via moves out until it does. (The hub
        # rule's plans are left as they were: its 0.6 m has the few centimetres the chord takes.)
        tight = {id(ob) for ob in cluster if ob.sigma_m is not None}

        def keep(o: MapObstacle) -> float:
            return self.clearance_for(o) - 1e-6 if id(o) in tight else 0.0

        for side in (prefer, -prefer):
            for grow in range(12 if tight else 1):
                via = np.array([*(centre + side * n * radius * 1.05**grow), b[2]])
                if not self.collision_map.clearance_violations(a, via, keep):
                    break
            if all(
                np.linalg.norm(ob.position[:2] - via[:2]) >= self.clearance_for(ob)
                for ob in self.collision_map.obstacles
            ):
                return via
        return None

    def _safe(self, waypoints: list[np.ndarray], ob: MapObstacle | None) -> Plan:
        safe = []
        for w in waypoints:
            c = self.geofence.clamp(w)
            if math.dist(c, w) > self.max_clamp_m:
                return Plan(
                    [], hold=True, reason=f"waypoint {np.round(w, 3).tolist()} is outside the geofence", obstacle=ob
                )
            safe.append(c)
        return Plan(safe, reason="detour" if len(safe) > 1 else "recover", obstacle=ob)


def plan_reaction(
    planner: ReactionPlanner,
    step: str,
    x_c: np.ndarray,
    propeller: int,
    t_s: float,
    yaw: float,
    goal: np.ndarray | None,
    waypoints: list[np.ndarray],
) -> tuple[str, Plan] | None:
    """Which reaction a collision gets in each mission step: flying to a goal, the trajectory reaction
    (section 4.3.2); hovering, the hover reaction (4.3.1); anything else (taking off, landing), none.
    ``waypoints`` is what is still to be flown; the flight direction is the leg being flown (mid-detour
    it is not the bearing of the goal)."""
    if step == "goto" and goal is not None:
        nxt = waypoints[0] if waypoints else goal
        heading = math.atan2(float(nxt[1] - x_c[1]), float(nxt[0] - x_c[0]))
        return "trajectory", planner.trajectory(
            x_c, propeller, t_s, goal, heading=heading, yaw=yaw, rest=waypoints
        )  # fmt: skip
    if step in ("hover", "goto"):
        return "hover", planner.hover(x_c, propeller, t_s, yaw=yaw)
    return None
