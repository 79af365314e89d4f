"""Reaction outcome (``tombo-gs bench reaction``): collisions with the detector and the planner in the
loop, lock-step and headless, scored on what the reaction achieved.

Two kinds of trial, both on the chapter-4 S5 drone. The emulated encoder board samples the rotors at
``rate_hz``, and the service's pipeline (speed estimate + detector) reads every frame.

* ``hover``: hovering at 1 m, a foam bar swings into a front rotor (the detector bench's hover flights,
  from a blade-tip graze to a full strike); the first detection sends the section-4.3.1 hover
  reaction x_r. Reached: within the service's 0.1 m acceptance radius.
* ``pass``: the default HIL scenario's second half, a flight along +y past a hanging bar that the
  front-left rotor sweeps, with random bar offset (0.22-0.28 m from the path) and cruise speed
  (0.4-0.6 m/s). Reached: the mission's target. The bar is the heavy one (``world.HEAVY_BAR``, the
  scenario's) unless told otherwise; section 3.4.2's light foam bar (``world.FOAM_BAR``) is the one
  section 4.3.2.2's strike is compared on (``bench fidelity``).

Our detector is fed the autopilot's motor commands as the service's bridge receives them (the detector
bench's ``AutopilotLink``: 100 Hz, 8 +- 4 ms late), so that the bench flies what a session flies.

Both are flown by the service's own mission sequencer (``core.mission``, through the emulator's
``MissionRunner``): every detection goes to it, its setpoints and commands reach the flight controller
``link_delay_s`` later, and it is ticked at the service's rate.

Per trial: the first collision (ground truth), whether and how fast it was detected on the right
propeller, whether and when the reaction got there, repeat contacts, and crashes.
"""

from __future__ import annotations

import argparse
import heapq
import math
import time
from collections import deque
from pathlib import Path

import numpy as np

from emulators.encoder_board import BoardSim, RotorTrace
from emulators.physics.flight import Flight, Setpoint
from emulators.physics.world import BAR_KINDS, HEAVY_BAR, World
from emulators.scenario import MissionRunner, collisions
from groundstation.config import Config
from groundstation.core.detector import DETECTORS, CollisionEvent, make_detector
from groundstation.core.errors import ConfigError
from groundstation.core.esc import esc_outputs
from groundstation.core.frames import (
    PROPELLERS,
    enu_to_ned,
    euler_from_rot,
    ned_to_enu,
    prop_angle_to_body,
    wrap_pi,
    yaw_ned_to_enu,
)
from groundstation.core.mission import Goto, Hover
from groundstation.core.pipeline import EncoderPipeline, ObstacleBearing
from groundstation.core.reactions import ReactionPlanner
from groundstation.flight import TICK_S
from groundstation.lab.bench.detection import Variant, hover_bar, vehicle
from groundstation.lab.bench.detector import add_variant_arguments, detector_list, variant_from_args
from groundstation.lab.bench.reaction_outcome import (
    AFTER_STRIKE_S,
    REPEAT_AFTER_S,
    ReactionResult,
    table,
    write_csv,
)
from groundstation.lab.pool import map_jobs
from groundstation.lab.scoring import match_detections, repeat_contacts
from groundstation.lab.sim import arena_planner

CRASH_TILT_RAD = math.radians(70.0)
#: Detection to setpoint at the autopilot [s]: ``tombo-gs bench latency`` at 1 kHz measures frame read ->
#: setpoint handed to the transport p99 1.1 ms and impact -> setpoint on the UDP socket p99 3.8 ms
#: (which includes the detector's own frames, simulated here); 4 ms covers the hop with margin.
LINK_DELAY_S = 0.004
#: Section 4.3.2.2's struck Tombo propeller 3, 20 ms encoder windows from before the strike [rpm].
SEED_STRUCK_RPM = (4450.0, 3900.0, 3300.0, 2775.0, 2675.0, 2925.0, 3325.0, 3850.0, 4425.0)
#: The struck rotor's speed is read in windows this long, the first centred on the first strike [s].
STRUCK_WINDOW_S = 0.02
#: Where the collision map puts a struck obstacle: at the struck rotor's hub, or on its blade's bearing.
MAP_RULES = ("hub", "bearing")


