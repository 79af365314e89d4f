"""Reactions of section 4.3 with the seed's own examples, and rotations that must stay consistent."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from groundstation.core.frames import enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from groundstation.core.reactions import (
    Geofence,
    Plan,
    ReactionPlanner,
    hover_reaction,
    obstacle_estimate,
    obstacle_side,
    trajectory_reaction,
)


def test_hover_example_of_section_4_3_1_2() -> None:
    # Propeller 3 struck at x_c = [0, 0.014, 1.093] with d = 0.5 -> x_r = [-0.5, -0.486, 1.093].
    assert hover_reaction([0.0, 0.014, 1.093], 3, d=0.5) == pytest.approx([-0.5, -0.486, 1.093])


def test_hover_offsets_per_propeller() -> None:
    x = np.array([1.0, 2.0, 1.0])
    assert hover_reaction(x, 1, 0.5) == pytest.approx([0.5, 2.5, 1.0])
    assert hover_reaction(x, 2, 0.5) == pytest.approx([1.5, 1.5, 1.0])
    assert hover_reaction(x, 3, 0.5) == pytest.approx([0.5, 1.5, 1.0])
    assert hover_reaction(x, 4, 0.5) == pytest.approx([1.5, 2.5, 1.0])
    # The seed's second hover example prints x_r = [-1.025, 0.014, 1.131] for propeller 1 at
    # x_c = [-0.525, -0.046, 1.131]; by its own rule (+[-d, d, 0]) y is 0.454: its y is a misprint.
    assert hover_reaction([-0.525, -0.046, 1.131], 1, 0.5) == pytest.approx([-1.025, 0.454, 1.131])


def test_trajectory_example_of_section_4_3_2_2() -> None:
    # Tombo propeller 3 at x_c = [0.213, -0.337, 1.004], d = 0.6: first waypoint [-0.387, -0.337, 1.004].
    wps = trajectory_reaction([0.213, -0.337, 1.004], 3, d=0.6, l_a=0.233)
    assert wps[0] == pytest.approx([-0.387, -0.337, 1.004])
    assert wps[1] == pytest.approx([0.213, 0.263, 1.004])


def test_trajectory_waypoints_are_eqs_4_43_to_4_47_with_the_defaults() -> None:
    x = np.array([0.0, 0.0, 1.0])
    d, la = 0.6, 0.233
    assert trajectory_reaction(x, 1, d, la) == []
    p2 = np.array(trajectory_reaction(x, 2, d, la))
    assert p2 == pytest.approx(np.array([[0, -d, 1], [d, la, 1], [0, d + la, 1]]))
    assert np.array(trajectory_reaction(x, 3, d, la)) == pytest.approx(np.array([[-d, 0, 1], [0, d, 1]]))
    assert np.array(trajectory_reaction(x, 4, d, la)) == pytest.approx(np.array([[d, 0, 1], [0, d, 1]]))
    assert obstacle_estimate(x, 2, la) == pytest.approx([0, la, 1])  # eq. 4.42
    assert obstacle_estimate(x, 3, la) == pytest.approx([la, 0, 1])  # eq. 4.44
    assert obstacle_estimate(x, 4, la) == pytest.approx([-la, 0, 1])  # eq. 4.46
    assert obstacle_estimate(x, 1, la) is None


@given(st.integers(1, 4), st.floats(-math.pi, math.pi), st.floats(0.1, 2.0))
def test_hover_reaction_rotates_with_the_vehicle(propeller: int, yaw: float, d: float) -> None:
    x = np.array([0.3, -0.2, 1.0])
    base = hover_reaction(x, propeller, d) - x
    turned = hover_reaction(x, propeller, d, yaw=yaw) - x
    c, s = math.cos(yaw), math.sin(yaw)
    assert turned == pytest.approx([c * base[0] - s * base[1], s * base[0] + c * base[1], 0.0], abs=1e-9)
    assert np.linalg.norm(turned) == pytest.approx(d * math.sqrt(2))


@given(st.integers(1, 4), st.floats(-math.pi, math.pi))
def test_turning_flight_and_vehicle_together_keeps_the_side_and_rotates_the_waypoints(
    propeller: int, turn: float
) -> None:
    """Fly any heading with the body turned by the same angle: the same propeller meets the same side."""
    x = np.array([1.0, 1.0, 1.0])
    assert obstacle_side(propeller, math.pi / 2 + turn, turn) == obstacle_side(propeller)
    base = [w - x for w in trajectory_reaction(x, propeller, 0.6, 0.233)]
    turned = [w - x for w in trajectory_reaction(x, propeller, 0.6, 0.233, heading=math.pi / 2 + turn, yaw=turn)]
    c, s = math.cos(turn), math.sin(turn)
    for b, t in zip(base, turned, strict=True):
        assert t == pytest.approx([c * b[0] - s * b[1], s * b[0] + c * b[1], b[2]], abs=1e-9)


def test_flying_the_other_way_turns_rear_into_front() -> None:
    # Flying along -y with yaw 0, propeller 1 (front-right) now faces the direction of flight.
    assert obstacle_side(1, heading=-math.pi / 2) == "ahead"
    assert trajectory_reaction([0, 0, 1], 1, 0.6, 0.233, heading=-math.pi / 2)[0] == pytest.approx([0, 0.6, 1])


def test_bad_propeller_number_is_named() -> None:
    with pytest.raises(ValueError, match=r"1\.\.4"):
        hover_reaction([0, 0, 1], 5)


@given(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3))
def test_enu_ned_round_trip(v: list[float]) -> None:
    assert ned_to_enu(enu_to_ned(v)) == pytest.approx(v)
    e, n, u = v
    assert enu_to_ned(v) == pytest.approx([n, e, -u])


@given(st.floats(-math.pi, math.pi))
def test_yaw_round_trip(yaw: float) -> None:
    back = yaw_ned_to_enu(yaw_enu_to_ned(yaw))
    assert math.cos(back) == pytest.approx(math.cos(yaw)) and math.sin(back) == pytest.approx(math.sin(yaw))
    assert yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # east in ENU is 90 degrees from north


def test_planner_clamps_to_the_geofence_or_holds() -> None:
    from groundstation.core.reactions import Geofence, ReactionPlanner

    planner = ReactionPlanner(geofence=Geofence(lower=(-2, -2, 0), upper=(2, 2, 2.2)))
    ok = planner.hover(np.array([0.0, 0.014, 1.093]), 3, t_s=1.0)
    assert not ok.hold and ok.waypoints[0] == pytest.approx([-0.5, -0.486, 1.093])
    near_wall = planner.hover(np.array([-1.65, 0.0, 1.0]), 3, t_s=2.0)  # x_r would be x = -2.15, outside
    assert near_wall.hold and "geofence" in near_wall.reason
    low = planner.hover(np.array([0.0, 0.0, 0.4]), 1, t_s=3.0)
    assert low.waypoints[0][2] >= 0.3  # minimum altitude


def test_planner_keeps_every_obstacle_and_routes_the_rest_of_the_flight_around_them() -> None:
    from groundstation.core.reactions import Geofence, ReactionPlanner

    planner = ReactionPlanner(geofence=Geofence(lower=(-5, -5, 0), upper=(5, 5, 3)))
    target = np.array([0.0, 3.0, 1.0])
    first = planner.trajectory(np.array([0.0, 0.0, 1.0]), 2, t_s=1.0, target=target)  # obstacle ahead
    assert len(planner.collision_map.obstacles) == 1
    assert first.waypoints[-1] == pytest.approx(target)
    # Every leg of the plan keeps clear of the obstacle it just felt.
    legs = zip([np.array([0.0, 0.0, 1.0]), *first.waypoints[:-1]], first.waypoints, strict=True)
    for a, b in legs:
        assert planner.collision_map.clearance_violations(a, b, planner.clearance_m * 0.99) == [] or np.allclose(
            a, [0.0, 0.0, 1.0]
        )
    # A second collision on the detour is handled: a new obstacle, a new plan from where it happened.
    second = planner.trajectory(first.waypoints[1], 3, t_s=2.0, target=target)
    assert len(planner.collision_map.obstacles) == 2
    assert not second.hold and second.waypoints[-1] == pytest.approx(target)


def test_collision_map_merges_repeated_hits_on_one_obstacle() -> None:
    from groundstation.core.reactions import CollisionMap

    m = CollisionMap()
    m.add(np.array([1.0, 1.0, 1.0]), 1.0, 3)
    m.add(np.array([1.1, 1.0, 1.0]), 2.0, 3)
    m.add(np.array([3.0, 1.0, 1.0]), 3.0, 1)
    assert len(m.obstacles) == 2 and m.obstacles[0].hits == 2
    assert m.obstacles[0].position[0] == pytest.approx(1.05)


def test_repeat_contacts_count_new_episodes_on_an_obstacle_already_detected() -> None:
    from groundstation.lab.scoring import repeat_contacts

    strikes = [(10.0, 0), (10.01, 0), (10.3, 0), (12.0, 1), (15.0, 0), (15.01, 0), (16.0, 1)]
    # Pole 0 detected at 10.02: the bounce at 10.3 is the same episode, 15.0 is a repeat. Obstacle 1 was
    # never detected: its second episode is not a repeat of a known obstacle.
    assert repeat_contacts(strikes, [10.02]) == [(15.0, 0)]
    assert repeat_contacts(strikes, []) == []


def test_repeated_strikes_on_one_pole_keep_the_plan_short_and_clear_of_every_estimate() -> None:
    """A pole struck four times from different positions leaves a cluster of estimates; each new plan
    has a bounded number of waypoints, and no leg of it passes within the clearance of any estimate."""
    planner = ReactionPlanner(geofence=Geofence(lower=(-3, -3, 0), upper=(3, 6, 2.5)))
    target = np.array([0.5, 5.0, 1.0])
    rest: list[np.ndarray] = [target]
    for x_c, prop in (([0.5, 2.75, 1.0], 3), ([0.68, 2.86, 0.9], 4), ([0.41, 2.23, 0.9], 3), ([0.27, 3.1, 0.9], 4)):
        plan = planner.trajectory(np.array(x_c), prop, 0.0, target, yaw=math.pi / 2, rest=rest)
        assert not plan.hold and len(plan.waypoints) <= 12
        legs = zip([np.array(x_c), *plan.waypoints[:-1]], plan.waypoints, strict=True)
        for k, (a, b) in enumerate(legs):
            near = planner.collision_map.clearance_violations(a, b, planner.clearance_m)
            assert k == 0 or not near or all(planner._leaving(ob, a, b) for ob in near)
        rest = plan.waypoints
    np.testing.assert_allclose(plan.waypoints[-1], target)


def test_a_rear_strike_mid_detour_keeps_the_detour() -> None:
    planner = ReactionPlanner(geofence=Geofence(lower=(-3, -3, 0), upper=(3, 6, 2.5)))
    target = np.array([0.5, 5.0, 1.0])
    first = planner.trajectory(np.array([0.5, 2.75, 1.0]), 3, 0.0, target, yaw=math.pi / 2)
    rest = first.waypoints[2:]
    # Flying the leg along +y with the nose along +y, propeller 4 (rear-right) is behind: nothing to avoid.
    second = planner.trajectory(
        np.array([1.1, 2.5, 1.0]), 4, 1.0, target, heading=math.pi / 2, yaw=math.pi / 2, rest=rest
    )
    assert [w.tolist() for w in second.waypoints[-len(rest) :]] == [w.tolist() for w in rest]


def test_a_second_strike_on_the_obstacle_being_backed_away_from_keeps_backing_away() -> None:
    """Recorded in the lock-step reaction bench (seed 2 of its flights past a heavy bar): after the
    front-left rotor's strike the vehicle's momentum carried it on into the bar and the front-right rotor
    touched it 0.33 s later. A fresh detour from there went left, through the bar; the vehicle was lost."""
    fence = Geofence(lower=(-3.0, -3.0, 0.0), upper=(3.0, 6.0, 2.5))
    goal = np.array([0.5, 5.0, 1.0])

    def first_strike() -> tuple[ReactionPlanner, Plan]:
        planner = ReactionPlanner(geofence=fence)
        return planner, planner.trajectory(np.array([0.5, 2.756, 0.994]), 3, 11.205, goal, yaw=math.pi / 2)

    planner, first = first_strike()
    assert first.waypoints[0][1] < 2.3  # backs off along the path it came by
    x = np.array([0.347, 2.894, 0.953])
    again = planner.trajectory(x, 1, 11.53, goal, heading=-math.pi / 2, yaw=math.pi / 2 + 0.17, rest=first.waypoints)
    assert np.allclose(again.waypoints[0], first.waypoints[0])  # still backing away
    assert np.allclose(again.waypoints[-1], goal)
    assert len(planner.collision_map.obstacles) == 1  # the same obstacle, seen twice
    # Later, once the back-off point is behind it (the detour's next legs), a new contact gets a new plan.
    planner, first = first_strike()
    later = planner.trajectory(x, 1, 13.5, goal, heading=-math.pi / 2, yaw=math.pi / 2 + 0.17, rest=first.waypoints[1:])
    assert not np.allclose(later.waypoints[0], first.waypoints[1])


def test_a_strike_while_still_backing_off_keeps_backing_off_however_late() -> None:
    """Recorded in a full test-suite run of the HIL flight (session 4): after the front-left rotor's strike
    the vehicle was held against the 2 kg bar and never reached x_r1; 2.7 s later, 17 cm low and knocked
    25 cm towards the bar, the same rotor struck again. A fresh detour from there went left, round the
    bar's far side: two more rotors struck it."""
    planner = ReactionPlanner(geofence=Geofence(lower=(-3.0, -3.0, 0.0), upper=(3.0, 6.0, 2.5)))
    goal = np.array([0.5, 5.0, 1.0])
    first = planner.trajectory(np.array([0.498, 2.754, 0.993]), 3, 20.287, goal, yaw=math.pi / 2)
    assert first.waypoints[0][1] < 2.2  # x_r1: back along the path
    again = planner.trajectory(np.array([0.252, 2.924, 0.827]), 3, 22.994, goal, yaw=math.pi / 2, rest=first.waypoints)
    assert np.allclose(again.waypoints[0], first.waypoints[0])  # still backing off
    assert np.allclose(again.waypoints[-1], goal)
    assert len(planner.collision_map.obstacles) == 1


