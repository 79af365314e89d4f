"""Reaction latency (``tombo-gs bench latency``): impact -> setpoint on the UDP socket, in real time,
through the real ports, with the service and the emulated drone as processes of their own.

The bench process writes encoder frames into a pty at ``rate_hz`` (a hover at 4600 rpm, then a sharp
single-rotor drop every ``spacing_s``, the rotors taken in turn), and relays MAVLink between the
service (``tombo-gs run``) and the emulated drone (``tombo-gs emulate drone``) through a relay process
that timestamps every SET_POSITION_TARGET_LOCAL_NED the service sends. An impact's clock starts when
the first frame of its drop has been written to the pty and stops when the first setpoint with the new
target reaches the relay's socket. The service's own stage timestamps (frame read, decoded, detected,
planned, handed to the transport) come from its SQLite store. All clocks are CLOCK_MONOTONIC.

``--load`` runs the service with the Zenoh bus and the Rerun view (rrd) and a REST client polling
``/status`` at 50 Hz; ``--vehicles N`` runs N boards, N drones and N flight services in one service
process (``python -m groundstation.lab.bench.latency --fleet``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import multiprocessing as mp
import os
import select
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from emulators.encoder_board import BoardSim, ProfileAngles, RpmProfile, ScriptedImpact
from groundstation.core.protocol import encode_frame

HOVER_RPM = 4600.0
#: The drop: a wing caught, the rotor at 55 % at once, held 4 ms steps back up over 24 ms. Sharp on
#: purpose: the bench measures the path from the first frame of a drop to the socket, not how early a
#: detector can tell a graze (``bench detector`` does that).
DROP_SHAPE = (0.55, 0.5, 0.6, 0.75, 0.9, 0.97)
DROP_STEP_S = 0.004
#: Between impacts: longer than either detector's hold-off (1 s) and the reaction's flight.
SPACING_S = 1.3
SET_POSITION_TARGET_LOCAL_NED = 84
#: A setpoint this far from the previous one carries a new target [m] (a hover reaction moves 0.7 m).
NEW_TARGET_M = 0.05
MISSION_TOML = """
[[mission]]
do = "takeoff"
altitude_m = 1.0
[[mission]]
do = "hover"
seconds = 3600.0
"""


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- the MAVLink relay (its own process) ---------------------------------------------------------


def _relay(drone_side_port: int, service_port: int, out: Any, stop: Any) -> None:
    """Forward UDP between the drone (which sends to ``drone_side_port``) and the service (listening on
    ``service_port``); report (monotonic ns, north, east, down) of every position setpoint."""
    from pymavlink.dialects.v20 import common as mavlink

    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", drone_side_port))
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    drone_addr: tuple[str, int] | None = None
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    while not stop.is_set():
        ready, _, _ = select.select([a, b], [], [], 0.1)
        for s in ready:
            data, addr = s.recvfrom(65536)
            t = time.monotonic_ns()
            if s is a:
                drone_addr = addr
                b.sendto(data, ("127.0.0.1", service_port))
                continue
            if drone_addr is not None:
                a.sendto(data, drone_addr)
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception:  # a packet pymavlink cannot read is still forwarded; it is not a setpoint
                msgs = []
            for m in msgs:
                if m.get_msgId() == SET_POSITION_TARGET_LOCAL_NED:
                    out.put((t, float(m.x), float(m.y), float(m.z)))
    a.close()
    b.close()


# --- the board writer (a thread of the bench process) ----------------------------------------------


@dataclass
class Board:
    """One emulated board writing into a pty master; impacts are scheduled while it runs."""

    rate_hz: int
    seed: int = 0
    impacts_write_ns: list[tuple[int, int]] = field(default_factory=list)  # (ns written, propeller)
    frames_written: int = 0

    def __post_init__(self) -> None:
        self.master, slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave
        base_t = np.array([0.0, 0.3, 1.8, 1e6])
        level = np.array([0.0, 0.0, HOVER_RPM, HOVER_RPM])
        self.profile = RpmProfile("latency", base_t, np.repeat(level[:, None], 4, axis=1), duration_s=1e6)
        self.sim = BoardSim(ProfileAngles(self.profile, seed=self.seed), rate_hz=self.rate_hz, seed=self.seed)
        self._pending: list[tuple[float, int]] = []  # (board time of the impact, propeller) not yet written
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self.thread = threading.Thread(target=self._run, name=f"board-{self.seed}", daemon=True)

    def start(self) -> Board:
        self.thread.start()
        return self

    def now_s(self) -> float:
        return time.monotonic() - self._t0

    def schedule_impact(self, propeller: int, in_s: float = 0.05) -> None:
        """An impact on the board's frame grid: the next frame after it is the first to carry the drop."""
        t = math.ceil((self.now_s() + in_s) * self.rate_hz) / self.rate_hz
        with self._lock:
            # Impacts long past are dropped: the profile evaluates every impact it holds at every sample.
            done = t - 1.0
            self.profile.impacts[:] = [i for i in self.profile.impacts if i.t_s > done]
            self.profile.impacts.append(ScriptedImpact(t, propeller, DROP_SHAPE, DROP_STEP_S, mode="hold"))
            self._pending.append((t, propeller))

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        k = 0
        while not self._stop.is_set():
            t_board = k * period
            wait = t_board - self.now_s()
            if wait > 0:
                time.sleep(wait)
            with self._lock:
                frame = self.sim.sample(t_board)
                due = [p for p in self._pending if p[0] < t_board - 1e-9]
                for p in due:
                    self._pending.remove(p)
            try:
                os.write(self.master, encode_frame(frame))
            except OSError:
                return
            written = time.monotonic_ns()
            self.frames_written += 1
            for _, prop in due:
                self.impacts_write_ns.append((written, prop))
            k += 1

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):  # already closed
                os.close(fd)


