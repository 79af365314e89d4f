"""Reaction outcome (``tombo-gs bench reaction``): hover strikes with the detector and the planner in the
loop, lock-step and headless, scored on what the reaction achieved.

A trial: the chapter-4 S5 drone hovers at 1 m and a foam bar swings into a front rotor (the detector
bench's hover flights: from a blade-tip graze to a full strike). The emulated encoder board samples the
rotors at ``rate_hz``, the service's pipeline (speed estimate + detector) reads every frame, and on its
first detection the planner's section-4.3.1 hover reaction x_r is sent to the flight controller after
``link_delay_s`` (the MAVLink hop of a real session). Per trial: the collision (ground truth), whether
and how fast it was detected on the right propeller, whether the vehicle reached x_r (within the
0.1 m acceptance radius the HIL service uses) and how long after the impact, whether it touched the
bar again afterwards, and whether it crashed.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass

import numpy as np

from emulators.encoder_board import BoardSim
from emulators.flight import Flight, Setpoint
from emulators.scenario import collisions
from emulators.world import World
from groundstation.bench.detection import hover_bar, vehicle
from groundstation.detector import make_detector
from groundstation.frames import enu_to_ned, euler_from_rot, ned_to_enu, yaw_ned_to_enu
from groundstation.pipeline import EncoderPipeline
from groundstation.reactions import ReactionPlanner
from groundstation.sim import MATCH_WINDOW_S

#: The HIL service's waypoint acceptance radius [m].
ACCEPT_RADIUS_M = 0.1
#: After the reaction starts, a strike later than this counts as touching the obstacle again [s]
#: (the first contact episode is over by then: ``emulators.scenario.collisions`` merges at 0.5 s).
REPEAT_AFTER_S = 0.5
CRASH_TILT_RAD = math.radians(70.0)


class _LiveRotors:
    """The rotor angles the physics has produced so far, for the board to sample between steps."""

    def __init__(self, t_s: float, angles: np.ndarray) -> None:
        self.t = [t_s]
        self.a = [angles.copy()]

    def add(self, t_s: float, angles: np.ndarray) -> None:
        self.t.append(t_s)
        self.a.append(angles.copy())
        if len(self.t) > 4:
            del self.t[0], self.a[0]

    def angles_at(self, t_s: float) -> np.ndarray:
        k = next((i for i, ti in enumerate(self.t) if ti >= t_s), len(self.t) - 1)
        if k == 0:
            return self.a[0].copy()
        t0, t1 = self.t[k - 1], self.t[k]
        u = min(1.0, max(0.0, (t_s - t0) / (t1 - t0)))
        return self.a[k - 1] + u * (self.a[k] - self.a[k - 1])


@dataclass
class ReactionResult:
    seed: int
    detector: str
    rate_hz: int
    impact_s: float | None  # first collision, flight time
    propeller: int | None  # struck first
    detected: bool  # on the right propeller within the match window
    latency_ms: float | None
    detected_propeller: int | None  # the first detection's, right or wrong
    reached_x_r: bool
    time_to_x_r_s: float | None  # from the impact
    repeat_contacts: int
    crashed: bool


def run_reaction_trial(
    seed: int, detector: str = "ours", rate_hz: int = 1000, link_delay_s: float = 0.02, after_s: float = 5.0
) -> ReactionResult:
    rng = np.random.default_rng(1000 + seed)  # the detector bench's hover flights use 0..999
    world = World()
    f = Flight(vehicle(), world=world)
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(5.0)
    world.bars.append(hover_bar(rng))
    live = _LiveRotors(f.t_s, f.state.rotor_angle)
    board = BoardSim(live, rate_hz=rate_hz, ppr=2048, seed=seed)
    t_boot = board.boot_t_us / 1e6
    pipe = EncoderPipeline(make_detector(detector))
    planner = ReactionPlanner()
    next_sample = f.t_s
    first_event = None
    x_r_ned: np.ndarray | None = None
    send_at: float | None = None
    sent_t: float | None = None
    reached_at: float | None = None
    crashed = False
    end = f.t_s + 4.0
    while f.t_s < end:
        f.step()
        live.add(f.t_s, f.state.rotor_angle)
        while next_sample <= f.t_s:
            res = pipe.process(board.sample(next_sample))
            next_sample += 1.0 / rate_hz
            if res.event is not None and first_event is None:
                first_event = res.event
                x_c = ned_to_enu(f.state.p)
                yaw = yaw_ned_to_enu(euler_from_rot(f.state.r)[2])
                plan = planner.hover(x_c, res.event.propeller, first_event.t_s, yaw)
                if plan.waypoints:
                    x_r_ned = enu_to_ned(plan.waypoints[0])
                    send_at = f.t_s + link_delay_s
                    end = f.t_s + after_s
        if x_r_ned is not None and sent_t is None and send_at is not None and f.t_s >= send_at:
            f.setpoint = Setpoint(p=x_r_ned, yaw=f.setpoint.yaw)
            sent_t = f.t_s
        near = x_r_ned is not None and float(np.linalg.norm(f.state.p - x_r_ned)) < ACCEPT_RADIUS_M
        if sent_t is not None and reached_at is None and near:
            reached_at = f.t_s
        roll, pitch, _ = euler_from_rot(f.state.r)
        if f.state.in_contact or max(abs(roll), abs(pitch)) > CRASH_TILT_RAD:
            crashed = True
            break
    episodes = collisions(f)
    impact_s, prop = episodes[0] if episodes else (None, None)
    detected, latency_ms = False, None
    if first_event is not None and impact_s is not None:
        t_event = first_event.t_s - t_boot
        detected = first_event.propeller == prop and impact_s <= t_event <= impact_s + MATCH_WINDOW_S
        latency_ms = round((t_event - impact_s) * 1e3, 2) if detected else None
    strikes = sorted(t for p in f.vehicle.props for t in p.impact_times)
    repeat = sum(1 for t in strikes if sent_t is not None and t > sent_t + REPEAT_AFTER_S)
    return ReactionResult(
        seed=seed,
        detector=detector,
        rate_hz=rate_hz,
        impact_s=None if impact_s is None else round(impact_s, 4),
        propeller=prop,
        detected=detected,
        latency_ms=latency_ms,
        detected_propeller=None if first_event is None else first_event.propeller,
        reached_x_r=reached_at is not None,
        time_to_x_r_s=None if reached_at is None or impact_s is None else round(reached_at - impact_s, 3),
        repeat_contacts=repeat,
        crashed=crashed,
    )


def _trial(job: tuple[int, str, int]) -> ReactionResult:
    return run_reaction_trial(job[0], job[1], job[2])


def run(trials: int, detectors: tuple[str, ...] = ("seed", "ours"), rate_hz: int = 1000, workers: int | None = None):  # type: ignore[no-untyped-def]
    jobs = [(seed, det, rate_hz) for det in detectors for seed in range(trials)]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(_trial, jobs, chunksize=2))


def table(results: list[ReactionResult], wall_s: float | None = None) -> str:
    struck = [r for r in results if r.impact_s is not None]
    n_det = len({r.detector for r in results})
    head = f"Reaction outcome: {len(struck) // max(1, n_det)} hover strikes"
    head += f", {results[0].rate_hz} Hz encoders" if results else ""
    head += f", {wall_s:.0f} s" if wall_s is not None else ""
    lines = [
        head,
        f"{'detector':<9} {'detected':>9} {'latency p50':>12} {'reached x_r':>12} {'time to x_r p50 / p90 [s]':>26} "
        f"{'repeat contacts':>16} {'crashed':>8}",
    ]
    for det in dict.fromkeys(r.detector for r in results):
        mine = [r for r in struck if r.detector == det]
        if not mine:
            continue
        lat = [r.latency_ms for r in mine if r.latency_ms is not None]
        tx = [r.time_to_x_r_s for r in mine if r.time_to_x_r_s is not None]
        p50 = f"{np.percentile(lat, 50):.1f} ms" if lat else "-"
        txs = f"{np.percentile(tx, 50):.2f} / {np.percentile(tx, 90):.2f}" if tx else "-"
        lines.append(
            f"{det:<9} {sum(r.detected for r in mine):4d}/{len(mine):<4d} {p50:>12} "
            f"{sum(r.reached_x_r for r in mine):7d}/{len(mine):<4d} {txs:>26} "
            f"{sum(r.repeat_contacts > 0 for r in mine):11d}/{len(mine):<4d} {sum(r.crashed for r in mine):8d}"
        )
    lines.append(
        "reached x_r: within 0.1 m of the hover reaction's waypoint (sent only after a detection); "
        "repeat contacts: trials with a strike more than 0.5 s after the reaction began"
    )
    return "\n".join(lines)


def write_csv(results: list[ReactionResult], path: str) -> None:
    import csv

    rows = [asdict(r) for r in results]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else [])
        w.writeheader()
        w.writerows(rows)


def timed_run(
    trials: int, detectors: tuple[str, ...], rate_hz: int, workers: int | None
) -> tuple[list[ReactionResult], float]:
    t0 = time.perf_counter()
    res = run(trials, detectors, rate_hz, workers)
    return res, time.perf_counter() - t0