class _Rig:
    """The emulated drone with the encoder board and the service's pipeline reading it, in lock-step."""

    def __init__(
        self,
        world: World,
        seed: int,
        detector: str,
        rate_hz: int,
        map_rule: str = "hub",
        bar: str = "",
        offset_m: float | None = None,
        variant: Variant | None = None,
    ) -> None:
        if map_rule not in MAP_RULES:
            raise ValueError(f"map_rule must be one of {MAP_RULES}, got {map_rule!r}")
        v = variant or Variant()
        self.f = Flight(vehicle(False, 0, v.rotor_inertia_scale, v.motor_kv_scale), world=world)
        self.esc = esc_outputs(v.esc)
        self.seed, self.rate_hz = seed, rate_hz
        self.detector = detector
        self.map_rule = map_rule
        self.bar, self.offset_m = bar, offset_m  # pass flights: the bar's kind and its axis' offset from the path
        self.bearings: list[ObstacleBearing] = []  # the pipeline's, as they come (bearing rule only)
        self.bearing_errors_deg: list[float | None] = []  # each one's error against the physics' truth
        #: horizontal path flown since the first strike [m], and where the vehicle was then (ENU)
        self.path_m = 0.0
        self.strike_xy: np.ndarray | None = None
        self._last_xy: np.ndarray | None = None
        self.strike: tuple[float, float, float] | None = None  # (flight time, yaw, height) at the first strike
        self.yaw_dev_rad = self.height_loss_m = self.tilt_rad = 0.0
        #: (flight time, rotor speeds [rad/s]): the last 0.1 s before the first strike, and 0.2 s after it
        self._speeds_before: deque[tuple[float, np.ndarray]] = deque(maxlen=int(0.1 / self.f.ts) + 1)
        self._speeds_after: list[tuple[float, np.ndarray]] = []
        #: A detector that reads the autopilot's motor commands gets them as the service's bridge does
        #: (the detector bench's link: 100 Hz, 8 +- 4 ms late, or the variant's): (receipt on the board's
        #: clock, commands as whole output steps of the ESC protocol).
        self.link = v.link
        self._link_rng = np.random.default_rng(seed + 31)
        #: commands in flight on the link, a heap by arrival: (arrival on the board's clock, sent count, commands)
        self._commands_due: list[tuple[float, int, list[float]]] = []
        self._sent = 0

    def _follow_strike(self) -> None:
        f = self.f
        roll, pitch, yaw = euler_from_rot(f.state.r)
        if self.strike is None:
            self._speeds_before.append((f.t_s, f.state.rotor_w.copy()))
            if not any(p.impact_times for p in f.vehicle.props):
                return
            self.strike = (f.t_s, yaw, -f.state.p[2])
        elif f.t_s - self.strike[0] <= 0.2:
            self._speeds_after.append((f.t_s, f.state.rotor_w.copy()))
        xy = ned_to_enu(f.state.p)[:2]
        if self._last_xy is None:
            self.strike_xy = xy
        else:
            self.path_m += float(np.hypot(*(xy - self._last_xy)))
        self._last_xy = xy
        t0, yaw0, z0 = self.strike
        if f.t_s - t0 > AFTER_STRIKE_S:
            return
        self.yaw_dev_rad = max(self.yaw_dev_rad, abs(wrap_pi(yaw - yaw0)))
        self.height_loss_m = max(self.height_loss_m, z0 + f.state.p[2])
        self.tilt_rad = max(self.tilt_rad, abs(roll), abs(pitch))

    def struck_speed_ratios(self, prop: int | None, impact_s: float | None) -> tuple[float, ...] | None:
        """The struck rotor's speed in 20 ms windows from the strike on, over its speed before it: what
        section 4.3.2.2's recorded sequence gives (its first window is the one the strike falls in)."""
        speeds = [*self._speeds_before, *self._speeds_after]
        if prop is None or impact_s is None or not speeds:
            return None
        t = np.array([s[0] for s in speeds])
        w = np.array([s[1][prop - 1] for s in speeds])
        half = STRUCK_WINDOW_S / 2
        before = w[t < impact_s - half]
        if before.size == 0:
            return None
        out = []
        for k in range(len(SEED_STRUCK_RPM) - 1):
            lo = impact_s - half + STRUCK_WINDOW_S * k
            sel = w[(t > lo) & (t <= lo + STRUCK_WINDOW_S)]
            if sel.size == 0:
                break
            out.append(round(float(sel.mean() / before.mean()), 3))
        return tuple(out)

    def start_encoders(self) -> None:
        f = self.f
        self.live = RotorTrace(f.t_s, f.state.rotor_angle)
        self.board = BoardSim(self.live, rate_hz=self.rate_hz, ppr=2048, seed=self.seed)
        # With the bearing rule the station asks the board for its index latches, as the service does.
        self.board.index_enabled = self.map_rule == "bearing"
        self.t_boot = self.board.boot_t_us / 1e6
        self.pipe = EncoderPipeline(make_detector(self.detector))
        self.next_sample = f.t_s
        self.feed_commands = getattr(self.pipe.detector, "autopilot_sample", None)
        self.next_command = f.t_s

    def step(self) -> list[CollisionEvent]:
        """One physics step; the detections of the frames the board sent during it."""
        f = self.f
        f.step()
        self._follow_strike()
        self.live.add(f.vehicle)
        link = self.link
        feed = self.feed_commands
        while feed is not None and self.next_command <= f.t_s:
            late = float(link.late_s(self._link_rng, 1)[0])
            self._sent += 1  # ties arrive in the order sent
            commands = [float(c) for c in self.esc.to_pct(self.esc.from_pct([float(t) for t in f.throttle]))]
            heapq.heappush(self._commands_due, (self.next_command + self.t_boot + late, self._sent, commands))
            self.next_command += 1.0 / link.rate_hz
        events = []
        while self.next_sample <= f.t_s:
            due = self._commands_due
            while due and due[0][0] <= self.next_sample + self.t_boot:
                rx, _, commands = heapq.heappop(due)
                if feed is not None:  # (only pushed when it is)
                    feed(rx, list(commands))
            res = self.pipe.process(self.board.sample(self.next_sample))
            index = self.board.index_frame()
            if index is not None:
                self.pipe.process(index)
            self.next_sample += 1.0 / self.rate_hz
            if res.event is not None:
                events.append(res.event)
            if res.bearing is not None:
                self.bearings.append(res.bearing)
                self.bearing_errors_deg.append(self._bearing_error_deg(res.bearing))
        return events

    def _bearing_error_deg(self, b: ObstacleBearing) -> float | None:
        """The bearing against the truth of the impact nearest its onset on that rotor (the physics records
        where each impact's obstacle stood in the rotor's plane)."""
        i = b.propeller - 1
        prop = self.f.vehicle.props[i]
        if not prop.impact_times:
            return None
        onset = b.onset_t_s - self.t_boot
        k = min(range(len(prop.impact_times)), key=lambda j: abs(prop.impact_times[j] - onset))
        truth = prop_angle_to_body(prop.impact_obstacles[k][0], PROPELLERS[i].spin)
        return math.degrees(abs(wrap_pi(b.bearing_body_rad - truth)))

    @property
    def crashed(self) -> bool:
        roll, pitch, _ = euler_from_rot(self.f.state.r)
        return bool(self.f.state.in_contact or max(abs(roll), abs(pitch)) > CRASH_TILT_RAD)

    def pose_enu(self) -> tuple[np.ndarray, float]:
        return ned_to_enu(self.f.state.p), yaw_ned_to_enu(euler_from_rot(self.f.state.r)[2])

    def detour_m(self, goal_enu: np.ndarray) -> float | None:
        """Path flown from the first strike to the target beyond the straight line between them [m]."""
        if self.strike_xy is None or self._last_xy is None:
            return None
        return (
            self.path_m
            + float(np.hypot(*(goal_enu[:2] - self._last_xy)))
            - float(np.hypot(*(goal_enu[:2] - self.strike_xy)))
        )

    def result(
        self,
        kind: str,
        first_event: CollisionEvent | None,
        reached_at: float | None,
        repeats: int,
        crashed: bool,
        detour_m: float | None = None,
    ) -> ReactionResult:
        """The trial's row: the ground truth of its first collision, and whether ``first_event`` was it."""
        episodes = collisions(self.f)
        impact_s, prop = episodes[0] if episodes else (None, None)
        detected, latency_ms = False, None
        if first_event is not None and impact_s is not None:
            matched, _, _ = match_detections([(impact_s + self.t_boot, int(prop or 0))], [first_event])
            detected = bool(matched)
            latency_ms = round(matched[0][2] * 1e3, 2) if matched else None
        return ReactionResult(
            kind=kind,
            seed=self.seed,
            detector=self.detector,
            rate_hz=self.rate_hz,
            impact_s=None if impact_s is None else round(impact_s, 4),
            propeller=prop,
            detected=detected,
            latency_ms=latency_ms,
            detected_propeller=None if first_event is None else first_event.propeller,
            reached=reached_at is not None,
            time_to_reach_s=None if reached_at is None or impact_s is None else round(reached_at - impact_s, 3),
            repeat_contacts=repeats,
            crashed=crashed,
            yaw_dev_deg=None if self.strike is None else round(math.degrees(self.yaw_dev_rad), 2),
            height_loss_m=None if self.strike is None else round(self.height_loss_m, 3),
            tilt_deg=None if self.strike is None else round(math.degrees(self.tilt_rad), 2),
            struck_speed_ratios=self.struck_speed_ratios(prop, impact_s),
            map_rule=self.map_rule,
            bar=self.bar,
            bar_offset_m=None if self.offset_m is None else round(self.offset_m, 4),
            detour_m=None if detour_m is None else round(detour_m, 3),
            bearings=len(self.bearings),
            commands_fed=int(getattr(self.pipe.detector, "status", {}).get("command_samples", 0)),
            bearing_error_deg=None
            if not self.bearing_errors_deg or self.bearing_errors_deg[0] is None
            else round(self.bearing_errors_deg[0], 1),
        )


