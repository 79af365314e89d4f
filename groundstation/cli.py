"""``tombo-gs``: the one entry point. Builds the Config once and turns errors into one line and an exit status."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from emulators.hil import VehicleVariant
    from groundstation.lab.bench.detection import Score, Variant

from groundstation import __version__, config, logs
from groundstation.core.errors import ConfigError, GroundStationError, UnavailableError
from groundstation.core.mission import OPERATOR_COMMANDS as API_COMMANDS

log = logging.getLogger("tombo.cli")


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML config file (section [groundstation] or top level)")
    p.add_argument("--vehicle-id", help="vehicle id used in logs, keys and files (default tombo1)")
    p.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"], help="log level (default INFO)")
    p.add_argument("--log-json", action="store_true", default=None, help="logs as JSON lines on stderr")


def _add_pipeline(p: argparse.ArgumentParser) -> None:
    p.add_argument("--detector", choices=["seed", "ours"], help="collision detector (default seed: Algorithm 4.1)")
    p.add_argument("--board-rate", type=int, metavar="HZ", help="set the board's frame rate on connect (e.g. 1000)")
    p.add_argument("--board-ppr", type=int, metavar="N", help="set the board's encoder PPR on connect")
    p.add_argument("--window-ms", type=float, help="speed window in ms (default 20, the seed's 50 Hz windows)")
    p.add_argument("--ppr", type=int, help="encoder PPR if the board sends no hello (default 2048)")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="detector parameter, e.g. --param r_collision=0.85 (repeatable)",
    )


def _add_bus(p: argparse.ArgumentParser, viewer_default: str | None = None) -> None:
    p.add_argument(
        "--zenoh-listen",
        metavar="EP[,EP]",
        help="Zenoh endpoints this process listens on (default tcp/127.0.0.1:7447; '' for none)",
    )
    p.add_argument("--zenoh-connect", metavar="EP[,EP]", help="Zenoh routers/peers to connect to, e.g. tcp/HOST:7447")
    p.add_argument("--no-bus", action="store_true", help="do not publish on Zenoh")
    if viewer_default is not None:
        p.add_argument(
            "--viewer",
            choices=["none", "rrd", "native", "web"],
            help=f"Rerun view: rrd writes flight.rrd beside the store, native spawns the viewer, web serves it "
            f"on localhost (default {viewer_default})",
        )


def _add_flight(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--forward",
        metavar="URL",
        help="forward MAVLink to and from a second endpoint while flying, e.g. udpout://127.0.0.1:14550 (QGC)",
    )
    p.add_argument(
        "--no-preflight", action="store_true", help="fly without judging PX4's failsafe parameters first (not advised)"
    )
    _add_esc_protocol(p, "PX4's motor outputs")


def _add_esc_protocol(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--esc-protocol",
        choices=["auto", "dshot", "pwm"],
        help=f"how {what} read as throttle (default auto: from DSHOT_CONFIG and PWM_MAIN_*)",
    )


def _flight_overrides(args: argparse.Namespace) -> dict[str, object]:
    return {
        "forward": getattr(args, "forward", None),
        "preflight": False if getattr(args, "no_preflight", False) else None,
        "esc_protocol": getattr(args, "esc_protocol", None),
    }


def _bus_overrides(args: argparse.Namespace, viewer_default: str = "none") -> dict[str, object]:
    return {
        "zenoh_listen": getattr(args, "zenoh_listen", None),
        "zenoh_connect": getattr(args, "zenoh_connect", None),
        "bus": False if getattr(args, "no_bus", False) else None,
        "viewer": getattr(args, "viewer", None) or (viewer_default if viewer_default != "none" else None),
    }


def _build_config(args: argparse.Namespace, **extra: object) -> config.Config:
    params: dict[str, float] = {}
    for item in getattr(args, "param", []) or []:
        name, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--param {item!r}: expected NAME=VALUE")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--param {item!r}: {value!r} is not a number") from None
    overrides = {
        "vehicle_id": getattr(args, "vehicle_id", None),
        "log_level": getattr(args, "log_level", None),
        "log_json": getattr(args, "log_json", None),
        "detector": getattr(args, "detector", None),
        "window_ms": getattr(args, "window_ms", None),
        "ppr": getattr(args, "ppr", None),
        "board_rate": getattr(args, "board_rate", None),
        "board_ppr": getattr(args, "board_ppr", None),
        "detector_params": params or None,
        **extra,
    }
    cfg = config.load(getattr(args, "config", None), os.environ, overrides)
    logs.setup(cfg.log_level, cfg.log_json)
    logs.set_context(vehicle_id=cfg.vehicle_id)
    return cfg


# --- run / monitor ----------------------------------------------------------------


async def _serve(cfg: config.Config, sinks: list, duration_s: float | None) -> object:  # type: ignore[type-arg]
    from groundstation.service import EncoderService, install_signal_handlers

    service = EncoderService(cfg, sinks)
    stop = asyncio.Event()
    install_signal_handlers(stop)
    if duration_s is not None:
        asyncio.get_running_loop().call_later(duration_s, stop.set)
    return await service.run(stop), service


def cmd_run(args: argparse.Namespace) -> int:
    from groundstation.io.sinks import ConsoleSink

    cfg = _build_config(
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
        **_flight_overrides(args),
        **_bus_overrides(args),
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
        stats, _ = asyncio.run(_serve(cfg, [ConsoleSink()], args.duration))  # type: ignore[misc]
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


def cmd_preflight(args: argparse.Namespace) -> int:
    cfg = _build_config(args, mavlink=args.mavlink)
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


def _api_call(api: str, method: str, path: str, token: str = "", body: dict[str, object] | None = None) -> object:
    """One REST call to a running service (stdlib only: a companion install has no HTTP client)."""
    import urllib.error
    import urllib.request

    api = api_url(api)
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(f"{api}{path}", data=data, method=method)
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=15) as resp:
            return json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as exc:
        try:
            detail = json.loads(exc.read()).get("detail")
        except (ValueError, AttributeError):
            detail = exc.reason
        if isinstance(detail, list):
            detail = "; ".join(f"{'.'.join(map(str, d.get('loc', [])))}: {d.get('msg')}" for d in detail)
        fix = (
            " — pass --token or set TOMBO_GS_TOKEN (the service names its token file at start)"
            if exc.code == 401
            else " (tombo-gs command kill --confirm-kill)"
            if "confirm" in str(detail)
            else ""
        )
        raise ConfigError(f"{method} {path}: HTTP {exc.code}: {detail}{fix}") from None
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        raise UnavailableError(
            f"no service at {api} ({reason}): is `tombo-gs run` or `sim --keep-running` up? "
            "A service started with --api-port P answers at --api http://127.0.0.1:P"
        ) from None


def api_url(api: str) -> str:
    """``--api`` as typed (``localhost:8001``, ``8001``, ``http://host:8001/``) as a base URL."""
    api = api.strip().rstrip("/")
    if api.isdigit():
        api = f"127.0.0.1:{api}"
    return api if "://" in api else f"http://{api}"


def _api_port(api: str) -> int | None:
    from urllib.parse import urlsplit

    try:
        return urlsplit(api_url(api)).port
    except ValueError:
        return None


def cmd_command(args: argparse.Namespace) -> int:
    cfg = _build_config(args)
    token = args.token or cfg.token
    if not token:  # a service started without one wrote its token here (mode 600)
        from groundstation.io.tokenfile import token_path_for

        path = token_path_for(cfg.token_file(), _api_port(args.api))
        token = path.read_text().strip() if path.exists() else ""
    body: dict[str, object] = {}
    if args.altitude_m is not None:
        body["altitude_m"] = args.altitude_m
    if args.position:
        try:
            body["position"] = [float(v) for v in args.position.split(",")]
        except ValueError:
            raise ConfigError(f"--position {args.position!r}: expected three numbers x,y,z in metres") from None
        body["frame"] = args.frame
    if args.confirm_kill:
        body["confirm"] = "kill"
    reply = _api_call(args.api, "POST", f"/commands/{args.name}", token, body or None)
    print(json.dumps(reply))
    return 0


def cmd_mission(args: argparse.Namespace) -> int:
    _build_config(args)
    progress = _api_call(args.api, "GET", "/mission")
    if args.json:
        print(json.dumps(progress))
        return 0
    assert isinstance(progress, dict)
    print(f"mission {progress['state']}" + (f", step {progress['step']}" if progress.get("step") else ""))
    for i, row in enumerate(progress["steps"], start=1):
        mark = ">" if progress.get("step") == i else " "
        print(f"{mark} {i:>2}  {_step_line(row)}")
    if progress.get("failure"):
        print(f"failure: {progress['failure']}")
    if progress.get("hands_off"):
        print(f"hands off: {progress['hands_off']}")
    nxt = progress.get("next")
    if isinstance(nxt, dict):
        print(f"now: {nxt['says']}")
        print(f"can: {', '.join(nxt['can']) or 'nothing yet'}  (tombo-gs command NAME)")
    return 0


def _step_line(row: dict[str, object]) -> str:
    """A mission step as its mission-file keys read (``goto  position = [0.5, 5.0, 1.0]``), not a dict."""
    rest = "  ".join(f"{k} = {json.dumps(v)}" for k, v in row.items() if k != "do")
    return f"{row.get('do', '?'):<8}{rest}"


def cmd_config_show(args: argparse.Namespace) -> int:
    import dataclasses

    cfg, origins = config.load_with_origins(getattr(args, "config", None), os.environ)
    rows = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if f.name == "token" and value:
            value = "(set)"  # a secret: where it came from, not what it is
        rows[f.name] = {"value": value, "origin": origins[f.name].layer, "source": origins[f.name].source}
    if args.json:
        print(json.dumps(rows))
        return 0
    width = max(len(k) for k in rows)
    for key, row in rows.items():
        origin = row["origin"] + (f" {row['source']}" if row["source"] else "")
        print(f"{key:<{width}}  {json.dumps(row['value'])}  [{origin}]")
    return 0


def cmd_board(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from groundstation.io.board import Board

    cfg = _build_config(args, baud=args.baud)
    with Board(args.url, cfg.baud) as board:
        if args.board_command == "info":
            hello = board.hello()
        elif args.board_command == "set-rate":
            hello = board.set_rate(args.hz)
        elif args.board_command == "set-ppr":
            hello = board.set_ppr(args.ppr)
        else:
            print(f"pong from {args.url} in {board.ping():.1f} ms")
            return 0
    from groundstation.core.protocol import HELLO_FLAG_INDEX

    index_wired = bool(hello.flags & HELLO_FLAG_INDEX)
    info = {"url": args.url, **asdict(hello), "counts_per_rev": 4 * hello.ppr, "index_wired": index_wired}
    if getattr(args, "json", False):
        print(json.dumps(info))
    else:
        index = (
            "index channels wired (blade angles and bearings)"
            if index_wired
            else "no index channels (no blade angle: the reaction falls back to the hub rule)"
        )
        print(
            f"{args.url}: tombo firmware {hello.fw_major}.{hello.fw_minor}, {hello.n_rotors} rotors, "
            f"{hello.rate_hz} Hz, {hello.ppr} PPR ({4 * hello.ppr} counts/rev, x4 decoding), {index}"
        )
    return 0


#: Exit status of a command whose stdout reader went away (``| head``), as a shell gives SIGPIPE's.
CLOSED_PIPE_EXIT = 141


def cmd_monitor(args: argparse.Namespace) -> int:
    from groundstation.io.sinks import ConsoleSink, JsonLinesSink, TableSink

    cfg = _build_config(args, serial=args.url, baud=args.baud, raw_log=args.raw_log)
    stop = asyncio.Event()  # set by Ctrl-C, --duration, or a closed stdout
    sink: JsonLinesSink | ConsoleSink | TableSink
    holder: dict[str, object] = {}
    if args.json:
        sink = JsonLinesSink(on_closed=stop.set)
    elif not sys.stdout.isatty():  # the live table redraws a terminal; into a pipe or file go lines
        sink = ConsoleSink(on_closed=stop.set)
    else:
        sink = TableSink(lambda: holder["service"].pipeline.decoder.stats, on_closed=stop.set)  # type: ignore[attr-defined]

    async def go() -> None:
        from groundstation.service import EncoderService, install_signal_handlers

        service = EncoderService(cfg, [sink])
        holder["service"] = service
        install_signal_handlers(stop)
        if args.duration is not None:
            asyncio.get_running_loop().call_later(args.duration, stop.set)
        await service.run(stop)
        log.info("decoder: %s", json.dumps(service.pipeline.decoder.stats.as_dict()))

    try:
        asyncio.run(go())
    finally:
        if isinstance(sink, TableSink):
            sink.close()
    return CLOSED_PIPE_EXIT if sink.closed else 0


def _print_event(e: Any, as_json: bool) -> None:
    from groundstation.io.sinks import event_json

    if as_json:
        print(json.dumps(event_json(e)))
    else:
        print(f"t={e.t_s:.3f} s  collision on propeller {e.propeller}  ratio {e.ratio:.3f}")


def _ulog_commands(args: argparse.Namespace, cfg: config.Config, path: Path, pipe: Any) -> list[Any]:
    """The motor commands of a PX4 log (``--ulog``) on the raw log's board clock: read as the log's ESC
    parameters say (or --esc-protocol), aligned on the rotors' spin-up and then on how the speeds follow
    them (``core.identify.align_commands``), with the command model fitted on the way handed to the
    detector. (board time, commands %) in order."""
    import numpy as np

    from groundstation.core.detector import OURS_PARAMS
    from groundstation.core.esc import choose
    from groundstation.core.identify import SpeedLog, align_commands
    from groundstation.core.pipeline import EncoderPipeline
    from groundstation.io.rawlog import CommandRecord, read_raw_records
    from groundstation.io.ulog import read_actuator_outputs

    logged = read_actuator_outputs(args.ulog)
    esc, why = choose(cfg.esc_protocol, logged.params)
    pct = np.array([esc.to_pct(row) for row in logged.outputs])
    speeds = SpeedLog(OURS_PARAMS["speed_window_s"].default)
    first = EncoderPipeline(speeds, cfg.window_ms / 1000.0, cfg.ppr)  # type: ignore[arg-type]
    for record in read_raw_records(path):
        if isinstance(record, CommandRecord):
            raise ConfigError(
                f"{path} holds the motor commands the station received: replay it without --ulog (the PX4 log is "
                "for flights whose commands were not recorded)"
            )
        if isinstance(record, tuple):
            first.feed(record[1])
    if len(speeds.t_s) < 2:
        raise ConfigError(f"{path}: no rotor speeds to align the PX4 log's commands on")
    try:
        offset, fit = align_commands(np.array(speeds.t_s), np.array(speeds.rpm), logged.t_s, pct)
    except ValueError as exc:
        raise ConfigError(f"--ulog {args.ulog}: {exc}") from None
    set_model = getattr(pipe.detector, "set_model", None)
    if set_model is not None and fit is not None and fit.converged:
        set_model(
            "identified", f"from the PX4 log, R2 {fit.r2:.2f}", motor_tau_s=min(0.5, max(0.005, fit.tau_s)),
            command_exponent=min(1.0, max(0.1, fit.exponent)), autopilot_delay_s=0.0,
        )  # fmt: skip
    fit_text = "no fit" if fit is None else f"fit R2 {fit.r2:.2f}"
    log.info("PX4 log %s: motor outputs read as %s (%s), %+.3f s onto the board's clock (%s)",
             args.ulog, esc.protocol, why, offset, fit_text)  # fmt: skip
    return [(float(t + offset), [float(v) for v in row]) for t, row in zip(logged.t_s, pct, strict=True)]


def cmd_replay(args: argparse.Namespace) -> int:
    from groundstation.core.detector import COMMAND_MODEL_PARAMS, make_detector
    from groundstation.core.pipeline import EncoderPipeline
    from groundstation.io.rawlog import CommandRecord, ModelRecord, RestartRecord, in_live_order, read_raw_records

    ignored = [flag for flag, given in (("--board-rate", args.board_rate), ("--board-ppr", args.board_ppr)) if given]
    if ignored:
        raise ConfigError(
            f"{', '.join(ignored)}: replay reads a recorded log and sets no board; the log's own hello gives "
            "its rate and PPR (--ppr for a log without one)"
        )
    cfg = _build_config(args, esc_protocol=args.esc_protocol)
    path = Path(args.log)
    if not path.exists():
        raise ConfigError(f"raw frame log {path} not found")
    pipe = EncoderPipeline(make_detector(cfg.detector, **cfg.detector_params), cfg.window_ms / 1000.0, cfg.ppr)
    logged = _ulog_commands(args, cfg, path, pipe) if args.ulog else None
    next_logged = 0
    events = []
    feed_commands = getattr(pipe.detector, "autopilot_sample", None)
    commands = 0
    # --param motor_tau_s=... (any of the command model's) replays with that model instead of the flight's
    given_model = bool(set(cfg.detector_params) & set(COMMAND_MODEL_PARAMS))
    try:
        for record in in_live_order(read_raw_records(path)):
            if logged is not None:  # a PX4 log's commands instead: fed as the frames reach their time
                if isinstance(record, RestartRecord):
                    pipe.reset_stream()
                elif isinstance(record, tuple):
                    for result in pipe.feed(record[1]):
                        now = result.frame.t_us / 1e6
                        while feed_commands is not None and next_logged < len(logged) and logged[next_logged][0] <= now:
                            commands += 1
                            feed_commands(*logged[next_logged])
                            next_logged += 1
                        if result.event is not None:
                            events.append(result.event)
                            _print_event(result.event, args.json)
                continue
            if isinstance(record, CommandRecord):
                commands += 1
                if feed_commands is not None:
                    feed_commands(record.t_board_s, list(record.command_pct))
                continue
            if isinstance(record, RestartRecord):
                pipe.reset_stream()
                continue
            if isinstance(record, ModelRecord):
                set_model = getattr(pipe.detector, "set_model", None)
                model = record.model
                if set_model is not None and not given_model:  # the model the flight's detector had from here
                    set_model(str(model.get("source")), str(model.get("reason")), **dict(model.get("params", {})))
                continue
            for result in pipe.feed(record[1]):
                if result.event is not None:
                    events.append(result.event)
                    _print_event(result.event, args.json)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    dec = pipe.decoder.stats
    summary = {
        "frames": dec.frames,
        "detections": len(events),
        "frames_lost": dec.frames_lost,
        "errors": dec.errors,
        "motor_commands": commands,
    }
    used = "fed to the detector" if feed_commands is not None else f"not read by the {cfg.detector} detector"
    print(
        json.dumps({"summary": summary})
        if args.json
        else f"{dec.frames} frames, {len(events)} detections, {dec.frames_lost} lost, {dec.errors} bad frames, "
        f"{commands} motor-command samples" + (f" ({used})" if commands else "")
    )
    return 0


# --- emulate ---------------------------------------------------------------------------


def _pair(text: str | None, flag: str) -> tuple[float, float] | None:
    if text is None:
        return None
    a, sep, b = text.partition(":")
    try:
        return float(a), float(b) if sep else 1.0
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: expected START_S:DURATION_S") from None


def cmd_emulate_encoder(args: argparse.Namespace) -> int:
    from emulators.encoder_board import (
        BoardSim,
        EncoderBoardServer,
        FaultPlan,
        ProfileAngles,
        PtyPort,
        TcpPort,
        make_profile,
    )

    _build_config(args)
    try:
        profile = make_profile(args.profile, args.duration)
        sim = BoardSim(
            ProfileAngles(profile, seed=args.seed),
            rate_hz=args.rate,
            ppr=args.ppr,
            seed=args.seed,
            index_wired=not args.no_index,
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    stall = _pair(args.stall, "--stall")
    if args.freeze_at is not None:
        if stall is not None:
            raise ConfigError("--freeze-at and --stall both stop the board's frames: give one")
        stall = (args.freeze_at, args.freeze_for if args.freeze_for is not None else math.inf)
    elif args.freeze_for is not None:
        raise ConfigError("--freeze-for needs --freeze-at S (when the board hangs)")
    unplug = _pair(args.disconnect, "--disconnect")
    faults = FaultPlan(
        drop_prob=args.drop,
        corrupt_prob=args.corrupt,
        stall_at_s=stall[0] if stall else None,
        stall_s=stall[1] if stall else 0.0,
        disconnect_at_s=unplug[0] if unplug else None,
        disconnect_s=unplug[1] if unplug else 1.0,
        seed=args.seed,
    )
    link = args.link
    if args.tcp is not None:
        port = TcpPort("127.0.0.1", args.tcp)
    else:
        if link is None and unplug is not None:
            link = str(Path(tempfile.mkdtemp(prefix="tombo-enc-")) / "board")
        port = PtyPort(link)
    # Until stopped unless --duration: the profile's script plays once, then its last speeds hold.
    server = EncoderBoardServer(sim, port, faults=faults, duration_s=args.duration, speed=args.speed)
    server.start()
    print(json.dumps({"encoder_board": server.path, "rate_hz": args.rate, "ppr": args.ppr, "profile": profile.name}))
    sys.stdout.flush()
    try:
        server.wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    print(json.dumps({"stats": server.stats.as_dict(), "impacts": [[i.t_s, i.propeller] for i in profile.impacts]}))
    return 0


def cmd_emulate_drone(args: argparse.Namespace) -> int:
    from emulators.physics.params import VehicleConfig
    from emulators.px4 import PX4Emulator, px4_params, set_params

    _build_config(args)
    if args.props not in ("tombo", "rigid"):
        raise ConfigError(f"--props {args.props!r}: choose tombo or rigid")
    if not (args.rotor_inertia_scale > 0.0 and args.motor_kv_scale > 0.0):
        raise ConfigError("--rotor-inertia-scale and --motor-kv-scale must be positive")
    config = VehicleConfig(
        propeller=args.props,
        l1=args.l1 == "on",
        rotor_inertia_scale=args.rotor_inertia_scale,
        motor_kv_scale=args.motor_kv_scale,
    )
    if not 0.0 <= args.link_delay_ms <= 1000.0:
        raise ConfigError(f"--link-delay-ms {args.link_delay_ms}: choose 0..1000 ms")
    emu = PX4Emulator(
        config, target_port=args.udp, bind_port=args.bind_port, speed=args.speed, link_delay_s=args.link_delay_ms / 1e3
    )
    params = px4_params({} if args.px4_defaults else None)
    if args.esc == "pwm":
        params["DSHOT_CONFIG"].value = 0  # what selects PWM on PX4; --px4-param may still set it
    try:
        set_params(params, args.px4_param or [])
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    emu.core.load_params(params)
    if args.deny_arm:
        emu.core.deny_commands[400] = -1  # MAV_CMD_COMPONENT_ARM_DISARM
    if args.setpoint_trace:
        emu.core.setpoint_trace = []
    if args.rc_takeover_at is not None:
        rc_mode = "ALTCTL" if args.rc_mode == "altitude" else "POSCTL"
        taken = [False]

        def rc_switch(core) -> None:  # type: ignore[no-untyped-def]
            if not taken[0] and core.t_s >= args.rc_takeover_at:
                taken[0] = True
                core.rc_takeover(rc_mode)

        emu.hooks.append(rc_switch)
    print(
        json.dumps(
            {"px4_emulator": f"udp://127.0.0.1:{emu.port}", "sends_to": args.udp, "props": args.props, "l1": args.l1}
        )
    )
    sys.stdout.flush()
    signal.signal(signal.SIGTERM, lambda *_: emu.stop_soon())
    try:
        emu.run(duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        print(json.dumps({"clock": emu.clock.as_dict(), "events": emu.core.events}))
        if args.setpoint_trace:
            trace = {"setpoints": emu.core.setpoint_trace, "events": emu.core.events}
            Path(args.setpoint_trace).write_text(json.dumps(trace))
    return 0


# --- sim ----------------------------------------------------------------------------------


def cmd_sim(args: argparse.Namespace) -> int:
    from groundstation.lab.sim import SimOptions, is_profile_scenario, run_flight_sim, run_sim

    if args.print_scenario:
        from emulators.scenario import DEFAULT_HIL_SCENARIO, DEFAULT_SCENARIO

        print(DEFAULT_SCENARIO if args.no_autopilot else DEFAULT_HIL_SCENARIO, end="")
        return 0
    quiet = {"log_level": "WARNING"} if args.quiet and args.log_level is None else {}  # "summary only"
    cfg = _build_config(
        args,
        api_host=args.api_host,
        api_port=args.api_port,
        **_flight_overrides(args),
        **_bus_overrides(args, "rrd"),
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
        from groundstation.flight import open_bus

        bus = open_bus(cfg)
        try:
            summary = asyncio.run(run_sim(cfg, opts, quiet=args.quiet, bus=bus))
        finally:
            bus.close()
    elif args.no_autopilot:
        summary = asyncio.run(run_flight_sim(cfg, args.scenario, quiet=args.quiet, duration_s=args.duration))
    else:
        from groundstation.lab.sim import run_hil_sim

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


def cmd_view(args: argparse.Namespace) -> int:
    from groundstation.io.viewer import FlightView, has_display, open_recording, subscribe

    cfg = _build_config(args)
    if args.connect and (args.viewer or args.save):
        raise ConfigError("--connect streams to a viewer elsewhere: --viewer and --save do not apply with it")
    if args.save and (args.viewer or "native") != "rrd":
        raise ConfigError("--save is the file of --viewer rrd: add --viewer rrd, or drop --save")
    if (args.viewer or "native") == "native" and not args.connect and not has_display():
        fix = (
            "the native viewer needs one: --viewer web serves a browser viewer on --web-port "
            "(over ssh: ssh -L PORT:localhost:PORT), --viewer rrd records to a file"
        )
        if args.viewer == "native":
            raise ConfigError(f"no display here (DISPLAY and WAYLAND_DISPLAY are unset): {fix}")
        log.warning("no display here (DISPLAY and WAYLAND_DISPLAY unset): serving the web viewer instead (%s)", fix)
        args.viewer = "web"
    args.viewer = args.viewer or "native"
    args.save = args.save or "view.rrd"
    vehicle = "*" if args.all else (args.vehicle or cfg.vehicle_id)
    selector = f"tombo/{vehicle}/**"
    # where the service listens (its zenoh_listen) unless told where to connect: a flag, the config's
    # zenoh_connect (a fleet's routers), or TOMBO_GS_ZENOH_CONNECT
    cfg = cfg.replace(zenoh_connect=args.zenoh_connect) if args.zenoh_connect else cfg
    connect = cfg.zenoh_connect or cfg.zenoh_listen
    session = _zenoh_session("peer", [], config.Config.endpoints(connect))
    rec = open_recording(args.viewer, args.save, web_port=args.web_port, connect_url=args.connect)
    view = FlightView(rec)
    sub_ = subscribe(session, selector, view)
    log.info("viewing %s from %s (%s)", selector, connect, "connect " + args.connect if args.connect else args.viewer)
    try:
        _wait(args.duration)
    finally:
        sub_.undeclare()
        session.close()
        rec.flush()
    log.info("view: %d messages shown, %d rejected", view.messages, view.rejected)
    if args.viewer == "rrd" and not args.connect:
        print(f"recording: {args.save}")
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    _build_config(args)
    listen = config.Config.endpoints(args.listen)
    session = _zenoh_session("router", listen, [])
    log.info("Zenoh router listening on %s: start services with --zenoh-connect tcp/THIS_HOST:PORT", listen)
    try:
        _wait(args.duration)
    finally:
        session.close()
    return 0


def _zenoh_session(mode: str, listen: list[str], connect: list[str]):  # type: ignore[no-untyped-def]
    import zenoh

    from groundstation.core.errors import UnavailableError
    from groundstation.io.bus import BusConfig

    try:
        return zenoh.open(BusConfig(mode=mode, listen=listen, connect=connect).zenoh_config())
    except Exception as exc:
        raise UnavailableError(f"cannot open a Zenoh {mode} on {listen or connect}: {exc}") from exc


def _wait(duration_s: float | None) -> None:
    """Block until the duration has passed or SIGINT/SIGTERM arrives (Zenoh works on its own threads)."""
    import signal
    import threading

    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait(duration_s)


# --- bench --------------------------------------------------------------------------------


def cmd_bench_link(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.link import run_link_bench

    cfg = _build_config(args)
    result = run_link_bench(cfg, duration_s=args.duration, rate_hz=args.rate, bus=args.bus, api=args.api)
    print(result.render())
    if args.json:
        print(json.dumps(result.as_dict()))
    return 0


def cmd_bench_drone(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.drone import collision_speed_bench, speed_bench

    _build_config(args)
    r = collision_speed_bench() if args.collisions else speed_bench(args.duration)
    text = r.render()
    if args.collisions:
        text = text.replace("(takeoff, square, circle, land)", "with two bar collisions, chapter-4.1 rotors")
    print(text)
    if args.against:
        from groundstation.lab.bench.drone import compare_with_revision

        try:
            print(compare_with_revision(args.against, args.collisions, args.duration))
        except RuntimeError as exc:
            raise ConfigError(f"--against: {exc}") from None
    return 0


def cmd_bench_l1(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.drone import l1_table

    _build_config(args)
    print(l1_table())
    return 0


def cmd_bench_chapter3(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.chapter3 import table

    _build_config(args)
    print(table(trials=args.trials, workers=args.workers))
    return 0


def cmd_bench_collision(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.campaign import DaskExecutor, LocalExecutor, grid, run_campaign
    from groundstation.lab.bench.report import write_report

    _build_config(args)
    specs = grid(args.configs.split(","), args.obstacles.split(","), args.trials)
    executor = DaskExecutor(args.dask_address, args.workers) if args.executor == "dask" else LocalExecutor(args.workers)
    out = Path(args.out)
    print(f"campaign: {len(specs)} trials ({args.obstacles} x {args.configs} x {args.trials}) -> {out}/trials.csv")
    run = run_campaign(specs, out, executor, progress=not args.quiet)
    command = "tombo-gs bench " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "tombo-gs bench collision"
    report = write_report(out, run.rows, run.wall_s if run.ran else None, command)
    print(
        f"ran {run.ran} trials, {run.skipped} already in the results file; {run.wall_s:.1f} s wall "
        f"({args.executor} executor, {executor.workers} workers)"
    )
    print(f"report: {report}   summary: {out / 'summary.json'}   plots: {out}/boxplot_*.png")
    return 0


def cmd_bench_report(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.campaign import read_trials
    from groundstation.lab.bench.report import write_report

    _build_config(args)
    out = Path(args.results)
    rows = read_trials(out / "trials.csv")
    if not rows:
        raise ConfigError(f"no trials in {out / 'trials.csv'}: run tombo-gs bench collision --out {out} first")
    print(f"report: {write_report(out, rows, command=f'tombo-gs bench report {out}')} ({len(rows)} trials)")
    return 0


def _add_vehicle_variant(p: argparse.ArgumentParser) -> None:
    """The flags that make the emulated vehicle and its command link another vehicle's."""
    g = p.add_argument_group("vehicle variant (defaults: the emulated S5 and its companion link)")
    g.add_argument("--link-delay-ms", type=float, help="how late the motor commands arrive (default 8)")
    g.add_argument("--link-jitter-ms", type=float, help="+- this much, uniform (default 4)")
    g.add_argument("--link-rate-hz", type=float, help="how often PX4 sends them (default 100)")
    g.add_argument("--rotor-inertia-scale", type=float, default=1.0, help="motor rotor + propeller inertia, x")
    g.add_argument("--motor-kv-scale", type=float, default=1.0, help="the motors' KV, x")
    g.add_argument("--esc", choices=("dshot", "pwm"), default="dshot", help="the ESCs' protocol (default dshot)")


def _vehicle_variant(args: argparse.Namespace) -> Variant:
    """The ``Variant`` the single-variant flags describe (the default one when none is given)."""
    from groundstation.lab.bench.detection import AutopilotLink, Variant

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


def cmd_bench_detector(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.detection import (
        as_rows,
        evaluate,
        identify_vehicle,
        parse_variants,
        render,
        render_variants,
    )

    _build_config(args)
    import time as _time

    if args.flights < 1 or (args.clean_flights is not None and args.clean_flights < 0):
        raise ConfigError("--flights must be at least 1 and --clean-flights at least 0")
    variant = _vehicle_variant(args)
    variants = None
    if args.variants is not None:
        if variant.name != "default":
            raise ConfigError("--variants names whole vehicles: give it alone, or the single-variant flags alone")
        try:
            variants = parse_variants(args.variants)
        except ValueError as exc:
            raise ConfigError(f"--variants: {exc}") from None
    t0 = _time.perf_counter()

    def progress(done: int, total: int) -> None:
        if not args.quiet and (done == total or done % max(1, total // 20) == 0):
            print(f"  {done}/{total} flights scored, {_time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)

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
        wall = _time.perf_counter() - t0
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
            results, args.flights, _time.perf_counter() - t0, args.clean_flights, realistic=not args.ideal_encoders,
            variant=variant, identified=identified.get(variant.name), identify=not args.no_identify,
        )
    )  # fmt: skip
    if not args.ideal_encoders:
        from groundstation.lab.bench.detection import speed_noise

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


def cmd_bench_reaction(args: argparse.Namespace) -> int:
    from groundstation.core.detector import DETECTORS
    from groundstation.lab.bench.reaction import table, timed_run, write_csv

    cfg = _build_config(args)
    detectors = tuple(d.strip() for d in args.detectors.split(",") if d.strip())
    for det in detectors:
        if det not in DETECTORS:
            raise ConfigError(f"unknown detector {det!r} in --detectors; known: {', '.join(sorted(DETECTORS))}")
    kinds = tuple(k.strip() for k in args.flights.split(",") if k.strip())
    for kind in kinds:
        if kind not in ("hover", "pass"):
            raise ConfigError(f"unknown flight {kind!r} in --flights; known: hover, pass")
    map_rule = args.map_rule or cfg.map_rule
    variant = _vehicle_variant(args)
    results, wall_s = timed_run(args.trials, detectors, args.rate_hz, args.workers, kinds, map_rule, args.bar, variant)
    print(table(results, wall_s, variant))
    if args.csv:
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        write_csv(results, args.csv)
        print(f"trials: {args.csv}")
    return 0


def cmd_bench_latency(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.latency import plot, run

    _build_config(args)
    if args.rate_hz < 1 or args.impacts < 1 or args.vehicles < 1:
        raise ConfigError("--rate-hz, --impacts and --vehicles must be at least 1")
    result = run(args.rate_hz, args.impacts, args.detector, args.vehicles, args.load)
    if args.png:
        print(f"histogram: {plot(result, args.png)}")
    print(result.render())
    return 0 if result.setpoints_matched else 1


def cmd_bench_soak(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.soak import main

    _build_config(args)
    return main(args.minutes, args.serial_bytes, args.kills)


def cmd_bench_fidelity(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.fidelity import main

    _build_config(args)
    return main(args.out, args.quick, args.trials, args.workers)


def cmd_bench_bearing(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.bearing import RATES_HZ, run, table

    _build_config(args)
    rates = (args.rate_hz,) if args.rate_hz else RATES_HZ
    t0 = time.perf_counter()
    results = run(args.impacts, rates, workers=args.workers)
    print(f"Obstacle bearing from the blade angle: {args.impacts} emulated impacts per rate, "
          f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
    print(table(results))
    if args.flights:
        from groundstation.core.detector import DETECTORS
        from groundstation.lab.bench.bearing import flights_table, run_flights

        detectors = tuple(d.strip() for d in args.detectors.split(",") if d.strip())
        unknown = [d for d in detectors if d not in DETECTORS]
        if unknown:
            raise ConfigError(f"unknown detector {unknown[0]!r} in --detectors; known: {', '.join(sorted(DETECTORS))}")
        t0 = time.perf_counter()
        flown = run_flights(args.flights, detectors, workers=args.workers)
        print(f"({len(flown)} pass flights in {time.perf_counter() - t0:.0f} s)")
        print(flights_table(flown))
    return 0


def cmd_bench_step(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.drone import step_responses

    _build_config(args)
    Path(args.png).parent.mkdir(parents=True, exist_ok=True)
    print(step_responses(args.png))
    print(f"plot: {args.png}")
    return 0


def cmd_bench_faults(args: argparse.Namespace) -> int:
    from groundstation.lab.bench.faults import FAULTS, render, run_bench

    _build_config(args, log_level=args.log_level or "WARNING")  # the sessions' own INFO lines would drown the table
    chosen = [f.strip() for f in args.faults.split(",") if f.strip()] if args.faults else list(FAULTS)
    unknown = [f for f in chosen if f not in FAULTS]
    if unknown:
        raise ConfigError(f"--faults: unknown {unknown}; known: {', '.join(FAULTS)}")
    if args.trials < 1 or not 50 <= args.rate_hz <= 2000:
        raise ConfigError("--trials must be >= 1 and --rate-hz within 50..2000")
    trials = asyncio.run(run_bench(chosen, args.trials, args.rate_hz, args.first_seed))
    print(render(trials, args.rate_hz))
    if args.json:
        print(json.dumps([t.__dict__ for t in trials], default=str))
    return 0 if all(t.answered for t in trials) else 1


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tombo-gs",
        description="Ground station for the collision-tolerant Tombo quadrotor.",
    )
    parser.add_argument("--version", action="version", version=f"tombo-gs {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("run", help="run the service beside a real drone (encoder board on serial)")
    _add_common(p)
    _add_pipeline(p)
    p.add_argument("--serial", help="board URL: /dev/ttyUSB0, a pty path, socket://HOST:PORT, loop://")
    p.add_argument("--baud", type=int, help="serial baud rate (default 921600, or the config's baud)")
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
    p.add_argument("--api-host", help="REST API address (default 127.0.0.1)")
    p.add_argument("--api-port", type=int, help="REST API port (default 8000)")
    _add_flight(p)
    _add_bus(p, viewer_default="none")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("preflight", help="PX4's failsafe parameters and state, judged for offboard flight")
    _add_common(p)
    p.add_argument(
        "--mavlink", metavar="URL", help="PX4 link, e.g. udpin://0.0.0.0:14540 or serial:///dev/ttyACM0:921600"
    )
    p.add_argument("--connect-timeout", type=float, default=20.0, help="seconds to wait for the autopilot")
    p.add_argument("--fix", action="store_true", help="offer to set each failed parameter, then check again")
    p.add_argument("--yes", action="store_true", help="with --fix: set them without asking")
    p.set_defaults(func=cmd_preflight)

    p = sub.add_parser("config", help="the effective configuration and where each setting came from")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    c = csub.add_parser("show", help="every setting with its layer: default, file, env (like git config --show-origin)")
    c.add_argument("--config", metavar="FILE", help="TOML config file (section [groundstation] or top level)")
    c.add_argument("--json", action="store_true", help="one JSON object: {key: {value, origin, source}}")
    c.set_defaults(func=cmd_config_show)

    p = sub.add_parser("command", help="an operator's command to a running service (REST): takeoff, goto, kill, ...")
    _add_common(p)
    p.add_argument("name", choices=list(API_COMMANDS), help="the command")
    p.add_argument(
        "--api",
        default="http://127.0.0.1:8000",
        help="the service's REST API: URL, host:port or port (default http://127.0.0.1:8000)",
    )
    p.add_argument("--token", help="bearer token (default: TOMBO_GS_TOKEN, the config's, or runs/<vehicle>/api-token)")
    p.add_argument("--altitude-m", type=float, help="takeoff: altitude in metres (default 1.0)")
    p.add_argument("--position", metavar="X,Y,Z", help="goto: the target in metres")
    p.add_argument("--frame", choices=["enu", "ned"], default="enu", help="goto: frame of --position (default enu)")
    p.add_argument("--confirm-kill", action="store_true", help="kill: yes, stop the motors in the air")
    p.set_defaults(func=cmd_command)

    p = sub.add_parser("mission", help="the running service's mission: its steps and which one flies")
    _add_common(p)
    p.add_argument(
        "--api",
        default="http://127.0.0.1:8000",
        help="the service's REST API: URL, host:port or port (default http://127.0.0.1:8000)",
    )
    p.add_argument("--json", action="store_true", help="one JSON object")
    p.set_defaults(func=cmd_mission)

    p = sub.add_parser("board", help="the encoder board as a device: its hello, rate, PPR, a ping")
    bsub_board = p.add_subparsers(dest="board_command", metavar="ACTION", required=True)
    for name, text in (
        ("info", "print the board's hello: firmware, rate, PPR"),
        ("set-rate", "set the frame rate (Hz) and confirm it from the next hello"),
        ("set-ppr", "set the encoder PPR (the AMT10E3 DIP-switch setting) and confirm it"),
        ("ping", "round trip of a ping"),
    ):
        b = bsub_board.add_parser(name, help=text)
        _add_common(b)
        b.add_argument("url", help="board URL: /dev/ttyUSB0, a pty path, socket://HOST:PORT")
        b.add_argument("--baud", type=int, help="serial baud rate (default 921600, or the config's baud)")
        if name == "info":
            b.add_argument("--json", action="store_true", help="one JSON object")
        elif name == "set-rate":
            b.add_argument("hz", type=int, help="frames per second")
        elif name == "set-ppr":
            b.add_argument("ppr", type=int, help="pulses per revolution")
        b.set_defaults(func=cmd_board)

    p = sub.add_parser("monitor", help="live rotor speeds, ratios and link errors of a board (--json for scripts)")
    _add_common(p)
    _add_pipeline(p)
    p.add_argument("url", help="board URL: /dev/ttyUSB0, a pty path, socket://HOST:PORT")
    p.add_argument("--baud", type=int, help="serial baud rate (default 921600, or the config's baud)")
    p.add_argument("--json", action="store_true", help="one JSON object per frame and per detection on stdout")
    p.add_argument("--raw-log", metavar="FILE", help="write the exact received bytes here for replay")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser("replay", help="feed a raw frame log through decoder, speed and detector")
    _add_common(p)
    _add_pipeline(p)
    p.add_argument("log", help="raw frame log written by run/monitor/sim (--raw-log)")
    p.add_argument("--json", action="store_true", help="JSON lines instead of text")
    p.add_argument(
        "--ulog",
        metavar="FILE",
        help="PX4's log of the same flight (.ulg): its logged motor outputs feed the detector, aligned on time, for "
        "a flight whose commands the station did not record",
    )
    _add_esc_protocol(p, "the PX4 log's motor outputs")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("sim", help="emulated hardware-in-the-loop session, end to end")
    _add_common(p)
    _add_pipeline(p)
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
    p.add_argument("--api-host", help="REST API address (default 127.0.0.1)")
    p.add_argument("--api-port", type=int, help="REST API port (default 8000)")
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
    _add_flight(p)
    _add_bus(p, viewer_default="rrd")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("view", help="Rerun live view of vehicles on the Zenoh bus (native, web or .rrd)")
    _add_common(p)
    who = p.add_mutually_exclusive_group()
    who.add_argument("--vehicle", metavar="ID", help="the vehicle to show (default: the --vehicle-id, tombo1)")
    who.add_argument("--all", action="store_true", help="every vehicle on the bus")
    p.add_argument(
        "--viewer", choices=["native", "web", "rrd"], help="how (default native; web where there is no display)"
    )
    p.add_argument("--save", metavar="FILE", help="recording file for --viewer rrd (default view.rrd)")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port (default 9090)")
    p.add_argument(
        "--connect",
        nargs="?",
        const="rerun+http://127.0.0.1:9876/proxy",
        metavar="URL",
        help="stream to a Rerun viewer elsewhere (run `rerun` there), e.g. rerun+http://LAPTOP:9876/proxy",
    )
    p.add_argument(
        "--zenoh-connect",
        metavar="EP[,EP]",
        help="where the service (or a router) listens (default: the config's zenoh_connect, else its zenoh_listen, "
        "tcp/127.0.0.1:7447)",
    )
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("router", help="a Zenoh router for a fleet: point every service and view at it")
    _add_common(p)
    p.add_argument("--listen", metavar="EP[,EP]", default="tcp/0.0.0.0:7447", help="default tcp/0.0.0.0:7447")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("emulate", help="run one emulator on its own")
    esub = p.add_subparsers(dest="device", metavar="DEVICE", required=True)
    e = esub.add_parser("encoder", help="emulated ESP32 encoder board on a pty or TCP")
    _add_common(e)
    e.add_argument("--rate", type=int, default=50, help="frame rate in Hz (default 50, up to 5000)")
    e.add_argument("--ppr", type=int, default=2048, help="AMT10E3 PPR (DIP setting, 48..2048; default 2048)")
    e.add_argument("--profile", default="collision", help="hover | collision | seed-hover | arming (default collision)")
    e.add_argument(
        "--duration",
        type=float,
        help="seconds to run (default: until stopped; the profile's script plays once, then its last speeds hold)",
    )
    e.add_argument("--tcp", type=int, metavar="PORT", help="serve on socket://127.0.0.1:PORT instead of a pty")
    e.add_argument("--link", metavar="PATH", help="stable symlink to the pty that survives unplug/replug")
    e.add_argument("--drop", type=float, default=0.0, help="probability of dropping each frame")
    e.add_argument("--corrupt", type=float, default=0.0, help="probability of flipping a bit in each frame")
    e.add_argument("--stall", metavar="T:D", help="send nothing from T for D seconds")
    e.add_argument(
        "--freeze-at",
        type=float,
        metavar="S",
        help="hang at S s: no frames and no answers, the port left open (a hung ESP32 behind its USB bridge)",
    )
    e.add_argument("--freeze-for", type=float, metavar="S", help="with --freeze-at: for S s (default: for good)")
    e.add_argument("--disconnect", metavar="T:D", help="unplug at T for D seconds, then come back")
    e.add_argument("--speed", type=float, default=1.0, help="time factor (2 = twice real time)")
    e.add_argument("--seed", type=int, default=0, help="random seed (encoder phase, jitter, faults)")
    e.add_argument("--no-index", action="store_true", help="no index channels wired (a board before INDEX frames)")
    e.set_defaults(func=cmd_emulate_encoder)

    e = esub.add_parser("drone", help="PX4-compatible MAVLink vehicle with flight physics (UDP, like PX4 SITL)")
    _add_common(e)
    e.add_argument("--udp", type=int, default=14540, help="send to 127.0.0.1:PORT, as PX4 SITL does (default 14540)")
    e.add_argument("--bind-port", type=int, default=0, help="local UDP port (default: any free one)")
    e.add_argument("--props", default="tombo", help="tombo | rigid (default tombo)")
    e.add_argument("--l1", choices=["on", "off"], default="on", help="L1 adaptive augmentation (default on)")
    e.add_argument("--speed", type=float, default=1.0, help="time factor (2 = twice real time)")
    e.add_argument("--duration", type=float, help="stop after this many emulated seconds")
    e.add_argument(
        "--deny-arm", action="store_true", help="refuse every arm command (as PX4 does when a preflight check fails)"
    )
    e.add_argument(
        "--px4-defaults",
        action="store_true",
        help="serve stock PX4 parameters (a freshly flashed Pixhawk), not the Tombo arena airframe's",
    )
    e.add_argument(
        "--px4-param", action="append", metavar="NAME=VALUE", help="set a PX4 parameter at start, e.g. COM_OF_LOSS_T=60"
    )
    e.add_argument(
        "--setpoint-trace",
        metavar="FILE",
        help="at exit, write every position setpoint received (flight time, sender's time_boot_ms) as JSON",
    )
    e.add_argument(
        "--rc-takeover-at",
        type=float,
        metavar="S",
        help="the pilot flips the RC mode switch at S s of flight: PX4 leaves offboard (or any mode) for --rc-mode",
    )
    e.add_argument(
        "--rc-mode", choices=["position", "altitude"], default="position", help="the RC switch's mode (position)"
    )
    e.add_argument(
        "--link-delay-ms",
        type=float,
        default=0.0,
        help="what the vehicle sends leaves this much later (a companion link; default 0, like UDP on one machine)",
    )
    e.add_argument("--esc", choices=("dshot", "pwm"), default="dshot", help="the ESCs' protocol (DSHOT_CONFIG)")
    e.add_argument("--rotor-inertia-scale", type=float, default=1.0, help="motor rotor + propeller inertia, x")
    e.add_argument("--motor-kv-scale", type=float, default=1.0, help="the motors' KV, x")
    e.set_defaults(func=cmd_emulate_drone)

    p = sub.add_parser("bench", help="benchmarks that print figures")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    b = bsub.add_parser("link", help="1 kHz frames through a real pty into the service: loss, latency, CPU")
    _add_common(b)
    b.add_argument("--duration", type=float, default=60.0, help="seconds to stream (default 60)")
    b.add_argument("--rate", type=int, default=1000, help="frame rate in Hz (default 1000)")
    b.add_argument("--json", action="store_true", help="also print the figures as JSON")
    b.add_argument("--bus", action="store_true", help="with the Zenoh bus publishing every window and detection")
    b.add_argument("--api", action="store_true", help="with the REST API serving /status at 20 Hz and /stream")
    b.set_defaults(func=cmd_bench_link)
    b = bsub.add_parser("drone", help="emulated seconds per wall second of a headless flight")
    _add_common(b)
    b.add_argument("--duration", type=float, default=60.0, help="emulated seconds (default 60)")
    b.add_argument("--collisions", action="store_true", help="a 10 s flight through two bars with BLDC rotors")
    b.add_argument(
        "--against",
        metavar="REV",
        help="also run the same bench on git revision REV of this checkout (before a change), in one run",
    )
    b.set_defaults(func=cmd_bench_drone)
    b = bsub.add_parser("l1", help="Table 3.5 (L1 off/on tracking RMSE) beside the emulator's")
    _add_common(b)
    b.set_defaults(func=cmd_bench_l1)
    b = bsub.add_parser("chapter3", help="the chapter-3 bar collision experiment, four configurations, beside the seed")
    _add_common(b)
    b.add_argument("--trials", type=int, default=30, help="randomised trials per configuration (default 30)")
    b.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    b.set_defaults(func=cmd_bench_chapter3)
    b = bsub.add_parser("collision", help="chapter-5 campaign: configurations x randomised trials, stats, report")
    _add_common(b)
    b.add_argument("--trials", type=int, default=30, help="randomised trials per configuration and obstacle (30)")
    b.add_argument("--obstacles", default="foam,carbon", help="comma-separated: foam,carbon (default both)")
    b.add_argument(
        "--configs", default="tombo-off,rigid-off,rigid-on,tombo-on", help="comma-separated (default all four)"
    )
    b.add_argument("--out", default="bench/out/campaign", help="results folder (resumes what is there)")
    b.add_argument("--workers", type=int, help="worker processes (default: one per core)")
    b.add_argument("--executor", choices=["local", "dask"], default="local", help="local processes or Dask")
    b.add_argument("--dask-address", help="Dask scheduler, e.g. tcp://host:8786 (default: a local cluster)")
    b.add_argument("--quiet", action="store_true", help="no progress line")
    b.set_defaults(func=cmd_bench_collision)
    b = bsub.add_parser("report", help="rebuild a campaign's report, summary and plots from its trials.csv")
    _add_common(b)
    b.add_argument("results", help="campaign folder (with trials.csv)")
    b.set_defaults(func=cmd_bench_report)
    b = bsub.add_parser("detector", help="seed vs our detector on the same emulated flights, at 50 Hz and 1 kHz")
    _add_common(b)
    b.add_argument("--flights", type=int, default=10, help="flights of each kind: hover strikes, passes, clean")
    b.add_argument("--first-seed", type=int, default=0, help="seed of the first flight (thresholds were tuned on 0-9)")
    b.add_argument("--json", action="store_true", help="also print the figures as JSON")
    b.add_argument(
        "--arena-air", action="store_true", help="fly in the chapter-3 arena's slow air, with the Tombo thrust wander"
    )
    b.add_argument("--clean-flights", type=int, help="collision-free hard flights (default: as many as --flights)")
    b.add_argument(
        "--ideal-encoders", action="store_true", help="encoders without eccentricity, ripple, vibration or noise"
    )
    b.add_argument("--workers", type=int, help="worker processes (default: one per core)")
    b.add_argument("--quiet", action="store_true", help="no progress lines")
    _add_vehicle_variant(b)
    b.add_argument(
        "--no-identify",
        action="store_true",
        help="ours keeps its configured command model instead of the one identified on the vehicle's first flights",
    )
    b.add_argument(
        "--variants",
        metavar="LIST",
        help="score named vehicle variants, one table row per variant and detector: 'all' or a comma list of "
        "default, radio, slow-rotor, fast-rotor, pwm, combined (the single-variant flags then are refused)",
    )
    b.set_defaults(func=cmd_bench_detector)
    b = bsub.add_parser("reaction", help="collisions, detector and planner in the loop: did the reaction get there?")
    _add_common(b)
    _add_vehicle_variant(b)
    b.add_argument("--trials", type=int, default=30, help="trials per flight kind and detector (default 30)")
    b.add_argument(
        "--flights", default="hover,pass", help="hover (strike in hover, hover reaction), pass (flight past a bar)"
    )
    b.add_argument("--detectors", default="seed,ours", help="comma-separated: seed,ours (default both)")
    b.add_argument("--rate-hz", type=int, default=1000, help="encoder frame rate (default 1000)")
    b.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    b.add_argument("--csv", default=None, help="also write every trial to this CSV file")
    b.add_argument(
        "--map-rule",
        choices=("bearing", "hub"),
        default=None,
        help="what the pass flights' collision map does with a strike (default: the configuration's map_rule, "
        "bearing): the blade's bearing, or the seed's struck-rotor hub with its fixed detour",
    )
    b.add_argument(
        "--bar",
        choices=("heavy", "foam", "carbon"),
        default="heavy",
        help="the bar the pass flights meet (default heavy: 2 kg, foam-padded, the scenario's); foam: section "
        "3.4.2's 0.12 kg foam bar; carbon: section 3.4.3's",
    )
    b.set_defaults(func=cmd_bench_reaction)
    b = bsub.add_parser(
        "latency", help="impact -> setpoint on the UDP socket through the real pty, service and emulated drone"
    )
    _add_common(b)
    b.add_argument("--rate-hz", type=int, default=1000, help="encoder frame rate (default 1000)")
    b.add_argument("--impacts", type=int, default=50, help="impacts per vehicle, 1.3 s apart (default 50)")
    b.add_argument("--detector", choices=["seed", "ours"], default="ours", help="collision detector (default ours)")
    b.add_argument("--vehicles", type=int, default=1, help="boards + drones into one service process (default 1)")
    b.add_argument("--load", action="store_true", help="with the Zenoh bus, the Rerun view and a REST client at 50 Hz")
    b.add_argument("--png", default=None, help="save the latency histograms here")
    b.set_defaults(func=cmd_bench_latency)
    b = bsub.add_parser("soak", help="reliability at full counts: bad bytes, replugs, kill -9, REST fuzz, strangers")
    _add_common(b)
    b.add_argument("--minutes", type=float, default=10.0, help="rounds until this many minutes (default 10)")
    b.add_argument("--serial-bytes", type=int, default=10_000_000, help="damaged bytes per round (default 1e7)")
    b.add_argument("--kills", type=int, default=20, help="kill -9 of the service per round (default 20)")
    b.set_defaults(func=cmd_bench_soak)

    b = bsub.add_parser("fidelity", help="the seed's figures predicted, not fitted: writes docs/fidelity.md")
    _add_common(b)
    b.add_argument("--quick", action="store_true", help="reduced run (make test): no chapter-3 fit, orderings only")
    b.add_argument("--out", default="docs/fidelity.md", help="the report (default docs/fidelity.md)")
    b.add_argument("--trials", type=int, default=None, help="chapter-3 trials per configuration (30; quick 4)")
    b.add_argument("--workers", type=int, default=None, help="worker processes (all cores; quick 1)")
    b.set_defaults(func=cmd_bench_fidelity)

    b = bsub.add_parser("bearing", help="obstacle bearing from the blade angle at impact, per frame rate")
    _add_common(b)
    b.add_argument("--impacts", type=int, default=300, help="emulated impacts per frame rate (default 300)")
    b.add_argument("--rate-hz", type=int, default=None, help="one frame rate (default: 50, 250 and 1000)")
    b.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    b.add_argument(
        "--flights", type=int, default=0, help="also fly this many pass flights per rule: hub rule vs bearing (0: none)"
    )
    b.add_argument("--detectors", default="ours", help="detectors for the pass flights, comma-separated (ours)")
    b.set_defaults(func=cmd_bench_bearing)

    b = bsub.add_parser("step", help="step responses of the emulated drone, plotted")
    _add_common(b)
    b.add_argument("--png", default="docs/step_response.png", help="where to save the plot")
    b.set_defaults(func=cmd_bench_step)

    b = bsub.add_parser(
        "faults", help="the default HIL session flown with one fault per trial: what reached the MAVLink wire"
    )
    _add_common(b)
    b.add_argument("--trials", type=int, default=10, help="sessions per fault (default 10)")
    b.add_argument("--rate-hz", type=int, default=1000, help="the encoder board's frame rate (default 1000)")
    b.add_argument("--faults", metavar="LIST", help="comma-separated subset (default all; see the module's list)")
    b.add_argument("--first-seed", type=int, default=1, help="seed of the first trial (the fault's moment)")
    b.add_argument("--json", action="store_true", help="also print every trial as JSON")
    b.set_defaults(func=cmd_bench_faults)
    return parser


#: The packages of each extra (pyproject.toml's [project.optional-dependencies]), looked for before a
#: command that needs them starts: a bench must not run for minutes and then fail on its plot's import.
EXTRA_PACKAGES = {
    "view": ("rerun",),
    "emulators": ("pymavlink", "numba"),
    "bench": ("pymavlink", "numba", "scipy", "matplotlib", "httpx"),
    "cluster": ("dask", "distributed"),
}


#: The extra that brings each package, for the error that names the extra to install (a package of the
#: emulators is named by that extra, though [bench] brings it too).
EXTRA_OF = {package: extra for extra in ("bench", "cluster", "view", "emulators") for package in EXTRA_PACKAGES[extra]}
EXTRA_OF["llvmlite"] = "emulators"  # numba's compiler


def needed_extras(args: argparse.Namespace) -> list[str]:
    """The extras a parsed command line needs."""
    command = args.command
    if command == "bench":
        return ["bench", *(["cluster"] if getattr(args, "executor", None) == "dask" else [])]
    if command == "sim" or (command == "emulate" and args.device == "drone"):
        return ["emulators"]
    if command == "view":
        return ["view"]
    return []


def require_extras(args: argparse.Namespace) -> None:
    """Raise ModuleNotFoundError for the first package missing from an extra this command needs (``main``
    turns it into the line that names the extra)."""
    import importlib.util

    for extra in needed_extras(args):
        for package in EXTRA_PACKAGES[extra]:
            if importlib.util.find_spec(package) is None:
                raise ModuleNotFoundError(f"No module named {package!r}", name=package)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        require_extras(args)
        return int(args.func(args))
    except GroundStationError as exc:
        print(f"tombo-gs {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except ModuleNotFoundError as exc:
        extra = EXTRA_OF.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        if args.command == "bench" and extra == "emulators":
            extra = "bench"  # the bench extra brings the emulators too
        print(
            f"tombo-gs {args.command}: error: this needs the [{extra}] extra ({exc.name} is not installed): "
            f"pip install 'tombo-gs[{extra}]'",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # stdout's reader quit (`| head`): what it wanted it has; end quietly
        from groundstation.io.sinks import quiet_closed_stdout

        quiet_closed_stdout()
        return CLOSED_PIPE_EXIT


if __name__ == "__main__":
    sys.exit(main())
