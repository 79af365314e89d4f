"""REST control (FastAPI, served by uvicorn inside the service).

Reads are open on localhost; every mutating call needs ``Authorization: Bearer <token>`` (from the
config or ``TOMBO_GS_TOKEN``; generated and printed at start when absent), compared in constant time,
and checked before the body is parsed, so a request without a valid token gets 401 whatever it
carries. Bad input is a 422 naming the field and changes nothing; a command the vehicle refuses is a
409 with the autopilot's reason.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import math
import re
import secrets
from collections.abc import AsyncIterator, Callable, Sequence
from typing import Annotated, Any, Literal, Protocol

import numpy as np
from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, ConfigDict, Field, field_validator
from starlette.types import Message, Receive, Scope, Send

from groundstation.core.frames import ned_to_enu
from groundstation.core.mission import OPERATOR_COMMANDS
from groundstation.core.reactions import Geofence

log = logging.getLogger("tombo.api")


class Controlled(Protocol):
    """What the API needs from the running service (FlightService satisfies it through ServiceAdapter)."""

    def status(self) -> dict[str, Any]: ...

    def health(self) -> dict[str, Any]: ...

    def events(self, since_id: int, limit: int) -> list[dict[str, Any]]: ...

    def collision_map(self) -> list[dict[str, Any]]: ...

    def detector_config(self) -> dict[str, Any]: ...

    def set_detector_config(self, values: dict[str, float]) -> dict[str, Any]: ...

    def set_mission(self, waypoints_enu: list[list[float]]) -> None: ...

    def mission_progress(self) -> dict[str, Any]: ...

    async def command(self, name: str, args: dict[str, Any] | None = None) -> str | None: ...


class MissionBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    waypoints: list[list[float]] = Field(min_length=1, max_length=500)
    frame: Literal["enu", "ned"] = "enu"

    @field_validator("waypoints")
    @classmethod
    def _three_numbers(cls, v: list[list[float]]) -> list[list[float]]:
        for i, w in enumerate(v):
            if len(w) != 3 or not all(np.isfinite(w)):
                raise ValueError(f"waypoint {i} must be three finite numbers [x, y, z] in metres")
        return v


class CommandBody(BaseModel):
    """Arguments of a command, all optional: takeoff's altitude, goto's position, kill's confirmation."""

    model_config = ConfigDict(extra="forbid")
    altitude_m: float | None = Field(default=None, gt=0.0, le=100.0, allow_inf_nan=False)
    position: list[float] | None = Field(default=None, min_length=3, max_length=3)
    frame: Literal["enu", "ned"] = "enu"
    #: kill must be confirmed by name: {"confirm": "kill"}
    confirm: str | None = None

    @field_validator("position")
    @classmethod
    def _finite(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and not all(np.isfinite(v)):
            raise ValueError("position must be three finite numbers [x, y, z] in metres")
        return v


COMMANDS = OPERATOR_COMMANDS


def make_token() -> str:
    return secrets.token_urlsafe(24)


#: The scheme in the OpenAPI document (module level: FastAPI resolves the annotations from here)
BEARER = HTTPBearer(auto_error=False, description="TOMBO_GS_TOKEN, or the token file the service names")
#: /stream: clients at once, and the fastest state rate one may ask for [Hz]
MAX_STREAM_CLIENTS = 4
MAX_STREAM_HZ = 50.0
#: Largest request body [bytes]: a 500-waypoint mission is ~20 KiB
MAX_BODY_BYTES = 64 * 1024
#: Deepest JSON nesting a body may have (ours need 3): deeper input is refused before any parser sees it
MAX_JSON_DEPTH = 32
MUTATING_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: Reads that stay open when ``protect_reads`` (a service bound beyond localhost): liveness and the docs
OPEN_PATHS = frozenset({"/health", "/docs", "/openapi.json", "/docs/oauth2-redirect"})
#: Path prefixes that stay open too: the docs page's own script, style and icon
OPEN_PREFIXES = ("/docs-assets/",)
_STRINGS = re.compile(rb'"(?:\\.|[^"\\])*"')


def json_depth(body: bytes) -> int:
    """How deep the brackets of a JSON text nest (strings skipped), without parsing it."""
    a = np.frombuffer(_STRINGS.sub(b'""', body), dtype=np.uint8)
    if a.size == 0:
        return 0
    step = np.isin(a, (0x5B, 0x7B)).astype(np.int32) - np.isin(a, (0x5D, 0x7D)).astype(np.int32)
    return int(np.cumsum(step).max(initial=0))


def token_matches(given: str, token: str) -> bool:
    """The one comparison of a presented token with ours, in constant time."""
    return hmac.compare_digest(given.encode(), token.encode())


def authorized(headers: dict[bytes, bytes] | Any, token: str) -> bool:
    scheme, _, given = headers.get(b"authorization", b"").decode("latin-1").partition(" ")
    return scheme.lower() == "bearer" and token_matches(given, token)


class Guard:
    """The API's front door, before FastAPI reads a byte of the body: the bearer token on every
    mutating call (and on reads when ``protect_reads``), then a size limit and a nesting limit. So a
    request without the token gets 401 whatever it carries, and no parser sees a megabyte or a
    ten-thousand-deep array (which made json.loads raise RecursionError: a 500)."""

    def __init__(self, app: Any, token: str, protect_reads: bool = False) -> None:
        self.app = app
        self.token = token
        self.protect_reads = protect_reads

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        method, path = scope["method"], scope["path"]
        headers = dict(scope.get("headers") or [])
        needs_token = method in MUTATING_METHODS or (
            self.protect_reads and path not in OPEN_PATHS and not path.startswith(OPEN_PREFIXES)
        )
        if needs_token and not authorized(headers, self.token):
            await _reply(send, 401, "missing or wrong bearer token", {"www-authenticate": "Bearer"})
            return
        if method not in MUTATING_METHODS:
            await self.app(scope, receive, send)
            return
        declared = headers.get(b"content-length", b"0")
        if declared.isdigit() and int(declared) > MAX_BODY_BYTES:
            await _reply(send, 413, f"body larger than {MAX_BODY_BYTES} bytes")
            return
        body = b""
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            body += msg.get("body", b"")
            if len(body) > MAX_BODY_BYTES:
                await _reply(send, 413, f"body larger than {MAX_BODY_BYTES} bytes")
                return
            if not msg.get("more_body", False):
                break
        if json_depth(body) > MAX_JSON_DEPTH:
            await _reply(send, 400, f"JSON nested deeper than {MAX_JSON_DEPTH} levels")
            return
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _reply(send: Any, status: int, detail: str, extra: dict[str, str] | None = None) -> None:
    payload = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(payload)).encode())]
    headers += [(k.encode(), v.encode()) for k, v in (extra or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": payload})


def invalid(*loc: str | int, msg: str) -> HTTPException:
    """A 422 naming the field that is wrong, in FastAPI's shape (``loc`` then ``msg``)."""
    return HTTPException(status_code=422, detail=[{"loc": list(loc), "msg": msg}])


def _json_safe(value: Any, non_finite: Callable[[float], Any]) -> Any:
    """``value`` with every NaN and infinity replaced by ``non_finite(x)``: JSON has no such numbers."""
    if isinstance(value, float) and not math.isfinite(value):
        return non_finite(value)
    if isinstance(value, dict):
        return {str(k): _json_safe(v, non_finite) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v, non_finite) for v in value]
    return value


def _finite(value: Any) -> Any:
    """A validation error's echo of the input: NaN and infinities as their names (failing to write them
    turned a 422 into a 500)."""
    return _json_safe(value, str)


def _nulls(value: Any) -> Any:
    """A response: NaN and infinities (a telemetry value not known yet) as null."""
    return _json_safe(value, lambda _: None)


# --- response models: what each route answers (the OpenAPI document and its clients rely on them) ---


class _Open(BaseModel):
    """A response whose named fields are guaranteed; the service may add more (it grows, clients ignore)."""

    model_config = ConfigDict(extra="allow")


class Check(BaseModel):
    ok: bool
    detail: str


class HealthReport(BaseModel):
    ok: bool
    checks: dict[str, Check]


class StatusReport(_Open):
    vehicle_id: str
    flight: int
    detections: int
    waypoints: list[list[float]]
    vehicle: dict[str, Any]
    #: seconds since the last telemetry from the autopilot; null before the first
    telemetry_age_s: float | None


class EventsPage(BaseModel):
    events: list[dict[str, Any]]
    #: the id to pass as ``since`` for the next page
    next: int


class CollisionMap(BaseModel):
    obstacles: list[dict[str, Any]]


class DetectorConfig(_Open):
    detector: str


class MissionAccepted(BaseModel):
    accepted: int
    frame: Literal["enu"]
    waypoints: list[list[float]]


class NextSteps(BaseModel):
    state: str
    says: str
    can: list[str]


class MissionProgress(_Open):
    steps: list[dict[str, Any]]
    #: what the vehicle can be asked now (``core.operator``)
    next: NextSteps | None = None


class CommandResult(_Open):
    ok: bool
    command: str


#: Where the Swagger UI's own files are served (the swagger-ui-bundle package ships them).
DOCS_ASSETS = "/docs-assets"


def _offline_docs(app: FastAPI) -> None:
    """``/docs`` from the Swagger UI files installed with the package: FastAPI's default page loads
    them from a CDN, and many flight arenas have no internet (the page stayed blank there)."""
    import swagger_ui_bundle
    from fastapi.openapi.docs import get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
    from fastapi.staticfiles import StaticFiles

    app.mount(DOCS_ASSETS, StaticFiles(directory=swagger_ui_bundle.swagger_ui_path), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> Any:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} — REST API",
            oauth2_redirect_url="/docs/oauth2-redirect",
            swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{DOCS_ASSETS}/favicon-32x32.png",
            swagger_ui_parameters={"validatorUrl": None},  # no badge from validator.swagger.io
        )

    @app.get("/docs/oauth2-redirect", include_in_schema=False)
    async def oauth2_redirect() -> Any:
        return get_swagger_ui_oauth2_redirect_html()