def run_reaction_trial(
    seed: int,
    detector: str = "ours",
    rate_hz: int = 1000,
    link_delay_s: float = LINK_DELAY_S,
    after_s: float = 5.0,
    kind: str = "hover",
    map_rule: str = "hub",
    bar: str = HEAVY_BAR.name,
    variant: Variant | None = None,
) -> ReactionResult:
    """``map_rule`` and ``bar`` apply to the pass flights; the hover reaction backs off along the struck arm
    either way, and its bar is the detector bench's."""
    if kind == "pass":
        return run_pass_trial(seed, detector, rate_hz, link_delay_s, map_rule=map_rule, bar=bar, variant=variant)
    rng = np.random.default_rng(1000 + seed)  # the detector bench's hover flights use 0..999
    world = World()
    rig = _Rig(world, seed, detector, rate_hz, variant=variant)
    f = rig.f
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(5.0)
    world.bars.append(hover_bar(rng))
    rig.start_encoders()
    # The service's sequencer, hovering in offboard: every detection goes to it, as in the service.
    runner = MissionRunner(steps=[Hover(3600.0)], planner=ReactionPlanner(), link_delay_s=link_delay_s, tick_s=TICK_S)
    first_event = None
    sent_t: float | None = None  # when the first reaction's setpoint reaches the vehicle
    reached_at: float | None = None
    crashed = False
    end = f.t_s + 4.0
    while f.t_s < end:
        runner(f)
        for event in rig.step():
            if first_event is None:
                first_event = event
                end = f.t_s + after_s
            out = runner.on_collision(f, event.t_s, event.propeller)
            if out.setpoint is not None and sent_t is None:
                sent_t = f.t_s + link_delay_s
        if sent_t is not None and reached_at is None and runner.sequencer.reached:
            reached_at = f.t_s
        if rig.crashed:
            crashed = True
            break
    strikes = sorted(t for p in f.vehicle.props for t in p.impact_times)
    repeat = sum(1 for t in strikes if sent_t is not None and t > sent_t + REPEAT_AFTER_S)
    return rig.result("hover", first_event, reached_at, repeat, crashed)