# --- the blade's bearing in the map and the planner (issue 17) ---------------------------------------


def _path_m(start: np.ndarray, waypoints: list[np.ndarray]) -> float:
    pts = [start, *waypoints]
    return sum(float(np.linalg.norm(b[:2] - a[:2])) for a, b in itertools.pairwise(pts))


def _closest_approach_m(start: np.ndarray, waypoints: list[np.ndarray], q: np.ndarray, first: bool = False) -> float:
    """How near the planned path comes to q (legs after the first, which backs away, unless ``first``)."""
    pts = [start, *waypoints]
    best = math.inf
    for a, b in list(itertools.pairwise(pts))[0 if first else 1 :]:
        ab = b[:2] - a[:2]
        u = min(1.0, max(0.0, float((q[:2] - a[:2]) @ ab) / max(float(ab @ ab), 1e-12)))
        best = min(best, float(np.linalg.norm(a[:2] + u * ab - q[:2])))
    return best


def test_a_bearing_puts_the_obstacle_on_the_blade_not_at_the_hub() -> None:
    from groundstation.core.reactions import CONTACT_RADIUS_M, bearing_obstacle

    # Yaw 0 (nose east): propeller 1, front-right, has its hub at +x -y; a bearing straight out along its
    # arm (body FRD +45 deg: forward and right) puts the obstacle CONTACT_RADIUS_M further out the same way.
    x_c = np.array([1.0, 2.0, 1.0])
    pos, sigma = bearing_obstacle(x_c, 1, math.radians(45.0), math.radians(8.0), yaw=0.0)
    out = np.array([math.sqrt(0.5), -math.sqrt(0.5), 0.0])
    np.testing.assert_allclose(pos, x_c + (0.233 + CONTACT_RADIUS_M) * out, atol=1e-9)
    assert 0.03 <= sigma < 0.04  # the distance along the wing dominates; 8 deg at 8 cm is 1.1 cm
    # Nose north (yaw pi/2): body right is east.
    pos, _ = bearing_obstacle(x_c, 3, math.radians(90.0), 0.1, yaw=math.pi / 2)
    hub = x_c + 0.233 * np.array([-math.sqrt(0.5), math.sqrt(0.5), 0.0])  # front-left: north-west
    np.testing.assert_allclose(pos, hub + CONTACT_RADIUS_M * np.array([1.0, 0.0, 0.0]), atol=1e-9)


