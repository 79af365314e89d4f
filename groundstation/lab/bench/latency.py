"""Reaction latency (``tombo-gs bench latency``): impact -> setpoint on the UDP socket, in real time,
through the real ports, with the service, the emulated drone and the board as processes of their own.

A board process per vehicle writes encoder frames into a pty at ``rate_hz`` (a hover at 4600 rpm, then
a sharp single-rotor drop every ``spacing_s``, the rotors taken in turn), and a relay process passes
MAVLink between the service (``tombo-gs run``) and the emulated drone (``tombo-gs emulate drone``),
timestamping every SET_POSITION_TARGET_LOCAL_NED the service sends. An impact's clock starts when the
first frame of its drop has been written to the pty and stops when the first setpoint with the new
target reaches the relay's socket; the table also gives the time from the moment the drop began
(between two frames), which adds the wait for the next frame, up to one frame period. The service's
own stage timestamps (frame read, decoded, detected, planned, handed to the transport) come from its
SQLite store. All clocks are CLOCK_MONOTONIC, shared by the processes.

A control process, at the service's priority and doing nothing but read, gets each frame's write stamp
from the board through a pipe: its written -> read delay is what the machine itself costs under the same
load, frame by frame, beside the service's.

``--load`` runs the service with the Zenoh bus and the Rerun view (rrd) and a REST client polling
``/status`` at 50 Hz; ``--vehicles N`` runs N boards, N drones and N flight services in one service
process (``python -m groundstation.lab.bench.latency --fleet``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import multiprocessing as mp
import os
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.config import Config
from groundstation.core.errors import ConfigError
from groundstation.lab.bench.latency_rig import (
    EMULATED_HARDWARE_NICE,
    board_process,
    probe_process,
    relay_process,
    sample_steal,
    steal_pct,
)
from groundstation.lab.net import free_port

#: Between impacts: longer than either detector's hold-off (1 s) and the reaction's flight.
SPACING_S = 1.3
#: How long the service waits for its autopilot: the emulated drones start at the hardware's low priority
#: (below), and on a loaded machine loading their imports and compiled kernels took longer than the
#: service's 20 s default (a `make test` beside a full regeneration of the figures: "no autopilot").
CONNECT_TIMEOUT_S = 60.0
#: An impact counts as quiet when the hypervisor took less than this share of the CPU around it [%]
QUIET_STEAL_PCT = 10.0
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


# --- the MAVLink relay (its own process) ---------------------------------------------------------


# --- the board (its own process, as a real board is its own hardware) ------------------------------


# --- the control: a bare reader at the service's priority --------------------------------------------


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
    impact_to_socket_ms: list[float]  # the first frame of the drop written -> the setpoint on the socket
    true_impact_to_socket_ms: list[float]  # the drop beginning (between frames) -> the setpoint on the socket
    stages_ms: dict[str, list[float]]
    frames_written: int
    frames_lost: int  # the first vehicle's decoder: sequence gaps
    frames_received: int
    wall_s: float
    api_polls: int = 0
    #: share of the machine's CPU time the hypervisor gave to other guests during the impacts [%]
    steal_pct: float = math.nan
    #: per impact, the steal share of the 0.1 s around it [%] (same order as impact_to_socket_ms)
    impact_steal_pct: list[float] = field(default_factory=list)
    #: the control reader's written -> read (ms): every frame, and the impacts' first frames
    control_ms: list[float] = field(default_factory=list)
    control_at_impacts_ms: list[float] = field(default_factory=list)
    #: vehicle 1's impact -> socket less the control's written -> read of the same frame (ms)
    own_cost_ms: list[float] = field(default_factory=list)

    def render(self) -> str:
        head = (
            f"bench latency: {self.rate_hz} Hz frames, detector {self.detector}, {self.vehicles} vehicle(s)"
            + (
                ", with bus + Rerun view + a REST client (own process, nice 10) polling /status at 50 Hz"
                if self.load
                else ""
            )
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
        if self.control_ms:
            lines.append(_row("control: written -> read, all frames", self.control_ms))
            lines.append(_row("control: written -> read, impact frames", self.control_at_impacts_ms))
            lines.append(
                "  (control: a process that only reads, at the service's priority, fed each frame's write stamp "
                "by the board through a pipe — this machine's own wake-up delay under the same load)"
            )
        lines.append(_row("drop begins -> setpoint on the socket", self.true_impact_to_socket_ms))
        lines.append(_row("impact -> setpoint on the socket", self.impact_to_socket_ms))
        lat = self.impact_to_socket_ms
        if self.own_cost_ms:
            ours = self.own_cost_ms
            lines.append(
                f"  impact -> socket less the control's wake-up at the same frame (the path's own cost): "
                f"p50 {np.percentile(ours, 50):.2f} ms, p99 {np.percentile(ours, 99):.2f} ms"
            )
        if self.impact_steal_pct:
            quiet = [x for x, st in zip(lat, self.impact_steal_pct, strict=True) if st < QUIET_STEAL_PCT]
            lines.append(
                f"  CPU time stolen by the hypervisor during the impacts: {self.steal_pct:.1f} % (a stolen core "
                "runs nothing, whatever its priority); "
                + (
                    f"impact -> socket p99 over the {len(quiet)} impacts with < {QUIET_STEAL_PCT:.0f} % steal in "
                    f"their 0.1 s: {np.percentile(quiet, 99):.2f} ms"
                    if quiet
                    else "no impact had a quiet 0.1 s"
                )
            )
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


def _match(impacts_ns: list[int], setpoints: list[tuple[int, float, float, float]]) -> list[tuple[int, float]]:
    """(impact, ms to the first setpoint after it whose target moved from the one before it)."""
    changes: list[int] = []
    prev: tuple[float, float, float] | None = None
    for t, x, y, z in setpoints:
        if prev is not None and math.dist(prev, (x, y, z)) > NEW_TARGET_M:
            changes.append(t)
        prev = (x, y, z)
    out = []
    for t_imp in impacts_ns:
        nxt = next((t for t in changes if t >= t_imp), None)
        if nxt is not None and nxt - t_imp < 0.5e9:
            out.append((t_imp, (nxt - t_imp) / 1e6))
    return out


def _wait_hovering(
    api_port: int, procs: list[subprocess.Popen[bytes]], timeout_s: float = 60.0, log: Path | None = None
) -> None:
    import httpx

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for p in procs:
            if p.poll() is not None:
                tail = log.read_text(errors="replace").strip().splitlines()[-5:] if log and log.exists() else []
                raise RuntimeError(
                    f"a bench process ended early (exit {p.returncode}): {p.args!r}" + "".join(f"\n  {t}" for t in tail)
                )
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


def _poll_status(api_port: int, stop: Any, answered: Any, rate_hz: float = 50.0) -> None:
    """The operator's dashboard: /status at ``rate_hz``, in a process of its own at the emulated
    hardware's priority (it stands for a laptop; the service's side of each request is the load)."""
    import httpx

    os.nice(EMULATED_HARDWARE_NICE)
    with httpx.Client(base_url=f"http://127.0.0.1:{api_port}", timeout=2.0) as client:
        next_t = time.monotonic()
        while not stop.is_set():
            try:
                if client.get("/status").status_code == 200:
                    with answered.get_lock():
                        answered.value += 1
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
    load_parts: tuple[str, ...] = ("bus", "viewer", "rest"),
    spacing_s: float = SPACING_S,
    progress: bool = True,
) -> LatencyResult:
    t_start = time.monotonic()
    logging.getLogger("httpx").setLevel(logging.WARNING)
    tmp = Path(tempfile.mkdtemp(prefix="tombo-latency-"))
    ctx = mp.get_context("fork")
    setpoints_q = ctx.Queue()
    stop_relay = ctx.Event()
    start_impacts, stop_boards = ctx.Event(), ctx.Event()
    board_qs = [ctx.Queue() for _ in range(vehicles)]
    probe_r, probe_w = os.pipe()
    probe_q, probe_stop = ctx.Queue(), ctx.Event()
    board_procs = [
        ctx.Process(
            target=board_process,
            args=(rate_hz, i, impacts, spacing_s, q, start_impacts, stop_boards, probe_w if i == 0 else -1),
            daemon=True,
        )
        for i, q in enumerate(board_qs)
    ]
    probe = ctx.Process(target=probe_process, args=(probe_r, probe_q, probe_stop), daemon=True)
    probe.start()
    for bp in board_procs:
        bp.start()
    os.close(probe_w)
    board_paths = [q.get(timeout=10) for q in board_qs]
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
    polls = ctx.Value("i", 0)
    steal_samples: list[tuple[int, int, int]] = []
    try:
        for i in range(vehicles):
            relay_port, service_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
            service_ports.append(service_port)
            q = setpoints_q if i == 0 else ctx.Queue()
            queues.append(q)
            r = ctx.Process(target=relay_process, args=(relay_port, service_port, q, stop_relay), daemon=True)
            r.start()
            relays.append(r)
            procs.append(
                subprocess.Popen(
                    [*gs, "emulate", "drone", "--udp", str(relay_port), "--log-level", "WARNING"],
                    preexec_fn=lambda: os.nice(EMULATED_HARDWARE_NICE),
                    stdout=subprocess.DEVNULL,
                    stderr=files.enter_context((tmp / f"drone{i}.log").open("wb")),
                    env=env,
                )
            )
        stores = [tmp / f"v{i}" / "gs.sqlite" for i in range(vehicles)]
        if vehicles == 1:
            cmd = [
                *gs, "run", "--serial", board_paths[0], "--mavlink", f"udpin://127.0.0.1:{service_ports[0]}",
                "--mission", str(tmp / "mission.toml"), "--store", str(stores[0]), "--detector", detector,
                "--api-port", str(api_port), "--log-level", "WARNING", "--on-shutdown", "none",
                "--connect-timeout", str(CONNECT_TIMEOUT_S),
            ]  # fmt: skip
            parts = load_parts if load else ()
            cmd += ["--viewer", "rrd"] if "viewer" in parts else []
            cmd += [] if "bus" in parts else ["--no-bus"]
            if "bus" in parts:
                cmd += ["--zenoh-listen", f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]
        else:
            spec = [
                {"serial": b, "mavlink": f"udpin://127.0.0.1:{p}", "store": str(s)}
                for b, p, s in zip(board_paths, service_ports, stores, strict=True)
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
        _wait_hovering(api_port, procs, log=tmp / "service.log")
        poll_stop = ctx.Event()
        poller = None
        if load and "rest" in load_parts:
            poller = ctx.Process(target=_poll_status, args=(api_port, poll_stop, polls), daemon=True)
            poller.start()
        time.sleep(1.0 if vehicles == 1 else 5.0)  # the other vehicles take off too
        steal_stop = threading.Event()
        sampler = threading.Thread(target=sample_steal, args=(steal_stop, steal_samples), daemon=True)
        sampler.start()
        start_impacts.set()
        for k in range(impacts):
            time.sleep(spacing_s)
            if progress and (k + 1) % 10 == 0:
                print(f"  {k + 1}/{impacts} impacts", file=sys.stderr, flush=True)
        time.sleep(1.0)
        decoder = _decoder_stats(api_port)
        steal_stop.set()
        sampler.join(timeout=1)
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
        stop_boards.set()
        files.close()
    board_reports: list[list[tuple[int, ...]]] = [[] for _ in range(vehicles)]
    for i, q in enumerate(board_qs):
        while True:
            item = q.get(timeout=10)
            board_reports[i].append(item)
            if len(item) == 1:
                break
        board_procs[i].join(timeout=5)
    setpoints: list[list[tuple[int, float, float, float]]] = [[] for _ in range(vehicles)]
    for i, q in enumerate(queues):
        while True:
            try:
                setpoints[i].append(q.get(timeout=0.2))
            except Exception:  # empty
                break
    stop_relay.set()
    for r in relays:
        r.join(timeout=3)
    probe_stop.set()
    pairs_ns = np.frombuffer(probe_q.get(timeout=10), dtype=np.int64).reshape(-1, 2)
    probe.join(timeout=3)
    os.close(probe_r)
    control = {int(w): (int(a) - int(w)) / 1e6 for w, a in pairs_ns}
    written_at = [r[1] for r in board_reports[0] if len(r) == 3]
    if written_at:  # the impacts' span (take-off and shutdown are not the load the figures are about)
        lo, hi = min(written_at) - 1_000_000_000, max(written_at) + 1_000_000_000
        control = {w: ms for w, ms in control.items() if lo <= w <= hi}
    lat: list[float] = []
    true_lat: list[float] = []
    impact_steal: list[float] = []
    own_cost: list[float] = []
    for i, (reports, sps) in enumerate(zip(board_reports, setpoints, strict=True)):
        pairs = _match([r[1] for r in reports if len(r) == 3], sps)
        if i == 0:  # the control reads vehicle 1's board
            own_cost = [ms - control[t] for t, ms in pairs if t in control]
        lat += [ms for _, ms in pairs]
        impact_steal += [steal_pct(steal_samples, t - 50_000_000, t + 50_000_000) for t, _ in pairs]
        true_lat += [ms for _, ms in _match([r[0] for r in reports if len(r) == 3], sps)]
    stages, detections, read_ns = _stages_from_store([s for s in stores if s.exists()])
    first_written = [r[1] for r in board_reports[0] if len(r) == 3]
    control_at_impacts = [control[w] for w in first_written if w in control]
    impacts_ns = sorted(r[1] for reports in board_reports for r in reports if len(r) == 3)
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
        true_impact_to_socket_ms=true_lat,
        stages_ms=stages,
        frames_written=sum(r[0] for reports in board_reports for r in reports if len(r) == 1),
        frames_lost=int(decoder.get("frames_lost", -1)),
        frames_received=int(decoder.get("frames", -1)),
        wall_s=time.monotonic() - t_start,
        api_polls=polls.value if load else 0,
        steal_pct=steal_pct(steal_samples, 0, time.monotonic_ns()),
        impact_steal_pct=impact_steal,
        control_ms=list(control.values()),
        control_at_impacts_ms=control_at_impacts,
        own_cost_ms=own_cost,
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
                SessionPlan(
                    cfg,
                    v["mavlink"],
                    Path(v["store"]),
                    mission,
                    cfg.planner(),
                    exit_after_mission=False,
                    connect_timeout_s=CONNECT_TIMEOUT_S,
                )
            )
        await asyncio.gather(*(fly_session(p) for p in plans))

    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C is how a fleet run is ended by hand
        asyncio.run(main())
    return 0


# --- tombo-gs bench latency ---------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rate-hz", type=int, default=1000, help="encoder frame rate (default 1000)")
    p.add_argument("--impacts", type=int, default=50, help="impacts per vehicle, 1.3 s apart (default 50)")
    p.add_argument("--detector", choices=["seed", "ours"], default="ours", help="collision detector (default ours)")
    p.add_argument("--vehicles", type=int, default=1, help="boards + drones into one service process (default 1)")
    p.add_argument("--load", action="store_true", help="with the Zenoh bus, the Rerun view and a REST client at 50 Hz")
    p.add_argument("--png", default=None, help="save the latency histograms here")


def main(args: argparse.Namespace, cfg: Config) -> int:
    if args.rate_hz < 1 or args.impacts < 1 or args.vehicles < 1:
        raise ConfigError("--rate-hz, --impacts and --vehicles must be at least 1")
    result = run(args.rate_hz, args.impacts, args.detector, args.vehicles, args.load)
    if args.png:
        print(f"histogram: {plot(result, args.png)}")
    print(result.render())
    return 0 if result.setpoints_matched else 1


if __name__ == "__main__":
    sys.exit(_fleet_main(sys.argv[1:]))
