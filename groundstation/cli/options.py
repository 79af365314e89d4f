"""The option groups several commands share, the one ``Config`` built from them, and the one serve-until-stopped
loop of ``run`` and ``monitor``; help texts read their defaults from ``Config``, so they cannot drift from it."""

from __future__ import annotations

import argparse
import asyncio
import os
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from groundstation import config, logs
from groundstation.core.errors import ConfigError

if TYPE_CHECKING:
    from groundstation.service import EncoderService, ServiceStats, Sink

#: The configuration's defaults, for the help texts.
DEFAULTS = config.Config()

#: Exit status of a command whose stdout reader went away (``| head``), as a shell gives SIGPIPE's.
CLOSED_PIPE_EXIT = 141


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML config file (section [groundstation] or top level)")
    p.add_argument("--vehicle-id", help=f"vehicle id used in logs, keys and files (default {DEFAULTS.vehicle_id})")
    p.add_argument(
        "--log-level",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help=f"log level (default {DEFAULTS.log_level})",
    )
    p.add_argument("--log-json", action="store_true", default=None, help="logs as JSON lines on stderr")


def add_pipeline(p: argparse.ArgumentParser) -> None:
    what = ": Algorithm 4.1" if DEFAULTS.detector == "seed" else ""
    p.add_argument(
        "--detector", choices=["seed", "ours"], help=f"collision detector (default {DEFAULTS.detector}{what})"
    )
    p.add_argument("--board-rate", type=int, metavar="HZ", help="set the board's frame rate on connect (e.g. 1000)")
    p.add_argument("--board-ppr", type=int, metavar="N", help="set the board's encoder PPR on connect")
    p.add_argument(
        "--window-ms", type=float, help=f"speed window in ms (default {DEFAULTS.window_ms:g}, the seed's 50 Hz windows)"
    )
    p.add_argument("--ppr", type=int, help="encoder PPR if the board sends no hello (default 2048)")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="detector parameter, e.g. --param r_collision=0.85 (repeatable)",
    )


def add_baud(p: argparse.ArgumentParser) -> None:
    p.add_argument("--baud", type=int, help=f"serial baud rate (default {DEFAULTS.baud}, or the config's baud)")


def add_api_address(p: argparse.ArgumentParser) -> None:
    """Where a service serves its REST API."""
    p.add_argument("--api-host", help=f"REST API address (default {DEFAULTS.api_host})")
    p.add_argument("--api-port", type=int, help=f"REST API port (default {DEFAULTS.api_port})")


def add_api_url(p: argparse.ArgumentParser) -> None:
    """Where a client finds a running service's REST API."""
    url = f"http://{DEFAULTS.api_host}:{DEFAULTS.api_port}"
    p.add_argument("--api", default=url, help=f"the service's REST API: URL, host:port or port (default {url})")


def add_bus(p: argparse.ArgumentParser, viewer_default: str | None = None) -> None:
    p.add_argument(
        "--zenoh-listen",
        metavar="EP[,EP]",
        help=f"Zenoh endpoints this process listens on (default {DEFAULTS.zenoh_listen}; '' for none)",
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


def add_flight(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--forward",
        metavar="URL",
        help="forward MAVLink to and from a second endpoint while flying, e.g. udpout://127.0.0.1:14550 (QGC)",
    )
    p.add_argument(
        "--no-preflight", action="store_true", help="fly without judging PX4's failsafe parameters first (not advised)"
    )
    add_esc_protocol(p, "PX4's motor outputs")


def add_esc_protocol(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--esc-protocol",
        choices=["auto", "dshot", "pwm"],
        help=f"how {what} read as throttle (default {DEFAULTS.esc_protocol}"
        f"{': from DSHOT_CONFIG and PWM_MAIN_*' if DEFAULTS.esc_protocol == 'auto' else ''})",
    )


def flight_overrides(args: argparse.Namespace) -> dict[str, object]:
    return {
        "forward": getattr(args, "forward", None),
        "preflight": False if getattr(args, "no_preflight", False) else None,
        "esc_protocol": getattr(args, "esc_protocol", None),
    }


def bus_overrides(args: argparse.Namespace, viewer_default: str = "none") -> dict[str, object]:
    return {
        "zenoh_listen": getattr(args, "zenoh_listen", None),
        "zenoh_connect": getattr(args, "zenoh_connect", None),
        "bus": False if getattr(args, "no_bus", False) else None,
        "viewer": getattr(args, "viewer", None) or (viewer_default if viewer_default != "none" else None),
    }


def build_config(args: argparse.Namespace, **extra: object) -> config.Config:
    """The one ``Config`` of a command: defaults, then the file, the environment and the flags; logging set up
    from it."""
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


async def serve_until_stopped(
    cfg: config.Config,
    sinks: Sequence[Sink],
    duration_s: float | None,
    stop: asyncio.Event | None = None,
    started: Callable[[EncoderService], None] | None = None,
) -> tuple[ServiceStats, EncoderService]:
    """The encoder path until Ctrl-C, SIGTERM, ``duration_s`` or ``stop``: what ``run`` without an autopilot and
    ``monitor`` both are."""
    from groundstation.service import EncoderService, install_signal_handlers

    service = EncoderService(cfg, sinks)
    if started is not None:
        started(service)
    stop = stop or asyncio.Event()
    install_signal_handlers(stop)
    if duration_s is not None:
        asyncio.get_running_loop().call_later(duration_s, stop.set)
    return await service.run(stop), service