def test_a_located_obstacle_keeps_the_reach_margin_and_its_uncertainty_never_more_than_the_hub_rule() -> None:
    from groundstation.core.reactions import BLADE_TIP_M, MapObstacle

    planner = ReactionPlanner()
    hub_ob = MapObstacle(np.zeros(3), 0.0, 3)
    assert planner.clearance_for(hub_ob) == planner.clearance_m == 0.6
    located = MapObstacle(np.zeros(3), 0.0, 3, sigma_m=0.03)
    assert planner.clearance_for(located) == pytest.approx(0.233 + BLADE_TIP_M + 0.1 + 2 * 0.03)
    assert planner.clearance_for(MapObstacle(np.zeros(3), 0.0, 3, sigma_m=1.0)) == 0.6
    # Two bearings of one obstacle: weighted by their uncertainty, and surer together.
    located.locate(np.array([0.3, 0.0, 0.0]), 0.03)
    assert located.position[0] == pytest.approx(0.15) and located.sigma_m == pytest.approx(0.03 / math.sqrt(2))
    hub_ob.locate(np.array([0.3, 0.0, 0.0]), 0.03)  # the first bearing replaces the hub rule's guess
    assert hub_ob.position[0] == pytest.approx(0.3) and hub_ob.sigma_m == 0.03