# --- one run ---------------------------------------------------------------------------------------


@dataclass
class LatencyResult:
    rate_hz: int
    detector: str
    vehicles: int
    load: bool
    impacts: int
    detections: int
    setpoints_matched: int
    impact_to_socket_ms: list[float]
    stages_ms: dict[str, list[float]]
    frames_written: int
    frames_lost: int  # the first vehicle's decoder: sequence gaps
    frames_received: int
    wall_s: float
    api_polls: int = 0

    def render(self) -> str:
        head = (
            f"bench latency: {self.rate_hz} Hz frames, detector {self.detector}, {self.vehicles} vehicle(s)"
            + (", with bus + Rerun view + REST client polling /status at 50 Hz" if self.load else "")
            + f"; {self.impacts} impacts in {self.wall_s:.0f} s"
        )
        lines = [
            head,
            f"  frames written {self.frames_written}, decoded by vehicle 1 {self.frames_received}, lost "
            f"{self.frames_lost}; detections {self.detections}; "
            f"impacts with a new setpoint on the socket {self.setpoints_matched}"
            + (f"; REST polls answered {self.api_polls}" if self.load else ""),
            f"  {'stage (ms)':<40} {'p50':>8} {'p99':>8} {'max':>8} {'n':>5}",
        ]
        for name, vals in self.stages_ms.items():
            lines.append(_row(name, vals))
        lines.append(_row("impact -> setpoint on the socket", self.impact_to_socket_ms))
        lat = self.impact_to_socket_ms
        p50, p99 = (np.percentile(lat, 50), np.percentile(lat, 99)) if lat else (math.nan, math.nan)
        lines.append(f"impact->setpoint on the socket: p50 {p50:.2f} ms, p99 {p99:.2f} ms (n={len(lat)})")
        return "\n".join(lines)


def _row(name: str, vals: list[float]) -> str:
    if not vals:
        return f"  {name:<40} {'-':>8} {'-':>8} {'-':>8} {0:>5}"
    a = np.asarray(vals)
    return f"  {name:<40} {np.percentile(a, 50):8.3f} {np.percentile(a, 99):8.3f} {a.max():8.3f} {a.size:>5}"


def _stages_from_store(paths: list[Path]) -> tuple[dict[str, list[float]], int, list[int]]:
    """Per-stage durations (ms) of every stored detection, from the service's SQLite files."""
    names = {
        "frame read -> decoded": ("received", "decoded"),
        "decoded -> detected": ("decoded", "detected"),
        "detected -> planned": ("detected", "planned"),
        "planned -> handed to transport": ("planned", "handed"),
        "detected -> handed to transport": ("detected", "handed"),
        "frame read -> handed to transport": ("received", "handed"),
    }
    out: dict[str, list[float]] = {k: [] for k in names}
    read_ns: list[int] = []  # monotonic time each detection's frame was read
    n = 0
    for path in paths:
        con = sqlite3.connect(path)
        try:
            rows = con.execute("SELECT stages_json FROM events ORDER BY id").fetchall()
        finally:
            con.close()
        for (raw,) in rows:
            n += 1
            st = json.loads(raw) if raw else {}
            st["received"] = 0.0
            if st.get("received_mono_ns") is not None:
                read_ns.append(int(st["received_mono_ns"]))
            for k, (a, b) in names.items():
                if st.get(a) is not None and st.get(b) is not None:
                    out[k].append(float(st[b]) - float(st[a]))
    return out, n, read_ns


