"""Zenoh bus: every stage published under ``tombo/<vehicle_id>/<topic>`` as versioned JSON.

Topics: ``encoders`` (rpm x4 per 20 ms window), ``detector/event``, ``reaction/setpoint``, ``state``,
``link/stats``, ``health``; a queryable ``status`` answers ``get``. The bus is for observing: the
detection -> reaction path never goes through it (a router restart makes ``put`` drop silently), and
events are in SQLite before they are published. ``NullBus`` stands in when the bus is off.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import zenoh

    from groundstation.core.detector import CollisionEvent
    from groundstation.core.pipeline import FrameResult
    from groundstation.io.link import LinkEvent

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

log = logging.getLogger("tombo.bus")

SCHEMA_VERSION = 1
#: Required keys per topic (the schema, in one place); every payload also carries "v" and "vehicle".
SCHEMAS: dict[str, tuple[str, ...]] = {
    "encoders": ("t_s", "rpm"),
    "detector/event": ("t_s", "propeller", "ratio", "detector"),
    # where the obstacle of a detection lies around the struck hub (boards with index channels only)
    "detector/bearing": ("propeller", "bearing_body_deg", "sigma_deg"),
    "reaction/setpoint": ("kind", "waypoints", "hold"),
    # detection -> setpoint handed to the transport, over the last detections: p50/p99/max and a histogram
    "detector/latency": ("stage", "n"),
    # the command model the detector took (identified in flight): where from, its parameters, the fit
    "detector/model": ("source", "params"),
    "state": ("position", "velocity", "attitude", "armed", "mode"),
    "link/stats": ("url", "connected", "bytes_rx"),
    "health": ("ok",),
    # an emulated session's simulation clock: flight time and flight seconds per wall second
    "sim/clock": ("t_s", "rtf"),
    "status": (),
}


def key(vehicle_id: str, topic: str) -> str:
    if topic not in SCHEMAS:
        raise ValueError(f"unknown bus topic {topic!r}; known: {sorted(SCHEMAS)}")
    return f"tombo/{vehicle_id}/{topic}"


def encode(vehicle_id: str, topic: str, body: dict[str, Any]) -> bytes:
    missing = [k for k in SCHEMAS[topic] if k not in body]
    if missing:
        raise ValueError(f"{topic} payload lacks {missing}")
    return json.dumps({"v": SCHEMA_VERSION, "vehicle": vehicle_id, **body}, separators=(",", ":")).encode()


def decode(key_expr: str, payload: bytes) -> tuple[str, str, dict[str, Any]]:
    """(vehicle, topic, body) of a received sample; raises ValueError on anything malformed."""
    parts = key_expr.split("/")
    if len(parts) < 3 or parts[0] != "tombo":
        raise ValueError(f"not a tombo key: {key_expr!r}")
    vehicle, topic = parts[1], "/".join(parts[2:])
    if topic not in SCHEMAS:
        raise ValueError(f"unknown topic {topic!r}")
    try:
        body = json.loads(payload)
    except ValueError as exc:
        raise ValueError(f"{key_expr}: payload is not JSON ({exc})") from None
    if not isinstance(body, dict) or body.get("v") != SCHEMA_VERSION:
        raise ValueError(f"{key_expr}: schema version {body.get('v') if isinstance(body, dict) else None!r}")
    missing = [k for k in SCHEMAS[topic] if k not in body]
    if missing:
        raise ValueError(f"{key_expr}: missing {missing}")
    return vehicle, topic, body


def protect_keys_acl(vehicle_id: str) -> dict[str, Any]:
    """Zenoh access control for a station's own session: no other session may put or delete on
    ``tombo/<vehicle_id>/**`` through it (a stranger cannot fake a detection or a state), while reads and
    other vehicles' keys (a fleet on one bus) stay open. A subject with no attributes matches every
    remote session; the station's own puts are local and not filtered."""
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [
            {
                "id": "station-keys",
                "permission": "deny",
                "flows": ["ingress"],
                "messages": ["put", "delete"],
                "key_exprs": [f"tombo/{vehicle_id}/**"],
            }
        ],
        "subjects": [{"id": "any-remote"}],
        "policies": [{"rules": ["station-keys"], "subjects": ["any-remote"]}],
    }


@dataclass
class BusConfig:
    mode: str = "peer"
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = field(default_factory=list)
    multicast: bool = False
    #: the vehicle whose keys only this session may publish (Zenoh ACL), or "" for no access control
    protect_vehicle: str = ""
    #: a Zenoh JSON5 configuration file to start from (TLS certificates, user/password auth, an ACL of
    #: its own): the settings above are put on top of it, and ``protect_vehicle`` only when the file has
    #: no ``access_control`` section
    base_file: str = ""

    def zenoh_config(self) -> zenoh.Config:
        import zenoh

        if self.base_file:
            try:
                conf = zenoh.Config.from_file(self.base_file)
            except Exception as exc:  # zenoh's own error type: a missing file or bad JSON5
                from groundstation.core.errors import ConfigError

                raise ConfigError(f"zenoh_config {self.base_file}: {exc}") from None
        else:
            conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        conf.insert_json5("scouting/multicast/enabled", "true" if self.multicast else "false")
        if self.protect_vehicle and not json.loads(conf.get_json("access_control")).get("enabled"):
            conf.insert_json5("access_control", json.dumps(protect_keys_acl(self.protect_vehicle)))
        return conf


class BusLike(Protocol):
    """What every bus is (Zenoh's, the null one, one with the Rerun view attached): where a service publishes
    each stage, and answers the status query."""

    vehicle_id: str

    def publish(self, topic: str, body: dict[str, Any]) -> None: ...

    def serve_status(self, status: Callable[[], dict[str, Any]]) -> None: ...

    def close(self) -> None: ...


class Bus:
    """One Zenoh session for this process, publishing for one vehicle."""

    def __init__(self, vehicle_id: str, config: BusConfig | None = None) -> None:
        import zenoh

        self.vehicle_id = vehicle_id
        self.config = config or BusConfig()
        conf = self.config.zenoh_config()  # a bad zenoh_config file is a ConfigError, not a busy port
        try:
            self.session = zenoh.open(conf)
        except Exception as exc:  # zenoh raises its own error type on a busy port
            from groundstation.core.errors import UnavailableError

            raise UnavailableError(
                f"cannot open the Zenoh session ({exc}) — is another tombo-gs listening on {self.config.listen}? "
                "pass --zenoh-listen tcp/127.0.0.1:PORT"
            ) from exc
        self._publishers: dict[str, Any] = {}
        self._queryables: list[Any] = []
        self.sent = 0
        self.closed = False

    def publish(self, topic: str, body: dict[str, Any]) -> None:
        if self.closed:  # a late publisher at shutdown (a clock line, a last state): nothing to send it on
            return
        pub = self._publishers.get(topic)
        if pub is None:
            pub = self._publishers[topic] = self.session.declare_publisher(key(self.vehicle_id, topic))
        pub.put(encode(self.vehicle_id, topic, body))
        self.sent += 1

    def serve_status(self, status: Callable[[], dict[str, Any]]) -> None:
        def answer(query: Any) -> None:  # a zenoh.Query
            query.reply(key(self.vehicle_id, "status"), encode(self.vehicle_id, "status", status()))

        self._queryables.append(self.session.declare_queryable(key(self.vehicle_id, "status"), answer))

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for p in self._publishers.values():
            p.undeclare()
        for q in self._queryables:
            q.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]  # zenoh's stub leaves close() unannotated


class NullBus:
    """The bus turned off: same calls, nothing sent."""

    def __init__(self, vehicle_id: str = "") -> None:
        self.vehicle_id = vehicle_id
        self.sent = 0

    def publish(self, topic: str, body: dict[str, Any]) -> None:
        pass

    def serve_status(self, status: Callable[[], dict[str, Any]]) -> None:
        pass

    def close(self) -> None:
        pass


class BusSink:
    """Service sink: encoder speeds per 20 ms window, every detection and its obstacle bearing, link changes."""

    def __init__(self, bus: BusLike) -> None:
        self.bus = bus

    def on_frame(self, result: FrameResult) -> None:
        sp = result.speed
        if sp is not None and sp.block_rpm is not None:
            self.bus.publish("encoders", {"t_s": sp.block_t_s, "rpm": [round(v, 2) for v in sp.block_rpm]})
        if result.bearing is not None:
            self.bus.publish("detector/bearing", result.bearing.as_dict())

    def on_event(self, event: CollisionEvent) -> None:
        body = event.as_dict()
        self.bus.publish(
            "detector/event",
            {k: body[k] for k in ("t_s", "propeller", "ratio", "detector", "confidence", "rpm", "thresholds")},
        )

    def on_link(self, event: LinkEvent) -> None:
        self.bus.publish("health", {"ok": event.kind == "connected", "link": event.kind, "t": time.time()})
