"""PX4 preflight for a station that flies offboard: what the autopilot will do when the station, the
link or the pilot goes away, judged from its parameters and state (pure: facts in, findings out).

PX4's failsafe logic that the judgement follows (commander ``failsafe.cpp``, v1.14+): on offboard loss
(no setpoint for ``COM_OF_LOSS_T``) ``COM_OBL_RC_ACT`` picks the action; its first three values fall
back to a manual mode (Position, Altitude, Stabilized), and when there is no manual control either
that fallback is replaced by the RC-loss action ``NAV_RCL_ACT``. With PX4's defaults (``COM_OBL_RC_ACT``
0, ``NAV_RCL_ACT`` 2) a vehicle without a transmitter answers a dead station with Return, which climbs
to ``RTL_RETURN_ALT`` (30 m): through the ceiling of a flight arena. The emulated PX4 takes its
offboard-loss action from ``offboard_loss_action`` below, so both sides read the parameters one way.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from groundstation.core.esc import ESC_PARAMS

#: Parameters preflight reads, with their MAVLink type (True: INT32, False: REAL32) and PX4's default
#: (v1.14+: commander_params.yaml, rtl_params.yaml, multicopter position control).
PARAMS: dict[str, tuple[bool, float]] = {
    "COM_OF_LOSS_T": (False, 1.0),
    "COM_OBL_RC_ACT": (True, 0),
    "COM_RC_IN_MODE": (True, 3),
    "NAV_DLL_ACT": (True, 0),
    "NAV_RCL_ACT": (True, 2),
    "RTL_RETURN_ALT": (False, 30.0),
    "MPC_XY_VEL_MAX": (False, 12.0),
}

#: COM_OBL_RC_ACT values and the mode each leads to (0..2 fall back to manual control)
OFFBOARD_LOSS = {
    0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate", 7: "Disarm",
}  # fmt: skip
#: NAV_RCL_ACT values (manual-control loss) and NAV_DLL_ACT values (GCS link loss, 0 = no action)
RC_LOSS = {1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm", 7: "Hold"}
DATALINK_LOSS = {0: "none", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}
#: Modes that keep a drone in the air or bring it down under control, indoors
SAFE_ACTIONS = ("Hold", "Land")

#: Widest COM_OF_LOSS_T we accept [s]: PX4's default; the vehicle flies the last setpoint this long
#: after the station stops. The station streams at 20 Hz, so below 0.2 s a late packet is a failsafe.
MAX_OFFBOARD_LOSS_S = 1.0
MIN_OFFBOARD_LOSS_S = 0.2
#: A reaction (section 4.3) must reach its waypoint within this time at MPC_XY_VEL_MAX [s]
REACTION_TIME_S = 1.0
#: Least battery charge to start a mission [fraction]
MIN_BATTERY = 0.3
#: Newest position estimate must be at most this old [s]
MAX_POSITION_AGE_S = 1.0
#: The checks of the vehicle's own state, which a PX4 still booting, or a link just up and slow to bring
#: the first SYS_STATUS, reports not ready for a while and then passes without anyone doing anything
#: (a parameter, by contrast, stays wrong until it is set).
STATE_CHECKS = frozenset({"local position", "sensors", "armable", "position stream"})


@dataclass(frozen=True)
class VehicleFacts:
    """What the station could learn from the autopilot (None: not read or not reported)."""

    params: Mapping[str, float | None]
    local_position_ok: bool | None = None
    armable: bool | None = None
    sensors_ok: bool | None = None
    rc_available: bool = False
    battery_remaining: float | None = None  # 0..1
    position_age_s: float | None = None


@dataclass(frozen=True)
class Limits:
    """The station's own settings the autopilot's must agree with."""

    reaction_distance_m: float  # the longest reaction move (max of d_hover, d_trajectory)
    ceiling_m: float  # the geofence's top (ENU z)


@dataclass(frozen=True)
class Finding:
    name: str  # the parameter or state
    ok: bool
    line: str  # one line: what it is, what it means, what to set
    fix: tuple[str, float] | None = None  # the parameter and value ``--fix`` would set

    def __str__(self) -> str:
        return self.line


def offboard_loss_action(params: Mapping[str, float | None], rc_available: bool) -> str:
    """The mode PX4 ends in when the setpoints stop, per ``failsafe.cpp``'s fromOffboardLossActParam
    and its manual-control fallback."""
    obl = int(params.get("COM_OBL_RC_ACT") or 0)
    action = OFFBOARD_LOSS.get(obl, "Position")  # PX4's switch: unknown values take the default
    if action in ("Position", "Altitude", "Stabilized") and not rc_available:
        return RC_LOSS.get(int(_value(params, "NAV_RCL_ACT")), "Return")
    return action


def _value(params: Mapping[str, float | None], name: str) -> float:
    v = params.get(name)
    return PARAMS[name][1] if v is None else float(v)


def fmt_value(name: str, value: float) -> str:
    """A parameter's value as PX4 shows it (integers without a decimal point)."""
    return str(int(value)) if is_int_param(name) else f"{value:g}"