def _match(impacts: list[tuple[int, int]], setpoints: list[tuple[int, float, float, float]]) -> list[float]:
    """Impact -> the first setpoint after it whose target moved from the one before it (ms)."""
    changes: list[int] = []
    prev: tuple[float, float, float] | None = None
    for t, x, y, z in setpoints:
        if prev is not None and math.dist(prev, (x, y, z)) > NEW_TARGET_M:
            changes.append(t)
        prev = (x, y, z)
    out = []
    for t_imp, _ in impacts:
        nxt = next((t for t in changes if t >= t_imp), None)
        if nxt is not None and nxt - t_imp < 0.5e9:
            out.append((nxt - t_imp) / 1e6)
    return out


def _wait_hovering(api_port: int, procs: list[subprocess.Popen[bytes]], timeout_s: float = 60.0) -> None:
    import httpx

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"a bench process ended early (exit {p.returncode}): {p.args}")
        try:
            if httpx.get(f"http://127.0.0.1:{api_port}/status", timeout=1.0).json().get("step") == "hover":
                return
        except (httpx.HTTPError, ValueError):
            pass
        time.sleep(0.2)
    raise RuntimeError(f"the service was not hovering in offboard after {timeout_s:.0f} s")


def _decoder_stats(api_port: int) -> dict[str, Any]:
    import httpx

    try:
        return dict(httpx.get(f"http://127.0.0.1:{api_port}/status", timeout=5.0).json()["decoder"])
    except (httpx.HTTPError, ValueError, KeyError):
        return {}


def _poll_status(api_port: int, stop: threading.Event, counter: list[int], rate_hz: float = 50.0) -> None:
    import httpx

    with httpx.Client(base_url=f"http://127.0.0.1:{api_port}", timeout=2.0) as client:
        next_t = time.monotonic()
        while not stop.is_set():
            try:
                if client.get("/status").status_code == 200:
                    counter[0] += 1
            except httpx.HTTPError:
                pass
            next_t += 1.0 / rate_hz
            time.sleep(max(0.0, next_t - time.monotonic()))


