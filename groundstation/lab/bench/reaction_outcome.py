"""The reaction bench's outcome: what one trial records, the definitions it is scored by, and its table."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from groundstation.core.reactions import WAYPOINT_ACCEPTANCE_M
from groundstation.lab.bench.detection import AutopilotLink, Variant

ACCEPT_RADIUS_M = WAYPOINT_ACCEPTANCE_M  # the HIL service's [m]


#: After the reaction starts, a strike later than this counts as touching the obstacle again [s]
#: (the first contact episode is over by then: ``emulators.scenario.collisions`` merges at 0.5 s).
REPEAT_AFTER_S = 0.5


#: The struck vehicle's attitude and height are followed for this long after its first strike [s].
AFTER_STRIKE_S = 2.0


#: Section 4.3.2.2, the Tombo drone struck in flight: it turned at most 5 deg in yaw, tilted 22 deg and
#: lost 0.11 m of height (the figures printed beside ours).
SEED_STRIKE = {"yaw_deg": 5.0, "tilt_deg": 22.0, "height_loss_m": 0.11}


@dataclass
class ReactionResult:
    kind: str  # hover | pass
    seed: int
    detector: str
    rate_hz: int
    impact_s: float | None  # first collision, flight time
    propeller: int | None  # struck first
    detected: bool  # on the right propeller within the match window
    latency_ms: float | None
    detected_propeller: int | None  # the first detection's, right or wrong
    reached: bool  # hover: x_r; pass: the mission's target
    time_to_reach_s: float | None  # from the impact
    repeat_contacts: int  # hover: strikes after the reaction; pass: contact episodes after a detected one
    crashed: bool
    #: within AFTER_STRIKE_S of the first strike: largest yaw change, height lost, largest roll or pitch
    yaw_dev_deg: float | None = None
    height_loss_m: float | None = None
    tilt_deg: float | None = None
    #: the struck rotor's speed in 20 ms windows from the first strike, over its speed before it
    struck_speed_ratios: tuple[float, ...] | None = None
    #: where the map puts a struck obstacle: "hub" (the struck rotor's hub, fixed clearance) or "bearing"
    map_rule: str = "hub"
    #: pass: the bar's kind (``world.BAR_KINDS``) and how far its axis passes left of the path [m]; the struck
    #: front-left hub passes 0.165 m left of it and its disc reaches 0.279 m
    bar: str = ""
    bar_offset_m: float | None = None
    #: pass: path flown from the first strike to the target beyond the straight line [m] (reached only)
    detour_m: float | None = None
    bearings: int = 0  # obstacle bearings the pipeline produced
    bearing_error_deg: float | None = None  # the first one's, against the impact it timed
    commands_fed: int = 0  # autopilot motor commands the detector took (0: it does not read them)


def table(results: list[ReactionResult], wall_s: float | None = None, variant: Variant | None = None) -> str:
    head = f"Reaction outcome, {results[0].rate_hz} Hz encoders" if results else "Reaction outcome"
    head += f", {len(results)} trials in {wall_s:.0f} s" if wall_s is not None else ""
    rules = sorted({r.map_rule for r in results if r.kind == "pass"})
    head += f"; pass flights map a strike by the {' and '.join(rules)} rule" if rules else ""
    bars = sorted({r.bar for r in results if r.kind == "pass"})
    head += f" and meet the {' and '.join(bars)} bar" if bars else ""
    if variant is not None and variant != Variant():
        head += f"; vehicle variant: {variant.describe()}"
    elif any(r.detector == "ours" for r in results):
        head += f"; ours is fed the motor commands at {AutopilotLink().describe()}"
    lines = [
        head,
        f"{'flight':<6} {'detector':<9} {'struck':>6} {'detected':>9} {'latency p50':>12} {'reached':>8} "
        f"{'time to it p50 / p90 [s]':>25} {'repeat contact':>15} {'crashed':>8}",
    ]
    for kind in dict.fromkeys(r.kind for r in results):
        for det in dict.fromkeys(r.detector for r in results):
            mine = [r for r in results if r.kind == kind and r.detector == det and r.impact_s is not None]
            if not mine:
                continue
            n = len(mine)
            lat = [r.latency_ms for r in mine if r.latency_ms is not None]
            tx = [r.time_to_reach_s for r in mine if r.time_to_reach_s is not None]
            p50 = f"{np.percentile(lat, 50):.1f} ms" if lat else "-"
            txs = f"{np.percentile(tx, 50):.2f} / {np.percentile(tx, 90):.2f}" if tx else "-"
            lines.append(
                f"{kind:<6} {det:<9} {n:6d} {sum(r.detected for r in mine):5d}/{n:<3d} {p50:>12} "
                f"{sum(r.reached for r in mine):4d}/{n:<3d} {txs:>25} "
                f"{sum(r.repeat_contacts > 0 for r in mine):11d}/{n:<3d} {sum(r.crashed for r in mine):8d}"
            )
    lines.append(
        f"After the first strike ({AFTER_STRIKE_S:.0f} s): p50 / p90 / max   [section 4.3.2.2, Tombo struck in flight: "
        f"yaw {SEED_STRIKE['yaw_deg']:.0f} deg, tilt {SEED_STRIKE['tilt_deg']:.0f} deg, "
        f"height lost {SEED_STRIKE['height_loss_m']} m]"
    )
    lines.append(f"{'flight':<6} {'detector':<9} {'yaw [deg]':>20} {'tilt [deg]':>20} {'height lost [m]':>22}")
    for kind in dict.fromkeys(r.kind for r in results):
        for det in dict.fromkeys(r.detector for r in results):
            mine = [r for r in results if r.kind == kind and r.detector == det and r.yaw_dev_deg is not None]
            if not mine:
                continue

            def spread(values: list[float | None], fmt: str) -> str:
                known = [v for v in values if v is not None]
                return " / ".join(format(float(v), fmt) for v in np.percentile(known, [50, 90, 100]))

            lines.append(
                f"{kind:<6} {det:<9} {spread([r.yaw_dev_deg for r in mine], '.1f'):>20} "
                f"{spread([r.tilt_deg for r in mine], '.1f'):>20} "
                f"{spread([r.height_loss_m for r in mine], '.3f'):>22}"
            )
    lines.append(
        f"reached: hover, the reaction's x_r within {ACCEPT_RADIUS_M} m (sent only after a detection); pass, "
        f"the mission's target. repeat contact: hover, a strike more than {REPEAT_AFTER_S} s after the reaction "
        "began; pass, a contact episode with the bar begun after a detected one (the HIL summary's). "
        "Counts: trials the bar struck."
    )
    return "\n".join(lines)


def write_csv(results: list[ReactionResult], path: str) -> None:
    import csv

    rows = [asdict(r) for r in results]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else [])
        w.writeheader()
        w.writerows(rows)
