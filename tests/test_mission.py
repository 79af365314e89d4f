"""The mission sequencer, pure: typed steps, the one owner of the setpoint, reactions inserted at once."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from groundstation.core.errors import ConfigError
from groundstation.core.mission import (
    Circle,
    Goto,
    Hover,
    Land,
    MissionSequencer,
    Takeoff,
    VehicleView,
    parse_mission,
    parse_step,
    step_table,
)
from groundstation.core.reactions import ReactionPlanner, hover_reaction


def view(t: float, x: float = 0.0, y: float = 0.0, z: float = 0.0, mode: str = "OFFBOARD", ground: bool = False):  # type: ignore[no-untyped-def]
    return VehicleView(t, np.array([x, y, z]), 0.0, mode, ground)


def airborne(steps: list, t: float = 0.0) -> MissionSequencer:  # type: ignore[type-arg]
    """A sequencer past its takeoff: armed, climbed to 1 m, offboard started."""
    seq = MissionSequencer([Takeoff(1.0), *steps], ReactionPlanner())
    out = seq.start(view(t, mode="HOLD", ground=True))
    assert [c.name for c in out.commands] == ["arm", "takeoff"]
    assert seq.commands_done(view(t, mode="TAKEOFF")).commands == []
    out = seq.tick(view(t + 2.0, z=0.95, mode="TAKEOFF"))
    assert [c.name for c in out.commands] == ["start_offboard"]
    assert out.setpoint is not None and out.setpoint.position_enu[2] == 1.0  # the takeoff's target, not 0.95
    seq.commands_done(view(t + 2.0, z=0.95))
    return seq


def test_parse_mission_types_every_step_and_names_the_bad_one() -> None:
    steps = parse_mission(
        [
            {"do": "takeoff", "altitude_m": 1.5},
            {"do": "hover", "seconds": 2},
            {"do": "goto", "position": [0.5, 5.0, 1.0]},
            {"do": "circle", "center": [0, 0, 1], "radius_m": 0.8, "speed_mps": 0.5, "laps": 2},
            {"do": "land"},
        ]
    )
    assert steps == [Takeoff(1.5), Hover(2.0), Goto((0.5, 5.0, 1.0)), Circle((0.0, 0.0, 1.0), 0.8, 0.5, 2.0), Land()]
    for bad, words in (
        ({"do": "fly"}, "mission[0].do"),
        ({"do": "goto"}, "needs position"),
        ({"do": "goto", "position": [0, 0]}, "three numbers"),
        ({"do": "hover", "seconds": -1}, "> 0"),
        ({"do": "hover", "seconds": math.nan}, "finite"),
        ({"do": "takeoff", "altitude": 1.0}, "unknown keys"),
    ):
        with pytest.raises(ConfigError, match=re.escape(words)):
            parse_mission([bad])


@given(
    st.one_of(
        st.builds(Takeoff, st.floats(0.1, 50.0)),
        st.builds(Hover, st.floats(0.01, 1e4)),
        st.builds(Goto, st.tuples(*[st.floats(-1e3, 1e3)] * 3)),
        st.builds(Circle, st.tuples(*[st.floats(-1e3, 1e3)] * 3), *[st.floats(0.01, 100.0)] * 3),
        st.just(Land()),
    )
)
def test_a_step_written_as_a_table_reads_back_the_same(step) -> None:  # type: ignore[no-untyped-def]
    assert parse_step(step_table(step)) == step


def test_hover_then_goto_then_land_in_order_with_the_setpoint_at_each_goal() -> None:
    seq = airborne([Hover(3.0), Goto((0.0, 2.0, 1.0)), Land()])
    assert seq.state == "hover"
    assert seq.tick(view(4.0, z=1.0)).setpoint is None  # hovering: nothing changes
    out = seq.tick(view(5.1, z=1.0))
    assert seq.state == "goto" and out.setpoint is not None
    assert np.allclose(out.setpoint.position_enu, [0.0, 2.0, 1.0])
    assert seq.tick(view(6.0, y=1.0, z=1.0)).commands == []  # on the way
    out = seq.tick(view(7.0, y=1.97, z=1.0))
    assert seq.state == "land" and [c.name for c in out.commands] == ["land"]
    assert seq.reached == [("goto", [0.0, 2.0, 1.0])]
    seq.commands_done(view(7.0, y=2.0, z=1.0, mode="LAND"))
    seq.tick(view(9.0, y=2.0, z=0.0, mode="LAND", ground=True))
    assert seq.state == "done" and not seq.flying


def test_a_collision_in_hover_becomes_the_setpoint_in_the_same_call() -> None:
    seq = airborne([Hover(10.0)])
    out = seq.on_collision(3.0, 3, view(3.0, z=1.0))
    assert out.reaction is not None and out.reaction[0] == "hover"
    assert out.setpoint is not None
    assert np.allclose(out.setpoint.position_enu, hover_reaction([0.0, 0.0, 1.0], 3))
    assert seq.setpoint is out.setpoint  # the sequencer owns it


def test_a_collision_during_a_goto_detours_and_still_ends_at_the_goal() -> None:
    seq = airborne([Goto((0.0, 1.5, 1.0))])
    out = seq.on_collision(3.0, 2, view(3.0, y=0.3, z=1.0))  # propeller 2 faces +y: the obstacle is ahead
    assert out.reaction is not None and out.reaction[0] == "trajectory" and not out.reaction[1].hold
    assert len(seq.waypoints) > 1 and np.allclose(seq.waypoints[-1], [0.0, 1.5, 1.0])
    assert out.setpoint is not None and np.allclose(out.setpoint.position_enu, seq.waypoints[0])


def test_a_bearing_after_a_goto_detection_replans_the_detour_round_the_located_obstacle() -> None:
    """The bearing comes a few frames after its detection: the sequencer locates the obstacle from the pose
    at the detection and flies a new detour at once; the wing an already located obstacle points at wins
    over the estimator's; an ambiguous first bearing keeps the hub rule."""
    seq = airborne([Goto((0.0, 1.5, 1.0))])
    seq.on_collision(3.0, 2, view(3.0, y=0.3, z=1.0))  # propeller 2 faces +y at yaw 0: ahead
    first = [w.copy() for w in seq.waypoints]
    ob = seq.reactions[-1][3].obstacle
    assert ob is not None and ob.sigma_m is None
    # Ambiguous, and nothing located yet: the hub rule's detour stays.
    out = seq.on_bearing(3.0, 2, (math.radians(-135.0), math.radians(45.0)), 0.1, True, view(3.004, y=0.3, z=1.0))
    assert out.setpoint is None and "ambiguous" in out.notices[0]
    assert all(np.allclose(a, b) for a, b in zip(seq.waypoints, first, strict=True)) and ob.sigma_m is None
    # Sure: the obstacle is on the blade's bearing, the detour planned again from here.
    out = seq.on_bearing(3.0, 2, (math.radians(-135.0), math.radians(45.0)), 0.1, False, view(3.004, y=0.3, z=1.0))
    assert out.reaction is not None and out.reaction[0] == "bearing" and out.setpoint is not None
    assert ob.sigma_m is not None and np.allclose(out.setpoint.position_enu, seq.waypoints[0])
    assert np.allclose(seq.waypoints[-1], [0.0, 1.5, 1.0])
    # A bearing for no reaction of this sequencer changes nothing.
    assert seq.on_bearing(9.0, 1, (0.0, math.pi), 0.1, False, view(9.0)).setpoint is None

    # map_rule "hub": bearings are ignored, the hub rule's detour stays.
    from groundstation.config import Config

    hub_only = MissionSequencer([Takeoff(1.0), Goto((0.0, 1.5, 1.0))], Config(map_rule="hub").planner())
    hub_only.start(view(0.0, mode="HOLD", ground=True))
    hub_only.commands_done(view(0.0, mode="TAKEOFF"))
    hub_only.tick(view(2.0, z=0.95, mode="TAKEOFF"))
    hub_only.commands_done(view(2.0, z=0.95))
    hub_only.on_collision(3.0, 2, view(3.0, y=0.3, z=1.0))
    before = [w.copy() for w in hub_only.waypoints]
    out = hub_only.on_bearing(3.0, 2, (math.radians(-135.0), math.radians(45.0)), 0.1, False, view(3.004, y=0.3, z=1.0))
    assert out.setpoint is None and all(np.allclose(a, b) for a, b in zip(hub_only.waypoints, before, strict=True))

    # Hovering: a bearing only locates. A second strike on that obstacle, its bearing given with the wrong
    # wing first (an obstacle between two rotors, where the arm's outward half is the wrong prior): the
    # located obstacle decides.
    seq = airborne([Hover(10.0)])
    seq.on_collision(3.0, 3, view(3.0, z=1.0))
    out = seq.on_bearing(3.0, 3, (math.radians(-60.0), math.radians(120.0)), 0.1, False, view(3.004, z=1.0))
    assert out.setpoint is None and "located" in out.notices[0]
    ob = seq.reactions[-1][3].obstacle
    located = ob.position.copy()
    seq.on_collision(4.0, 3, view(4.0, x=0.02, z=1.0))
    assert seq.reactions[-1][3].obstacle is ob
    seq.on_bearing(4.0, 3, (math.radians(120.0), math.radians(-60.0)), 0.1, False, view(4.004, x=0.02, z=1.0))
    assert np.linalg.norm(ob.position[:2] - located[:2]) < 0.06  # not the other wing, 16 cm away