def test_a_bearing_replans_the_pass_detour_shorter_and_clear_of_the_obstacle() -> None:
    """The HIL scenario's strike (flight along +y, nose +y, the front-left rotor meets a bar left of the
    path): the seed's detour allows for anywhere in the rotor's quadrant; the bearing's goes straight away
    from where the blade met the bar, by the seed's d, then past it, and is still at least 30 % shorter."""
    from groundstation.core.reactions import bearing_obstacle

    fence = Geofence(lower=(-3, -3, 0), upper=(3, 6, 2.5))
    goal = np.array([0.5, 5.0, 1.0])
    x_c = np.array([0.5, 2.79, 1.0])
    hub_rule = ReactionPlanner(geofence=fence)
    first = hub_rule.trajectory(x_c, 3, 15.6, goal, yaw=math.pi / 2)
    planner = ReactionPlanner(geofence=fence)
    seen = planner.trajectory(x_c, 3, 15.6, goal, yaw=math.pi / 2)
    assert seen.obstacle is not None and seen.obstacle.sigma_m is None
    pos, sigma = bearing_obstacle(x_c, 3, math.radians(-30.0), math.radians(8.0), yaw=math.pi / 2)
    refined = planner.refine(seen.obstacle, pos, sigma, x_c, goal)
    assert refined.obstacle is seen.obstacle and np.allclose(seen.obstacle.position, pos)
    keep = planner.clearance_for(seen.obstacle)
    assert keep < planner.clearance_m
    # The back-off: straight away from where the blade met the bar, d further than the vehicle is from it.
    away = float(np.linalg.norm(x_c[:2] - pos[:2]))
    assert away + planner.d_trajectory_m > keep + 0.05
    assert np.linalg.norm(refined.waypoints[0][:2] - pos[:2]) == pytest.approx(away + planner.d_trajectory_m)
    back = (refined.waypoints[0][:2] - x_c[:2]) / planner.d_trajectory_m
    np.testing.assert_allclose(back, (x_c[:2] - pos[:2]) / away, atol=1e-9)
    assert _closest_approach_m(x_c, refined.waypoints, pos) >= keep - 1e-6
    np.testing.assert_allclose(refined.waypoints[-1], goal)
    straight = float(np.linalg.norm(goal[:2] - x_c[:2]))
    detour_hub = _path_m(x_c, first.waypoints) - straight
    detour_bearing = _path_m(x_c, refined.waypoints) - straight
    assert detour_bearing <= 0.7 * detour_hub, (detour_bearing, detour_hub)
    # Hovering there is no detour to plan again: the obstacle is only located.
    hovering = planner.refine(seen.obstacle, pos, sigma, x_c, None)
    assert hovering.waypoints == [] and hovering.reason == "located"


