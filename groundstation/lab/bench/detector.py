"""``tombo-gs bench detector``: its flags, its tables (with the false alarms' Poisson bounds and the identification
against the truth), and the vehicle-variant flags it shares with ``bench reaction``; the flights and their
scoring are ``detection``'s."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from groundstation.config import Config
from groundstation.core.detector import DETECTORS
from groundstation.core.errors import ConfigError
from groundstation.lab.bench.detection import (
    IDENTIFY_SEEDS,
    AutopilotLink,
    Identified,
    Score,
    Variant,
    evaluate,
    identify_vehicle,
    parse_variants,
    speed_noise,
    true_motor_lag_s,
)


def detector_list(text: str, flag: str) -> tuple[str, ...]:
    """A comma-separated list of detector names, each one the station knows."""
    names = tuple(d.strip() for d in text.split(",") if d.strip())
    unknown = [d for d in names if d not in DETECTORS]
    if unknown:
        raise ConfigError(f"unknown detector {unknown[0]!r} in {flag}; known: {', '.join(sorted(DETECTORS))}")
    return names


def add_variant_arguments(p: argparse.ArgumentParser) -> None:
    """The flags that make the emulated vehicle and its command link another vehicle's."""
    g = p.add_argument_group("vehicle variant (defaults: the emulated S5 and its companion link)")
    g.add_argument("--link-delay-ms", type=float, help="how late the motor commands arrive (default 8)")
    g.add_argument("--link-jitter-ms", type=float, help="+- this much, uniform (default 4)")
    g.add_argument("--link-rate-hz", type=float, help="how often PX4 sends them (default 100)")
    g.add_argument("--rotor-inertia-scale", type=float, default=1.0, help="motor rotor + propeller inertia, x")
    g.add_argument("--motor-kv-scale", type=float, default=1.0, help="the motors' KV, x")
    g.add_argument("--esc", choices=("dshot", "pwm"), default="dshot", help="the ESCs' protocol (default dshot)")


def variant_from_args(args: argparse.Namespace) -> Variant:
    """The ``Variant`` the single-variant flags describe (the default one when none is given)."""
    base = AutopilotLink()
    link = AutopilotLink(
        rate_hz=args.link_rate_hz if args.link_rate_hz is not None else base.rate_hz,
        delay_s=args.link_delay_ms / 1e3 if args.link_delay_ms is not None else base.delay_s,
        jitter_s=args.link_jitter_ms / 1e3 if args.link_jitter_ms is not None else base.jitter_s,
    )
    if not (link.rate_hz > 0.0 and link.delay_s >= 0.0 and 0.0 <= link.jitter_s <= link.delay_s):
        raise ConfigError("--link-rate-hz must be positive and 0 <= --link-jitter-ms <= --link-delay-ms")
    if not (args.rotor_inertia_scale > 0.0 and args.motor_kv_scale > 0.0):
        raise ConfigError("--rotor-inertia-scale and --motor-kv-scale must be positive")
    variant = Variant("custom", link, args.rotor_inertia_scale, args.motor_kv_scale, args.esc)
    default = Variant()
    return default if variant == Variant("custom", default.link, 1.0, 1.0, default.esc) else variant