def test_a_reaction_outside_the_geofence_holds_instead() -> None:
    seq = airborne([Hover(10.0)])
    # At the default fence's +x edge (2.85 m), struck on propeller 4: x_r is 0.5 m further out.
    out = seq.on_collision(3.0, 4, view(3.0, x=2.8, z=1.0))
    assert out.reaction is not None and out.reaction[1].hold and "geofence" in out.reaction[1].reason
    assert [c.name for c in out.commands] == ["hold"] and out.setpoint is None


def test_a_collision_while_taking_off_gets_no_reaction() -> None:
    seq = MissionSequencer([Takeoff(1.0), Hover(5.0)])
    seq.start(view(0.0, mode="HOLD", ground=True))
    out = seq.on_collision(0.5, 1, view(0.5, z=0.3, mode="TAKEOFF"))
    assert out.reaction is None and out.setpoint is None and "no reaction" in out.notices[0]


def test_abort_holds_and_no_later_step_runs() -> None:
    seq = airborne([Hover(2.0), Goto((0.0, 2.0, 1.0))])
    out = seq.abort("operator")
    assert [c.name for c in out.commands] == ["hold"] and seq.state == "aborted"
    for t in (5.0, 10.0, 20.0):
        assert seq.tick(view(t, z=1.0)).setpoint is None
    assert seq.state == "aborted" and seq.setpoint is not None and seq.setpoint.position_enu[1] == 0.0