def run_pass_trial(
    seed: int,
    detector: str = "ours",
    rate_hz: int = 1000,
    link_delay_s: float = LINK_DELAY_S,
    timeout_s: float = 30.0,
    offset_m: float | None = None,
    speed_mps: float | None = None,
    map_rule: str = "hub",
    bar: str = HEAVY_BAR.name,
    variant: Variant | None = None,
) -> ReactionResult:
    """The HIL scenario's second half in lock-step: from hover at [0.5, 0, 1] (ENU) to [0.5, 5, 1] past the
    heavy hanging bar the front-left rotor sweeps, flown by the service's mission sequencer (its goto,
    its trajectory reactions, its waypoint sequencing). Random per seed: the bar's offset from the path
    and the cruise speed. ``map_rule`` "bearing": the board sends its index latches and every obstacle
    bearing goes to the sequencer, as the flight service hands it on. ``bar``: which hanging bar
    (``world.BAR_KINDS``); its free end hangs 0.4 m below the flight's altitude."""
    if bar not in BAR_KINDS:
        raise ValueError(f"bar must be one of {sorted(BAR_KINDS)}, got {bar!r}")
    kind = BAR_KINDS[bar]
    rng = np.random.default_rng(5000 + seed)
    world = World()
    offset = rng.uniform(0.22, 0.28) if offset_m is None else offset_m  # bar axis left of the path
    rig = _Rig(world, seed, detector, rate_hz, map_rule, bar, offset, variant)
    f = rig.f
    start, goal = np.array([0.5, 0.0, 1.0]), np.array([0.5, 5.0, 1.0])
    f.arm()
    f.setpoint = Setpoint(p=enu_to_ned(start))
    f.run(6.0)
    world.bars.append(kind.hanging(enu_to_ned([start[0] - offset, 3.0, start[2] + kind.length_m - 0.4])))
    f.controller.smoother.v_max_xy = rng.uniform(0.4, 0.6) if speed_mps is None else speed_mps
    rig.start_encoders()
    runner = MissionRunner(
        steps=[Goto((float(goal[0]), float(goal[1]), float(goal[2])))],
        planner=arena_planner(Config()),
        link_delay_s=link_delay_s,
        tick_s=TICK_S,
    )
    first_event = None
    events: list[CollisionEvent] = []
    reached_at: float | None = None
    crashed = False
    t_end = f.t_s + timeout_s
    used = 0
    while f.t_s < t_end:
        runner(f)
        for event in rig.step():
            first_event = first_event or event
            events.append(event)
            runner.on_collision(f, event.t_s, event.propeller)
        while rig.bearings[used:]:
            runner.on_bearing(f, rig.bearings[used])
            used += 1
        if runner.sequencer.state == "done":
            reached_at = f.t_s
            break
        if rig.crashed:
            crashed = True
            break
    # The HIL summary's repeat contacts (one bar: every strike is on obstacle 0): contact episodes begun
    # after a collision that was detected on its propeller.
    strikes = [(t, 0) for p in f.vehicle.props for t in p.impact_times]
    impacts = [(t + rig.t_boot, p) for t, p in collisions(f)]
    matched, _, _ = match_detections(impacts, events)
    repeats = repeat_contacts(strikes, [t - rig.t_boot for t, _, _ in matched])
    detour = rig.detour_m(goal) if reached_at is not None else None
    return rig.result("pass", first_event, reached_at, len(repeats), crashed, detour)