def poisson_interval(count: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact (Garwood) interval on a Poisson count: the false alarms' rate bounds."""
    from scipy.stats import chi2

    a = 1.0 - confidence
    lo = 0.0 if count == 0 else float(chi2.ppf(a / 2, 2 * count)) / 2
    return lo, float(chi2.ppf(1 - a / 2, 2 * count + 2)) / 2


def render(
    results: dict[tuple[str, int], Score], flights: int, wall_s: float, clean_flights: int | None = None,
    realistic: bool = True, variant: Variant | None = None, identified: Identified | None = None,
    identify: bool = False,
) -> str:  # fmt: skip
    first = next(iter(results.values()))
    hours = first.flight_s / 3600.0
    clean = flights if clean_flights is None else clean_flights
    encoders = "realistic encoders (EncoderImperfections.realistic)" if realistic else "ideal encoders"
    v = variant or Variant()
    vehicle_text = (
        f"ours fed the motor commands at {v.link.describe()}"
        if v == Variant()
        else f"vehicle variant {v.name}: {v.describe()}"
    )
    lines = [
        f"Detector evaluation: {flights} flights each of hover strikes and bar passes, {clean} collision-free "
        f"hard flights ({hours:.2f} h of flight, {first.impacts} impacts), {encoders}; "
        f"{vehicle_text}; {wall_s:.0f} s",
    ]
    if identify:
        lines.append("ours reads the commands through the command model the station identified on the vehicle:")
        lines.append(identification_line(v, identified))
    lines.append(HEADER)
    lines += rows(results)
    return "\n".join(lines)


HEADER = (
    f"{'detector':<10}{'rate':>6}{'recall':>8}{'precision':>10}{'F1':>7}{'localised':>11}"
    f"{'FP/h':>8}{'latency p50':>13}{'p99 [ms]':>10}   false alarms (FP/h 95 % interval)"
)


def rows(results: dict[tuple[str, int], Score], prefix: str = "") -> list[str]:
    """One line per detector and rate, under ``HEADER`` (``prefix``: a column before it)."""
    lines = []
    for (det, rate), s in results.items():
        loc, seen = s.localised_of_seen
        lo, hi = poisson_interval(s.false_positives)
        per_h = 3600.0 / s.flight_s if s.flight_s else 0.0
        lines.append(
            f"{det:<10}{rate:>6}{s.recall:8.3f}{s.precision:10.3f}{s.f1:7.3f}{(loc / seen if seen else 1.0):11.3f}"
            f"{s.fp_per_hour:8.1f}{s.latency_ms(50):13.1f}{s.latency_ms(99):10.1f}"
            f"   {s.false_positives} ({lo * per_h:.1f} - {hi * per_h:.1f})"
        )
    return [prefix + line for line in lines]


#: What the identification must reach against the truth (issue targets): the lag within 20 %, the
#: link's delay within 5 ms.
LAG_TOLERANCE = 0.2


DELAY_TOLERANCE_S = 0.005


def identification_line(variant: Variant, identified: Identified | None) -> str:
    """The identified command model against the emulated vehicle's truth, one line."""
    if identified is None:
        return f"  {variant.name}: not identified (too little data on the identification flights)"
    fit = identified.fit
    true_lag, true_delay = true_motor_lag_s(variant), variant.link.delay_s
    lag_err = fit.tau_s / true_lag - 1.0
    delay_err = identified.link_delay_s - true_delay
    ok = abs(lag_err) <= LAG_TOLERANCE and abs(delay_err) <= DELAY_TOLERANCE_S and fit.converged
    return (
        f"  {variant.name}: identified on {len(IDENTIFY_SEEDS)} clean flights: motor lag {fit.tau_s * 1e3:.0f} ms "
        f"(true {true_lag * 1e3:.0f} ms, {lag_err:+.0%}), link delay {identified.link_delay_s * 1e3:.1f} ms (true "
        f"{true_delay * 1e3:.1f} ms, {delay_err * 1e3:+.1f}), exponent {fit.exponent:.2f}, R2 {fit.r2:.2f}"
        + ("" if fit.converged else " NOT CONVERGED: ours kept its configured model")
        + ("" if ok else f"  MISS (targets: lag within {LAG_TOLERANCE:.0%}, delay within "
           f"{DELAY_TOLERANCE_S * 1e3:.0f} ms)")
    )  # fmt: skip


def render_variants(
    results: list[tuple[Variant, dict[tuple[str, int], Score]]], flights: int, wall_s: float,
    clean_flights: int | None = None, realistic: bool = True,
    identified: dict[str, Identified | None] | None = None,
) -> str:  # fmt: skip
    """One table for every variant: the same rows per variant, the variant's name first."""
    first = next(iter(results[0][1].values()))
    clean = flights if clean_flights is None else clean_flights
    encoders = "realistic encoders" if realistic else "ideal encoders"
    width = max(len(v.name) for v, _ in results) + 2
    lines = [
        f"Detector evaluation by vehicle variant: {flights} flights each of hover strikes and bar passes, {clean} "
        f"collision-free hard flights per variant ({first.flight_s / 3600.0:.2f} h of flight each), {encoders}; "
        f"the same detector configuration for every variant; {wall_s:.0f} s",
    ]
    lines += [f"  {v.name}: {v.describe()}" for v, _ in results]
    if identified is not None:
        lines.append("ours reads the commands through the command model the station identified on each vehicle:")
        lines += [identification_line(v, identified.get(v.name)) for v, _ in results]
    lines.append(f"{'variant':<{width}}" + HEADER)
    for v, res in results:
        lines += rows(res, f"{v.name:<{width}}")
    return "\n".join(lines)


def run(flights: int = 10) -> str:
    t0 = time.perf_counter()
    results = evaluate(flights)
    return render(results, flights, time.perf_counter() - t0)


def as_rows(results: dict[tuple[str, int], Score]) -> list[dict[str, Any]]:
    return [
        {
            "detector": det,
            "rate_hz": rate,
            "false_positives": s.false_positives,
            "flight_h": s.flight_s / 3600.0,
            "fp_per_hour_95": [b * 3600.0 / s.flight_s for b in poisson_interval(s.false_positives)],
            "recall": s.recall,
            "precision": s.precision,
            "f1": s.f1,
            "fp_per_hour": s.fp_per_hour,
            "latency_p50_ms": s.latency_ms(50),
            "latency_p99_ms": s.latency_ms(99),
        }
        for (det, rate), s in results.items()
    ]


# --- tombo-gs bench detector --------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--flights", type=int, default=10, help="flights of each kind: hover strikes, passes, clean")
    p.add_argument("--first-seed", type=int, default=0, help="seed of the first flight (thresholds were tuned on 0-9)")
    p.add_argument("--json", action="store_true", help="also print the figures as JSON")
    p.add_argument(
        "--arena-air", action="store_true", help="fly in the chapter-3 arena's slow air, with the Tombo thrust wander"
    )
    p.add_argument("--clean-flights", type=int, help="collision-free hard flights (default: as many as --flights)")
    p.add_argument(
        "--ideal-encoders", action="store_true", help="encoders without eccentricity, ripple, vibration or noise"
    )
    p.add_argument("--workers", type=int, help="worker processes (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    add_variant_arguments(p)
    p.add_argument(
        "--no-identify",
        action="store_true",
        help="ours keeps its configured command model instead of the one identified on the vehicle's first flights",
    )
    p.add_argument(
        "--variants",
        metavar="LIST",
        help="score named vehicle variants, one table row per variant and detector: 'all' or a comma list of "
        "default, radio, slow-rotor, fast-rotor, pwm, combined (the single-variant flags then are refused)",
    )


def main(args: argparse.Namespace, cfg: Config) -> int:
    if args.flights < 1 or (args.clean_flights is not None and args.clean_flights < 0):
        raise ConfigError("--flights must be at least 1 and --clean-flights at least 0")
    variant = variant_from_args(args)
    variants = None
    if args.variants is not None:
        if variant.name != "default":
            raise ConfigError("--variants names whole vehicles: give it alone, or the single-variant flags alone")
        try:
            variants = parse_variants(args.variants)
        except ValueError as exc:
            raise ConfigError(f"--variants: {exc}") from None
    t0 = time.perf_counter()

    def progress(done: int, total: int) -> None:
        if not args.quiet and (done == total or done % max(1, total // 20) == 0):
            print(f"  {done}/{total} flights scored, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)

    identified: dict[str, Any] = {}

    def one(v: Variant) -> dict[tuple[str, int], Score]:
        if not args.no_identify:
            identified[v.name] = identify_vehicle(v, args.arena_air, not args.ideal_encoders)
        return evaluate(
            args.flights,
            first_seed=args.first_seed,
            arena_air=args.arena_air,
            clean_flights=args.clean_flights,
            realistic=not args.ideal_encoders,
            workers=args.workers,
            progress=progress,
            variant=v,
            identified=identified.get(v.name),
        )

    if variants is not None:
        table = []
        for v in variants:
            if not args.quiet:
                print(f"variant {v.name}: {v.describe()}", file=sys.stderr, flush=True)
            table.append((v, one(v)))
        wall = time.perf_counter() - t0
        print(
            render_variants(
                table, args.flights, wall, args.clean_flights, realistic=not args.ideal_encoders,
                identified=None if args.no_identify else identified,
            )
        )  # fmt: skip
        if args.json:
            print(json.dumps([{"variant": v.name, **row} for v, res in table for row in as_rows(res)]))
        return 0
    results = one(variant)
    print(
        render(
            results, args.flights, time.perf_counter() - t0, args.clean_flights, realistic=not args.ideal_encoders,
            variant=variant, identified=identified.get(variant.name), identify=not args.no_identify,
        )
    )  # fmt: skip
    if not args.ideal_encoders:
        for rate in (1000, 50):
            n = speed_noise(rate)
            print(
                f"encoder noise at {rate} Hz (std of the yaw-mode estimate hovering, hover flight 3): ideal "
                f"{n['ideal']:.2%}, realistic {n['realistic, raw']:.2%} as read, {n['realistic, corrected']:.2%} "
                "with the periodic errors learned and taken out"
            )
    if args.json:
        print(json.dumps(as_rows(results)))
    return 0
