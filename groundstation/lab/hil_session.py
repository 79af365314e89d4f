"""The emulated HIL session (``tombo-gs sim`` with a PX4 link): the emulated vehicle in a process of its own on
one simulation clock -- PX4 on UDP, the encoder board on a pty -- and the full flight service flying it, with
the summary of what happened against the physics' truth."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import tempfile
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from emulators.hil import VehicleVariant
from groundstation.config import Config
from groundstation.core.detector import CollisionEvent
from groundstation.core.errors import StartupError
from groundstation.io.sinks import ConsoleSink
from groundstation.io.viewer import has_display
from groundstation.lab.scoring import repeat_contacts, score_detections
from groundstation.lab.sim import REPLUG_RECOVERY_S, LinkTimes, flight_dir_of, replug_recoveries

#: The emulated HIL arena (ENU corners), larger than the default fence (the seed's 5.7 x 4 m room): the
#: default scenario flies 5 m along +y.
ARENA_GEOFENCE = ("-3,-3,0", "3,6,2.5")


def arena_planner(cfg: Config):
    """The reaction planner of an emulated session: the configuration's, fenced by the emulated arena."""
    return cfg.replace(geofence_lower=ARENA_GEOFENCE[0], geofence_upper=ARENA_GEOFENCE[1]).planner()


log = logging.getLogger("tombo.sim")


def _command_model_line(detector: Any, identified: Any) -> str:
    """The detector's command model in one line (empty for a detector that reads no commands)."""
    model = getattr(detector, "model", None)
    if model is None:
        return ""
    m = model()
    p = m["params"]
    figures = (
        f"lag {p['motor_tau_s'] * 1e3:.0f} ms, commands {p['autopilot_delay_s'] * 1e3:.1f} ms late, "
        f"exponent {p['command_exponent']:.2f}"
    )
    if m["source"] == "identified":
        return f"identified in flight ({m['reason']}): {figures}"
    if m["source"] == "identifying":
        last = "" if identified is None else f"; last fit R2 {identified.r2:.2f}"
        return f"not identified ({m['reason']}{last}): the detector decided on the speeds alone"
    return f"configured: {figures}"


