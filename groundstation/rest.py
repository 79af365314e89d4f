"""The flight service as the REST API sees it (``ServiceAdapter``), and the API served inside the service's loop:
its socket bound before anything else opens, uvicorn without its signal handlers, the token file."""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from dataclasses import dataclass
from typing import Any

from groundstation.commander import CommandRefused
from groundstation.config import Config
from groundstation.core.errors import ConfigError, UnavailableError
from groundstation.core.mission import (
    Command,
    Goto,
)
from groundstation.core.operator import refusal
from groundstation.flight import MAVLINK_STALE_S, FlightService
from groundstation.io.tokenfile import TokenFile

log = logging.getLogger("tombo.flight")


class ServiceAdapter:
    """The running FlightService as the REST API sees it (``groundstation.io.api.Controlled``)."""

    def __init__(self, service: FlightService) -> None:
        self.service = service

    def status(self) -> dict[str, Any]:
        return self.service.status()

    def health(self) -> dict[str, Any]:
        """ok, and per check whether it is and why not: encoder link, MAVLink link, store, detector."""
        h = self.service
        link = h.encoder.link.stats
        age = h.bridge.telemetry_age_s()
        silence = h.encoder.silence_s()
        if not link.connected:
            encoder_link = {"ok": False, "detail": "not connected"}
        elif h.encoder.stalled_since_s is not None and silence is not None:
            encoder_link = {"ok": False, "detail": f"no encoder frames for {silence * 1e3:.0f} ms ({link.url})"}
        else:
            encoder_link = {"ok": True, "detail": link.url}
        checks: dict[str, dict[str, Any]] = {
            "encoder_link": encoder_link,
            "mavlink": {
                "ok": age < MAVLINK_STALE_S,
                "detail": f"telemetry {age:.2f} s old" if age != math.inf else "no telemetry yet",
            },
        }
        rec = h.records
        raw = h.encoder.link.raw_log
        try:
            h.store.db.execute("SELECT 1").fetchone()
            checks["store"] = {"ok": True, "detail": str(h.store.path)}
        except Exception as exc:  # a closed or broken database is what this check is for
            checks["store"] = {"ok": False, "detail": f"{type(exc).__name__}: {exc}"}
        if rec.failing is not None:
            checks["store"] = {
                "ok": False,
                "detail": f"cannot be written ({rec.failing}): {rec.pending} records kept in memory",
            }
        if raw is not None and raw.failing is not None:
            checks["raw_log"] = {
                "ok": False,
                "detail": f"cannot be written ({raw.failing}): {raw.chunks_lost} chunks missing",
            }
        if h.supervisor.deaths:
            d = h.supervisor.deaths[-1]
            checks["tasks"] = {"ok": False, "detail": f"{len(h.supervisor.deaths)} died; last {d.name}: {d.error!r}"}
        last_t = h.encoder.pipeline.speed.last_t_s
        checks["detector"] = {
            "ok": last_t is not None,
            "detail": f"{h.encoder.pipeline.detector.name}, fed up to board time {last_t:.3f} s"
            if last_t is not None
            else "no speeds yet",
        }
        return {"ok": all(c["ok"] for c in checks.values()), "checks": checks}

    def events(self, since_id: int, limit: int) -> list[dict[str, Any]]:
        return self.service.store.events(self.service.flight, since_id, limit)

    def collision_map(self) -> list[dict[str, Any]]:
        return [ob.as_dict() for ob in self.service.planner.collision_map.obstacles]

    def detector_config(self) -> dict[str, Any]:
        det = self.service.encoder.pipeline.detector
        return {"detector": det.name, **det.config()}

    def set_detector_config(self, values: dict[str, float]) -> dict[str, Any]:
        self.service.encoder.pipeline.detector.reconfigure(**values)
        return self.detector_config()

    def set_mission(self, waypoints_enu: list[list[float]]) -> None:
        try:
            self.service.sequencer.replace_steps([Goto((w[0], w[1], w[2])) for w in waypoints_enu])
        except RuntimeError as exc:
            raise CommandRefused(str(exc)) from None

    def mission_progress(self) -> dict[str, Any]:
        return self.service.mission_progress()

    async def command(self, name: str, args: dict[str, Any] | None = None) -> str | None:
        """An operator's command; ``args`` carries takeoff's ``altitude_m`` and goto's ``position_enu``
        (validated by the API). Refused before it is sent when ``core.operator`` says it cannot go now
        (with what to send first); anything that takes the vehicle over stops the mission first.
        Returns what the command did beyond its name (a paused mission), for the operator."""
        h = self.service
        args = args or {}
        view = h.operator_view()
        if (why := refusal(name, view)) is not None:
            raise CommandRefused(why)
        paused = h.sequencer.flying and name in ("hold", "land", "rtl", "kill")
        if name == "start":
            resumes = None if view.on_ground else h.sequencer.resumes_at()
            h.start_mission()
            return f"mission resumed at step {resumes}" if resumes else "mission started at step 1"
        elif name == "abort":
            await h.abort("REST abort")
            return "mission aborted: the vehicle holds; start flies it again from the step it stopped in"
        elif name == "takeoff":
            await h.commander.run(Command("takeoff", float(args.get("altitude_m") or 1.0)))
        elif name == "goto":
            if h.sequencer.flying:
                out = h.sequencer.abort("REST goto")
                log.warning("%s", out.notices[0])
                await h.mission_ended()
            x, y, z = (float(v) for v in args["position_enu"])
            h.sequencer.replace_steps([Goto((x, y, z))])
            h.start_mission(preflight_first=False)
        elif name in ("arm", "disarm", "land", "hold", "rtl", "kill"):
            if name not in ("arm", "disarm") and h.sequencer.flying:
                h.sequencer.abort(f"REST {name}")
            if name == "kill":
                log.critical("KILL from the operator: motors off")
            try:
                await h.commander.run(Command(name))
            finally:
                if name == "kill":
                    h.incident("operator", "kill", "motors off on the operator's command")
            at = h.sequencer.resumes_at()
            if paused and at is not None:
                if name == "hold":
                    return f"mission paused at step {at}: start resumes it there"
                return (
                    f"mission stopped at step {at} ({name}): a start in the air resumes it there, on the ground step 1"
                )
        return None