def run(
    rate_hz: int = 1000,
    impacts: int = 50,
    detector: str = "ours",
    vehicles: int = 1,
    load: bool = False,
    spacing_s: float = SPACING_S,
    progress: bool = True,
) -> LatencyResult:
    t_start = time.monotonic()
    logging.getLogger("httpx").setLevel(logging.WARNING)
    tmp = Path(tempfile.mkdtemp(prefix="tombo-latency-"))
    ctx = mp.get_context("fork")
    setpoints_q = ctx.Queue()
    stop_relay = ctx.Event()
    boards = [Board(rate_hz, seed=i).start() for i in range(vehicles)]
    procs: list[subprocess.Popen[bytes]] = []
    relays = []
    api_port = free_port(socket.SOCK_STREAM)
    (tmp / "mission.toml").write_text(MISSION_TOML)
    gs = [sys.executable, "-m", "groundstation.cli"]
    env = {**os.environ, "TOMBO_GS_TOKEN": "latency-bench", "RERUN_ANALYTICS": "0"}
    service_ports = []
    queues = []
    files = contextlib.ExitStack()  # the processes' logs, kept in the run's folder
    decoder: dict[str, Any] = {}
    polls = [0]
    try:
        for i in range(len(boards)):
            relay_port, service_port = free_port(), free_port()
            service_ports.append(service_port)
            q = setpoints_q if i == 0 else ctx.Queue()
            queues.append(q)
            r = ctx.Process(target=_relay, args=(relay_port, service_port, q, stop_relay), daemon=True)
            r.start()
            relays.append(r)
            procs.append(
                subprocess.Popen(
                    [*gs, "emulate", "drone", "--udp", str(relay_port), "--log-level", "WARNING"],
                    stdout=subprocess.DEVNULL,
                    stderr=files.enter_context((tmp / f"drone{i}.log").open("wb")),
                    env=env,
                )
            )
        stores = [tmp / f"v{i}" / "gs.sqlite" for i in range(vehicles)]
        if vehicles == 1:
            cmd = [
                *gs, "run", "--serial", boards[0].path, "--mavlink", f"udpin://127.0.0.1:{service_ports[0]}",
                "--mission", str(tmp / "mission.toml"), "--store", str(stores[0]), "--detector", detector,
                "--api-port", str(api_port), "--log-level", "WARNING", "--on-shutdown", "none",
            ]  # fmt: skip
            cmd += ["--viewer", "rrd"] if load else ["--no-bus"]
            if load:
                cmd += ["--zenoh-listen", f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]
        else:
            spec = [
                {"serial": b.path, "mavlink": f"udpin://127.0.0.1:{p}", "store": str(s)}
                for b, p, s in zip(boards, service_ports, stores, strict=True)
            ]
            (tmp / "fleet.json").write_text(json.dumps(spec))
            cmd = [
                sys.executable, "-m", "groundstation.lab.bench.latency", "--fleet", str(tmp / "fleet.json"),
                "--mission", str(tmp / "mission.toml"), "--detector", detector, "--api-port", str(api_port),
            ]  # fmt: skip
        service = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=files.enter_context((tmp / "service.log").open("wb")), env=env
        )
        procs.append(service)
        _wait_hovering(api_port, procs)
        poll_stop = threading.Event()
        poller = None
        if load:
            poller = threading.Thread(target=_poll_status, args=(api_port, poll_stop, polls), daemon=True)
            poller.start()
        time.sleep(1.0)
        for k in range(impacts):
            for board in boards:
                board.schedule_impact(1 + k % 4, in_s=0.05 + 0.0003 * board.seed)
            time.sleep(spacing_s)
            if progress and (k + 1) % 10 == 0:
                print(f"  {k + 1}/{impacts} impacts", file=sys.stderr, flush=True)
        time.sleep(0.5)
        decoder = _decoder_stats(api_port)
        poll_stop.set()
        if poller is not None:
            poller.join(timeout=3)
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs[::-1]:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        for b in boards:
            b.stop()
        files.close()
    setpoints: list[list[tuple[int, float, float, float]]] = [[] for _ in boards]
    for i, q in enumerate(queues):
        while True:
            try:
                setpoints[i].append(q.get(timeout=0.2))
            except Exception:  # empty
                break
    stop_relay.set()
    for r in relays:
        r.join(timeout=3)
    lat: list[float] = []
    for board, sps in zip(boards, setpoints, strict=True):
        lat += _match(board.impacts_write_ns, sps)
    stages, detections, read_ns = _stages_from_store([s for s in stores if s.exists()])
    impacts_ns = sorted(t for b in boards for t, _ in b.impacts_write_ns)
    # the pty hop and the detector's own confirmation: impact written -> the detecting frame read
    stages = {
        "impact written -> detecting frame read": [
            (r - i) / 1e6
            for i in impacts_ns
            for r in [next((r for r in sorted(read_ns) if r >= i), None)]
            if r is not None and r - i < 0.5e9
        ],
        **stages,
    }
    return LatencyResult(
        rate_hz=rate_hz,
        detector=detector,
        vehicles=vehicles,
        load=load,
        impacts=impacts * vehicles,
        detections=detections,
        setpoints_matched=len(lat),
        impact_to_socket_ms=lat,
        stages_ms=stages,
        frames_written=sum(b.frames_written for b in boards),
        frames_lost=int(decoder.get("frames_lost", -1)),
        frames_received=int(decoder.get("frames", -1)),
        wall_s=time.monotonic() - t_start,
        api_polls=polls[0] if load else 0,
    )


def plot(result: LatencyResult, path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].hist(result.impact_to_socket_ms, bins=30, color="tab:blue")
    ax[0].set_xlabel("impact -> setpoint on the UDP socket [ms]")
    ax[0].set_ylabel("impacts")
    ax[1].hist(result.stages_ms.get("detected -> handed to transport", []), bins=30, color="tab:orange")
    ax[1].set_xlabel("detected -> setpoint handed to the transport [ms]")
    fig.suptitle(
        f"{result.rate_hz} Hz, detector {result.detector}, {result.vehicles} vehicle(s)"
        + (", loaded" if result.load else "")
    )
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


# --- the fleet service: N flight services in one process ---------------------------------------


def _fleet_main(argv: list[str]) -> int:
    import argparse
    import asyncio

    from groundstation.app import SessionPlan, fly_session
    from groundstation.config import Config, load_mission_file

    ap = argparse.ArgumentParser()
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--mission", required=True)
    ap.add_argument("--detector", default="ours")
    ap.add_argument("--api-port", type=int, required=True)
    args = ap.parse_args(argv)
    spec = json.loads(Path(args.fleet).read_text())
    mission = load_mission_file(args.mission)

    async def main() -> None:
        plans = []
        for i, v in enumerate(spec):
            cfg = Config(
                vehicle_id=f"tombo{i + 1}", serial=v["serial"], detector=args.detector, bus=False,
                api_port=args.api_port if i == 0 else 0, on_shutdown="none", token="latency-bench",
            )  # fmt: skip
            plans.append(
                SessionPlan(cfg, v["mavlink"], Path(v["store"]), mission, cfg.planner(), exit_after_mission=False)
            )
        await asyncio.gather(*(fly_session(p) for p in plans))

    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C is how a fleet run is ended by hand
        asyncio.run(main())
    return 0


if __name__ == "__main__":
    sys.exit(_fleet_main(sys.argv[1:]))