@dataclass
class HILSummary:
    scenario: str
    collisions: list[tuple[float, int]]
    detections: list[CollisionEvent]
    reactions: list[str]
    reached: list[tuple[str, list[float]]]
    final_position: list[float]
    target: list[float] | None
    frames_sent: int
    frames_received: int
    frames_lost: int
    store: str
    raw_log: str
    wall_s: float
    crashed: bool = False
    matched: list[tuple[float, int, float]] = field(default_factory=list)
    missed: list[tuple[float, int]] = field(default_factory=list)
    recording: str | None = None
    #: contact episodes with an obstacle after a detected collision with that same obstacle
    repeat_contacts: list[tuple[float, int]] = field(default_factory=list)
    #: the emulated vehicle's clock: flight seconds per wall second, worst window and overall
    rtf_min: float = 1.0
    rtf_mean: float = 1.0
    emulator_log: str = ""
    #: per unplug of the board: seconds from the device coming back to the link reconnected (None: never)
    replug_recoveries: list[float | None] = field(default_factory=list)
    #: detections that match no strike of their rotor (each may have flown a real detour)
    false_alarms: list[CollisionEvent] = field(default_factory=list)
    #: impacts seen in the match window only on another rotor (also in ``missed``)
    wrong_rotor: list[tuple[float, int, CollisionEvent]] = field(default_factory=list)
    #: detections of a second rotor struck within a collision counted for the first
    secondary: list[CollisionEvent] = field(default_factory=list)
    #: the station's hands-off moments: (old mode, new mode, who asked)
    takeovers: list[tuple[str, str, str]] = field(default_factory=list)
    #: what the detector read the motor commands through at the end (``ours`` only): source and figures
    command_model: str = ""

    @property
    def target_reached(self) -> bool:
        if self.target is None:
            return True
        return float(np.linalg.norm(np.asarray(self.final_position) - np.asarray(self.target))) < 0.15

    @property
    def ok(self) -> bool:
        return (
            not self.missed
            and not self.false_alarms
            and not self.takeovers
            and self.target_reached
            and not self.crashed
            and not self.repeat_contacts
            and all(r is not None and r <= REPLUG_RECOVERY_S for r in self.replug_recoveries)
        )

    def render(self) -> str:
        lines = [
            "",
            f"=== tombo-gs sim summary: {self.scenario} ({self.wall_s:.1f} s) ===",
            f"encoder frames: sent {self.frames_sent} by the board, received {self.frames_received} by the station, "
            f"lost {self.frames_lost} (gaps in the board's sequence numbers)"
            + (
                f"; the other {self.frames_sent - self.frames_received - self.frames_lost} were sent before the "
                "station opened the port or after it closed it"
                if self.frames_sent > self.frames_received + self.frames_lost
                else ""
            ),
            f"real-time factor: {self.rtf_min:.2f} min, {self.rtf_mean:.2f} mean"
            + ("" if self.rtf_min >= 0.95 else "  (the host could not keep up: the emulated flight slowed down)"),
            f"collisions: {len(self.collisions)}",
        ]
        for t, prop, lat in self.matched:
            lines.append(f"  t={t:7.3f} s propeller {prop}: detected on propeller {prop} after {lat * 1e3:5.1f} ms")
        wrong = {t: e for t, _, e in self.wrong_rotor}
        for t, prop in self.missed:
            on = f" (detected on propeller {wrong[t].propeller}: the wrong rotor)" if t in wrong else ""
            lines.append(f"  t={t:7.3f} s propeller {prop}: MISSED{on}")
        lines.append(f"detections: {len(self.detections)}")
        for e in self.secondary:
            lines.append(
                f"  t={e.t_s:7.3f} s propeller {e.propeller}: struck too, within the collision of another rotor"
            )
        for e in self.false_alarms:
            lines.append(f"  t={e.t_s:7.3f} s propeller {e.propeller}: FALSE ALARM (matches no strike of that rotor)")
        if self.replug_recoveries:
            done = [r for r in self.replug_recoveries if r is not None]
            lines.append(
                f"encoder board unplugged {len(self.replug_recoveries)} times: reconnected {len(done)}, "
                + (f"worst {max(done) * 1e3:.0f} ms after the device came back" if done else "never")
            )
        if self.command_model:
            lines.append(f"command model: {self.command_model}")
        lines.append(f"reactions sent: {len(self.reactions)}")
        lines += [f"  {r}" for r in self.reactions]
        lines.append(f"repeat contacts with a known obstacle: {len(self.repeat_contacts)}")
        lines += [f"  t={t:7.3f} s obstacle {k + 1} struck again" for t, k in self.repeat_contacts]
        for step, wp in self.reached:
            lines.append(f"  reached {step} waypoint {np.round(wp, 3).tolist()}")
        lines.append(f"final position (ENU): {np.round(self.final_position, 3).tolist()}")
        if self.target is not None:
            lines.append(
                f"target {np.round(self.target, 3).tolist()}: {'reached' if self.target_reached else 'NOT reached'}"
            )
        if self.crashed:
            lines.append("vehicle: CRASHED")
        for old, new, who in self.takeovers:
            lines.append(f"vehicle taken over: {old} -> {new} ({who}); the station let go")
        lines.append(f"store: {self.store}   raw frame log: {self.raw_log}")
        if self.emulator_log:
            lines.append(f"emulated vehicle's log: {self.emulator_log}")
        if self.recording:
            how = "rerun" if has_display() else "rerun --web-viewer"  # no window without a display
            lines.append(f"Rerun recording: {self.recording}   (view it: {how} {self.recording})")
        lines.append(f"result: {'ok' if self.ok else 'MISMATCH (' + self.why_not() + ')'}")
        return "\n".join(lines)

    def why_not(self) -> str:
        """What made the flight not ok, in a few words."""
        reasons = [
            f"{len(self.missed)} missed" if self.missed else "",
            f"{len(self.false_alarms)} false alarms" if self.false_alarms else "",
            "taken over" if self.takeovers else "",
            "target not reached" if not self.target_reached else "",
            "crashed" if self.crashed else "",
            f"{len(self.repeat_contacts)} repeat contacts" if self.repeat_contacts else "",
            "slow reconnect" if not all(r is not None and r <= REPLUG_RECOVERY_S for r in self.replug_recoveries)
            else "",
        ]  # fmt: skip
        return ", ".join(r for r in reasons if r) or "ok"


