"""``tombo-gs sim``: emulated sessions; with the autopilot, the service and the emulated vehicle as two processes.

Encoder-only sessions (``--profile``, ``--no-autopilot``) stream an emulated board on a real pty (opened
through the same serial code as ``/dev/ttyUSB0``) into the service, which prints live rotor speeds and
detections, writes the raw frame log, and ends with a summary that matches detections to impacts. The
full HIL session runs the emulated vehicle (PX4 on UDP, the board on a pty, one physics and one clock)
in a process of its own, so the service is measured against it as against hardware.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import tempfile
import time
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from emulators.encoder_board import BoardSim, EncoderBoardServer, FaultPlan, ProfileAngles, PtyPort, make_profile
from groundstation.config import Config
from groundstation.core.detector import CollisionEvent
from groundstation.core.errors import ConfigError
from groundstation.io.bus import BusLike
from groundstation.io.sinks import ConsoleSink
from groundstation.lab.scoring import score_detections
from groundstation.service import EncoderService, install_signal_handlers

#: The emulated HIL arena (ENU corners), larger than the default fence (the seed's 5.7 x 4 m room): the
#: default scenario flies 5 m along +y.
ARENA_GEOFENCE = ("-3,-3,0", "3,6,2.5")


def arena_planner(cfg: Config):
    """The reaction planner of an emulated session: the configuration's, fenced by the emulated arena."""
    return cfg.replace(geofence_lower=ARENA_GEOFENCE[0], geofence_upper=ARENA_GEOFENCE[1]).planner()


log = logging.getLogger("tombo.sim")

#: A replugged board must be read again within this long of its device reappearing [s] (#15).
REPLUG_RECOVERY_S = 0.5


class LinkTimes:
    """A sink that keeps the wall time of every encoder-link (re)connection, and of the last frame."""

    def __init__(self) -> None:
        self.connected: list[float] = []
        self.last_frame = 0.0

    def on_frame(self, result: Any) -> None:
        self.last_frame = time.time()

    def on_event(self, event: Any) -> None:
        pass

    def on_link(self, event: Any) -> None:
        if event.kind == "connected":
            self.connected.append(event.t_rx_ns / 1e9)


def replug_recoveries(replugged_at: list[float], connected: list[float], ended_at: float) -> list[float | None]:
    """For each time a device came back while the service read it (after its first connection, before it
    stopped at ``ended_at``): how long until the link connected after it (None: it did not)."""
    out: list[float | None] = []
    first = min(connected, default=ended_at)
    for up in replugged_at:
        if not first < up < ended_at - REPLUG_RECOVERY_S:
            continue
        after = [c - up for c in connected if c >= up - 0.001]
        out.append(max(0.0, min(after)) if after else None)
    return out


