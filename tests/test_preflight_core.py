"""The preflight judgement: PX4's offboard-loss logic read from its parameters, each failure one line that
names the parameter and the value to set."""

from __future__ import annotations

from groundstation.core.preflight import (
    PARAMS,
    STATE_CHECKS,
    Finding,
    Limits,
    VehicleFacts,
    judge,
    offboard_loss_action,
    settling,
)

ARENA = Limits(reaction_distance_m=0.6, ceiling_m=2.2)
PX4_DEFAULTS = {name: default for name, (_, default) in PARAMS.items()}
READY = {**PX4_DEFAULTS, "COM_OBL_RC_ACT": 5, "MPC_XY_VEL_MAX": 2.0}


def facts(params: dict[str, float | None], **kw: object) -> VehicleFacts:
    state = {"local_position_ok": True, "armable": True, "sensors_ok": True, "position_age_s": 0.05}
    return VehicleFacts(params=params, **{**state, **kw})  # type: ignore[arg-type]


def failed(findings: list) -> dict[str, str]:  # type: ignore[type-arg]
    return {f.name: f.line for f in findings if not f.ok}


def test_a_configured_arena_vehicle_passes_every_check() -> None:
    assert failed(judge(facts(READY, battery_remaining=0.9), ARENA)) == {}


def test_px4_defaults_without_a_transmitter_return_through_the_ceiling() -> None:
    # failsafe.cpp: COM_OBL_RC_ACT 0 falls back to Position mode; with no manual control PX4 takes
    # NAV_RCL_ACT (2, Return), which climbs to RTL_RETURN_ALT.
    assert offboard_loss_action(PX4_DEFAULTS, rc_available=False) == "Return"
    assert offboard_loss_action(PX4_DEFAULTS, rc_available=True) == "Position"
    bad = failed(judge(facts(PX4_DEFAULTS), ARENA))
    assert set(bad) == {"COM_OBL_RC_ACT"}
    assert "Return climbs to RTL_RETURN_ALT 30 m" in bad["COM_OBL_RC_ACT"]
    assert "set COM_OBL_RC_ACT 5" in bad["COM_OBL_RC_ACT"]
    # with a safety pilot on the sticks the same parameters are fine
    assert failed(judge(facts(PX4_DEFAULTS, rc_available=True), ARENA)) == {}


def test_an_offboard_loss_timeout_of_a_minute_fails_and_is_named() -> None:
    findings = judge(facts({**READY, "COM_OF_LOSS_T": 60.0}), ARENA)
    bad = failed(findings)
    assert set(bad) == {"COM_OF_LOSS_T"}
    assert "flies its last setpoint for 60 s" in bad["COM_OF_LOSS_T"] and "set COM_OF_LOSS_T 1" in bad["COM_OF_LOSS_T"]
    assert next(f.fix for f in findings if f.name == "COM_OF_LOSS_T") == ("COM_OF_LOSS_T", 1.0)


def test_each_dangerous_setting_is_named_with_its_fix() -> None:
    cases = {
        "COM_OBL_RC_ACT": ({"COM_OBL_RC_ACT": 6}, "Terminate"),
        "NAV_DLL_ACT": ({"NAV_DLL_ACT": 2}, "set NAV_DLL_ACT 1"),
        "MPC_XY_VEL_MAX": ({"MPC_XY_VEL_MAX": 0.3}, "would take 2.0 s"),
        "COM_RC_IN_MODE": ({"COM_RC_IN_MODE": 0}, "set COM_RC_IN_MODE 4"),
    }
    for name, (change, text) in cases.items():
        bad = failed(judge(facts({**READY, **change}), ARENA))
        assert set(bad) == {name} and text in bad[name], (name, bad)
    # Return is fine when it stays under the ceiling
    low = {**READY, "COM_OBL_RC_ACT": 3, "RTL_RETURN_ALT": 2.0}
    assert failed(judge(facts(low), ARENA)) == {}


def test_state_checks_and_unreadable_parameters() -> None:
    bad = failed(
        judge(
            facts({**READY, "NAV_RCL_ACT": None}, local_position_ok=False, battery_remaining=0.1, position_age_s=None),
            ARENA,
        )
    )
    assert {"NAV_RCL_ACT", "local position", "battery", "position stream"} <= set(bad)
    assert "could not be read" in bad["NAV_RCL_ACT"] and "charge or swap" in bad["battery"]
    # nothing said about the offboard action it could not work out
    assert "COM_OBL_RC_ACT" not in bad


def test_only_the_vehicle_state_is_worth_waiting_for() -> None:
    """A PX4 still booting passes its state checks by itself; a wrong parameter stays wrong."""
    state = Finding("armable", False, "armable: not ready")
    param = Finding("COM_OF_LOSS_T", False, "COM_OF_LOSS_T: too long")
    ok = Finding("sensors", True, "sensors: ok")
    assert settling([state, ok])
    assert not settling([state, param])
    assert not settling([ok])
    # the names are the judgement's own: a vehicle reporting nothing fails exactly these, and only waits
    silent = judge(facts(READY, local_position_ok=None, armable=None, sensors_ok=None, position_age_s=None), ARENA)
    assert set(failed(silent)) == STATE_CHECKS
    assert settling(silent)
