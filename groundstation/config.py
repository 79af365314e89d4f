"""Configuration in layers, built once: defaults -> TOML file -> environment -> CLI flags.

``groundstation.cli`` builds one ``Config`` and passes it down; no other module reads the
environment. Environment variables are ``TOMBO_GS_<FIELD>`` (upper case), e.g.
``TOMBO_GS_SERIAL=/dev/ttyUSB0``.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from groundstation.core.errors import ConfigError

ENV_PREFIX = "TOMBO_GS_"


@dataclass
class Config:
    vehicle_id: str = "tombo1"
    serial: str = ""
    baud: int = 921600
    mavlink: str = ""  # PX4 link for reactions, e.g. udpin://0.0.0.0:14540 or serial:///dev/ttyACM0:57600
    detector: str = "seed"
    detector_params: dict[str, float] = field(default_factory=dict)
    window_ms: float = 20.0
    ppr: int | None = None  # None: from the board's hello frame (2048 until one arrives)
    raw_log: str | None = None
    data_dir: str = "runs"
    log_level: str = "INFO"
    log_json: bool = False
    api_host: str = "127.0.0.1"
    api_port: int = 8000
    token: str = ""  # bearer token for mutating REST calls (TOMBO_GS_TOKEN); generated when empty
    #: web origins a browser dashboard may call the REST API from, comma-separated, e.g.
    #: "http://localhost:3000" (empty: none, and no CORS header is sent)
    api_cors_origins: str = ""
    #: Zenoh endpoints, comma-separated: the peer listens here so any client on the machine can connect
    zenoh_listen: str = "tcp/127.0.0.1:7447"
    zenoh_connect: str = ""  # routers or peers to connect to (a fleet: every process points at the routers)
    bus: bool = True  # publish on Zenoh at all
    #: Zenoh access control on the station's session: no other session may publish on tombo/<vehicle>/**
    zenoh_protect: bool = True
    #: a Zenoh JSON5 file the station's session starts from: TLS between hosts, user/password auth, an
    #: ACL of its own (docs/live.md, "Securing the bus")
    zenoh_config: str = ""
    viewer: str = "none"  # Rerun view: none | rrd | native | web (sim defaults to rrd)
    #: what the vehicle does when the encoder link drops in flight: continue (fly the plan, detection off,
    #: warn), hold (PX4 Hold), land
    on_encoder_loss: str = "continue"
    #: no encoder frame for this long [ms] on an open port is an encoder loss (a board hung with its port
    #: open, its USB bridge still enumerated): the on_encoder_loss action runs and /health says so. 0: the
    #: larger of 10 frame periods at the board's rate and 50 ms (longer than this host's own wake-up stalls)
    encoder_stall_ms: float = 0.0
    #: what the vehicle does when the store or the raw log cannot be written (disk full, read-only,
    #: locked): continue (records kept in memory and written when the store works again), hold, land
    on_store_failure: str = "continue"
    #: the board's frame rate [Hz] and encoder PPR the station sets on connect when its hello differs
    #: (0: leave the board as it is)
    board_rate: int = 0
    board_ppr: int = 0
    #: judge PX4's parameters and state before a mission flies (``tombo-gs preflight``); off only for a
    #: vehicle whose failsafes are known to differ on purpose
    preflight: bool = True
    #: MAVLink forwarding while the station flies (QGroundControl, MAVProxy), a MAVSDK URL such as
    #: udpout://127.0.0.1:14550 (empty: none)
    forward: str = ""
    #: how PX4's motor outputs (the detector's commands) read as throttle: auto (from the vehicle's
    #: DSHOT_CONFIG and PWM_MAIN_* parameters), dshot, pwm
    esc_protocol: str = "auto"
    #: what the vehicle is told when the service is stopped (SIGINT/SIGTERM) while flying: hold, land, none
    on_shutdown: str = "hold"
    #: MAVLink silence [s]: telemetry older than this is recorded as a link incident; a silence longer than
    #: PX4's COM_OF_LOSS_T (1 s: PX4 has left offboard) is answered with Hold when the link returns, and
    #: one that lasts mavlink_land_after_s with Land (sent blind, retried, in case only the downlink died)
    mavlink_silence_s: float = 0.5
    mavlink_land_after_s: float = 10.0
    #: Section 4.3 reaction distances: d for hover (4.3.1.1) and trajectory (4.3.2.1) reactions, and l_a,
    #: the arm length used to estimate the obstacle position (0.233 m, section 4.2.1)
    d_hover_m: float = 0.5
    d_trajectory_m: float = 0.6
    l_a_m: float = 0.233
    clearance_m: float = 0.6  # centre-to-obstacle distance planned legs keep
    #: where the collision map puts a struck obstacle: "bearing" (on the blade's bearing, from a board with
    #: index channels; the hub rule without them) or "hub" (always the struck rotor's hub)
    map_rule: str = "bearing"
    #: a located obstacle's clearance is the reach + this margin + 2 sigma of its position (at most clearance_m)
    located_margin_m: float = 0.1
    #: Geofence (ENU metres, "x,y,z" corners) and minimum altitude every waypoint is clamped to
    geofence_lower: str = "-2.85,-2.0,0.0"
    geofence_upper: str = "2.85,2.0,2.2"
    min_altitude_m: float = 0.3

    def geofence(self):
        from groundstation.core.reactions import Geofence

        def corner(name: str, text: str) -> tuple[float, float, float]:
            try:
                x, y, z = (float(v) for v in text.split(","))
            except ValueError:
                raise ConfigError(f"{name} must be three numbers x,y,z in metres, got {text!r}") from None
            return x, y, z

        lo, hi = corner("geofence_lower", self.geofence_lower), corner("geofence_upper", self.geofence_upper)
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise ConfigError(f"geofence_lower {lo} must be below geofence_upper {hi} on every axis")
        return Geofence(lower=lo, upper=hi, min_altitude_m=self.min_altitude_m)

    def planner(self):
        """The reaction planner these settings describe."""
        from groundstation.core.reactions import ReactionPlanner

        if self.map_rule not in ("bearing", "hub"):
            raise ConfigError(f"map_rule must be 'bearing' or 'hub', got {self.map_rule!r}")
        return ReactionPlanner(
            d_hover_m=self.d_hover_m,
            d_trajectory_m=self.d_trajectory_m,
            l_a_m=self.l_a_m,
            clearance_m=self.clearance_m,
            tracking_margin_m=self.located_margin_m,
            use_bearings=self.map_rule == "bearing",
            geofence=self.geofence(),
        )

    def token_file(self) -> Path:
        """Where a service without a configured token keeps the one it made (per vehicle, mode 600),
        and where ``tombo-gs command`` looks for it."""
        return Path(self.data_dir) / self.vehicle_id / "api-token"

    def replace(self, **changes: Any) -> Config:
        return dataclasses.replace(self, **changes)

    @staticmethod
    def endpoints(value: str) -> list[str]:
        return [e.strip() for e in value.split(",") if e.strip()]


def _coerce(name: str, value: Any, current: Any) -> Any:
    if isinstance(current, dict):
        if isinstance(value, str):  # the environment's form: NAME=VALUE[,NAME=VALUE]
            value = dict(item.split("=", 1) for item in value.split(",") if "=" in item)
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name} must be a table of NAME = number, got {value!r}")
        try:
            return {str(k).strip(): float(v) for k, v in value.items()}
        except (TypeError, ValueError):
            raise ConfigError(f"{name}: every value must be a number, got {dict(value)!r}") from None
    if isinstance(current, bool):
        if isinstance(value, str):
            return value.strip().lower() in ("1", "true", "yes", "on")
        return bool(value)
    if isinstance(current, int) and not isinstance(current, bool):
        try:
            return int(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name} must be an integer, got {value!r}") from None
    if isinstance(current, float):
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{name} must be a number, got {value!r}") from None
    return value


@dataclass(frozen=True)
class Origin:
    """Where a setting's value came from: the layer, and the file, variable or flag within it."""

    layer: str  # default | file | env | flag
    source: str = ""

    def __str__(self) -> str:
        return self.layer if not self.source else f"{self.layer} ({self.source})"