def test_a_second_start_while_flying_is_refused() -> None:
    seq = airborne([Hover(5.0)])
    with pytest.raises(RuntimeError, match="already flying"):
        seq.start(view(3.0, z=1.0))
    with pytest.raises(RuntimeError, match="abort it"):
        seq.replace_steps([Goto((1.0, 1.0, 1.0))])


def test_a_refused_arm_is_tried_again_seconds_later_then_fails_the_mission() -> None:
    """PX4's arming checks take seconds to change their answer: each try waits TAKEOFF_RETRY_S."""
    from groundstation.core.mission import TAKEOFF_RETRY_S

    seq = MissionSequencer([Takeoff(1.0), Hover(5.0)])
    out = seq.start(view(0.0, mode="HOLD", ground=True))
    t = 0.0
    for attempt in (2, 3):
        refused = out.commands[0]
        out = seq.command_failed(refused, "DENIED", view(t, mode="HOLD", ground=True))
        assert out.commands == [] and f"({attempt}/3)" in out.notices[0]
        assert seq.tick(view(t + TAKEOFF_RETRY_S - 0.1, mode="HOLD", ground=True)).commands == []
        t += TAKEOFF_RETRY_S
        out = seq.tick(view(t, mode="HOLD", ground=True))
        assert [c.name for c in out.commands] == ["arm", "takeoff"]
    out = seq.command_failed(out.commands[0], "DENIED", view(t, mode="HOLD", ground=True))
    assert out.failed is not None and "failed 3 times" in out.failed and seq.state == "failed"


def test_a_takeoff_that_ends_on_the_ground_is_commanded_again() -> None:
    from groundstation.core.mission import TAKEOFF_RETRY_S

    seq = MissionSequencer([Takeoff(1.0)])
    seq.start(view(0.0, mode="HOLD", ground=True))
    seq.commands_done(view(0.0, mode="TAKEOFF"))
    assert seq.tick(view(1.0, z=0.0, mode="TAKEOFF")).commands == []
    out = seq.tick(view(2.5, z=0.0, mode="HOLD"))  # PX4 dropped to Hold on the ground
    assert out.commands == [] and "trying again" in out.notices[0]
    out = seq.tick(view(2.5 + TAKEOFF_RETRY_S, z=0.0, mode="HOLD"))
    assert [c.name for c in out.commands] == ["arm", "takeoff"]


