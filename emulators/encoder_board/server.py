"""The board served in real time on a port (``EncoderBoardServer``, with fault injection) or clocked by the
flight physics (``PhysicsClockedBoard``)."""

from __future__ import annotations

import logging
import math
import random
import threading
import time
from collections.abc import Callable

import numpy as np

from emulators.encoder_board.angles import RotorTrace
from emulators.encoder_board.board import BoardSim, BoardStats, FaultPlan
from emulators.encoder_board.ports import Port
from groundstation.core.protocol import (
    Frame,
    FrameDecoder,
    encode_frame,
)

log = logging.getLogger("tombo.emulator.encoder")


class FrameWriter:
    """The one way a board's frames reach its port, for both ways of running a board: encoded, damaged when
    fault injection asks (``damage``), counted; and the station's commands read from the port and answered."""

    def __init__(self, port: Port, stats: BoardStats, damage: Callable[[bytes], bytes] | None = None) -> None:
        self.port = port
        self.stats = stats
        self.damage = damage
        self._decoder = FrameDecoder()

    def send(self, frame: Frame) -> None:
        wire = encode_frame(frame)
        if self.damage is not None:
            wire = self.damage(wire)
        if self.port.write(wire):
            self.stats.frames_written += 1
            self.stats.last_seq = frame.seq
        else:
            self.stats.frames_dropped_tx_full += 1

    def answer_commands(self, sim: BoardSim) -> None:
        data = self.port.read()
        if not data:
            return
        for cmd in self._decoder.feed(data):
            self.stats.commands_rx += 1
            reply = sim.handle(cmd)
            if reply is not None:
                self.send(reply)