def _trial(job: tuple[str, int, str, int, str, str, Variant | None]) -> ReactionResult:
    kind, seed, det, rate_hz, map_rule, bar, variant = job
    return run_reaction_trial(seed, det, rate_hz, kind=kind, map_rule=map_rule, bar=bar, variant=variant)


def run(
    trials: int,
    detectors: tuple[str, ...] = tuple(DETECTORS),
    rate_hz: int = 1000,
    workers: int | None = None,
    kinds: tuple[str, ...] = ("hover", "pass"),
    map_rule: str = "bearing",
    bar: str = HEAVY_BAR.name,
    variant: Variant | None = None,
):
    """``map_rule``: what the pass flights' collision map does with a strike; the service's default
    (``Config.map_rule``) unless told otherwise, so that the bench flies what a session flies. ``bar``:
    the bar the pass flights meet."""
    if map_rule not in MAP_RULES:
        raise ValueError(f"map_rule must be one of {MAP_RULES}, got {map_rule!r}")
    if bar not in BAR_KINDS:
        raise ValueError(f"bar must be one of {sorted(BAR_KINDS)}, got {bar!r}")
    jobs = [
        (kind, seed, det, rate_hz, map_rule, bar, variant)
        for kind in kinds
        for det in detectors
        for seed in range(trials)
    ]
    return list(map_jobs(_trial, jobs, workers, chunksize=2))