def is_int_param(name: str) -> bool:
    """INT32 on the wire (the param plugin has a getter and setter per type); REAL32 otherwise."""
    return name in ESC_PARAMS or PARAMS.get(name, (False, 0))[0]


def judge(facts: VehicleFacts, limits: Limits) -> list[Finding]:
    """Every check, passed or failed, in a fixed order."""
    p = facts.params
    out: list[Finding] = []
    missing = [n for n in PARAMS if p.get(n) is None]
    for name in missing:
        out.append(Finding(name, False, f"{name} could not be read: is this PX4 (firmware v1.14 or newer)?"))

    if p.get("COM_OF_LOSS_T") is not None:
        t = _value(p, "COM_OF_LOSS_T")
        ok = MIN_OFFBOARD_LOSS_S <= t <= MAX_OFFBOARD_LOSS_S
        out.append(
            Finding(
                "COM_OF_LOSS_T",
                ok,
                f"COM_OF_LOSS_T is {t:g} s"
                + (
                    ": offboard loss is noticed in time"
                    if ok
                    else (
                        f": after the station stops, the vehicle flies its last setpoint for {t:g} s"
                        if t > MAX_OFFBOARD_LOSS_S
                        else ": one late setpoint packet would already be a failsafe"
                    )
                    + f" — set COM_OF_LOSS_T {MAX_OFFBOARD_LOSS_S:g}"
                ),
                None if ok else ("COM_OF_LOSS_T", MAX_OFFBOARD_LOSS_S),
            )
        )

    if p.get("COM_OBL_RC_ACT") is not None and p.get("NAV_RCL_ACT") is not None:
        action = offboard_loss_action(p, facts.rc_available)
        obl = int(_value(p, "COM_OBL_RC_ACT"))
        ret_alt = _value(p, "RTL_RETURN_ALT")
        via = (
            ""
            if OFFBOARD_LOSS.get(obl) == action
            else f" (COM_OBL_RC_ACT {obl} needs a pilot; without RC: NAV_RCL_ACT)"
        )
        ok = (
            action in SAFE_ACTIONS
            or (action == "Return" and ret_alt <= limits.ceiling_m)
            or (action == "Position" and facts.rc_available)
        )
        why = {
            "Return": f"Return climbs to RTL_RETURN_ALT {ret_alt:g} m, above the {limits.ceiling_m:g} m ceiling",
            "Terminate": "Terminate cuts the motors in the air",
            "Disarm": "Disarm cuts the motors in the air",
        }.get(action, f"{action} does not hold the vehicle in place")
        out.append(
            Finding(
                "COM_OBL_RC_ACT",
                ok,
                f"offboard loss ends in {action}{via}"
                + (" (the safety pilot takes over)" if ok and action == "Position" else "")
                + ("" if ok else f": {why} — set COM_OBL_RC_ACT 5 (Hold)"),
                None if ok else ("COM_OBL_RC_ACT", 5),
            )
        )

    if p.get("COM_RC_IN_MODE") is not None:
        mode = int(_value(p, "COM_RC_IN_MODE"))
        ok = not (mode == 0 and not facts.rc_available)
        out.append(
            Finding(
                "COM_RC_IN_MODE",
                ok,
                f"COM_RC_IN_MODE is {mode}"
                + (
                    ""
                    if ok
                    else ": PX4 takes sticks from RC only and sees no transmitter, so it refuses to arm — switch "
                    "the transmitter on, or set COM_RC_IN_MODE 4 to fly from the station alone"
                ),
                None if ok else ("COM_RC_IN_MODE", 4),
            )
        )

    if p.get("NAV_DLL_ACT") is not None:
        dll = int(_value(p, "NAV_DLL_ACT"))
        action = DATALINK_LOSS.get(dll, f"unknown ({dll})")
        ret_alt = _value(p, "RTL_RETURN_ALT")
        ok = action in ("none", *SAFE_ACTIONS) or (action == "Return" and ret_alt <= limits.ceiling_m)
        out.append(
            Finding(
                "NAV_DLL_ACT",
                ok,
                f"ground-station link loss ends in {action} (NAV_DLL_ACT {dll})"
                + (
                    ""
                    if ok
                    else (
                        f": Return climbs to RTL_RETURN_ALT {ret_alt:g} m, above the {limits.ceiling_m:g} m ceiling"
                        if action == "Return"
                        else f": {action} does not keep the vehicle under control"
                    )
                    + " — set NAV_DLL_ACT 1 (Hold)"
                ),
                None if ok else ("NAV_DLL_ACT", 1),
            )
        )

    if p.get("MPC_XY_VEL_MAX") is not None:
        v = _value(p, "MPC_XY_VEL_MAX")
        need = limits.reaction_distance_m / REACTION_TIME_S
        ok = v >= need
        out.append(
            Finding(
                "MPC_XY_VEL_MAX",
                ok,
                f"MPC_XY_VEL_MAX is {v:g} m/s"
                + (
                    ""
                    if ok
                    else f": a {limits.reaction_distance_m:g} m reaction would take "
                    f"{limits.reaction_distance_m / v:.1f} s — set MPC_XY_VEL_MAX {max(need, 1.0):g} or more"
                ),
                None if ok else ("MPC_XY_VEL_MAX", max(need, 1.0)),
            )
        )

    for name, value, what, fix in (
        ("local position", facts.local_position_ok, "PX4's local position estimate", "check the position source "
         "(motion capture, EKF2_EV_CTRL / EKF2_HGT_REF) and wait for the estimator to converge"),
        ("sensors", facts.sensors_ok, "gyro/accelerometer/magnetometer calibration", "calibrate the sensors in "
         "QGroundControl (Vehicle Setup > Sensors)"),
        ("armable", facts.armable, "PX4's arming checks", "read PX4's preflight messages (`commander check` in "
         "the MAVLink shell, or QGroundControl's arming check report)"),
    ):  # fmt: skip
        if value is None:
            out.append(Finding(name, False, f"{name}: the autopilot did not report {what} — {fix}"))
        else:
            out.append(Finding(name, bool(value), f"{name}: " + ("ok" if value else f"{what} not ready — {fix}")))

    if facts.position_age_s is None or facts.position_age_s > MAX_POSITION_AGE_S:
        age = "never" if facts.position_age_s is None else f"{facts.position_age_s:.1f} s ago"
        out.append(
            Finding(
                "position stream",
                False,
                f"position stream: last local position {age} — PX4 must stream LOCAL_POSITION_NED "
                "(a position source and `mavlink stream -r 30 -s LOCAL_POSITION_NED` on this link)",
            )
        )
    else:
        out.append(Finding("position stream", True, f"position stream: {facts.position_age_s:.2f} s old"))

    if facts.battery_remaining is None:
        out.append(Finding("battery", True, "battery: not reported (no charge check)"))
    else:
        ok = facts.battery_remaining >= MIN_BATTERY
        out.append(
            Finding(
                "battery",
                ok,
                f"battery: {facts.battery_remaining:.0%}"
                + ("" if ok else f" — charge or swap it (at least {MIN_BATTERY:.0%} to start a mission)"),
            )
        )
    return out


def settling(findings: list[Finding]) -> bool:
    """Worth asking again shortly: something failed, and only checks the vehicle settles by itself."""
    failed = [f for f in findings if not f.ok]
    return bool(failed) and all(f.name in STATE_CHECKS for f in failed)