class VehicleProcess:
    """The emulated vehicle (``python -m emulators.hil``) as a child process: started, read, stopped.

    Its JSON lines arrive on stdout (``vehicle`` when ready, ``clock`` once a second, ``truth`` at the
    end); its log goes to a file kept with the flight. ``exited`` is set when it ends, asked or not.
    """

    def __init__(
        self,
        scenario_path: str | Path | None,
        mav_port: int,
        link: Path,
        log_path: Path,
        replug_every_s: float = 0.0,
        replug_down_s: float = 0.3,
        index_wired: bool = True,
        px4_params: list[str] | None = None,
        variant: VehicleVariant | None = None,
    ) -> None:
        self.truth_path = log_path.with_name("truth.json")
        #: the emulated PX4's own log of its motor outputs (``tombo-gs replay --ulog``)
        self.ulog_path = log_path.with_name("px4.ulg")
        self.args = ["--udp", str(mav_port), "--link", str(link), "--truth", str(self.truth_path)]
        self.args += ["--ulog", str(self.ulog_path)]
        if variant is not None:
            self.args += variant.args()
        for assignment in px4_params or []:
            self.args += ["--px4-param", assignment]
        #: each fault the vehicle injected, as it said (kind, flight t_s, monotonic s)
        self.faults: list[dict[str, Any]] = []
        if replug_every_s > 0.0:
            self.args += ["--replug-every", str(replug_every_s), "--replug-down", str(replug_down_s)]
        if not index_wired:
            self.args.append("--no-index")
        #: wall times (time.time) the board's device came back after each unplug
        self.replugged_at: list[float] = []
        if scenario_path is not None:
            self.args += ["--scenario", str(scenario_path)]
        self.log_path = log_path
        self.ready: dict[str, Any] = {}
        self.truth: dict[str, Any] = {}
        self.clock: list[tuple[float, float]] = []  # (flight t_s, rtf) per wall second
        self.on_clock: list[Any] = []
        self.exited = asyncio.Event()
        self.stopping = False
        self.proc: asyncio.subprocess.Process | None = None
        self._reader: asyncio.Task[None] | None = None

    async def start(self, timeout_s: float = 30.0) -> None:
        import sys

        with self.log_path.open("ab") as log_file:
            self.proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "emulators.hil", *self.args,
                stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, stderr=log_file, limit=1 << 24,
            )  # fmt: skip
        ready = asyncio.get_running_loop().create_future()
        self._reader = asyncio.create_task(self._read(ready))
        try:
            self.ready = await asyncio.wait_for(ready, timeout_s)
        except (TimeoutError, asyncio.CancelledError, RuntimeError):
            await self.stop()
            raise StartupError(
                f"the emulated vehicle did not start within {timeout_s:.0f} s; its log: {self.log_path}"
            ) from None
        log.info("emulated vehicle pid %s: MAVLink %s, board %s", self.ready.get("pid"), self.ready.get("mavlink"),
                 self.ready.get("encoder_board"))  # fmt: skip

    async def _read(self, ready: asyncio.Future[dict[str, Any]]) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        try:
            await self._read_lines(ready)
        except Exception as exc:  # a reader that fails must still let the sim end, and say why
            log.error("reading the emulated vehicle's output failed (%s: %s)", type(exc).__name__, exc)
        finally:
            await self.proc.wait()
            if not self.truth and self.truth_path.exists():
                self.truth = json.loads(self.truth_path.read_text())
            if not ready.done():
                ready.set_exception(RuntimeError("exited"))
            if not self.stopping:
                log.error(
                    "the emulated vehicle exited by itself (code %s); its log: %s", self.proc.returncode, self.log_path
                )
            self.exited.set()

    async def _read_lines(self, ready: asyncio.Future[dict[str, Any]]) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        async for raw in self.proc.stdout:
            try:
                ((kind, body),) = json.loads(raw).items()
            except (ValueError, AttributeError):
                log.warning("emulated vehicle said something that is not a JSON line: %r", raw[:200])
                continue
            if kind == "vehicle" and not ready.done():
                ready.set_result(body)
            elif kind == "clock":
                self.clock.append((float(body["t_s"]), float(body["rtf"])))
                for listener in self.on_clock:
                    # A clock line may come after the bus closed (the session's end): a listener's failure
                    # must not stop the reading, or the truth that follows is lost.
                    try:
                        listener(body)
                    except Exception as exc:
                        log.warning("a clock listener failed: %s: %s", type(exc).__name__, exc)
            elif kind == "truth":
                self.truth = body
            elif kind == "replug" and body.get("phase") == "up":
                self.replugged_at.append(float(body["wall"]))
            elif kind == "fault":
                self.faults.append(body)

    def inject(self, fault: dict[str, Any]) -> None:
        """A fault for the vehicle to inject now (``emulators.hil`` reads its stdin)."""
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write((json.dumps(fault) + "\n").encode())

    async def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM, wait for its last line (the truth), SIGKILL if it does not go."""
        self.stopping = True
        if self.proc is None:
            return
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.terminate()
        try:
            await asyncio.wait_for(self.exited.wait(), timeout_s)
        except TimeoutError:
            log.error("the emulated vehicle did not stop within %.0f s: killed", timeout_s)
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            await self.proc.wait()


async def run_hil_sim(
    cfg: Config,
    scenario_path: str | Path | None,
    *,
    quiet: bool = False,
    keep_running: bool = False,
    replug_every_s: float = 0.0,
    replug_down_s: float = 0.3,
    index_wired: bool = True,
    px4_params: list[str] | None = None,
    raw_log_dir: Path | None = None,
    during: Callable[[VehicleProcess, Any], Coroutine[Any, Any, None]] | None = None,
    variant: VehicleVariant | None = None,
) -> HILSummary:
    """The full service against the emulated vehicle in its own process (PX4 on UDP for MAVSDK, the
    encoder board on a pty): the service sees exactly what it would see beside hardware. ``during``
    (``bench faults``) runs beside the flight from the moment the flight service exists, with the vehicle
    and the service; it is cancelled when the session ends."""
    import socket

    from emulators.scenario import load
    from groundstation.app import SessionPlan, fly_session

    sc = load(scenario_path, hil=True)  # the mission and the duration; the vehicle process loads it too
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        mav_port = s.getsockname()[1]
    flight_dir = flight_dir_of(cfg)
    raw_log = (raw_log_dir or flight_dir) / "frames.tomboraw"
    store_path = flight_dir / "groundstation.sqlite"
    rrd_path = flight_dir / "flight.rrd"
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="tombo-sim-") as tmp:
        vehicle = VehicleProcess(
            scenario_path,
            mav_port,
            Path(tmp) / "encoder-board",
            flight_dir / "emulator.log",
            replug_every_s,
            replug_down_s,
            index_wired,
            px4_params,
            variant,
        )
        link_times = LinkTimes()
        await vehicle.start()
        if keep_running:
            log.info("--keep-running: the service, REST API and bus stay up after the mission; Ctrl-C stops")
        plan = SessionPlan(
            cfg.replace(serial=vehicle.ready["encoder_board"], raw_log=str(raw_log)),
            f"udpin://0.0.0.0:{mav_port}",
            store_path,
            sc.mission,
            arena_planner(cfg),
            rrd_path=rrd_path,
            sinks=[link_times] if quiet else [link_times, ConsoleSink()],
            duration_s=None if keep_running else sc.duration_s + 30.0,  # a hard limit in wall time
            exit_after_mission=not keep_running,
        )

        beside: list[asyncio.Task[None]] = []

        def publish_clock(service: Any) -> None:
            vehicle.on_clock.append(lambda body: service.bus.publish("sim/clock", body))
            if during is not None:
                beside.append(asyncio.get_running_loop().create_task(during(vehicle, service), name="beside"))

        session = asyncio.create_task(fly_session(plan, on_service=publish_clock))
        died = asyncio.create_task(vehicle.exited.wait())
        try:
            await asyncio.wait({session, died}, return_when=asyncio.FIRST_COMPLETED)
            if not session.done():
                session.cancel()
                try:
                    await session
                except asyncio.CancelledError:
                    pass
                except Exception as exc:  # the vehicle's death is the error reported; this one is logged
                    log.error("the session failed while it was stopped: %s: %s", type(exc).__name__, exc)
                raise StartupError(
                    f"the emulated vehicle exited mid-flight (code {vehicle.proc.returncode if vehicle.proc else '?'})"
                    f"; its log: {vehicle.log_path}"
                )
            hil = session.result()
            ended_at = time.time()
        finally:
            died.cancel()
            if not session.done():
                session.cancel()
            for task in beside:
                task.cancel()
            for result in await asyncio.gather(*beside, return_exceptions=True):
                if isinstance(result, Exception):
                    log.error("what ran beside the flight failed: %r", result, exc_info=result)
            await vehicle.stop()
    wall = time.monotonic() - t0
    truth = vehicle.truth
    if not truth:
        raise StartupError(f"the emulated vehicle ended without its record of the flight; its log: {vehicle.log_path}")
    boot = vehicle.ready["boot_t_us"] / 1e6
    impacts = [(t + boot, int(p)) for t, p in truth["collisions"]]
    strikes = [(t + boot, int(p)) for t, p in truth.get("strikes", [])]
    scored = score_detections(impacts, hil.encoder.stats.events, strikes)
    matched = scored.matched
    obstacle_strikes = [(float(t), int(k)) for t, k in truth["obstacle_strikes"]]
    repeats = repeat_contacts(obstacle_strikes, [t - boot for t, _, _ in matched])
    goal = next((step["position"] for step in reversed(sc.mission) if step["do"] == "goto"), None)
    reactions = [
        f"{r.mode} reaction to propeller {r.event.propeller} at {np.round(r.x_c, 3).tolist()}: "
        + (
            "HOLD (" + r.plan.reason + ")"
            if r.plan.hold
            else f"waypoints {[np.round(w, 3).tolist() for w in r.plan.waypoints]}"
        )
        for r in hil.reactions
    ]
    dec = hil.encoder.pipeline.decoder.stats
    clock = truth["clock"]
    return HILSummary(
        scenario=sc.name,
        collisions=impacts,
        detections=hil.encoder.stats.events,
        reactions=reactions,
        reached=hil.sequencer.reached,
        final_position=[float(v) for v in truth["final_position_enu"]],
        target=[float(v) for v in goal] if goal is not None else None,
        frames_sent=int(truth["frames_written"]),
        frames_received=dec.frames,
        frames_lost=dec.frames_lost,
        store=str(store_path),
        raw_log=str(raw_log),
        wall_s=wall,
        recording=str(rrd_path) if cfg.viewer == "rrd" and rrd_path.exists() else None,
        crashed=bool(truth["crashed"]),
        matched=matched,
        missed=scored.missed,
        false_alarms=scored.false_alarms,
        wrong_rotor=scored.wrong_rotor,
        secondary=scored.secondary,
        takeovers=[(old, new, who) for _, old, new, who in hil.takeovers],
        command_model=_command_model_line(hil.encoder.pipeline.detector, hil.encoder.identified),
        repeat_contacts=repeats,
        rtf_min=float(clock["rtf_min"]),
        rtf_mean=float(clock["rtf_mean"]),
        emulator_log=str(vehicle.log_path),
        # the service stops reading before the session has closed everything (the shutdown's Hold)
        replug_recoveries=replug_recoveries(
            vehicle.replugged_at, link_times.connected, min(ended_at, link_times.last_frame + REPLUG_RECOVERY_S)
        ),
    )