@dataclass
class SimOptions:
    """An encoder-profile session (scripted rpm, no flight): the ``[encoder]`` table of a scenario with
    a ``profile`` key. Flight scenarios (world, vehicle, mission) go through ``run_flight_sim``."""

    profile: str = "collision"
    rate_hz: int = 1000
    ppr: int = 2048
    duration_s: float = 12.0
    seed: int = 0
    drop_prob: float = 0.0
    corrupt_prob: float = 0.0

    @classmethod
    def from_scenario(cls, path: str | Path) -> SimOptions:
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"scenario file {path} not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"scenario {path}: {exc}") from None
        section = dict(data.get("encoder", {}))
        known = {f.name for f in fields(cls)}
        unknown = set(section) - known
        if unknown:
            raise ConfigError(f"scenario {path}: unknown [encoder] keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**section)


@dataclass
class SimSummary:
    profile: str
    duration_s: float
    impacts: list[tuple[float, int]]
    detections: list[CollisionEvent]
    matched: list[tuple[float, int, float]] = field(default_factory=list)  # impact t, propeller, latency
    missed: list[tuple[float, int]] = field(default_factory=list)
    false_detections: list[CollisionEvent] = field(default_factory=list)
    #: detections of a second rotor struck within a collision counted for the first
    secondary: list[CollisionEvent] = field(default_factory=list)
    frames_sent: int = 0
    frames_received: int = 0
    frames_lost: int = 0
    bad_frames: int = 0
    raw_log: str = ""
    wall_s: float = 0.0
    crashed: bool = False

    @property
    def ok(self) -> bool:
        return not self.missed and not self.false_detections

    def render(self) -> str:
        lines = [
            "",
            f"=== tombo-gs sim summary: {self.profile}, {self.duration_s:.1f} s emulated in {self.wall_s:.1f} s ===",
            f"encoder frames: sent {self.frames_sent} by the board, received {self.frames_received} by the station, "
            f"lost {self.frames_lost} (gaps in the board's sequence numbers), bad {self.bad_frames}"
            + (
                f" ({self.frames_sent - self.frames_received - self.frames_lost} sent before the port was opened)"
                if self.frames_sent > self.frames_received + self.frames_lost
                else ""
            ),
            f"collisions: {len(self.impacts)}",
            f"detections: {len(self.detections)}",
        ]
        for t, prop, latency in self.matched:
            lines.append(
                f"  impact t={t:7.3f} s on propeller {prop}: detected on propeller {prop} after {latency * 1e3:5.1f} ms"
            )
        for t, prop in self.missed:
            lines.append(f"  impact t={t:7.3f} s on propeller {prop}: MISSED")
        for e in self.secondary:
            lines.append(f"  detection t={e.t_s:7.3f} s on propeller {e.propeller}: struck too, within that collision")
        for e in self.false_detections:
            lines.append(f"  detection t={e.t_s:7.3f} s on propeller {e.propeller} matches no strike of that rotor")
        lines.append("reactions sent: none (no PX4 link in this session; drop --no-autopilot for the full loop)")
        if self.crashed:
            lines.append("vehicle: CRASHED (a propeller broke)")
        lines.append(f"raw frame log: {self.raw_log}  (tombo-gs replay {self.raw_log})")
        lines.append(f"result: {'all impacts detected on the right propeller' if self.ok else 'MISMATCH'}")
        return "\n".join(lines)


def flight_dir_of(cfg: Config) -> Path:
    d = Path(cfg.data_dir) / cfg.vehicle_id / time.strftime("%Y%m%d-%H%M%S")
    d.mkdir(parents=True, exist_ok=True)
    return d


async def _stream_board_to_service(
    cfg: Config,
    sim: BoardSim,
    duration_s: float,
    raw_log: Path,
    quiet: bool,
    faults: FaultPlan | None = None,
    bus: BusLike | None = None,
) -> SimSummary:
    """Run a board on a pty in real time, the encoder service on its other end, until the board is done;
    return the summary fields both sims share (impacts are filled in by the caller). With ``bus``, the
    service publishes its speeds, detections and link changes there, as beside a real drone."""
    from groundstation.io.bus import BusSink

    with tempfile.TemporaryDirectory(prefix="tombo-sim-") as tmp:
        port = PtyPort(Path(tmp) / "encoder-board")
        board = EncoderBoardServer(sim, port, faults=faults, duration_s=duration_s)
        board.start()
        sinks: list[Any] = [] if quiet else [ConsoleSink()]
        if bus is not None:
            sinks.append(BusSink(bus))
        service = EncoderService(cfg.replace(serial=board.path, raw_log=str(raw_log)), sinks)
        stop = asyncio.Event()
        install_signal_handlers(stop)
        loop = asyncio.get_running_loop()
        t0 = time.monotonic()

        async def stop_when_board_done() -> None:
            await loop.run_in_executor(None, board.wait)
            await asyncio.sleep(0.3)  # let the last bytes arrive
            stop.set()

        watcher = asyncio.create_task(stop_when_board_done())
        try:
            stats = await service.run(stop)
        finally:
            board.stop()
            watcher.cancel()
        wall = time.monotonic() - t0
    dec = service.pipeline.decoder.stats
    return SimSummary(
        profile="",
        duration_s=duration_s,
        impacts=[],
        detections=stats.events,
        frames_sent=board.stats.frames_written,
        frames_received=dec.frames,
        frames_lost=dec.frames_lost,
        bad_frames=dec.errors,
        raw_log=str(raw_log),
        wall_s=wall,
    )


def _with_impacts(
    summary: SimSummary, name: str, impacts: list[tuple[float, int]], strikes: list[tuple[float, int]] | None = None
) -> SimSummary:
    summary.profile = name
    summary.impacts = impacts
    scored = score_detections(impacts, summary.detections, strikes or [])
    summary.matched, summary.missed, summary.false_detections = scored.matched, scored.missed, scored.false_alarms
    summary.secondary = scored.secondary
    return summary


async def run_sim(cfg: Config, opts: SimOptions, *, quiet: bool = False, bus: BusLike | None = None) -> SimSummary:
    try:
        profile = make_profile(opts.profile, opts.duration_s)
        sim = BoardSim(ProfileAngles(profile, seed=opts.seed), rate_hz=opts.rate_hz, ppr=opts.ppr, seed=opts.seed)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    faults = FaultPlan(drop_prob=opts.drop_prob, corrupt_prob=opts.corrupt_prob, seed=opts.seed)
    summary = await _stream_board_to_service(
        cfg, sim, profile.duration_s, flight_dir_of(cfg) / "frames.tomboraw", quiet, faults, bus
    )
    boot_s = sim.boot_t_us / 1e6
    return _with_impacts(summary, profile.name, [(imp.t_s + boot_s, imp.propeller) for imp in profile.impacts])


async def run_fleet_sim(cfg: Config, opts: SimOptions, vehicles: int, *, quiet: bool = False) -> list[SimSummary]:
    """``vehicles`` emulated boards and encoder services side by side (ids tombo1..N, each with its own
    board seed), all publishing on the bus under their own keys: the first service's Zenoh peer listens
    where ``cfg`` says, the others connect to it, as a fleet's ground stations would to a router."""
    from groundstation.publishing import open_bus

    joined = ",".join(Config.endpoints(cfg.zenoh_listen))
    configs = [cfg.replace(vehicle_id=f"tombo{i + 1}") for i in range(vehicles)]
    buses = [open_bus(c if i == 0 else c.replace(zenoh_listen="", zenoh_connect=joined)) for i, c in enumerate(configs)]
    try:
        runs = (
            run_sim(c, dataclasses.replace(opts, seed=opts.seed + i), quiet=quiet or vehicles > 1, bus=bus)
            for i, (c, bus) in enumerate(zip(configs, buses, strict=True))
        )
        return list(await asyncio.gather(*runs))
    finally:
        for b in buses:
            b.close()


def is_profile_scenario(path: str | Path | None) -> bool:
    if path is None:
        return False
    try:
        data = tomllib.loads(Path(path).read_text())
    except (FileNotFoundError, tomllib.TOMLDecodeError):
        return False
    return "profile" in data.get("encoder", {})


async def run_flight_sim(
    cfg: Config, scenario_path: str | Path | None, *, quiet: bool = False, duration_s: float | None = None
) -> SimSummary:
    """A scenario flown by the emulated drone (physics, controller, world) whose rotors drive the emulated
    encoder board on a pty, read by the service through the same serial code as a real board."""
    from emulators.encoder_board import FlightAngles
    from emulators.scenario import MissionRunner, collisions, load

    sc = load(scenario_path)
    if duration_s is not None:
        sc.duration_s = duration_s
    flight = sc.make_flight()
    try:
        sim = BoardSim(FlightAngles(flight, MissionRunner(sc)), rate_hz=sc.rate_hz, ppr=sc.ppr, seed=sc.seed)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    from groundstation.publishing import open_bus

    bus = open_bus(cfg)
    try:
        summary = await _stream_board_to_service(
            cfg, sim, sc.duration_s, flight_dir_of(cfg) / "frames.tomboraw", quiet, bus=bus
        )
    finally:
        bus.close()
    boot_s = sim.boot_t_us / 1e6
    strikes = [(t + boot_s, i + 1) for i, p in enumerate(flight.vehicle.props) for t in p.impact_times]
    summary = _with_impacts(summary, sc.name, [(t + boot_s, prop) for t, prop in collisions(flight)], strikes)
    summary.crashed = bool(flight.state.in_contact and any(getattr(p, "broken", False) for p in flight.vehicle.props))
    return summary
