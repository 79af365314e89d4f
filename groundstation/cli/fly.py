"""The commands that fly: ``run`` beside a real drone, ``preflight`` of its PX4, ``sim`` with the emulators."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from groundstation import config, logs
from groundstation.cli.options import (
    add_api_address,
    add_baud,
    add_bus,
    add_common,
    add_flight,
    add_pipeline,
    build_config,
    bus_overrides,
    flight_overrides,
    serve_until_stopped,
)
from groundstation.core.errors import ConfigError

if TYPE_CHECKING:
    from emulators.hil import VehicleVariant
    from groundstation.lab.hil_session import HILSummary
    from groundstation.lab.sim import SimSummary

log = logging.getLogger("tombo.cli")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("run", help="run the service beside a real drone (encoder board on serial)")
    add_common(p)
    add_pipeline(p)
    p.add_argument("--serial", help="board URL: /dev/ttyUSB0, a pty path, socket://HOST:PORT, loop://")
    add_baud(p)
    p.add_argument("--raw-log", metavar="FILE", help="write the exact received bytes here for replay")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument(
        "--mavlink",
        metavar="URL",
        help="PX4 link for reactions, e.g. udpin://0.0.0.0:14540 (SITL, companion) or serial:///dev/ttyACM0:921600",
    )
    p.add_argument("--mission", metavar="FILE", help="scenario TOML whose [[mission]] steps the service flies")
    p.add_argument("--store", metavar="FILE", help="SQLite file for events and reactions (default under runs/)")
    p.add_argument("--connect-timeout", type=float, default=20.0, help="seconds to wait for the autopilot")
    p.add_argument(
        "--on-encoder-loss",
        choices=["continue", "hold", "land"],
        help="when the encoder link drops in flight (default continue: fly the plan, detection off, warn)",
    )
    p.add_argument(
        "--encoder-stall-ms",
        type=float,
        metavar="MS",
        help="no encoder frame for this long on an open port is an encoder loss (default 0: the larger of 10 frame "
        "periods and 50 ms)",
    )
    p.add_argument(
        "--on-store-failure",
        choices=["continue", "hold", "land"],
        help="when the store or raw log cannot be written, e.g. a full disk (default continue: records kept in "
        "memory and written when it works again)",
    )
    p.add_argument(
        "--on-shutdown", choices=["hold", "land", "none"], help="what PX4 is told on Ctrl-C while flying (hold)"
    )
    add_api_address(p)
    add_flight(p)
    add_bus(p, viewer_default="none")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("preflight", help="PX4's failsafe parameters and state, judged for offboard flight")
    add_common(p)
    p.add_argument(
        "--mavlink", metavar="URL", help="PX4 link, e.g. udpin://0.0.0.0:14540 or serial:///dev/ttyACM0:921600"
    )
    p.add_argument("--connect-timeout", type=float, default=20.0, help="seconds to wait for the autopilot")
    p.add_argument("--fix", action="store_true", help="offer to set each failed parameter, then check again")
    p.add_argument("--yes", action="store_true", help="with --fix: set them without asking")
    p.set_defaults(func=cmd_preflight)

    p = sub.add_parser("sim", help="emulated hardware-in-the-loop session, end to end")
    add_common(p)
    add_pipeline(p)
    _add_sim_variant(p)
    p.add_argument("--scenario", metavar="FILE", help="scenario TOML (default: built-in hover, bar strike, flight)")
    p.add_argument("--duration", type=float, help="flight length in seconds")
    p.add_argument("--rate", type=int, help="encoder frame rate in Hz")
    p.add_argument("--quiet", action="store_true", help="summary only (and warnings, unless --log-level)")
    p.add_argument("--profile", help="encoder-only session with a scripted rpm profile (collision, seed-hover, ...)")
    p.add_argument("--check", action="store_true", help="exit 1 unless every collision was detected on its propeller")
    p.add_argument(
        "--vehicles", type=int, default=1, help="with --profile: N boards and services (tombo1..N) on one bus"
    )
    add_api_address(p)
    p.add_argument(
        "--no-autopilot",
        action="store_true",
        help="fly the scenario's mission inside the emulator (no PX4 link, no reactions): the encoder path only",
    )
    p.add_argument(
        "--keep-running", action="store_true", help="stay up after the mission (REST, bus, view) until Ctrl-C"
    )
    p.add_argument(
        "--replug-every",
        type=float,
        default=0.0,
        metavar="S",
        help="fault injection: unplug the emulated encoder board every S s of flight (pty and path gone)",
    )
    p.add_argument(
        "--replug-down", type=float, default=0.3, metavar="S", help="how long each unplug lasts (default 0.3 s)"
    )
    p.add_argument(
        "--no-index",
        action="store_true",
        help="the emulated board has no encoder index channels (an old board): obstacles stay on the hub rule",
    )
    p.add_argument(
        "--print-scenario",
        action="store_true",
        help="print the built-in scenario (--no-autopilot: the lock-step one) as TOML and exit, to start your own",
    )
    add_flight(p)
    add_bus(p, viewer_default="rrd")
    p.set_defaults(func=cmd_sim)


def cmd_run(args: argparse.Namespace) -> int:
    from groundstation.io.sinks import ConsoleSink

    cfg = build_config(
        args,
        serial=args.serial,
        baud=args.baud,
        raw_log=args.raw_log,
        api_host=args.api_host,
        api_port=args.api_port,
        on_encoder_loss=args.on_encoder_loss,
        encoder_stall_ms=args.encoder_stall_ms,
        on_store_failure=args.on_store_failure,
        on_shutdown=args.on_shutdown,
        mavlink=args.mavlink,
        **flight_overrides(args),
        **bus_overrides(args),
    )
    if not cfg.serial:
        raise ConfigError("no serial port: pass --serial /dev/ttyUSB0 (or set TOMBO_GS_SERIAL)")
    flight_id = _flight_id()
    logs.set_context(flight_id=flight_id)
    if not cfg.mavlink:
        ignored = [
            flag
            for flag, given in (
                ("--mission", args.mission), ("--store", args.store), ("--forward", args.forward),
                ("--no-preflight", args.no_preflight), ("--on-shutdown", args.on_shutdown),
                ("--on-encoder-loss", args.on_encoder_loss), ("--on-store-failure", args.on_store_failure),
                ("--api-host", args.api_host),
                ("--api-port", args.api_port), ("--viewer", args.viewer), ("--zenoh-listen", args.zenoh_listen),
                ("--zenoh-connect", args.zenoh_connect), ("--no-bus", args.no_bus),
            )
            if given not in (None, False)
        ]  # fmt: skip
        if ignored:
            raise ConfigError(
                f"{', '.join(ignored)} need{'s' if len(ignored) == 1 else ''} the autopilot link: add --mavlink URL "
                "(without it `run` only reads the board and logs its detections)"
            )
        log.info("running encoder path on %s (no --mavlink: detections are logged, nothing is flown)", cfg.serial)
        stats, _ = asyncio.run(serve_until_stopped(cfg, [ConsoleSink()], args.duration))
        log.info("stopped: %d frames, %d detections", stats.frames, len(stats.events))
        return 0
    return asyncio.run(_run_with_autopilot(cfg, args, flight_id))


async def _run_with_autopilot(cfg: config.Config, args: argparse.Namespace, flight_id: str) -> int:
    from groundstation.app import SessionPlan, fly_session
    from groundstation.io.sinks import ConsoleSink

    mission = config.load_mission_file(args.mission) if args.mission else []
    store_path = Path(args.store) if args.store else _recent_unfinished_store(cfg)
    if store_path is None:
        store_path = Path(cfg.data_dir) / cfg.vehicle_id / flight_id / "groundstation.sqlite"
    if not cfg.raw_log:  # beside a real drone every byte from the board is kept with the flight
        cfg = cfg.replace(raw_log=str(store_path.parent / "frames.tomboraw"))
    plan = SessionPlan(
        cfg,
        cfg.mavlink,
        store_path,
        mission,
        cfg.planner(),
        rrd_path=store_path.parent / "flight.rrd",
        sinks=[ConsoleSink()],
        connect_timeout_s=args.connect_timeout,
        duration_s=args.duration,
        exit_after_mission=False,
    )
    await fly_session(plan)
    return 0


#: A flight whose service died (kill -9, a crash, power) is resumed by a `run` started within this long
#: of its store's last write; later, a new flight starts.
RESUME_WITHIN_S = 600.0


def _recent_unfinished_store(cfg: config.Config) -> Path | None:
    """The vehicle's newest flight store under data_dir, if its flight was never closed and it was
    written to in the last RESUME_WITHIN_S: the service before this one died mid-flight."""
    import sqlite3
    import time

    stores = sorted(Path(cfg.data_dir, cfg.vehicle_id).glob("*/groundstation.sqlite"), key=lambda p: p.stat().st_mtime)
    if not stores:
        return None
    newest = stores[-1]
    wal = newest.with_name(newest.name + "-wal")
    last_write = max(newest.stat().st_mtime, wal.stat().st_mtime if wal.exists() else 0.0)
    if time.time() - last_write > RESUME_WITHIN_S:
        return None
    try:
        with contextlib.closing(sqlite3.connect(f"file:{newest}?mode=ro", uri=True)) as db:
            row = db.execute(
                "SELECT flight_id FROM flights WHERE vehicle_id = ? AND ended_s IS NULL", (cfg.vehicle_id,)
            ).fetchone()
    except sqlite3.Error:
        return None
    if row is None:
        return None
    log.warning("flight %s in %s was never closed: resuming it (its service was killed or crashed)", row[0], newest)
    return newest


def _flight_id() -> str:
    import time

    return time.strftime("%Y%m%d-%H%M%S")


def cmd_preflight(args: argparse.Namespace) -> int:
    cfg = build_config(args, mavlink=args.mavlink)
    if not cfg.mavlink:
        raise ConfigError("no autopilot: pass --mavlink URL (e.g. udpin://0.0.0.0:14540, serial:///dev/ttyACM0:921600)")
    return asyncio.run(_preflight(cfg, args))


def _confirm(question: str) -> bool:
    """Ask on the terminal (or read the answer from a pipe); no answer is no."""
    print(f"{question} [y/N] ", end="", file=sys.stderr, flush=True)
    answer = sys.stdin.readline()
    if not sys.stdin.isatty():
        print(answer.strip(), file=sys.stderr)
    return answer.strip().lower() in ("y", "yes")


async def _preflight(cfg: config.Config, args: argparse.Namespace) -> int:
    from groundstation.core.preflight import fmt_value
    from groundstation.flight import preflight
    from groundstation.io.autopilot import AutopilotBridge

    bridge = AutopilotBridge(cfg.mavlink)
    try:
        await bridge.connect(timeout_s=args.connect_timeout, require_healthy=False)
        findings = await preflight(bridge, cfg)
        fixes = [f.fix for f in findings if not f.ok and f.fix is not None]
        if args.fix and fixes:
            for name, value in fixes:
                if args.yes or _confirm(f"set {name} to {fmt_value(name, value)}?"):
                    await bridge.set_param(name, value)
                    log.warning("set %s to %s", name, fmt_value(name, value))
            findings = await preflight(bridge, cfg)
        failed = [f for f in findings if not f.ok]
        for f in findings:
            if f.ok:
                log.info("ok: %s", f.line)
        for f in failed:
            print(f"FAIL: {f.line}", flush=True)
        if failed:
            hint = "" if args.fix else f"; `tombo-gs preflight --mavlink {cfg.mavlink} --fix` sets the parameters"
            log.error("preflight: %d of %d checks failed%s", len(failed), len(findings), hint)
            return 1
        log.info("preflight: ready to fly (%d checks)", len(findings))
        return 0
    finally:
        await bridge.close()


def cmd_sim(args: argparse.Namespace) -> int:
    from groundstation.lab.sim import SimOptions, is_profile_scenario, run_flight_sim, run_sim

    if args.print_scenario:
        from emulators.scenario import DEFAULT_HIL_SCENARIO, DEFAULT_SCENARIO

        print(DEFAULT_SCENARIO if args.no_autopilot else DEFAULT_HIL_SCENARIO, end="")
        return 0
    quiet = {"log_level": "WARNING"} if args.quiet and args.log_level is None else {}  # "summary only"
    cfg = build_config(
        args,
        api_host=args.api_host,
        api_port=args.api_port,
        **flight_overrides(args),
        **bus_overrides(args, "rrd"),
        **quiet,
    )
    logs.set_context(flight_id=_flight_id())
    encoder_only = is_profile_scenario(args.scenario) or args.profile is not None
    no_link = [
        flag
        for flag, given in (("--forward", args.forward), ("--no-preflight", args.no_preflight),
                            ("--keep-running", args.keep_running), ("--replug-every", args.replug_every),
                            ("--no-index", args.no_index), ("--esc", args.esc != "dshot"),
                            ("--link-delay-ms", args.link_delay_ms), ("--link-jitter-ms", args.link_jitter_ms),
                            ("--link-rate-hz", args.link_rate_hz),
                            ("--rotor-inertia-scale", args.rotor_inertia_scale != 1.0),
                            ("--motor-kv-scale", args.motor_kv_scale != 1.0))
        if given
    ]  # fmt: skip
    if (encoder_only or args.no_autopilot) and no_link:
        why = "an --profile session has no drone" if encoder_only else "--no-autopilot flies without a PX4 link"
        raise ConfigError(f"{', '.join(no_link)}: {why}, so there is nothing to apply it to")
    if args.vehicles > 1 and not encoder_only:
        raise ConfigError("--vehicles N runs N encoder boards: it needs --profile (e.g. --profile collision)")
    if encoder_only:
        opts = SimOptions.from_scenario(args.scenario) if args.scenario else SimOptions()
        if args.profile is not None:
            opts.profile = args.profile
        if args.duration is not None:
            opts.duration_s = args.duration
        if args.rate is not None:
            opts.rate_hz = args.rate
        if args.vehicles > 1:
            from groundstation.lab.sim import run_fleet_sim

            summaries = asyncio.run(run_fleet_sim(cfg, opts, args.vehicles, quiet=args.quiet))
            for vehicle, one in enumerate(summaries, start=1):
                print(one.render().replace("=== tombo-gs sim summary:", f"=== tombo{vehicle}:", 1))
            return 1 if args.check and not all(one.ok for one in summaries) else 0
        from groundstation.publishing import open_bus

        bus = open_bus(cfg)
        try:
            summary: SimSummary | HILSummary = asyncio.run(run_sim(cfg, opts, quiet=args.quiet, bus=bus))
        finally:
            bus.close()
    elif args.no_autopilot:
        summary = asyncio.run(run_flight_sim(cfg, args.scenario, quiet=args.quiet, duration_s=args.duration))
    else:
        from groundstation.lab.hil_session import run_hil_sim

        summary = asyncio.run(
            run_hil_sim(
                cfg,
                args.scenario,
                quiet=args.quiet,
                keep_running=args.keep_running,
                replug_every_s=args.replug_every,
                replug_down_s=args.replug_down,
                index_wired=not args.no_index,
                variant=_sim_variant(args),
            )
        )
    print(summary.render())
    return 1 if args.check and not summary.ok else 0


def _add_sim_variant(p: argparse.ArgumentParser) -> None:
    """The flags that make the emulated vehicle of a HIL session another vehicle, on another link."""
    g = p.add_argument_group("vehicle variant (defaults: the scenario's vehicle, UDP on this machine)")
    g.add_argument("--link-delay-ms", type=float, default=0.0, help="what PX4 sends arrives this much later")
    g.add_argument("--link-jitter-ms", type=float, default=0.0, help="+- this much, uniform, in order")
    g.add_argument("--link-rate-hz", type=float, default=0.0, help="PX4 sends its motor outputs at most this often")
    g.add_argument("--rotor-inertia-scale", type=float, default=1.0, help="motor rotor + propeller inertia, x")
    g.add_argument("--motor-kv-scale", type=float, default=1.0, help="the motors' KV, x")
    g.add_argument("--esc", choices=("dshot", "pwm"), default="dshot", help="the ESCs' protocol (DSHOT_CONFIG)")


def _sim_variant(args: argparse.Namespace) -> VehicleVariant:
    from emulators.hil import VehicleVariant

    if not (args.rotor_inertia_scale > 0.0 and args.motor_kv_scale > 0.0):
        raise ConfigError("--rotor-inertia-scale and --motor-kv-scale must be positive")
    if not (0.0 <= args.link_jitter_ms <= args.link_delay_ms <= 1000.0 and args.link_rate_hz >= 0.0):
        raise ConfigError("choose 0 <= --link-jitter-ms <= --link-delay-ms <= 1000 and --link-rate-hz >= 0")
    return VehicleVariant(
        args.rotor_inertia_scale, args.motor_kv_scale, args.esc, args.link_delay_ms / 1e3, args.link_jitter_ms / 1e3,
        args.link_rate_hz,
    )  # fmt: skip