def test_a_circle_streams_setpoints_with_velocity_feed_forward_and_ends_after_its_laps() -> None:
    seq = airborne([Circle((0.0, 0.0, 1.0), radius_m=1.0, speed_mps=1.0, laps=1.0)])
    positions = []
    t = 2.0
    while seq.flying:
        t += 0.05
        out = seq.tick(view(t, z=1.0))
        if out.setpoint is not None:
            positions.append(out.setpoint.position_enu)
            assert out.setpoint.velocity_enu is not None
            assert np.linalg.norm(out.setpoint.velocity_enu) == pytest.approx(1.0)
    assert np.allclose([np.linalg.norm(p[:2]) for p in positions], 1.0)
    assert t - 2.0 == pytest.approx(2 * math.pi, abs=0.1)


def test_a_mission_file_is_held_to_the_same_geofence_as_rest_and_the_planner() -> None:
    from groundstation.core.mission import fence_violations, parse_mission
    from groundstation.core.reactions import Geofence

    fence = Geofence()  # the seed's arena: 5.7 x 4.0 x 2.2 m, 0.3 m minimum altitude
    good = parse_mission([{"do": "takeoff", "altitude_m": 1.0}, {"do": "goto", "position": [1, 1, 1]}])
    assert fence_violations(good, fence) == []
    bad = parse_mission(
        [
            {"do": "takeoff", "altitude_m": 5.0},
            {"do": "goto", "position": [9, 0, 1]},
            {"do": "goto", "position": [0, 0, 0.1]},
            {"do": "circle", "center": [2.5, 0, 1], "radius_m": 1.0},
        ]
    )
    lines = fence_violations(bad, fence)
    assert [line.split(":")[0] for line in lines] == ["step 1", "step 2", "step 3", "step 4"]
    assert "minimum altitude" in lines[2] and "outside the geofence" in lines[1]


def test_a_service_restarted_in_flight_skips_the_takeoff_and_goes_on_from_where_the_vehicle_is() -> None:
    """After a crash or kill -9 the next service finds the vehicle hovering (PX4 held it): arming again
    would be refused, so the takeoff step is skipped and the mission goes on in offboard from there."""
    seq = MissionSequencer([Takeoff(1.0), Hover(5.0), Land()], ReactionPlanner())
    out = seq.start(view(0.0, x=0.2, z=0.98, mode="HOLD"))
    assert "arm" not in [c.name for c in out.commands] and "takeoff" not in [c.name for c in out.commands]
    assert out.notices[0] == "already airborne at 0.98 m: takeoff step 1 skipped"
    assert seq.state == "hover" and out.setpoint is not None
    assert out.setpoint.position_enu.tolist() == [0.2, 0.0, 0.98]  # holds where it is
    # On the ground the takeoff is flown as ever.
    fresh = MissionSequencer([Takeoff(1.0), Hover(5.0)], ReactionPlanner())
    assert [c.name for c in fresh.start(view(0.0, mode="HOLD", ground=True)).commands] == ["arm", "takeoff"]


def test_a_start_after_a_hold_in_the_air_resumes_the_step_it_stopped() -> None:
    seq = airborne([Hover(5.0), Goto((0.0, 2.0, 1.0)), Hover(1.0)])
    seq.tick(view(8.0, z=1.0))  # the hover's 5 s are up: the goto flies
    assert seq.state == "goto" and seq.resumes_at() is None
    seq.abort("REST hold")
    assert seq.resumes_at() == 3
    out = seq.start(view(9.0, y=0.7, z=1.0, mode="HOLD"))
    assert seq.state == "goto" and seq.index == 2
    assert [c.name for c in out.commands] == ["start_offboard"]  # Hold is not offboard: switch back to it
    assert out.setpoint is not None and list(out.setpoint.position_enu) == [0.0, 2.0, 1.0]


def test_a_start_on_the_ground_after_an_abort_flies_from_the_first_step() -> None:
    seq = airborne([Hover(5.0)])
    seq.abort("REST land")
    out = seq.start(view(20.0, mode="LAND", ground=True))
    assert seq.state == "takeoff" and [c.name for c in out.commands] == ["arm", "takeoff"]


def test_a_new_mission_after_one_that_ended_in_offboard_switches_offboard_again() -> None:
    """goto, then a takeoff in the air (PX4: Takeoff -> Hold), then start: the sequencer last flew
    offboard, but the vehicle is in Hold now, so the start must ask for offboard again."""
    seq = airborne([Goto((0.0, 0.5, 1.0))])
    seq.tick(view(3.0, y=0.5, z=1.0))
    assert seq.state == "done" and seq.offboard
    seq.replace_steps([Goto((0.0, 0.0, 1.2))])
    out = seq.start(view(10.0, y=0.5, z=1.4, mode="HOLD"))
    assert [c.name for c in out.commands] == ["start_offboard"]