def _embedded_server_class():
    import contextlib

    import uvicorn

    class _EmbeddedServer(uvicorn.Server):
        """uvicorn inside our service: the service owns SIGINT/SIGTERM and stops the server itself. (A
        plain Server takes the signals over, and re-raises them when it ends, so one Ctrl-C reached
        our handler twice and forced an exit before the store was flushed.)"""

        @contextlib.contextmanager
        def capture_signals(self):
            yield

    return _EmbeddedServer


def embedded_server(config):
    return _embedded_server_class()(config)


#: How long the REST server may take from its socket to serving (then the start fails, with the reason).
API_START_TIMEOUT_S = 10.0


#: the REST socket's listen backlog (uvicorn's default)
API_BACKLOG = 2048


def bind_api(cfg: Config) -> socket.socket:
    """The REST API's listening socket, bound as uvicorn binds (SO_REUSEADDR: a closed connection's
    TIME-WAIT after a restart is no reason to refuse). Bound before anything else opens, so a port
    that another program really holds ends the command before the vehicle is touched."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(cfg.api_host, cfg.api_port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as exc:
        raise ConfigError(f"api_host {cfg.api_host!r} is not an address of this machine ({exc.strerror})") from None
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(address)
        # Listening at once claims the port: two services bound but not yet listening could otherwise
        # both pass here, and the later one's server would end without a word of why.
        sock.listen(API_BACKLOG)
    except OSError as exc:
        sock.close()
        raise UnavailableError(
            f"the REST API cannot listen on {cfg.api_host}:{cfg.api_port}: {exc.strerror} — another program "
            f"listens there (`ss -ltnp 'sport = :{cfg.api_port}'` names it): stop it, or pass --api-port"
        ) from None
    sock.set_inheritable(True)
    return sock


@dataclass
class ServedApi:
    """What ``serve_api`` started, for ``stop_api``."""

    server: Any
    task: asyncio.Task[None]
    token_file: TokenFile | None


async def serve_api(service: FlightService, sock: socket.socket, geofence=None) -> ServedApi:
    """Serve the REST API on ``sock`` (from ``bind_api``) inside this loop; the token file is written
    once it serves, so no file names a token that nothing answers to."""
    import uvicorn

    from groundstation.io.api import create_app, make_token

    cfg = service.cfg
    token = cfg.token or make_token()
    protect_reads = cfg.api_host not in ("127.0.0.1", "localhost", "::1")
    if protect_reads:
        log.warning("REST API bound to %s: reads need the token too", cfg.api_host)
    fence = geofence or service.planner.geofence
    app = create_app(ServiceAdapter(service), token, fence, protect_reads, Config.endpoints(cfg.api_cors_origins))
    server = embedded_server(uvicorn.Config(app, host=cfg.api_host, port=cfg.api_port, log_level="warning"))
    task = asyncio.get_running_loop().create_task(server.serve(sockets=[sock]))
    deadline = time.monotonic() + API_START_TIMEOUT_S
    while not server.started:
        if task.done() or time.monotonic() > deadline:
            server.should_exit = True
            reason = "it ended" if task.done() else f"not serving after {API_START_TIMEOUT_S:.0f} s"
            try:
                await asyncio.wait_for(task, 2.0)
            except Exception as exc:  # uvicorn's own failure: the reason below, the detail in the log
                log.warning("the REST server ended with %r", exc)
            raise UnavailableError(f"the REST API on {cfg.api_host}:{cfg.api_port} did not start ({reason})")
        await asyncio.sleep(0.01)
    url = f"http://{cfg.api_host}:{cfg.api_port}"
    token_file = None
    if not cfg.token:  # never in the log: in a file only this user can read, where `command` looks for it
        token_file = TokenFile(cfg.token_file(), token, cfg.api_port, url)
        token_file.claim()
    log.info("REST API on %s (docs at /docs)", url)
    return ServedApi(server, task, token_file)


async def stop_api(api: ServedApi | None) -> None:
    """Stop what ``serve_api`` started (nothing if it did not start)."""
    if api is None:
        return
    api.server.should_exit = True
    try:
        await api.task
    finally:
        if api.token_file is not None:
            api.token_file.release()
