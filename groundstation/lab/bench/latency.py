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
import select
import socket
import sqlite3
import struct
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
from groundstation.config import Config
from groundstation.core.errors import ConfigError
from groundstation.core.protocol import encode_frame
from groundstation.lab.net import free_port

HOVER_RPM = 4600.0
#: The drop: a wing caught, the rotor at 55 % at once, held 4 ms steps back up over 24 ms. Sharp on
#: purpose: the bench measures the path from the first frame of a drop to the socket, not how early a
#: detector can tell a graze (``bench detector`` does that).
DROP_SHAPE = (0.55, 0.5, 0.6, 0.75, 0.9, 0.97)
DROP_STEP_S = 0.004
#: Between impacts: longer than either detector's hold-off (1 s) and the reaction's flight.
SPACING_S = 1.3
SET_POSITION_TARGET_LOCAL_NED = 84
#: Linux's socket option for kernel receive timestamps (struct timespec); Python does not name it
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
#: How long the service waits for its autopilot: the emulated drones start at the hardware's low priority
#: (below), and on a loaded machine loading their imports and compiled kernels took longer than the
#: service's 20 s default (a `make test` beside a full regeneration of the figures: "no autopilot").
CONNECT_TIMEOUT_S = 60.0
#: Scheduling priority of the emulated hardware, the drones and the boards (0 = the service's own; 19 =
#: lowest). They stand in for separate hardware: at a lower priority they cannot take the ground
#: station's cores (a board process alone takes half a core at 1 kHz, a drone a fifth).
EMULATED_HARDWARE_NICE = 10
#: Frames the board computes at once: one at a time a 1 kHz board took 0.2 ms of CPU a frame, most
#: of it numpy call overhead, and two thirds of a core in all; ten at a time, 0.06 ms.
CHUNK_FRAMES = 10
CHUNK_S = 0.01  # ... and at most this far ahead: impacts are put in the profile 49 ms before they begin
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


def _relay(drone_side_port: int, service_port: int, out: Any, stop: Any) -> None:
    """Forward UDP between the drone (which sends to ``drone_side_port``) and the service (listening on
    ``service_port``); report (monotonic ns, north, east, down) of every position setpoint."""
    from pymavlink.dialects.v20 import common as mavlink

    # The network between station and drone: it forwards at the emulated hardware's priority, and the
    # kernel stamps each setpoint's arrival, so its own scheduling is in neither figure.
    os.nice(EMULATED_HARDWARE_NICE)
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", drone_side_port))
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b.bind(("127.0.0.1", 0))
    # The kernel stamps each datagram from the service as it arrives (SO_TIMESTAMPNS, CLOCK_REALTIME):
    # the relay's own wake-up on a busy machine is then not part of the figure.
    b.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    drone_addr: tuple[str, int] | None = None
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    while not stop.is_set():
        ready, _, _ = select.select([a, b], [], [], 0.1)
        for s in ready:
            data, anc, _, addr = s.recvmsg(65536, socket.CMSG_SPACE(16))
            t = time.monotonic_ns()
            for level, kind, stamp in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(stamp) >= 16:
                    sec, nsec = struct.unpack("qq", stamp[:16])
                    t = sec * 1_000_000_000 + nsec - (time.time_ns() - time.monotonic_ns())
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


# --- the board (its own process, as a real board is its own hardware) ------------------------------