class EncoderBoardServer:
    """Runs a ``BoardSim`` in real time (times ``speed``) on a port, in a thread."""

    def __init__(
        self,
        sim: BoardSim,
        port: Port,
        *,
        faults: FaultPlan | None = None,
        duration_s: float | None = None,
        speed: float = 1.0,
        on_frame: Callable[[Frame], None] | None = None,
    ) -> None:
        self.sim = sim
        self.port = port
        self.faults = faults or FaultPlan()
        self.duration_s = duration_s
        self.speed = speed
        self.stats = BoardStats()
        self.on_frame = on_frame
        self._rng = random.Random(self.faults.seed)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._writer = FrameWriter(port, self.stats, self._damage)
        self._unplugged_until: float | None = None
        self._unplug_request_s: float | None = None  # set by another thread, applied by the board's own
        self._unplug_lock = threading.Lock()
        self.finished = threading.Event()

    @property
    def path(self) -> str:
        return self.port.path

    def start(self) -> EncoderBoardServer:
        self.port.open()
        self._thread = threading.Thread(target=self._run, name="encoder-board", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.port.close()

    def wait(self, timeout: float | None = None) -> bool:
        return self.finished.wait(timeout)

    def unplug(self, seconds: float) -> None:
        """Disconnect now and come back after ``seconds`` of simulated time.

        From another thread this is a request the board's thread carries out before its next frame:
        closing the pty under a write in progress crashed the board (EBADF, CI stop 24), and a closed
        descriptor's number can be reused by the process, so only the writing thread may close it."""
        running = self._thread is not None and self._thread.is_alive()
        if running and threading.current_thread() is not self._thread:
            with self._unplug_lock:
                self._unplug_request_s = seconds
            return
        self._unplug_now(seconds)

    def _unplug_now(self, seconds: float) -> None:
        self._unplugged_until = self.sim.t_s + seconds
        self.stats.disconnects += 1
        self.port.unplug()
        log.info("board unplugged for %.2f s", seconds)

    def _damage(self, wire: bytes) -> bytes:
        if self.faults.corrupt_prob and self._rng.random() < self.faults.corrupt_prob:
            buf = bytearray(wire)
            i = self._rng.randrange(len(buf))
            buf[i] ^= 1 << self._rng.randrange(8)
            wire = bytes(buf)
            self.stats.frames_corrupted += 1
        return wire

    def _send(self, frame: Frame) -> None:
        self._writer.send(frame)

    def _poll_commands(self) -> None:
        self._writer.answer_commands(self.sim)

    def _run(self) -> None:
        try:
            self._loop()
        except Exception:  # the thread must report, not vanish
            log.exception("encoder board emulator crashed")
        finally:
            self.finished.set()

    def _loop(self) -> None:
        f = self.faults
        self._send(self.sim.hello())
        t0 = time.monotonic()
        while not self._stop.is_set():
            t_next = self.sim.t_s + self.sim.period_s
            if self.duration_s is not None and t_next > self.duration_s:
                return
            wall_due = t0 + t_next / self.speed
            delay = wall_due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.5:
                t0 -= delay  # far behind (machine stalled): resync instead of bursting
            frame = self.sim.step()
            self.stats.frames_generated += 1
            if self.on_frame is not None:
                self.on_frame(frame)
            sim_t = self.sim.t_s
            with self._unplug_lock:
                requested_s, self._unplug_request_s = self._unplug_request_s, None
            if requested_s is not None and self._unplugged_until is None:
                self._unplug_now(requested_s)
            if f.disconnect_at_s is not None and self._unplugged_until is None and sim_t >= f.disconnect_at_s:
                self._unplug_now(f.disconnect_s)
                f.disconnect_at_s = None
            if self._unplugged_until is not None:
                if sim_t < self._unplugged_until:
                    self.stats.frames_dropped_unplugged += 1
                    continue
                self._unplugged_until = None
                self.port.open()
                log.info("board plugged back in at %s", self.port.path)
                self._send(self.sim.hello())
            if f.stall_at_s is not None and f.stall_at_s <= sim_t < f.stall_at_s + f.stall_s:
                self.stats.frames_stalled += 1
                continue
            if f.drop_prob and self._rng.random() < f.drop_prob:
                self.stats.frames_dropped_fault += 1
                continue
            self._send(frame)
            index = self.sim.index_frame()
            if index is not None:
                self._send(index)
            self._poll_commands()


class PhysicsClockedBoard:
    """The encoder board sampling a flight that someone else steps (the PX4 emulator's thread).

    Call ``on_physics_step(t_s)`` after every physics step: every sample time that has passed is read
    from the rotors  and written to the
    port. The board's own clock is the physics clock, so the emulated flight and the encoders agree.
    The angles between steps come from the physics' own finer steps where it took them (``RotorTrace``).
    """

    def __init__(
        self, flight, port: Port, rate_hz: int = 1000, ppr: int = 2048, seed: int = 0, index_wired: bool = True
    ) -> None:
        self.flight = flight
        self.port = port
        self.sim = BoardSim(self, rate_hz=rate_hz, ppr=ppr, seed=seed, index_wired=index_wired)
        self.stats = BoardStats()
        self._writer = FrameWriter(port, self.stats)
        self._next_t = 0.0
        self._hello_sent = False
        self.trace = RotorTrace(flight.t_s, flight.state.rotor_angle)
        #: a hung board (fault injection): until this flight time it sends nothing and answers nothing,
        #: its port open all the while
        self.frozen_until_s: float | None = None
        self._freeze_request: float | None = None

    def freeze(self, for_s: float = math.inf) -> None:
        """Hang the board from the next physics step for ``for_s`` of flight time (inf: for good); safe
        from another thread."""
        self._freeze_request = for_s

    def angles_at(self, t_s: float) -> np.ndarray:
        return self.trace.angles_at(t_s)

    @property
    def path(self) -> str:
        return self.port.path

    def start(self) -> PhysicsClockedBoard:
        self.port.open()
        return self

    def stop(self) -> None:
        self.port.close()

    def _send(self, frame: Frame) -> None:
        self._writer.send(frame)

    def on_physics_step(self, t_s: float) -> None:
        self.trace.add(self.flight.vehicle)
        if self._freeze_request is not None:
            self.frozen_until_s, self._freeze_request = t_s + self._freeze_request, None
        if self.frozen_until_s is not None:
            if t_s < self.frozen_until_s:
                while self._next_t <= t_s:  # the samples it would have sent are gone
                    self.stats.frames_stalled += 1
                    self._next_t += self.sim.period_s
                return
            self.frozen_until_s = None
        if not self._hello_sent:
            self._send(self.sim.hello())
            self._hello_sent = True
            self._next_t = t_s
        while self._next_t <= t_s:
            self._send(self.sim.sample(self._next_t))
            index = self.sim.index_frame()
            if index is not None:
                self._send(index)
            self.stats.frames_generated += 1
            self._next_t += self.sim.period_s
        self._writer.answer_commands(self.sim)
