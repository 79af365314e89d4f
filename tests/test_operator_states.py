"""The operator's state machine, pure: what the vehicle can be asked in each state, and refusals that
say what to send first."""

from __future__ import annotations

import pytest

from groundstation.core.mission import OPERATOR_COMMANDS
from groundstation.core.operator import OperatorView, next_steps, refusal


def v(**changes: object) -> OperatorView:
    base: dict[str, object] = {
        "connected": True, "armed": False, "landed": "ON_GROUND", "mode": "HOLD",
        "mission_state": "idle", "mission_flying": False, "hands_off": None,
    }  # fmt: skip
    base.update(changes)
    return OperatorView(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("view", "state", "can"),
    [
        (v(connected=False), "no_vehicle", ()),
        (v(), "landed_disarmed", ("arm", "start")),
        (v(mode="LAND", mission_state="aborted"), "landed_disarmed", ("arm", "start")),
        (v(armed=True), "landed_armed", ("takeoff", "start", "disarm", "kill")),
        (v(armed=True, landed="IN_AIR", mode="OFFBOARD", mission_state="goto", mission_flying=True),
         "flying_mission", ("hold", "goto", "land", "rtl", "abort", "kill")),
        (v(armed=True, landed="IN_AIR", mode="HOLD", mission_state="aborted"), "in_air",
         ("start", "goto", "takeoff", "hold", "land", "rtl", "kill")),
        (v(armed=True, landed="IN_AIR", mode="LAND", mission_state="aborted"), "descending",
         ("hold", "goto", "land", "rtl", "kill")),
        (v(armed=True, landed="IN_AIR", mode="POSCTL", hands_off="the RC switch"), "taken_over",
         ("start", "hold", "land", "rtl", "kill", "disarm")),
    ],
)  # fmt: skip
def test_each_state_names_what_can_be_asked(view: OperatorView, state: str, can: tuple[str, ...]) -> None:
    steps = next_steps(view)
    assert (steps.state, steps.can) == (state, can)
    assert set(can) <= set(OPERATOR_COMMANDS) and steps.says


def test_after_a_landing_in_land_mode_the_hint_is_arm_then_takeoff() -> None:
    says = next_steps(v(mode="LAND")).says
    assert "arm" in says and "then takeoff" in says and "LAND" in says


@pytest.mark.parametrize(
    ("command", "view", "words"),
    [
        ("takeoff", v(), "arm first, then takeoff"),
        ("takeoff", v(armed=True, landed="IN_AIR", mission_flying=True, mission_state="hover"), "hold or abort"),
        ("goto", v(), "takeoff first"),
        ("disarm", v(armed=True, landed="IN_AIR"), "land first"),
        ("start", v(armed=True, landed="IN_AIR", mission_flying=True, mission_state="goto"), "already flying"),
        ("arm", v(connected=False), "heartbeat"),
    ],
)
def test_a_refusal_says_what_to_send_first(command: str, view: OperatorView, words: str) -> None:
    why = refusal(command, view)
    assert why is not None and words in why


@pytest.mark.parametrize("command", ["hold", "land", "rtl", "kill", "abort"])
def test_the_safety_commands_are_never_refused(command: str) -> None:
    for view in (v(), v(connected=False), v(armed=True, landed="IN_AIR", hands_off="pilot")):
        assert refusal(command, view) is None


def test_what_each_state_offers_is_not_refused_there() -> None:
    for view in (v(), v(mode="LAND"), v(armed=True), v(armed=True, landed="IN_AIR", mission_state="done")):
        for command in next_steps(view).can:
            assert refusal(command, view) is None, (command, view)
