"""Detector evaluation (``tombo-gs bench detector``): both detectors on the same emulated flights, at the
seed's 50 Hz and at 1 kHz, scored against the physics' ground truth.

Flights, lock-step and headless (the rotor angles are recorded at every physics step and the encoder
board samples them afterwards at each rate, with the AMT10E3's quantisation):

* ``hover``: hovering at 1 m, a foam bar swings into a rotor; the swing rate and the bar's offset are
  random per seed, from a graze of the blade tips (the seed's undetected hover impacts of 4.3.1.2 were
  of that kind) to a full strike, and a swinging bar may come back for a second strike;
* ``pass``: a flight past a hanging bar at 0.3-0.8 m/s with a random lateral offset;
* ``clean``: no obstacle, flown hard: arming and takeoff from the ground, 1.5 m steps, a 1.5 m/s
  circle, a fast climb and descent, landing. Every detection here is a false positive.

Scores, through ``lab.scoring.score_detections``: an impact (one contact episode,
``emulators.scenario.collisions``) is detected when a detection on the right propeller follows it
within 150 ms; localisation is that share among impacts with any detection in the window; latency is
impact to detection; false positives are detections matching no strike of their rotor (a detection on
the wrong rotor is one, and its impact is missed), per flight hour over all flights.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from emulators.encoder_board import BoardSim, EncoderImperfections
from emulators.physics.flight import Flight, Setpoint, circle_reference
from emulators.physics.params import S5_AIRFRAME, S5_GAINS, VehicleConfig, arena_noise, uncertain_tombo
from emulators.physics.retune import retuned_for_rotors, rotor_lag_s
from emulators.physics.world import Bar, World
from emulators.scenario import collisions
from groundstation.core.detector import OURS_PARAMS, make_detector
from groundstation.core.esc import DSHOT, EscOutputs, esc_outputs
from groundstation.core.frames import PROPELLERS
from groundstation.core.identify import MotorFit, fit_motor
from groundstation.core.pipeline import EncoderPipeline
from groundstation.lab.pool import map_jobs
from groundstation.lab.scoring import MATCH_WINDOW_S, score_detections

KINDS = ("hover", "pass", "clean")


def vehicle(
    arena_air: bool = False, seed: int = 0, rotor_inertia_scale: float = 1.0, motor_kv_scale: float = 1.0
) -> VehicleConfig:
    """The chapter-4 S5 drone with the hand-made Tombo set (hover ~4400 rpm, like the seed's flights);
    ``arena_air`` adds the chapter-3 arena's slow air and the set's thrust wander (``params.ARENA_AIR_*``);
    the scales make it another vehicle's rotors (``VehicleConfig.rotor_inertia_scale``), with its attitude
    gains retuned for them (``retune.retuned_for_rotors``)."""
    base = uncertain_tombo(True)
    noise = arena_noise("tombo", seed) if arena_air else {}
    config = VehicleConfig(
        **{
            **base.__dict__,
            "rotor_model": "bldc",
            "airframe": S5_AIRFRAME,
            "gains": S5_GAINS,
            "propeller": "tombo",
            "rotor_inertia_scale": rotor_inertia_scale,
            "motor_kv_scale": motor_kv_scale,
            **noise,
        }
    )
    return retuned_for_rotors(config)


@dataclass
class RecordedFlight:
    """Rotor angles at every physics step, and what really happened."""

    kind: str
    seed: int
    t_s: np.ndarray
    angles: np.ndarray  # (n, 4) rad, signed as the encoders count
    impacts: list[tuple[float, int]]
    duration_s: float
    strikes: list[tuple[float, int]] = field(default_factory=list)  # every wing strike (t, propeller)
    commands_pct: np.ndarray | None = None  # (n, 4) the autopilot's motor commands at each step

    def angles_at(self, t_s: float) -> np.ndarray:
        return interpolate_angles(self.t_s, self.angles, t_s)

    def angles_at_many(self, times_s: np.ndarray) -> np.ndarray:
        """``angles_at`` for many times at once (held at either end), for ``BoardSim.sample_many``."""
        return np.stack([np.interp(times_s, self.t_s, self.angles[:, i]) for i in range(4)], axis=1)


def interpolate_angles(times_s: Any, angles: Any, t_s: float) -> np.ndarray:
    """Rotor angles at ``t_s`` between recorded physics steps (times ascending), held at either end: what
    the emulated board reads when it samples between steps."""
    k = int(np.searchsorted(times_s, t_s))
    if k <= 0:
        return np.array(angles[0], dtype=float)
    if k >= len(times_s):
        return np.array(angles[-1], dtype=float)
    t0, t1 = times_s[k - 1], times_s[k]
    u = (t_s - t0) / (t1 - t0)
    return angles[k - 1] + u * (angles[k] - angles[k - 1])


def hover_bar(rng: np.random.Generator) -> Bar:
    """A bar hanging beside a front rotor of a drone hovering at the origin, swung in: the random offset
    and swing rate set how deep and hard it hits, from a graze of the blade tips to a full strike."""
    side = rng.choice([-1.0, 1.0])
    offset = rng.uniform(0.33, 0.50)  # bar axis from the body centre, along body y
    bar = Bar(pivot=np.array([0.17, side * offset, -2.2]), length_m=1.6, material="foam", mass_kg=0.15)
    bar.swing_rate = np.array([side * math.radians(rng.uniform(15.0, 70.0)), 0.0])
    return bar


def _record(f: Flight, seconds: float, t: list[float], a: list[np.ndarray], u: list[np.ndarray], setpoint=None) -> None:
    for _ in range(round(seconds / f.ts)):
        if setpoint is not None:
            f.setpoint = setpoint(f.t_s)
        f.step()
        t.append(f.t_s)
        a.append(f.state.rotor_angle.copy())
        u.append(f.throttle.copy())


def fly(kind: str, seed: int, arena_air: bool = False, variant: Variant | None = None) -> RecordedFlight:
    rng = np.random.default_rng(1000 * KINDS.index(kind) + seed)
    world = World()
    v = variant or Variant()
    config = vehicle(arena_air, 1000 * KINDS.index(kind) + seed, v.rotor_inertia_scale, v.motor_kv_scale)
    f = Flight(config, world=world)
    t: list[float] = [0.0]
    a: list[np.ndarray] = [f.state.rotor_angle.copy()]
    u: list[np.ndarray] = [f.throttle.copy()]
    f.arm()
    hover = np.array([0.0, 0.0, -1.0])
    if kind == "clean":
        f.setpoint = Setpoint(p=hover)
        _record(f, 5.0, t, a, u)  # arming and takeoff from the ground
        for _ in range(4):  # hard steps: up to 1.5 m sideways and 0.8 m up or down, 2.5-3.5 s apart
            target = [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), -rng.uniform(0.6, 1.8)]
            f.setpoint = Setpoint(p=np.array(target))
            _record(f, rng.uniform(2.5, 3.5), t, a, u)
        t0 = f.t_s

        def circle(now: float) -> Setpoint:
            return Setpoint(reference=circle_reference(now - t0, 1.0, 1.5, 1.0))

        _record(f, 2 * math.pi / 1.5 + 0.5, t, a, u, circle)
        f.setpoint = Setpoint(p=np.array([f.state.p[0], f.state.p[1], math.nan]), v=np.array([0.0, 0.0, 0.7]))
        _record(f, 3.0, t, a, u)  # landing
    else:
        f.setpoint = Setpoint(p=hover)
        _record(f, 5.0, t, a, u)
        if kind == "hover":
            world.bars.append(hover_bar(rng))
            _record(f, 4.0, t, a, u)
        else:  # pass
            speed = rng.uniform(0.3, 0.8)
            offset = rng.choice([-1.0, 1.0]) * rng.uniform(0.12, 0.30)
            world.bars.append(Bar(pivot=np.array([2.0, offset, -2.2]), length_m=1.6, material="foam", mass_kg=0.15))
            f.controller.smoother.v_max_xy = speed
            f.setpoint = Setpoint(p=np.array([4.0, 0.0, -1.0]))
            _record(f, 4.0 / speed + 2.0, t, a, u)
    strikes = sorted((tt, i + 1) for i, p in enumerate(f.vehicle.props) for tt in p.impact_times)
    return RecordedFlight(
        kind,
        seed,
        np.array(t),
        np.array(a),
        collisions(f),
        f.t_s,
        strikes,
        np.array(u),
    )


@dataclass(frozen=True)
class AutopilotLink:
    """The autopilot's motor commands as the station receives them: PX4's actuator outputs
    (SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS) at ``rate_hz``, each ``delay_s`` +- ``jitter_s`` old on
    arrival (uniform), out-of-order arrivals dropped by the detector. 100 Hz is what the bridge asks PX4
    for with SET_MESSAGE_INTERVAL (PX4's onboard-link default is 10 Hz); 8 +- 4 ms: a companion link
    (serial at 921600 baud or UDP) with PX4's mavlink thread's send cycle. Chosen, not measured."""

    rate_hz: float = 100.0
    delay_s: float = 0.008
    jitter_s: float = 0.004

    def late_s(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """How old each of the next ``n`` commands is when it arrives [s]."""
        return self.delay_s + rng.uniform(-self.jitter_s, self.jitter_s, size=n)

    def receipts(
        self, flight: RecordedFlight, offset_s: float, seed: int, esc: EscOutputs = DSHOT
    ) -> list[tuple[float, np.ndarray]]:
        """(time of receipt on the board's clock, the four commands) in order of receipt, each command as
        the station reads it: PX4's output value for ``esc`` (whole steps) back to throttle %."""
        if flight.commands_pct is None:
            return []
        rng = np.random.default_rng(seed + 31)
        times = np.arange(0.0, flight.duration_s, 1.0 / self.rate_hz)
        idx = np.clip(np.searchsorted(flight.t_s, times, side="right") - 1, 0, len(flight.t_s) - 1)
        rx = times + offset_s + self.late_s(rng, len(times))
        order = np.argsort(rx, kind="stable")
        return [(float(rx[k]), np.array(esc.to_pct(esc.from_pct(flight.commands_pct[idx[k]])))) for k in order]

    def describe(self) -> str:
        return f"{self.rate_hz:.0f} Hz, {self.delay_s * 1e3:.0f} +- {self.jitter_s * 1e3:.0f} ms late"


@dataclass(frozen=True)
class Variant:
    """A vehicle and a command link other than the emulator's defaults, to test a detector on vehicles it
    was not tuned on: the command link, the rotors' inertia and KV (``VehicleConfig``), the ESC protocol
    the motor outputs come in."""

    name: str = "default"
    link: AutopilotLink = AutopilotLink()
    rotor_inertia_scale: float = 1.0
    motor_kv_scale: float = 1.0
    esc: str = "dshot"

    def describe(self) -> str:
        parts = [f"commands at {self.link.describe()}"]
        if self.rotor_inertia_scale != 1.0:
            parts.append(f"rotor inertia x{self.rotor_inertia_scale:g}")
        if self.motor_kv_scale != 1.0:
            parts.append(f"motor KV x{self.motor_kv_scale:g}")
        parts.append(f"{self.esc} ESCs")
        return ", ".join(parts)


#: The named variants of ``bench detector --variants``: none of them was used to choose a parameter.
RADIO_LINK = AutopilotLink(rate_hz=50.0, delay_s=0.035, jitter_s=0.010)
VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("default"),
        Variant("radio", link=RADIO_LINK),  # a telemetry radio: outputs at 50 Hz, 35 +- 10 ms late
        Variant("slow-rotor", rotor_inertia_scale=2.5),
        Variant("fast-rotor", rotor_inertia_scale=0.5),
        Variant("pwm", esc="pwm"),
        Variant("combined", link=RADIO_LINK, rotor_inertia_scale=2.5, motor_kv_scale=0.8, esc="pwm"),
    )
}


def parse_variants(text: str) -> list[Variant]:
    """``all`` or a comma-separated list of ``VARIANTS`` names; the error lists them."""
    names = list(VARIANTS) if text.strip() == "all" else [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        raise ValueError(f"unknown variant(s) {unknown or [text]}; known: all, {', '.join(VARIANTS)}")
    return [VARIANTS[n] for n in names]


#: The table's rows: (row name, detector, fed the autopilot's commands).
ROWS = (("seed", "seed", False), ("ours", "ours", True), ("ours-noap", "ours", False))


@dataclass
class Score:
    impacts: int = 0
    detected: int = 0
    localised_of_seen: tuple[int, int] = (0, 0)
    false_positives: int = 0
    latencies_s: list[float] = field(default_factory=list)
    flight_s: float = 0.0

    @property
    def precision(self) -> float:
        tp = self.detected
        return tp / (tp + self.false_positives) if tp + self.false_positives else 1.0

    @property
    def recall(self) -> float:
        return self.detected / self.impacts if self.impacts else 1.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0

    @property
    def fp_per_hour(self) -> float:
        return self.false_positives / (self.flight_s / 3600.0) if self.flight_s else 0.0

    def latency_ms(self, q: float) -> float:
        return float(np.percentile(self.latencies_s, q) * 1e3) if self.latencies_s else float("nan")

    def add(self, other: Score) -> None:
        self.impacts += other.impacts
        self.detected += other.detected
        self.localised_of_seen = (
            self.localised_of_seen[0] + other.localised_of_seen[0],
            self.localised_of_seen[1] + other.localised_of_seen[1],
        )
        self.false_positives += other.false_positives
        self.latencies_s += other.latencies_s
        self.flight_s += other.flight_s


def score(
    flight: RecordedFlight,
    detector: str,
    rate_hz: int,
    params: dict[str, float] | None = None,
    *,
    autopilot: AutopilotLink | None = None,
    imperfections: EncoderImperfections | None = None,
    esc: EscOutputs = DSHOT,
) -> Score:
    """Sample the recorded rotors as the board would at ``rate_hz`` and run one detector over them,
    fed the autopilot's commands as they arrive when ``autopilot`` is given."""
    board = BoardSim(flight, rate_hz=rate_hz, ppr=2048, seed=flight.seed, imperfections=imperfections)
    det = make_detector(detector, **(params or {}))
    pipe = EncoderPipeline(det)
    boot = board.boot_t_us / 1e6
    receipts = autopilot.receipts(flight, boot, flight.seed, esc) if autopilot is not None else []
    feed = getattr(det, "autopilot_sample", None)
    events = []
    n = int(flight.duration_s * rate_hz)
    j = 0
    frames = board.sample_many(np.arange(n) / rate_hz)
    for k, frame in enumerate(frames):
        t = k / rate_hz
        while feed is not None and j < len(receipts) and receipts[j][0] <= t + boot:
            feed(*receipts[j])
            j += 1
        res = pipe.process(frame)
        if res.event is not None:
            events.append(res.event)
    # An impact in the last match window of the recording has no window to be found in: not scored (a hover
    # flight's bar swinging back in its last 20 ms counted as a miss at 50 Hz, where no frame follows it).
    impacts = [(t + boot, p) for t, p in flight.impacts if t <= flight.duration_s - MATCH_WINDOW_S]
    scored = score_detections(impacts, events, [(t + boot, p) for t, p in flight.strikes])
    s = Score(impacts=len(impacts), flight_s=flight.duration_s)
    s.detected = len(scored.matched)
    s.latencies_s = [lat for _, _, lat in scored.matched]
    s.localised_of_seen = (len(scored.matched), len(scored.matched) + len(scored.wrong_rotor))
    s.false_positives = len(scored.false_alarms)
    return s


#: Clean flights the station identifies each vehicle on before it is scored (``identify_vehicle``): seeds
#: no threshold was tuned on and no score is taken from.
IDENTIFY_SEEDS = (900, 901)


@dataclass(frozen=True)
class Identified:
    """What the station learned of a vehicle on its first flights, and what the detector takes from it."""

    fit: MotorFit
    command_period_s: float  # the median interval of the commands received

    @property
    def link_delay_s(self) -> float:
        """The link's delay: the fitted delay less the hold's mean lag (half a command period; the fitted
        delay counts it, and the detector, which holds each command too, wants it counted)."""
        return self.fit.delay_s - 0.5 * self.command_period_s

    def detector_params(self) -> dict[str, float]:
        if not self.fit.converged:
            return {}
        return {
            "motor_tau_s": self.fit.tau_s,
            "command_exponent": min(1.0, max(0.1, self.fit.exponent)),
            "autopilot_delay_s": self.fit.delay_s,
        }


def identify_vehicle(
    variant: Variant | None = None, arena_air: bool = False, realistic: bool = True, rate_hz: int = 1000
) -> Identified | None:
    """Fly the ``IDENTIFY_SEEDS`` clean flights (takeoff, steps, a circle, landing) and fit the command
    model to the fast speeds the pipeline measures against the commands as the link delivers them
    (``core.identify.fit_motor``), as the station does on a new vehicle's first flights."""
    v = variant or Variant()
    esc = esc_outputs(v.esc)
    times, speeds, t_cmd, cmds, gaps = [], [], [], [], []
    offset = 0.0
    for seed in IDENTIFY_SEEDS:
        rec = fly("clean", seed, arena_air, v)
        board = BoardSim(
            rec, rate_hz=rate_hz, ppr=2048, seed=seed,
            imperfections=EncoderImperfections.realistic() if realistic else None,
        )  # fmt: skip
        recorder = _SpeedRecorder()
        pipe = EncoderPipeline(recorder)
        for frame in board.sample_many(np.arange(int(rec.duration_s * rate_hz)) / rate_hz):
            pipe.process(frame)
        boot = board.boot_t_us / 1e6
        times.append(np.array([x[0] for x in recorder.samples]) - boot + offset)
        speeds.append(np.array([x[1] for x in recorder.samples]))
        rx = v.link.receipts(rec, 0.0, seed, esc)
        t_cmd.append(np.array([x[0] for x in rx]) + offset)
        cmds.append(np.array([x[1] for x in rx]))
        gaps.append((offset + rec.duration_s, offset + rec.duration_s + 100.0))
        offset += rec.duration_s + 100.0
    tc = np.concatenate(t_cmd)
    fit = fit_motor(np.concatenate(times), np.concatenate(speeds), tc, np.concatenate(cmds), exclude=gaps)
    if fit is None:
        return None
    return Identified(fit, float(np.median(np.diff(t_cmd[0]))))


def true_motor_lag_s(variant: Variant | None = None) -> float:
    """The emulated motor's lag about hover, the bench's truth (``retune.rotor_lag_s``: the physics'
    own answer to a small step, not a parameter of it)."""
    v = variant or Variant()
    return rotor_lag_s(vehicle(False, 0, v.rotor_inertia_scale, v.motor_kv_scale))


def _one_flight(
    job: tuple[str, int, bool, tuple[int, ...], dict[str, dict[str, float]], bool, Variant],
) -> list[Score]:
    """One flight flown and scored for every row and rate (a worker's unit: flights are independent)."""
    kind, seed, arena_air, rates, params, realistic, variant = job
    rec = fly(kind, seed, arena_air, variant)
    imperfect = EncoderImperfections.realistic() if realistic else None
    esc = esc_outputs(variant.esc)
    return [
        score(rec, det, rate, params.get(det), autopilot=variant.link if ap else None, imperfections=imperfect, esc=esc)
        for _, det, ap in ROWS
        for rate in rates
    ]


def evaluate(
    flights: int = 10,
    rates: tuple[int, ...] = (50, 1000),
    params: dict[str, dict[str, float]] | None = None,
    first_seed: int = 0,
    arena_air: bool = False,
    *,
    clean_flights: int | None = None,
    realistic: bool = True,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    variant: Variant | None = None,
    identified: Identified | None = None,
) -> dict[tuple[str, int], Score]:
    """``flights`` of each kind (``clean_flights`` collision-free ones, default as many), on ``workers``
    processes (default one per core), of the default vehicle and link or ``variant``; ``identified``: the
    command model ``ours`` takes (its parameters, unless ``params`` sets them)."""
    params = dict(params or {})
    if identified is not None:
        params["ours"] = {**identified.detector_params(), **params.get("ours", {})}
    n_clean = flights if clean_flights is None else clean_flights
    jobs = [
        (kind, first_seed + seed, arena_air, rates, params, realistic, variant or Variant())
        for kind in KINDS
        for seed in range(n_clean if kind == "clean" else flights)
    ]
    keys = [(row, rate) for row, _, _ in ROWS for rate in rates]
    out = {key: Score() for key in keys}
    for scores in map_jobs(_one_flight, jobs, workers, progress, start_method="spawn"):
        for key, sc in zip(keys, scores, strict=True):
            out[key].add(sc)
    return out


class _SpeedRecorder:
    """A stand-in detector that keeps the fast speeds the pipeline hands ``ours`` (same window)."""

    name = "recorder"

    def __init__(self) -> None:
        self.speed_window_s = OURS_PARAMS["speed_window_s"].default
        self.samples: list[tuple[float, tuple[float, ...]]] = []

    def update(self, t_s: float, rpm: Any) -> None:
        self.samples.append((t_s, tuple(rpm)))

    def config(self) -> dict[str, float]:
        return {}

    def reconfigure(self, **values: float) -> None:
        pass

    def reset(self) -> None:
        self.samples.clear()

    def forget_samples(self) -> None:
        pass


def speed_noise(rate_hz: int = 1000, seed: int = 3) -> dict[str, float]:
    """The yaw-mode estimate's noise (std of the relative change over ``ours``' horizon; what it fires on)
    hovering before the bar comes (hover flight ``seed``, 3.5-4.9 s, after 1.5 s in which the periodic model
    learns): ideal encoders, realistic ones as they read, and realistic ones with the periodic errors taken
    out."""
    rec = fly("hover", seed)
    times = np.arange(round(2.9 * rate_hz)) / rate_hz + 2.0
    horizon_s = OURS_PARAMS["horizon_s"].default
    spin = np.array([p.spin for p in PROPELLERS], dtype=float)
    out = {}
    for name, imperfect, periodic in (
        ("ideal", None, True),
        ("realistic, raw", EncoderImperfections.realistic(), False),
        ("realistic, corrected", EncoderImperfections.realistic(), True),
    ):
        board = BoardSim(rec, rate_hz=rate_hz, ppr=2048, seed=seed, imperfections=imperfect)
        recorder = _SpeedRecorder()
        pipe = EncoderPipeline(recorder)
        if not periodic:
            pipe.periodic = None
        for frame in board.sample_many(times):
            pipe.process(frame)
        t = np.array([x[0] for x in recorder.samples]) - board.boot_t_us / 1e6
        rpm = np.array([x[1] for x in recorder.samples])
        ref = np.searchsorted(t, t - horizon_s)
        keep = (t >= 3.5) & (ref > 0)
        rel = rpm[keep] / rpm[ref[keep]] - 1.0
        out[name] = float(np.std(rel @ spin))
    return out
