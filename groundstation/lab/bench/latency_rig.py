"""The latency bench's rig, each part a process of its own: the MAVLink relay that timestamps the service's
setpoints, the encoder board writing frames (and its drops) into a pty, the control probe that reads them at
the service's priority, and the CPU share the hypervisor took."""

from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import struct
import threading
import time
import tty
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
SET_POSITION_TARGET_LOCAL_NED = 84
#: Linux's socket option for kernel receive timestamps (struct timespec); Python does not name it
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
#: Scheduling priority of the emulated hardware, the drones and the boards (0 = the service's own; 19 =
#: lowest). They stand in for separate hardware: at a lower priority they cannot take the ground
#: station's cores (a board process alone takes half a core at 1 kHz, a drone a fifth).
EMULATED_HARDWARE_NICE = 10
#: Frames the board computes at once: one at a time a 1 kHz board took 0.2 ms of CPU a frame, most
#: of it numpy call overhead, and two thirds of a core in all; ten at a time, 0.06 ms.
CHUNK_FRAMES = 10
CHUNK_S = 0.01  # ... and at most this far ahead: impacts are put in the profile 49 ms before they begin


def relay_process(drone_side_port: int, service_port: int, out: Any, stop: Any) -> None:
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


def board_process(
    rate_hz: int, seed: int, impacts: int, spacing_s: float, out: Any, start: Any, stop: Any, probe_fd: int = -1
) -> None:
    """Write frames into a pty at ``rate_hz`` until ``stop``; once ``start`` is set, a drop every
    ``spacing_s`` on the rotors in turn. Reports the pty path first, then per impact (when the drop
    began, when its first frame was written, propeller), then (frames written,). With ``probe_fd``,
    each frame's write stamp also goes down that pipe to the control reader (``probe_process``)."""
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


def probe_process(read_fd: int, out: Any, stop: Any) -> None:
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


def cpu_ticks() -> tuple[int, int]:
    """(all, stolen) CPU ticks of the machine so far, from /proc/stat (0, 0 where there is none)."""
    try:
        with open("/proc/stat") as f:
            values = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return sum(values[:8]), (values[7] if len(values) > 7 else 0)


def sample_steal(stop: threading.Event, out: list[tuple[int, int, int]], period_s: float = 0.05) -> None:
    while not stop.is_set():
        out.append((time.monotonic_ns(), *cpu_ticks()))
        stop.wait(period_s)


def steal_pct(samples: list[tuple[int, int, int]], t0_ns: int, t1_ns: int) -> float:
    inside = [s for s in samples if t0_ns <= s[0] <= t1_ns]
    if len(inside) < 2 or inside[-1][1] == inside[0][1]:
        return math.nan
    return 100.0 * (inside[-1][2] - inside[0][2]) / (inside[-1][1] - inside[0][1])