def timed_run(
    trials: int,
    detectors: tuple[str, ...],
    rate_hz: int,
    workers: int | None,
    kinds: tuple[str, ...],
    map_rule: str = "bearing",
    bar: str = HEAVY_BAR.name,
    variant: Variant | None = None,
) -> tuple[list[ReactionResult], float]:
    t0 = time.perf_counter()
    res = run(trials, detectors, rate_hz, workers, kinds, map_rule, bar, variant)
    return res, time.perf_counter() - t0


# --- tombo-gs bench reaction --------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_variant_arguments(p)
    p.add_argument("--trials", type=int, default=30, help="trials per flight kind and detector (default 30)")
    p.add_argument(
        "--flights", default="hover,pass", help="hover (strike in hover, hover reaction), pass (flight past a bar)"
    )
    p.add_argument("--detectors", default="seed,ours", help="comma-separated: seed,ours (default both)")
    p.add_argument("--rate-hz", type=int, default=1000, help="encoder frame rate (default 1000)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--csv", default=None, help="also write every trial to this CSV file")
    p.add_argument(
        "--map-rule",
        choices=("bearing", "hub"),
        default=None,
        help="what the pass flights' collision map does with a strike (default: the configuration's map_rule, "
        "bearing): the blade's bearing, or the seed's struck-rotor hub with its fixed detour",
    )
    p.add_argument(
        "--bar",
        choices=("heavy", "foam", "carbon"),
        default="heavy",
        help="the bar the pass flights meet (default heavy: 2 kg, foam-padded, the scenario's); foam: section "
        "3.4.2's 0.12 kg foam bar; carbon: section 3.4.3's",
    )


def main(args: argparse.Namespace, cfg: Config) -> int:
    detectors = detector_list(args.detectors, "--detectors")
    kinds = tuple(k.strip() for k in args.flights.split(",") if k.strip())
    for kind in kinds:
        if kind not in ("hover", "pass"):
            raise ConfigError(f"unknown flight {kind!r} in --flights; known: hover, pass")
    map_rule = args.map_rule or cfg.map_rule
    variant = variant_from_args(args)
    results, wall_s = timed_run(args.trials, detectors, args.rate_hz, args.workers, kinds, map_rule, args.bar, variant)
    print(table(results, wall_s, variant))
    if args.csv:
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        write_csv(results, args.csv)
        print(f"trials: {args.csv}")
    return 0
