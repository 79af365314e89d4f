"""Obstacle bearing from the blade angle (``tombo-gs bench bearing``): emulated impacts on the chapter-4.1
Tombo propeller at random bearings, speeds, intrusions and obstacle materials, read by an emulated
encoder with an index channel at each frame rate, and the bearing estimated by ``core.bearing`` beside
the obstacle's true bearing.

Per impact: the propeller free-runs at 3000-5500 rpm (the S5 drone's flight speeds); an obstacle (foam or
the padded carbon of chapter 3) enters the disc at a random radius between the hub and the tip, at a
bearing within 90 degrees of the arm's outward direction (the half-disc an obstacle outside the airframe
meets first), for 20-60 ms. The board samples the cumulative count at the frame rate with a random phase
and latches the count at every index pulse (wing 0 at the index angle). The estimator is given the arm's
direction as its prior, nothing else. The hub rule, today's collision map, places the obstacle on the arm:
its error is printed beside.

With ``flights``: the pass flights of ``bench reaction`` (the HIL scenario's flight past the heavy bar,
lock-step, the service's pipeline and sequencer) flown on the same seeds with the hub rule and with the
bearing (the board's index latches, the pipeline's estimate, the sequencer's new detour): how far the
detour went beyond the straight line, how long to the target, repeat contacts, crashes, and the bearing's
error in flight against the physics' record of where the bar met the blade.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from emulators.physics.propeller import PlanarObstacle, PropellerLog, TomboPropeller
from emulators.physics.world import MATERIALS
from groundstation.config import Config
from groundstation.core import protocol
from groundstation.core.bearing import TWO_PI, CountSample, angle_error_rad, estimate_bearing
from groundstation.lab.bench.detector import detector_list
from groundstation.lab.pool import map_jobs

RATES_HZ = (50, 250, 1000)
RPM_RANGE = (3000.0, 5500.0)
RADIUS_RANGE_M = (0.05, 0.11)  # the hub's half-length is 0.029 m, the tip 0.115 m (Table 4.2)
PRESENT_RANGE_S = (0.02, 0.06)
#: The impact comes after this much steady rotation (the estimator's baseline needs four frame intervals
#: before it, 80 ms at 50 Hz) and the record runs this long after it (two frames after the onset).
IMPACT_AFTER_S = 0.12
RECORD_AFTER_S = 0.1


@dataclass(frozen=True)
class ImpactResult:
    seed: int
    rate_hz: int
    rpm: float
    radius_m: float
    material: str
    true_bearing_rad: float
    estimated: bool
    error_deg: float | None  # the estimate's
    hub_rule_error_deg: float  # the arm direction's
    onset_error_ms: float | None  # estimated onset - first impact
    wrong_wing: bool


def _counts(t_log: np.ndarray, angle_log: np.ndarray, offset_rad: float, t_s: float, cpr: int) -> tuple[int, int]:
    """The board at time t: the cumulative count, and the count latched at the last index pulse (wing 0
    passing the index angle: the hub angle ``offset_rad`` + 2 pi n)."""
    count_rad = TWO_PI / cpr
    a = float(np.interp(t_s, t_log, angle_log))
    n = math.floor((a - offset_rad) / TWO_PI)
    return math.floor(a / count_rad), math.floor((offset_rad + n * TWO_PI) / count_rad)


def run_impact(seed: int, rate_hz: int) -> ImpactResult:
    rng = np.random.default_rng(seed)
    w0 = rng.uniform(*RPM_RANGE) * TWO_PI / 60.0
    radius = rng.uniform(*RADIUS_RANGE_M)
    arm = rng.uniform(0.0, TWO_PI)
    bearing = (arm + rng.uniform(-math.pi / 2.0, math.pi / 2.0)) % TWO_PI
    material = str(rng.choice(["foam", "carbon"]))
    present = rng.uniform(*PRESENT_RANGE_S)
    t_in = IMPACT_AFTER_S + rng.uniform(0.0, 0.02)
    phase = rng.uniform(0.0, 1.0 / rate_hz)

    p = TomboPropeller()
    v = p.voltage_for_speed(w0)
    p.spin_up(v)
    p.th1 = rng.uniform(0.0, TWO_PI)
    offset = p.angle_total - p.th1  # the encoder's count of wing 0 at the index angle
    obs = PlanarObstacle(radius, bearing, lambda t: t_in <= t < t_in + present, contact=MATERIALS[material])
    p.log = PropellerLog()
    p.log.t.append(p.t)
    p.log.angle.append(p.angle_total)
    p.step(t_in + RECORD_AFTER_S + 3.0 / rate_hz, v, obs)
    t_log, angle_log = np.array(p.log.t), np.array(p.log.angle)
    cpr = protocol.counts_per_rev(protocol.DEFAULT_PPR)
    samples = []
    t = phase
    while t <= t_log[-1]:
        count, index_count = _counts(t_log, angle_log, offset, t, cpr)
        samples.append(CountSample(t, count, index_count))
        t += 1.0 / rate_hz
    hub_err = math.degrees(angle_error_rad(arm, bearing))
    common: dict[str, Any] = {
        "seed": seed,
        "rate_hz": rate_hz,
        "rpm": round(w0 * 60.0 / TWO_PI),
        "radius_m": round(radius, 4),
    }
    common |= {"material": material, "true_bearing_rad": bearing, "hub_rule_error_deg": hub_err}
    est = estimate_bearing(samples, cpr, prior_rad=(arm,)) if p.impact_times else None
    if est is None:
        return ImpactResult(**common, estimated=False, error_deg=None, onset_error_ms=None, wrong_wing=False)
    err = angle_error_rad(est.bearing_rad, bearing)
    other = angle_error_rad(est.candidates[1 - est.wing], bearing)
    return ImpactResult(
        **common,
        estimated=True,
        error_deg=math.degrees(err),
        onset_error_ms=(est.onset.t_s - p.impact_times[0]) * 1e3,
        wrong_wing=other < err,
    )


def _job(job: tuple[int, int]) -> ImpactResult:
    return run_impact(*job)


def run(impacts: int, rates_hz: tuple[int, ...] = RATES_HZ, workers: int | None = None) -> list[ImpactResult]:
    jobs = [(seed, rate) for rate in rates_hz for seed in range(impacts)]
    return list(map_jobs(_job, jobs, workers, chunksize=8))


def table(results: list[ImpactResult]) -> str:
    lines = []
    for rate in dict.fromkeys(r.rate_hz for r in results):
        mine = [r for r in results if r.rate_hz == rate]
        errs = [r.error_deg for r in mine if r.error_deg is not None]
        if not errs:
            lines.append(f"bearing error at {rate} Hz: no estimate (n=0 of {len(mine)})")
            continue
        med, p90 = (float(x) for x in np.percentile(errs, [50, 90]))
        hub = [r.hub_rule_error_deg for r in mine]
        onset = [abs(r.onset_error_ms) for r in mine if r.onset_error_ms is not None]
        lines.append(f"bearing error at {rate} Hz: median {med:.1f} deg, p90 {p90:.1f} deg (n={len(errs)})")
        lines.append(
            f"  hub rule (the arm's direction): median {np.median(hub):.1f} deg, p90 {np.percentile(hub, 90):.1f} deg; "
            f"onset |error| median {np.median(onset):.2f} ms; wrong wing {sum(r.wrong_wing for r in mine)}; "
            f"no estimate {len(mine) - len(errs)}"
        )
    return "\n".join(lines)


# --- the pass flights: hub rule against the bearing ------------------------------------------------


def _flight(job: tuple[int, str, str, int]):
    from groundstation.lab.bench.reaction import run_pass_trial

    seed, detector, rule, rate_hz = job
    return run_pass_trial(seed, detector, rate_hz, map_rule=rule)


def run_flights(flights: int, detectors: tuple[str, ...] = ("ours",), rate_hz: int = 1000, workers: int | None = None):
    jobs = [(seed, det, rule, rate_hz) for det in detectors for rule in ("hub", "bearing") for seed in range(flights)]
    return list(map_jobs(_flight, jobs, workers, chunksize=2))


def flights_table(results) -> str:
    def spread(values: list[float], fmt: str) -> str:
        if not values:
            return "-"
        return " / ".join(format(float(v), fmt) for v in np.percentile(values, [50, 90]))

    lines = [
        f"Pass flights past the heavy bar ({results[0].rate_hz} Hz encoders, the same seeds for each rule): "
        "hub rule vs blade bearing",
        f"{'detector':<9} {'map':<8} {'struck':>6} {'reached':>8} {'crashed':>8} {'repeat':>7} "
        f"{'detour p50 / p90 [m]':>21} {'to target p50 / p90 [s]':>24} {'bearing err p50 / p90':>22}",
    ]
    summary = []
    for det in dict.fromkeys(r.detector for r in results):
        detour_p50 = {}
        for rule in ("hub", "bearing"):
            mine = [r for r in results if r.detector == det and r.map_rule == rule and r.impact_s is not None]
            n = len(mine)
            detours = [r.detour_m for r in mine if r.detour_m is not None]
            times = [r.time_to_reach_s for r in mine if r.time_to_reach_s is not None]
            errs = [r.bearing_error_deg for r in mine if r.bearing_error_deg is not None]
            detour_p50[rule] = float(np.median(detours)) if detours else math.nan
            reached, crashed = sum(r.reached for r in mine), sum(r.crashed for r in mine)
            lines.append(
                f"{det:<9} {rule:<8} {n:6d} {reached:4d}/{n:<3d} {crashed:8d} "
                f"{sum(r.repeat_contacts > 0 for r in mine):7d} {spread(detours, '.2f'):>21} "
                f"{spread(times, '.2f'):>24} {spread(errs, '.0f') + (' deg' if errs else ''):>22}"
            )
        saved = 1.0 - detour_p50["bearing"] / detour_p50["hub"]
        summary.append(f"detour with the bearing ({det}): {100.0 * saved:.0f} % shorter (p50)")
    lines += summary
    lines.append(
        "detour: path flown from the first strike to the target beyond the straight line between them (reached "
        "flights); repeat: a contact episode begun after a detected one; bearing err: the first bearing of a flight "
        "against the physics' impact it timed."
    )
    return "\n".join(lines)


# --- tombo-gs bench bearing ---------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--impacts", type=int, default=300, help="emulated impacts per frame rate (default 300)")
    p.add_argument("--rate-hz", type=int, default=None, help="one frame rate (default: 50, 250 and 1000)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument(
        "--flights", type=int, default=0, help="also fly this many pass flights per rule: hub rule vs bearing (0: none)"
    )
    p.add_argument("--detectors", default="ours", help="detectors for the pass flights, comma-separated (ours)")


def main(args: argparse.Namespace, cfg: Config) -> int:
    rates = (args.rate_hz,) if args.rate_hz else RATES_HZ
    t0 = time.perf_counter()
    results = run(args.impacts, rates, workers=args.workers)
    print(f"Obstacle bearing from the blade angle: {args.impacts} emulated impacts per rate, "
          f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
    print(table(results))
    if args.flights:
        detectors = detector_list(args.detectors, "--detectors")
        t0 = time.perf_counter()
        flown = run_flights(args.flights, detectors, workers=args.workers)
        print(f"({len(flown)} pass flights in {time.perf_counter() - t0:.0f} s)")
        print(flights_table(flown))
    return 0