def test_a_strike_inside_the_clearance_of_a_located_obstacle_never_plans_nearer_to_it() -> None:
    """Recorded in a default HIL sim (session 10): the front-left rotor struck the heavy bar, its bearing
    located the bar and the detour backed away from it; 1 s later, still 0.44 m beside the bar (inside its
    clearance), Algorithm 4.1 flagged the rear-left rotor (the yaw correction slowing it). The fresh detour
    for that rotor led 0.29 m past the bar, which swung back into two more rotors. Swept over where the
    vehicle is, which rotor reports, its yaw and the bearing: no plan comes nearer the obstacle being left
    than the vehicle already is (before the fix 75 of these 324 did, one to 3 cm)."""
    from groundstation.core.reactions import bearing_obstacle

    goal = np.array([0.5, 5.0, 1.0])
    x_c = np.array([0.499, 2.758, 0.993])
    cases = 0
    for deg, yaw_then, dx, dy, prop in itertools.product(
        (-15.0, -30.0, -45.0), (1.07, math.pi / 2, 2.07, 2.44), (0.05, 0.1, 0.15), (0.0, 0.1, 0.2), (1, 2, 4)
    ):
        planner = ReactionPlanner(geofence=Geofence(lower=(-3, -3, 0), upper=(3, 6, 2.5)))
        seen = planner.trajectory(x_c, 3, 18.2355, goal, yaw=math.pi / 2)
        assert seen.obstacle is not None
        pos, sigma = bearing_obstacle(x_c, 3, math.radians(deg), math.radians(8.0), yaw=math.pi / 2)
        backing_off = planner.refine(seen.obstacle, pos, sigma, x_c, goal)
        x = np.array([x_c[0] + dx, x_c[1] + dy, 0.85])
        now_m = float(np.linalg.norm(x[:2] - pos[:2]))
        if now_m >= planner.clearance_for(seen.obstacle):
            continue
        cases += 1
        again = planner.trajectory(x, prop, 19.2555, goal, yaw=yaw_then, rest=backing_off.waypoints)
        np.testing.assert_allclose(again.waypoints[-1], goal)
        nearest = _closest_approach_m(x, again.waypoints, pos, first=True)
        assert nearest >= now_m - 0.02, (deg, yaw_then, dx, dy, prop, nearest, now_m)
    assert cases == 324