def create_app(
    service: Controlled,
    token: str,
    geofence: Geofence | None = None,
    protect_reads: bool = False,
    cors_origins: Sequence[str] = (),
) -> Any:
    """The REST app behind its ``Guard`` (token, size and nesting limits); ``protect_reads`` asks for
    the token on reads too, for a service bound beyond localhost. ``cors_origins``: the web origins a
    browser dashboard may call it from (none by default: no CORS header is ever sent)."""
    fence = geofence or Geofence()
    app = FastAPI(
        title="tombo-gs",
        version="0.1.0",
        description="Tombo ground station REST control",
        docs_url=None,  # served below from the package's own Swagger UI files
        redoc_url=None,  # ReDoc comes only from a CDN: nothing a flight arena without internet can load
    )
    _offline_docs(app)

    async def require_token(credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)]) -> None:
        # The Guard has checked it already; this dependency puts the scheme into the OpenAPI document.
        given = "" if credentials is None else credentials.credentials
        if not token_matches(given, token):
            raise HTTPException(
                status_code=401, detail="missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"}
            )

    auth = [Depends(require_token)]

    admitted = fence.admits

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        """FastAPI's own 422 shape, with the echoed input made JSON-safe."""
        return JSONResponse(status_code=422, content={"detail": _finite(jsonable_encoder(exc.errors()))})

    @app.get(
        "/health",
        response_model=HealthReport,
        responses={503: {"model": HealthReport, "description": "a part the flight depends on is degraded"}},
    )
    async def health() -> JSONResponse:
        """Each part the flight depends on, and 503 when any is degraded (for a load balancer, a
        dashboard or a script that must not start a mission on a half-working station)."""
        body = service.health()
        return JSONResponse(status_code=200 if body["ok"] else 503, content=body)

    @app.get("/status", response_model=StatusReport)
    async def status() -> dict[str, Any]:
        return _nulls(service.status())

    @app.get("/events", response_model=EventsPage)
    async def events(
        since: Annotated[int, Query(ge=0, le=2**63 - 1)] = 0, limit: Annotated[int, Query(ge=1, le=1000)] = 100
    ) -> dict[str, Any]:
        items = service.events(since, limit)
        return {"events": items, "next": items[-1]["id"] if items else since}

    streams = [0]  # open /stream clients: each builds the status on the loop that carries the reactions

    @app.get("/stream")
    async def stream(request: Request, rate_hz: float = 20.0, max_s: float | None = None) -> StreamingResponse:
        """Server-sent events for dashboards: ``state`` (the status) at ``rate_hz`` and a ``collision``
        event for each new detection, as they are stored. ``max_s`` ends the stream (scripts, tests).
        Every event's id is ``c<the last collision id sent>``, so a client that reconnects with
        ``Last-Event-ID`` gets every collision it missed; a new client gets only what is new."""
        if not 0.1 <= rate_hz <= MAX_STREAM_HZ or (max_s is not None and max_s <= 0):
            raise invalid("query", "rate_hz", msg=f"0.1 <= rate_hz <= {MAX_STREAM_HZ:g}, max_s > 0")
        if streams[0] >= MAX_STREAM_CLIENTS:
            raise HTTPException(status_code=503, detail=f"{MAX_STREAM_CLIENTS} /stream clients already: try later")
        resume = re.fullmatch(r"c(\d{1,18})", request.headers.get("last-event-id", "").strip())
        since = int(resume.group(1)) if resume else 0
        if not resume:  # the newest stored event: only what comes after it is news
            while page := service.events(since, 1000):
                since = page[-1]["id"]
        streams[0] += 1

        async def frames() -> AsyncIterator[str]:
            nonlocal since
            loop = asyncio.get_running_loop()
            start = next_tick = loop.time()
            try:
                while max_s is None or loop.time() - start < max_s:
                    if await request.is_disconnected():
                        return
                    for ev in service.events(since, 100):
                        since = ev["id"]
                        yield f"event: collision\nid: c{ev['id']}\ndata: {json.dumps(ev, default=float)}\n\n"
                    yield f"event: state\nid: c{since}\ndata: {json.dumps(_nulls(service.status()), default=float)}\n\n"
                    next_tick += 1.0 / rate_hz
                    await asyncio.sleep(max(0.0, next_tick - loop.time()))
            finally:
                streams[0] -= 1

        return StreamingResponse(frames(), media_type="text/event-stream", headers={"Cache-Control": "no-cache"})

    @app.get("/collision-map", response_model=CollisionMap)
    async def collision_map() -> dict[str, Any]:
        return {"obstacles": service.collision_map()}

    @app.get("/detector/config", response_model=DetectorConfig)
    async def get_detector_config() -> dict[str, Any]:
        return service.detector_config()

    @app.put("/detector/config", dependencies=auth, response_model=DetectorConfig)
    async def put_detector_config(request: Request) -> dict[str, Any]:
        try:
            body = await request.json()
        except ValueError:
            raise invalid("body", msg="body must be JSON") from None
        if not isinstance(body, dict) or not body:
            raise invalid("body", msg="expected an object of parameters")
        values: dict[str, float] = {}
        for k, v in body.items():
            if k == "detector":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise invalid("body", k, msg="must be a number")
            try:
                values[k] = float(v)  # an integer of 400 digits does not fit
            except OverflowError:
                raise invalid("body", k, msg="too large for a number (a float)") from None
            if not math.isfinite(values[k]):
                raise invalid("body", k, msg="must be a finite number (not NaN or infinity)")
        try:
            return service.set_detector_config(values)
        except ValueError as exc:
            field = next((k for k in values if k in str(exc)), "body")
            raise invalid("body", field, msg=str(exc)) from None

    @app.post("/mission", dependencies=auth, response_model=MissionAccepted)
    async def mission(body: MissionBody) -> dict[str, Any]:
        wps = [list(map(float, ned_to_enu(w))) if body.frame == "ned" else w for w in body.waypoints]
        for i, w in enumerate(wps):
            if not admitted(w):
                raise invalid("body", "waypoints", i, msg=f"outside the geofence {fence.lower}..{fence.upper}")
        service.set_mission(wps)
        return {"accepted": len(wps), "frame": "enu", "waypoints": wps}

    @app.get("/mission", response_model=MissionProgress)
    async def mission_progress() -> dict[str, Any]:
        return service.mission_progress()

    @app.post("/commands/{name}", dependencies=auth, response_model=CommandResult)
    async def command(
        name: Annotated[str, PathParam(description="an operator command", json_schema_extra={"enum": list(COMMANDS)})],
        body: CommandBody | None = None,
    ) -> dict[str, Any]:
        if name not in COMMANDS:
            raise HTTPException(status_code=404, detail=f"unknown command {name!r}; known: {list(COMMANDS)}")
        body = body or CommandBody()
        args: dict[str, Any] = {}
        if name == "kill" and body.confirm != "kill":
            raise invalid(
                "body", "confirm", msg='kill stops the motors in the air: send {"confirm": "kill"} to mean it'
            )
        if name == "takeoff" and body.altitude_m is not None:
            if not fence.min_altitude_m <= body.altitude_m <= fence.upper[2]:
                raise invalid(
                    "body",
                    "altitude_m",
                    msg=f"takeoff altitude must be within {fence.min_altitude_m}..{fence.upper[2]} m",
                )
            args["altitude_m"] = body.altitude_m
        if name == "goto":
            if body.position is None:
                raise invalid("body", "position", msg="goto needs a position [x, y, z] in metres")
            p = list(map(float, ned_to_enu(body.position))) if body.frame == "ned" else body.position
            if not admitted(p):
                raise invalid("body", "position", msg=f"outside the geofence {fence.lower}..{fence.upper}")
            args["position_enu"] = p
        try:
            says = await service.command(name, args)
        except Exception as exc:  # refused (by the state machine or the vehicle): say why
            raise HTTPException(status_code=409, detail=f"{name}: {exc}") from None
        return {"ok": True, "command": name, **args, **({"says": says} if says else {})}

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> JSONResponse:  # never a bare 500 page
        log.exception("unexpected error on %s", request.url.path)
        return JSONResponse(status_code=500, content={"detail": f"internal error: {type(exc).__name__}"})

    guarded = Guard(app, token, protect_reads)
    if not cors_origins:
        return guarded
    from starlette.middleware.cors import CORSMiddleware

    # Outside the Guard: a browser's preflight (OPTIONS, no token) is answered here; the Guard's own
    # replies (401, 413) go back through it and carry the CORS headers a dashboard needs to read them.
    return CORSMiddleware(
        guarded,
        allow_origins=list(cors_origins),
        allow_methods=["GET", "POST", "PUT"],
        allow_headers=["Authorization", "Content-Type", "Last-Event-ID"],
        max_age=600,
    )
