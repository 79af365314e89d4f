"""The live bus: ``view`` (Rerun view of the vehicles on Zenoh) and ``router`` (a Zenoh router for a fleet)."""

from __future__ import annotations

import argparse
import logging

from groundstation import config
from groundstation.cli.options import DEFAULTS, add_common, build_config
from groundstation.core.errors import ConfigError

log = logging.getLogger("tombo.cli")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("view", help="Rerun live view of vehicles on the Zenoh bus (native, web or .rrd)")
    add_common(p)
    who = p.add_mutually_exclusive_group()
    who.add_argument(
        "--vehicle", metavar="ID", help=f"the vehicle to show (default: the --vehicle-id, {DEFAULTS.vehicle_id})"
    )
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
    add_common(p)
    p.add_argument("--listen", metavar="EP[,EP]", default="tcp/0.0.0.0:7447", help="default tcp/0.0.0.0:7447")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    p.set_defaults(func=cmd_router)


def cmd_view(args: argparse.Namespace) -> int:
    from groundstation.io.viewer import FlightView, has_display, open_recording, ready_line, subscribe

    cfg = build_config(args)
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
    print(ready_line(selector, config.Config.endpoints(connect), args.connect or args.viewer), flush=True)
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
    build_config(args)
    listen = config.Config.endpoints(args.listen)
    session = _zenoh_session("router", listen, [])
    log.info("Zenoh router listening on %s: start services with --zenoh-connect tcp/THIS_HOST:PORT", listen)
    try:
        _wait(args.duration)
    finally:
        session.close()
    return 0


def _zenoh_session(mode: str, listen: list[str], connect: list[str]):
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