def _board(
    rate_hz: int, seed: int, impacts: int, spacing_s: float, out: Any, start: Any, stop: Any, probe_fd: int = -1
) -> None:
    """Write frames into a pty at ``rate_hz`` until ``stop``; once ``start`` is set, a drop every
    ``spacing_s`` on the rotors in turn. Reports the pty path first, then per impact (when the drop
    began, when its first frame was written, propeller), then (frames written,). With ``probe_fd``,
    each frame's write stamp also goes down that pipe to the control reader (``_probe``)."""
    os.nice(EMULATED_HARDWARE_NICE)
    if probe_fd >= 0:
        os.set_blocking(probe_fd, False)
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    os.set_blocking(master, False)  # a UART sends whether anyone listens: a full pty drops the frame
    out.put(os.ttyname(slave))
    base_t = np.array([0.0, 0.3, 1.8, 1e6])
    level = np.array([0.0, 0.0, HOVER_RPM, HOVER_RPM])
    profile = RpmProfile("latency", base_t, np.repeat(level[:, None], 4, axis=1), duration_s=1e6)
    sim = BoardSim(ProfileAngles(profile, seed=seed), rate_hz=rate_hz, seed=seed)
    rng = np.random.default_rng(seed)
    t0 = time.monotonic()
    period = 1.0 / rate_hz
    pending: list[tuple[float, int]] = []  # (board time the drop begins, propeller), not yet written
    next_impact_s: float | None = None
    done_impacts = 0
    frames = 0
    k = 0
    chunk: list[bytes] = []
    chunk_frames = max(1, min(CHUNK_FRAMES, round(CHUNK_S * rate_hz)))  # never past the impacts scheduled
    while not stop.is_set():
        t_board = k * period
        wait = t_board - (time.monotonic() - t0)
        if wait > 0:
            time.sleep(wait)
        if start.is_set() and next_impact_s is None:
            next_impact_s = t_board + 0.5
        if next_impact_s is not None and done_impacts < impacts and t_board + 0.05 >= next_impact_s:
            # at a random phase of the frame period, so the wait for the next frame is part of the figure
            t_imp = next_impact_s + float(rng.uniform(0.0, period))
            prop = 1 + done_impacts % 4
            profile.impacts[:] = [i for i in profile.impacts if i.t_s > t_board - 1.0]  # each is evaluated per sample
            profile.impacts.append(ScriptedImpact(t_imp, prop, DROP_SHAPE, DROP_STEP_S, mode="hold"))
            pending.append((t_imp, prop))
            done_impacts += 1
            next_impact_s += spacing_s
        if not chunk:  # the next frames, computed together (impacts are scheduled >= 49 ms ahead)
            chunk = [encode_frame(f) for f in sim.sample_many(period * np.arange(k, k + chunk_frames))][::-1]
        wire = chunk.pop()
        # Stamped before the write: this process runs below the service's priority, and a stamp taken
        # after it could land after the service had already answered the frame.
        written = time.monotonic_ns()
        try:
            os.write(master, wire)
            frames += 1
        except BlockingIOError:
            pass
        except OSError:
            break
        if probe_fd >= 0:
            with contextlib.suppress(BlockingIOError):  # a control reader that fell behind loses a stamp
                os.write(probe_fd, struct.pack("q", written))
        for item in [p for p in pending if p[0] < t_board]:
            pending.remove(item)
            out.put((int((t0 + item[0]) * 1e9), written, item[1]))
        k += 1
    out.put((frames,))
    for fd in (master, slave):
        with contextlib.suppress(OSError):  # already closed
            os.close(fd)


# --- the control: a bare reader at the service's priority --------------------------------------------


def _probe(read_fd: int, out: Any, stop: Any) -> None:
    """Read the board's write stamps from a pipe and note when each arrived: the wake-up of a process
    that does nothing else, at the service's priority, on this machine under this load. Reports an
    int64 array of (write stamp, arrival) pairs at the end."""
    stamps: list[int] = []
    buf = b""
    while not stop.is_set():
        ready, _, _ = select.select([read_fd], [], [], 0.1)
        if not ready:
            continue
        data = os.read(read_fd, 4096)
        t = time.monotonic_ns()
        if not data:
            break
        buf += data
        whole = len(buf) // 8 * 8
        for (w,) in struct.iter_unpack("q", buf[:whole]):
            stamps += (w, t)
        buf = buf[whole:]
    out.put(np.asarray(stamps, dtype=np.int64).tobytes())


# --- one run ---------------------------------------------------------------------------------------


def _cpu_ticks() -> tuple[int, int]:
    """(all, stolen) CPU ticks of the machine so far, from /proc/stat (0, 0 where there is none)."""
    try:
        with open("/proc/stat") as f:
            values = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return sum(values[:8]), (values[7] if len(values) > 7 else 0)


def _sample_steal(stop: threading.Event, out: list[tuple[int, int, int]], period_s: float = 0.05) -> None:
    while not stop.is_set():
        out.append((time.monotonic_ns(), *_cpu_ticks()))
        stop.wait(period_s)


def _steal_pct(samples: list[tuple[int, int, int]], t0_ns: int, t1_ns: int) -> float:
    inside = [s for s in samples if t0_ns <= s[0] <= t1_ns]
    if len(inside) < 2 or inside[-1][1] == inside[0][1]:
        return math.nan
    return 100.0 * (inside[-1][2] - inside[0][2]) / (inside[-1][1] - inside[0][1])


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
            target=_board,
            args=(rate_hz, i, impacts, spacing_s, q, start_impacts, stop_boards, probe_w if i == 0 else -1),
            daemon=True,
        )
        for i, q in enumerate(board_qs)
    ]
    probe = ctx.Process(target=_probe, args=(probe_r, probe_q, probe_stop), daemon=True)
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
            r = ctx.Process(target=_relay, args=(relay_port, service_port, q, stop_relay), daemon=True)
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
        sampler = threading.Thread(target=_sample_steal, args=(steal_stop, steal_samples), daemon=True)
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
        impact_steal += [_steal_pct(steal_samples, t - 50_000_000, t + 50_000_000) for t, _ in pairs]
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
        steal_pct=_steal_pct(steal_samples, 0, time.monotonic_ns()),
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
