"""``tombo-gs bench detector``: its flags and its tables, and the vehicle-variant flags it shares with ``bench
reaction``; the flights and their scoring are ``detection``'s."""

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
    AutopilotLink,
    Score,
    Variant,
    as_rows,
    evaluate,
    identify_vehicle,
    parse_variants,
    render,
    render_variants,
    speed_noise,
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
