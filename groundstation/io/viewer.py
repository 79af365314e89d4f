"""Rerun live view of one vehicle or a fleet, fed by the same messages the Zenoh bus carries.

``FlightView`` turns bus messages (vehicle, topic, body) into Rerun entities. It is fed either by a
Zenoh subscriber (``tombo-gs view``, any process on the bus) or in-process by ``RecordingBus``, which
wraps the service's bus so that every ``sim`` flight writes an ``.rrd`` of exactly what it published.

Entities (``<v>`` = vehicle id):
  world/<v>/vehicle          pose (Transform3D) with the four propellers as points, coloured per rotor
  world/<v>/trajectory       the flown path: its open strip, full strips under trajectory/<k>
  world/<v>/setpoints        waypoints of the active reaction
  world/<v>/collisions       x_c of each detection, coloured by propeller
  world/<v>/obstacles        estimated obstacle positions (the collision map)
  rpm/<v>/p1..p4             rotor speeds per 20 ms window
  ratio/<v>/p1..p4           r_i = rpm_i(k) / rpm_i(k-1), with ratio/<v>/threshold (r_collision)
  position/<v>/z, position/<v>/error   altitude and distance to the current setpoint
  events/<v>                 text log of detections, reactions and link changes

Time axes use the board/flight clock carried in the payloads (``t_s``), not arrival time, so a
recording of a replay lines up with the live one.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.core.frames import ARM_LENGTH_M, PROPELLERS, body_flu_to_enu

log = logging.getLogger("tombo.viewer")

TIMELINE = "flight_time"
#: One colour per propeller 1..4 (front-right red, rear-left blue, front-left green, rear-right orange).
PROPELLER_RGB: tuple[tuple[int, int, int], ...] = ((230, 60, 50), (60, 110, 230), (50, 180, 80), (240, 160, 30))
#: points per strip of the flown path (a full strip is logged once; the open one as it grows)
TRAJECTORY_CHUNK_POINTS = 256
VIEWER_MODES = ("rrd", "native", "web")


def propeller_points_enu(position: list[float], attitude: dict[str, float], arm_m: float = ARM_LENGTH_M) -> np.ndarray:
    """World (ENU) positions of the four hubs: the body FLU arm directions rotated by the attitude."""
    r = body_flu_to_enu(float(attitude["roll"]), float(attitude["pitch"]), float(attitude["yaw"]))
    arms = np.array([[p.x_sign, -p.y_sign, 0.0] for p in PROPELLERS]) * (arm_m / math.sqrt(2.0))
    return np.asarray(position, dtype=float) + arms @ r.T


#: The ratio plot's y range: strikes drop r_i to 0.5-0.9 (seed Table 4.1/4.2), clean flight stays in
#: 0.95-1.05; the upper margin shows a rotor recovering.
RATIO_AXIS = (0.4, 1.3)


def blueprint(vehicles: list[str] | None = None) -> Any:  # a rerun.blueprint.Blueprint
    """3D scene on the left; speeds, ratios and position on the right; the event log below them."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="flight (ENU)"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/rpm", name="rotor speed (rpm)"),
                # The band where strikes and thresholds live: a start-up ratio of 10+ (a rotor spinning up
                # from rest) otherwise sets the range and flattens every strike to a line.
                rrb.TimeSeriesView(
                    origin="/ratio", name="speed ratio r_i", axis_y=rrb.ScalarAxis(range=RATIO_AXIS, zoom_lock=False)
                ),
                rrb.TimeSeriesView(origin="/position", name="altitude and setpoint error (m)"),
                rrb.TimeSeriesView(origin="/latency", name="detection -> setpoint handed (ms)"),
                rrb.TextLogView(origin="/events", name="events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class FlightView:
    """Bus message -> Rerun entities. Holds only what a view needs between messages (last speeds for
    the ratio, the path so far, the latest clock), so a view started mid-flight picks up cleanly."""

    def __init__(self, rec: Any, r_collision: float = 0.9) -> None:
        self.rec = rec
        self.r_collision = r_collision
        self._last_rpm: dict[str, list[float]] = {}
        self._path: dict[str, list[list[float]]] = {}  # the open strip of the flown path
        self._chunks: dict[str, int] = {}  # full strips logged so far
        self._t_s: dict[str, float] = {}
        self._target: dict[str, list[float]] = {}
        self._obstacles: dict[str, list[list[float]]] = {}
        self._static_done: set[str] = set()
        self.messages = 0
        self.rejected = 0

    def _time(self, vehicle: str, body: dict[str, Any]) -> None:
        t = body.get("t_s")
        if isinstance(t, int | float) and math.isfinite(t):
            self._t_s[vehicle] = float(t)
        self.rec.set_time(TIMELINE, duration=self._t_s.get(vehicle, 0.0))

    def _static(self, vehicle: str) -> None:
        if vehicle in self._static_done:
            return
        import rerun as rr

        self._static_done.add(vehicle)
        for i, rgb in enumerate(PROPELLER_RGB, start=1):
            self.rec.log(f"rpm/{vehicle}/p{i}", rr.SeriesLines(colors=[rgb], names=[f"propeller {i}"]), static=True)
            self.rec.log(f"ratio/{vehicle}/p{i}", rr.SeriesLines(colors=[rgb], names=[f"r{i}"]), static=True)
        self.rec.log(
            f"ratio/{vehicle}/threshold", rr.SeriesLines(colors=[(160, 160, 160)], names=["r_collision"]), static=True
        )
        # The airframe in its own (FLU) frame, under the pose transform: the two diagonals of the X.
        d = ARM_LENGTH_M / math.sqrt(2.0)
        self.rec.log(
            f"world/{vehicle}/vehicle/airframe",
            rr.LineStrips3D(
                [[[d, -d, 0.0], [-d, d, 0.0]], [[d, d, 0.0], [-d, -d, 0.0]]], colors=[(90, 90, 90)], radii=0.01
            ),
            static=True,
        )

    def handle(self, vehicle: str, topic: str, body: dict[str, Any]) -> None:
        """One message; a malformed one is counted and logged, never raised into the subscriber thread."""
        try:
            self._handle(vehicle, topic, body)
            self.messages += 1
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            self.rejected += 1
            log.warning("view: dropped a malformed %s message from %s (%s)", topic, vehicle, exc)

    def _handle(self, vehicle: str, topic: str, body: dict[str, Any]) -> None:
        import rerun as rr

        self._static(vehicle)
        self._time(vehicle, body)
        rec = self.rec
        if topic == "encoders":
            rpm = [float(v) for v in body["rpm"]]
            for i, v in enumerate(rpm, start=1):
                rec.log(f"rpm/{vehicle}/p{i}", rr.Scalars(v))
            last = self._last_rpm.get(vehicle)
            if last is not None:
                for i, (now, before) in enumerate(zip(rpm, last, strict=True), start=1):
                    if before > 0.0:
                        rec.log(f"ratio/{vehicle}/p{i}", rr.Scalars(now / before))
                rec.log(f"ratio/{vehicle}/threshold", rr.Scalars(self.r_collision))
            self._last_rpm[vehicle] = rpm
        elif topic == "state":
            pos = [float(v) for v in body["position"]]
            att = body["attitude"]
            r = body_flu_to_enu(float(att["roll"]), float(att["pitch"]), float(att["yaw"]))
            rec.log(f"world/{vehicle}/vehicle", rr.Transform3D(translation=pos, mat3x3=r))
            hubs = propeller_points_enu(pos, att)
            rec.log(
                f"world/{vehicle}/propellers",
                rr.Points3D(hubs, colors=list(PROPELLER_RGB), radii=0.03, labels=["1", "2", "3", "4"]),
            )
            path = self._path.setdefault(vehicle, [])
            if not path or math.dist(path[-1], pos) > 0.01:
                path.append(pos)
                grey, radius = [(200, 200, 200)], 0.008
                if len(path) >= TRAJECTORY_CHUNK_POINTS:
                    # A full strip is logged once, under its own entity, and the open one starts again where
                    # it ended: re-logging the whole path on every point made a long flight quadratic.
                    k = self._chunks[vehicle] = self._chunks.get(vehicle, 0) + 1
                    rec.log(f"world/{vehicle}/trajectory/{k}", rr.LineStrips3D([path], colors=grey, radii=radius))
                    del path[:-1]
                rec.log(f"world/{vehicle}/trajectory", rr.LineStrips3D([path], colors=grey, radii=radius))
            rec.log(f"position/{vehicle}/z", rr.Scalars(pos[2]))
            target = body.get("target") or self._target.get(vehicle)
            if target is not None:
                rec.log(f"position/{vehicle}/error", rr.Scalars(math.dist(pos, [float(v) for v in target])))
        elif topic == "detector/event":
            prop = int(body["propeller"])
            if not 1 <= prop <= 4:
                raise ValueError(f"propeller {prop} is not 1..4")
            text = f"collision on propeller {prop} (ratio {float(body['ratio']):.3f}, {body['detector']})"
            rec.log(f"events/{vehicle}", rr.TextLog(text, level="WARN"))
            x_c = body.get("x_c")
            if x_c is not None:
                self._log_collision(vehicle, prop, x_c)
        elif topic == "reaction/setpoint":
            wps = [[float(v) for v in w] for w in body["waypoints"]]
            # A bearing's detour follows its detection's reaction: the collision is already marked.
            if body.get("x_c") is not None and body.get("propeller") is not None and body.get("kind") != "bearing":
                self._log_collision(vehicle, int(body["propeller"]), body["x_c"])
            if wps:
                self._target[vehicle] = wps[0]
                rec.log(
                    f"world/{vehicle}/setpoints",
                    rr.LineStrips3D([wps], colors=[(250, 220, 60)], radii=0.01),
                    rr.Points3D(wps, colors=[(250, 220, 60)], radii=0.025),
                )
            if body.get("obstacle") is not None:
                obs = self._obstacles.setdefault(vehicle, [])
                obs.append([float(v) for v in body["obstacle"]])
                # An obstacle estimate is a point in the flight plane; drawn as a post through it.
                posts = [[[o[0], o[1], o[2] - 0.4], [o[0], o[1], o[2] + 0.4]] for o in obs]
                rec.log(f"world/{vehicle}/obstacles", rr.LineStrips3D(posts, colors=[(200, 50, 200)], radii=0.02))
            what = "HOLD: " + str(body.get("reason", "")) if body["hold"] else f"{len(wps)} waypoint(s)"
            rec.log(f"events/{vehicle}", rr.TextLog(f"{body['kind']} reaction: {what}", level="INFO"))
        elif topic == "detector/latency":
            # One point per detection: where the reaction path stands (the last 1000 detections).
            for name in ("p50_ms", "p99_ms", "max_ms"):
                if body.get(name) is not None:
                    rec.log(f"latency/{vehicle}/{name[:-3]}", rr.Scalars(float(body[name])))
        elif topic == "health":
            level = "INFO" if body["ok"] else "ERROR"
            rec.log(f"events/{vehicle}", rr.TextLog(f"health: {body.get('link', body['ok'])}", level=level))
        elif topic == "link/stats":
            pass  # counters: the REST status and the bus carry them; not worth a plot

    def _log_collision(self, vehicle: str, prop: int, x_c: list[float]) -> None:
        import rerun as rr

        self.rec.log(
            f"world/{vehicle}/collisions/{prop}",
            rr.Points3D([[float(v) for v in x_c]], colors=[PROPELLER_RGB[prop - 1]], radii=0.04, labels=[f"P{prop}"]),
        )


#: The first line ``tombo-gs view`` prints on stdout, once it has subscribed: a JSON object whose ``view``
#: is this. A service that starts the view waits for it (not for a log message, which may change).
VIEW_READY = "ready"


def ready_line(selector: str, connect: list[str], viewer: str) -> str:
    return json.dumps({"view": VIEW_READY, "selector": selector, "connect": connect, "viewer": viewer})


def is_ready_line(line: str | bytes) -> bool:
    try:
        obj = json.loads(line)
    except ValueError:
        return False
    return isinstance(obj, dict) and obj.get("view") == VIEW_READY


def has_display() -> bool:
    """Whether a native viewer's window can open: macOS and Windows always, elsewhere an X or Wayland
    display (without one, Rerun's viewer waits ~20 s and ends in a winit error)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_recording(
    mode: str, rrd_path: str | Path | None = None, web_port: int = 9090, connect_url: str | None = None
) -> Any:
    """A recording stream for ``mode``: rrd (write a file), native (spawn the viewer) or web (serve the
    web viewer on localhost); with ``connect_url`` (rerun+http://HOST:9876/proxy) it streams to a Rerun
    viewer elsewhere instead, e.g. on the operator's laptop. The blueprint goes with it in every mode."""
    import rerun as rr

    if mode not in VIEWER_MODES:
        from groundstation.core.errors import ConfigError

        raise ConfigError(f"viewer must be one of {', '.join(VIEWER_MODES)}, got {mode!r}")
    rec = rr.RecordingStream("tombo-gs")
    bp = blueprint()
    if connect_url:
        if not connect_url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            from groundstation.core.errors import ConfigError

            raise ConfigError(
                f"--connect {connect_url!r}: a Rerun viewer URL looks like rerun+http://HOST:9876/proxy "
                "(start the viewer there with `rerun`)"
            )
        rec.connect_grpc(connect_url, default_blueprint=bp)
        log.info("streaming to the Rerun viewer at %s", connect_url)
    elif mode == "rrd":
        if rrd_path is None:
            raise ValueError("rrd mode needs a path")
        Path(rrd_path).parent.mkdir(parents=True, exist_ok=True)
        rec.save(rrd_path, default_blueprint=bp)
    elif mode == "native":
        rec.spawn(default_blueprint=bp)
    else:
        uri = rec.serve_grpc(default_blueprint=bp)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
        log.info("Rerun web viewer on http://127.0.0.1:%d", web_port)
    return rec


#: The service's own view draws the vehicle's state at this rate at most [Hz] (the bus carries 60 Hz).
#: Its Rerun calls run on the event loop that carries the reactions: at 60 Hz the 3D state was most of
#: the loop's load (bench latency --load). Speeds and events are drawn in full: the ratio plot is
#: between consecutive 20 ms windows. ``tombo-gs view`` in its own process draws everything.
EMBEDDED_VIEW_MAX_HZ = {"state": 20.0}
#: Topics the view has nothing to draw for.
NOT_DRAWN = frozenset({"link/stats", "status"})


class RecordingBus:
    """The service's bus with a view attached: every publish goes to the bus, and what the view draws
    to the view, in order, on the publishing thread (the event loop). Status queries and close pass
    through."""

    def __init__(self, bus: Any, view: FlightView) -> None:
        self.bus = bus
        self.view = view
        self.vehicle_id = getattr(bus, "vehicle_id", "")
        self._last_drawn_s: dict[str, float] = {}

    @property
    def sent(self) -> int:
        return int(self.bus.sent)

    def publish(self, topic: str, body: dict[str, Any]) -> None:
        self.bus.publish(topic, body)
        if topic in NOT_DRAWN:
            return
        max_hz = EMBEDDED_VIEW_MAX_HZ.get(topic)
        if max_hz is not None:
            now = time.monotonic()
            if now - self._last_drawn_s.get(topic, -math.inf) < 1.0 / max_hz:
                return
            self._last_drawn_s[topic] = now
        self.view.handle(self.vehicle_id, topic, body)

    def serve_status(self, status: Callable[[], dict[str, Any]]) -> None:
        self.bus.serve_status(status)

    def close(self) -> None:
        self.bus.close()
        self.view.rec.flush()


def subscribe(session: Any, selector: str, view: FlightView, loop_call: Callable[..., Any] | None = None) -> Any:
    """A Zenoh subscriber feeding ``view``. Rerun's logging is thread-safe, so the Zenoh callback logs
    directly unless ``loop_call`` (e.g. ``loop.call_soon_threadsafe``) asks for a hand-over."""
    from groundstation.io.bus import decode

    def on_sample(sample: Any) -> None:  # a zenoh.Sample
        try:
            vehicle, topic, body = decode(str(sample.key_expr), sample.payload.to_bytes())
        except ValueError as exc:
            view.rejected += 1
            log.warning("view: %s", exc)
            return
        if loop_call is None:
            view.handle(vehicle, topic, body)
        else:
            loop_call(view.handle, vehicle, topic, body)

    return session.declare_subscriber(selector, on_sample)
