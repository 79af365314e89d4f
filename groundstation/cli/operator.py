"""The operator's commands: to a running service over REST (command, mission), the configuration, the board as
a device, and its frames live (monitor) or recorded (replay)."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from groundstation import config
from groundstation.cli.options import (
    CLOSED_PIPE_EXIT,
    add_api_url,
    add_baud,
    add_common,
    add_esc_protocol,
    add_pipeline,
    build_config,
    serve_until_stopped,
)
from groundstation.core.errors import ConfigError, UnavailableError
from groundstation.core.mission import OPERATOR_COMMANDS as API_COMMANDS

if TYPE_CHECKING:
    from groundstation.service import EncoderService

    pass

log = logging.getLogger("tombo.cli")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("config", help="the effective configuration and where each setting came from")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    c = csub.add_parser("show", help="every setting with its layer: default, file, env (like git config --show-origin)")
    c.add_argument("--config", metavar="FILE", help="TOML config file (section [groundstation] or top level)")
    c.add_argument("--json", action="store_true", help="one JSON object: {key: {value, origin, source}}")
    c.set_defaults(func=cmd_config_show)

    p = sub.add_parser("command", help="an operator's command to a running service (REST): takeoff, goto, kill, ...")
    add_common(p)
    p.add_argument("name", choices=list(API_COMMANDS), help="the command")
    add_api_url(p)
    p.add_argument("--token", help="bearer token (default: TOMBO_GS_TOKEN, the config's, or runs/<vehicle>/api-token)")
    p.add_argument("--altitude-m", type=float, help="takeoff: altitude in metres (default 1.0)")
    p.add_argument("--position", metavar="X,Y,Z", help="goto: the target in metres")
    p.add_argument("--frame", choices=["enu", "ned"], default="enu", help="goto: frame of --position (default enu)")
    p.add_argument("--confirm-kill", action="store_true", help="kill: yes, stop the motors in the air")
    p.set_defaults(func=cmd_command)

    p = sub.add_parser("mission", help="the running service's mission: its steps and which one flies")
    add_common(p)
    add_api_url(p)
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
        add_common(b)
        b.add_argument("url", help="board URL: /dev/ttyUSB0, a pty path, socket://HOST:PORT")
        add_baud(b)
        if name == "info":
            b.add_argument("--json", action="store_true", help="one JSON object")
        elif name == "set-rate":
            b.add_argument("hz", type=int, help="frames per second")
        elif name == "set-ppr":
            b.add_argument("ppr", type=int, help="pulses per revolution")
        b.set_defaults(func=cmd_board)

    p = sub.add_parser("monitor", help="live rotor speeds, ratios and link errors of a board (--json for scripts)")
    add_common(p)
    add_pipeline(p)
    p.add_argument("url", help="board URL: /dev/ttyUSB0, a pty path, socket://HOST:PORT")
    add_baud(p)
    p.add_argument("--json", action="store_true", help="one JSON object per frame and per detection on stdout")
    p.add_argument("--raw-log", metavar="FILE", help="write the exact received bytes here for replay")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser("replay", help="feed a raw frame log through decoder, speed and detector")
    add_common(p)
    add_pipeline(p)
    p.add_argument("log", help="raw frame log written by run/monitor/sim (--raw-log)")
    p.add_argument("--json", action="store_true", help="JSON lines instead of text")
    p.add_argument(
        "--ulog",
        metavar="FILE",
        help="PX4's log of the same flight (.ulg): its logged motor outputs feed the detector, aligned on time, for "
        "a flight whose commands the station did not record",
    )
    add_esc_protocol(p, "the PX4 log's motor outputs")
    p.set_defaults(func=cmd_replay)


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
    cfg = build_config(args)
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
    build_config(args)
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

    cfg = build_config(args, baud=args.baud)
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


def cmd_monitor(args: argparse.Namespace) -> int:
    from groundstation.io.sinks import ConsoleSink, JsonLinesSink, TableSink

    cfg = build_config(args, serial=args.url, baud=args.baud, raw_log=args.raw_log)
    stop = asyncio.Event()  # set by Ctrl-C, --duration, or a closed stdout
    sink: JsonLinesSink | ConsoleSink | TableSink
    held: list[EncoderService] = []  # the table reads the decoder's counters of the service it is drawn for
    if args.json:
        sink = JsonLinesSink(on_closed=stop.set)
    elif not sys.stdout.isatty():  # the live table redraws a terminal; into a pipe or file go lines
        sink = ConsoleSink(on_closed=stop.set)
    else:
        sink = TableSink(lambda: held[0].pipeline.decoder.stats, on_closed=stop.set)
    try:
        _, service = asyncio.run(serve_until_stopped(cfg, [sink], args.duration, stop, held.append))
        log.info("decoder: %s", json.dumps(service.pipeline.decoder.stats.as_dict()))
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
    first = EncoderPipeline(speeds, cfg.window_ms / 1000.0, cfg.ppr)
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
    cfg = build_config(args, esc_protocol=args.esc_protocol)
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
