"""The emulated PX4 on a UDP socket, paced in real time (or faster), with the clock's lag reported."""

from __future__ import annotations

import collections
import logging
import math
import os
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from emulators.physics.flight import Flight
from emulators.physics.params import VehicleConfig
from emulators.physics.warmup import compile_all
from emulators.px4.core import PX4Core

log = logging.getLogger("tombo.emulator.px4")


class PX4Emulator:
    """The UDP endpoint and the simulation clock of a ``PX4Core``: real time (times ``speed``), slowing
    down uniformly when the host cannot keep up. ``run`` in a process of its own (``tombo-gs emulate``,
    ``tombo-gs sim``), or ``start`` it in a thread beside a test."""

    def __init__(
        self,
        config: VehicleConfig | None = None,
        *,
        target_port: int = 14540,
        target_host: str = "127.0.0.1",
        bind_port: int = 0,
        speed: float = 1.0,
        flight: Flight | None = None,
        link_delay_s: float = 0.0,
        link_jitter_s: float = 0.0,
        jitter_seed: int = 0,
    ) -> None:
        """``link_delay_s``: what the vehicle sends leaves that much flight time later (a companion link's
        serial and radio delay; UDP on one machine has none), +- ``link_jitter_s`` (uniform, in order: a
        radio delivers in sequence). Commands in are not delayed."""
        self.core = PX4Core(flight or Flight(config or VehicleConfig()))
        self.speed = speed
        self.link_delay_s = link_delay_s
        self.link_jitter_s = min(link_jitter_s, link_delay_s)
        self._jitter = np.random.default_rng(jitter_seed)
        self._delayed: collections.deque[tuple[float, list[Any]]] = collections.deque()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.sock.setblocking(False)
        self.peers: set[tuple[str, int]] = {(target_host, target_port)}
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lock = threading.Lock()  # hold it to touch the core from another thread (e.g. the world)
        self.packets_rx = 0
        self.packets_tx = 0
        self.hooks: list[Any] = []  # callables run after every physics step (encoder board, world)
        self._muted_until = 0.0
        self._uplink_open = False
        self._uplink_muted_until = 0.0
        self.clock = ClockStats()
        self.clock_listeners: list[Any] = []  # called with (flight t_s, real-time factor) once a window

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def start(self) -> PX4Emulator:
        self._thread = threading.Thread(target=self.run, name="px4-emulator", daemon=True)
        self._thread.start()
        return self

    def stop_soon(self) -> None:
        """Ask ``run`` to return after the step it is in (safe from a signal handler or another thread)."""
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3.0)
        self.sock.close()

    def mute(self, seconds: float, downlink_only: bool = False) -> None:
        """Fault injection: the link goes silent for ``seconds`` of wall time: both ways (a radio drop), or
        only from the vehicle (a telemetry radio whose uplink still works)."""
        self._muted_until = time.monotonic() + seconds
        self._uplink_open = downlink_only

    def mute_uplink(self, seconds: float) -> None:
        """Fault injection: nothing the ground station sends arrives for ``seconds`` of wall time, while
        the vehicle's telemetry still does (a radio whose uplink died)."""
        self._uplink_muted_until = time.monotonic() + seconds

    def _send(self, msgs: list[Any]) -> None:
        if self.link_delay_s > 0.0 and msgs:
            due = self.core.t_s + self.link_delay_s
            if self.link_jitter_s > 0.0:
                due += float(self._jitter.uniform(-self.link_jitter_s, self.link_jitter_s))
                if self._delayed:
                    due = max(due, self._delayed[-1][0])
            self._delayed.append((due, msgs))
            return
        self._transmit(msgs)

    def _send_due(self) -> None:
        while self._delayed and self._delayed[0][0] <= self.core.t_s + 1e-9:
            self._transmit(self._delayed.popleft()[1])

    def _transmit(self, msgs: list[Any]) -> None:
        if time.monotonic() < self._muted_until:
            return
        for msg in msgs:
            buf = msg.pack(self.core.mav)
            for peer in tuple(self.peers):
                try:
                    self.sock.sendto(buf, peer)
                    self.packets_tx += 1
                except OSError:
                    pass  # nobody listening there yet, as with PX4 SITL

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable surfaced as ECONNREFUSED
            now = time.monotonic()
            if (now < self._muted_until and not self._uplink_open) or now < self._uplink_muted_until:
                continue  # the radio is down: what was sent is lost
            self.peers.add(addr)
            try:
                msgs = self._parser.parse_buffer(data) or []
            except mavlink.MAVError as exc:
                log.debug("bad MAVLink from %s: %s", addr, exc)
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    continue
                self.packets_rx += 1
                with self.lock:
                    replies = self.core.handle(msg)
                self._send(replies)

    def run(self, duration_s: float | None = None) -> None:
        """Step the physics on one simulation clock, in fixed steps paced by the wall clock.

        Before every step the socket is drained, so a setpoint that arrived before the step's wall time
        is applied before it, in arrival order. When the host falls behind by more than ``MAX_LAG_S``
        the schedule moves instead of being caught up: the simulation slows down (the real-time factor
        in ``clock`` says by how much) and never runs a burst of steps that no setpoint could reach. Every
        time inside the vehicle (MAVLink time_boot_ms, offboard loss, the board's t_us) is flight time.
        """
        # The compiled kernels load (or, on a machine's first run, compile) at their first call: do it
        # before the clock starts, not as a stall in the first physics step (one slowdown in every session).
        compile_all()
        core = self.core
        period_s = core.flight.ts / self.speed
        sim0 = core.t_s
        next_wall = time.monotonic()
        window = (next_wall, core.t_s)
        while not self._stop.is_set():
            if duration_s is not None and core.t_s - sim0 >= duration_s - 1e-9:
                break
            self._receive()
            with self.lock:
                core.step()
                for hook in self.hooks:
                    hook(core)
                out = core.due()
            self._send(out)
            self._send_due()
            next_wall += period_s
            now = time.monotonic()
            if now - next_wall > MAX_LAG_S:
                self.clock.slowdowns += 1
                next_wall = now
            elif next_wall > now:
                time.sleep(next_wall - now)
                now = time.monotonic()
            if now - window[0] >= CLOCK_REPORT_S:
                rtf = self.clock.add(now - window[0], core.t_s - window[1])
                for listener in self.clock_listeners:
                    listener(core.t_s, rtf)
                window = (now, core.t_s)
        now = time.monotonic()
        if now - window[0] > 0.2 * CLOCK_REPORT_S:
            self.clock.add(now - window[0], core.t_s - window[1])


#: How far the physics may fall behind its wall-clock schedule and still step back to back to catch up
#: (10 steps at 400 Hz, each after a receive); beyond it the schedule moves and the simulation slows down.
MAX_LAG_S = 0.025


#: The real-time factor is measured over windows of this many wall seconds.
CLOCK_REPORT_S = 1.0


@dataclass
class ClockStats:
    """The simulation clock's pace: flight seconds per wall second, per window and overall."""

    wall_s: float = 0.0
    sim_s: float = 0.0
    rtf_min: float = math.inf
    slowdowns: int = 0

    def add(self, wall_s: float, sim_s: float) -> float:
        rtf = sim_s / wall_s if wall_s > 0 else 1.0
        self.wall_s += wall_s
        self.sim_s += sim_s
        self.rtf_min = min(self.rtf_min, rtf)
        return rtf

    @property
    def rtf_mean(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 1.0

    def as_dict(self) -> dict[str, float]:
        return {
            "rtf_min": round(self.rtf_min if self.wall_s > 0 else 1.0, 3),
            "rtf_mean": round(self.rtf_mean, 3),
            "wall_s": round(self.wall_s, 3),
            "sim_s": round(self.sim_s, 3),
            "slowdowns": self.slowdowns,
        }