def load(
    file: str | Path | None = None, env: Mapping[str, str] | None = None, overrides: Mapping[str, Any] | None = None
) -> Config:
    return load_with_origins(file, env, overrides)[0]


def load_with_origins(
    file: str | Path | None = None, env: Mapping[str, str] | None = None, overrides: Mapping[str, Any] | None = None
) -> tuple[Config, dict[str, Origin]]:
    """The configuration and, per setting, the layer it came from (``tombo-gs config show``). A layer
    sets only what it names: a flag counts only when it was given (the CLI passes None otherwise)."""
    cfg = Config()
    names = {f.name for f in fields(Config)}
    origins = {name: Origin("default") for name in names}
    layers: list[tuple[str, str, Mapping[str, Any]]] = []
    if file:
        data = read_toml(file, "config file")
        layers.append(("file", str(file), data.get("groundstation", data)))
    if env:
        layers.append(
            ("env", ENV_PREFIX, {k[len(ENV_PREFIX) :].lower(): v for k, v in env.items() if k.startswith(ENV_PREFIX)})
        )
    if overrides:
        layers.append(("flag", "", {k: v for k, v in overrides.items() if v is not None}))
    for layer, source, values in layers:
        for key, value in values.items():
            if key not in names:
                if layer == "env":
                    continue  # unrelated TOMBO_GS_* variables belong to other parts
                where = source if layer == "file" else "command line"
                raise ConfigError(f"{where}: unknown setting {key!r}; known: {sorted(names)}")
            cfg = cfg.replace(**{key: _coerce(key, value, getattr(cfg, key))})
            flag = "--param" if key == "detector_params" else "--" + key.replace("_", "-")
            detail = {"file": source, "env": f"{ENV_PREFIX}{key.upper()}", "flag": flag}
            origins[key] = Origin(layer, detail[layer])
    if cfg.on_encoder_loss not in ("continue", "hold", "land"):
        raise ConfigError(f"on_encoder_loss must be continue, hold or land, got {cfg.on_encoder_loss!r}")
    if cfg.on_store_failure not in ("continue", "hold", "land"):
        raise ConfigError(f"on_store_failure must be continue, hold or land, got {cfg.on_store_failure!r}")
    if not 0.0 <= cfg.encoder_stall_ms <= 60_000.0:
        raise ConfigError(f"encoder_stall_ms must be 0 (automatic) .. 60000 ms, got {cfg.encoder_stall_ms!r}")
    if cfg.esc_protocol not in ("auto", "dshot", "pwm"):
        raise ConfigError(f"esc_protocol must be auto, dshot or pwm, got {cfg.esc_protocol!r}")
    if cfg.on_shutdown not in ("hold", "land", "none"):
        raise ConfigError(f"on_shutdown must be hold, land or none, got {cfg.on_shutdown!r}")
    if cfg.viewer not in ("none", "rrd", "native", "web"):
        raise ConfigError(f"viewer must be none, rrd, native or web, got {cfg.viewer!r}")
    return cfg, origins


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file's tables, or a ConfigError that names the file and what is wrong with it."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what} {p} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {p}: {exc}") from None


def load_mission_file(path: str | Path):
    """The ``[[mission]]`` steps of a TOML file (a scenario file or a mission of its own), typed by the
    core's one mission parser."""
    from groundstation.core.mission import parse_mission

    p = Path(path)
    steps = read_toml(p, "mission file").get("mission")
    if not steps:
        raise ConfigError(f'mission file {p} has no [[mission]] steps (e.g. [[mission]] do = "takeoff")')
    return parse_mission(steps, f"{p}: mission")
