"""Emulated ESP32 encoder board: the firmware's behaviour on a pty or a TCP port.

Pure part (``BoardSim``): rotor angles come from a source (an rpm profile now,
the flight emulator later), are quantised like an AMT10E3 in x4 decoding at
the configured PPR, sampled on the board's own clock, accumulated into int32
counts that wrap, and framed exactly like ``firmware_esp32/core`` (the same
``groundstation.core.protocol`` codec, held to the C core by the shared vectors).
Station commands (set rate, set PPR, ping, hello) are answered as the
firmware's ``tombo_board_handle_command`` does.

I/O part (``EncoderBoardServer``): paces the frames in real time onto a pty
(``os.openpty``; the slave path works with any serial program, and an optional
stable symlink survives unplug/replug) or a TCP server (``socket://``), with
fault injection: dropped frames, corrupted bytes, stalls and disconnects.
"""

from __future__ import annotations

import bisect
import contextlib
import errno
import logging
import math
import os
import random
import socket
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from groundstation.core.frames import SPIN
from groundstation.core.protocol import (
    AMT10E3_PPR,
    HELLO_FLAG_INDEX,
    HELLO_FLAG_X4,
    NUM_ROTORS,
    RATE_MAX_HZ,
    RATE_MIN_HZ,
    Counts,
    Flag,
    Frame,
    FrameDecoder,
    Hello,
    HelloRequest,
    Index,
    IndexEnable,
    Ping,
    SetPpr,
    SetRate,
    Status,
    StatusCode,
    counts_per_rev,
    encode_frame,
)

log = logging.getLogger("tombo.emulator.encoder")

TWO_PI = 2.0 * math.pi


#: What a 921600 baud UART carries of 30-byte frames (firmware core: tombo_max_rate_hz) [Hz].
MAX_RATE_AT_921600_BAUD = 921600 // (10 * 30)


class AngleSource(Protocol):
    """Rotor angles in radians at board time t_s; called with increasing t_s."""

    def angles_at(self, t_s: float) -> np.ndarray: ...


# --- rpm profiles ----------------------------------------------------------------

#: In-flight Tombo impact of the seed (section 4.3.2.2, propeller 3, 20 ms apart), relative to 4450 rpm.
SEED_TOMBO_DROP = np.array([4450, 3900, 3300, 2775, 2675, 2925, 3325, 3850, 4425, 4450]) / 4450.0


@dataclass(frozen=True, slots=True)
class ScriptedImpact:
    """A collision written into a profile: its speed shape on one propeller, relative to hover."""

    t_s: float
    propeller: int  # 1..4
    shape: tuple[float, ...] = tuple(SEED_TOMBO_DROP)
    step_s: float = 0.02
    #: "linear" interpolates the shape; "hold" keeps each value for step_s, so 20 ms
    #: windows aligned with t_s read the seed's recorded numbers exactly.
    mode: str = "linear"


@dataclass
class RpmProfile:
    """Piecewise-linear rotor speeds: a base speed curve plus scripted impacts."""

    name: str
    base_t_s: np.ndarray
    base_rpm: np.ndarray  # (n, 4)
    impacts: list[ScriptedImpact] = field(default_factory=list)
    duration_s: float = 10.0
    noise_rpm: float = 0.0

    def rpm(self, t_s: np.ndarray) -> np.ndarray:
        """Speeds (len(t), 4) at the given times, vectorised.

        One segment search for the four rotors, and only the impacts whose shape overlaps the times
        asked for: a board at 1 kHz calls this for every frame, so its cost is the board's CPU."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        bt = self.base_t_s
        # (np.minimum/np.maximum, not np.clip: clip's dtype checks cost more than the rest together)
        i = np.minimum(np.maximum(np.searchsorted(bt, t, side="right"), 1), len(bt) - 1)
        t0, t1 = bt[i - 1], bt[i]
        w = np.minimum(np.maximum((t - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0), 1.0)[:, None]
        out = self.base_rpm[i - 1] * (1.0 - w) + self.base_rpm[i] * w
        t_lo, t_hi = (float(t.min()), float(t.max())) if t.size > 1 else (float(t[0]), float(t[0]))
        for imp in self.impacts:
            shape = np.asarray(imp.shape)
            if t_hi < imp.t_s or t_lo >= imp.t_s + imp.step_s * len(shape):
                continue  # outside its shape the factor is 1 (hold and linear alike)
            if imp.mode == "hold":
                k = np.floor((t - imp.t_s) / imp.step_s).astype(int)
                inside = (k >= 0) & (k < len(shape))
                factor = np.where(inside, shape[np.clip(k, 0, len(shape) - 1)], 1.0)
            else:
                shape_t = imp.t_s + imp.step_s * np.arange(len(shape))
                factor = np.interp(t, shape_t, shape, left=1.0, right=1.0)
            out[:, imp.propeller - 1] *= factor
        return out


def _hover_base(hover_rpm: float, duration_s: float, spin_up_s: float = 1.5, start_s: float = 0.3) -> RpmProfile:
    t = np.array([0.0, start_s, start_s + spin_up_s, max(duration_s - 1.0, start_s + spin_up_s + 0.1), duration_s])
    level = np.array([0.0, 0.0, hover_rpm, hover_rpm, hover_rpm])
    return RpmProfile("hover", t, np.repeat(level[:, None], NUM_ROTORS, axis=1), duration_s=duration_s)


def profile_hover(duration_s: float = 10.0, hover_rpm: float = 4600.0) -> RpmProfile:
    return _hover_base(hover_rpm, duration_s)


def profile_collision(duration_s: float = 12.0, hover_rpm: float = 4600.0) -> RpmProfile:
    """Spin-up (the eq. 4.40 gate must hold detection off), hover, then a Tombo-like impact every 2.5 s."""
    prof = _hover_base(hover_rpm, duration_s)
    prof.name = "collision"
    order = (3, 1, 4, 2)
    t = 3.0
    k = 0
    while t < duration_s - 1.0:
        prof.impacts.append(ScriptedImpact(t_s=t + 0.0063 * k, propeller=order[k % 4]))
        t += 2.5
        k += 1
    return prof


def profile_seed_hover(duration_s: float = 9.0) -> RpmProfile:
    """The three hover impacts of section 4.3.1.2 at 50 Hz: P3 detected, P1 mild (missed), P1 detected."""
    prof = _hover_base(4600.0, duration_s)
    prof.name = "seed-hover"
    base = 4600.0
    # Board samples fall on multiples of 20 ms from boot, so held 20 ms steps that start
    # on the grid are read back as the recorded speeds (ratios 0.86/0.92, 0.96/0.99, 0.94/0.88).
    prof.impacts = [
        ScriptedImpact(3.0, 3, (3975 / base, 3650 / base, 4300 / base), mode="hold"),
        ScriptedImpact(5.0, 1, (4575 / 4750, 4550 / 4750, 4700 / 4750), mode="hold"),
        ScriptedImpact(7.0, 1, (4475 / 4775, 3925 / 4775, 4400 / 4775), mode="hold"),
    ]
    return prof


def profile_arming(duration_s: float = 10.0, hover_rpm: float = 4600.0) -> RpmProfile:
    """Repeated arm / spin-up / disarm cycles and no impact: a false-positive check."""
    t: list[float] = [0.0]
    v: list[float] = [0.0]
    now = 0.5
    while now + 3.0 < duration_s:
        t += [now, now + 0.2, now + 1.2, now + 2.2, now + 2.6]
        v += [0.0, 1200.0, hover_rpm, hover_rpm, 0.0]
        now += 3.0
    t.append(duration_s)
    v.append(0.0)
    level = np.array(v)
    return RpmProfile("arming", np.array(t), np.repeat(level[:, None], NUM_ROTORS, axis=1), duration_s=duration_s)


PROFILES: dict[str, Callable[..., RpmProfile]] = {
    "hover": profile_hover,
    "collision": profile_collision,
    "seed-hover": profile_seed_hover,
    "arming": profile_arming,
}


def make_profile(name: str, duration_s: float | None = None) -> RpmProfile:
    try:
        factory = PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown profile {name!r}; choose one of {sorted(PROFILES)}") from None
    return factory() if duration_s is None else factory(duration_s=duration_s)


class ProfileAngles:
    """Integrates an rpm profile into rotor angles (midpoint rule, ≤ 0.25 ms steps)."""

    def __init__(self, profile: RpmProfile, seed: int = 0, max_step_s: float = 0.00025) -> None:
        self.profile = profile
        self.max_step_s = max_step_s
        self._t = 0.0
        rng = np.random.default_rng(seed)
        self._angle = rng.uniform(0.0, TWO_PI, NUM_ROTORS)  # encoders start anywhere in a revolution
        self._rng = rng

    def angles_at(self, t_s: float) -> np.ndarray:
        if t_s > self._t:
            n = max(1, math.ceil((t_s - self._t) / self.max_step_s))
            mids = self._t + (np.arange(n) + 0.5) * ((t_s - self._t) / n)
            rpm = self.profile.rpm(mids)
            if self.profile.noise_rpm > 0.0:
                rpm = rpm + self._rng.normal(0.0, self.profile.noise_rpm, rpm.shape)
            self._angle = self._angle + SPIN * (rpm.sum(axis=0) * (t_s - self._t) / n) * TWO_PI / 60.0
            self._t = t_s
        return self._angle.copy()

    def angles_at_many(self, times_s: np.ndarray) -> np.ndarray:
        """The angles (len(times), 4) at increasing times, in one vectorised integration: the same
        midpoint rule as ``angles_at`` with each interval cut into equal steps of at most
        ``max_step_s``. A 1 kHz board costs ~0.2 ms a frame one at a time, mostly numpy call overhead."""
        ts = np.asarray(times_s, dtype=float)
        starts = np.concatenate(([self._t], ts[:-1]))
        spans = ts - starts
        if ts.size == 0 or np.any(spans < 0.0):
            raise ValueError("angles_at_many needs increasing times after the last one asked for")
        n = max(1, math.ceil(float(spans.max()) / self.max_step_s))
        steps = spans / n
        mids = starts[:, None] + (np.arange(n)[None, :] + 0.5) * steps[:, None]  # (m, n)
        rpm = self.profile.rpm(mids.ravel()).reshape(ts.size, n, NUM_ROTORS)
        if self.profile.noise_rpm > 0.0:
            rpm = rpm + self._rng.normal(0.0, self.profile.noise_rpm, rpm.shape)
        increments = SPIN * (rpm.sum(axis=1) * steps[:, None]) * TWO_PI / 60.0
        angles = self._angle + np.cumsum(increments, axis=0)
        self._angle, self._t = angles[-1].copy(), float(ts[-1])
        return angles


class RotorTrace:
    """The rotor angles a flight's physics produced lately, for an encoder that samples between its steps.

    Each rotor keeps its own points: the end of every physics step, and inside a step every internal
    step of the propeller model where it stepped finer (an impact is resolved at 50 us; the physics
    steps at 2.5 ms, in which a hover-speed rotor turns 70 degrees). A board sampling at 1 kHz then
    reads when a wing met the obstacle, not a straight line across the step.
    """

    def __init__(self, t_s: float, angles: np.ndarray, horizon_s: float = 0.05) -> None:
        self.horizon_s = horizon_s
        self.t: list[list[float]] = [[t_s] for _ in range(NUM_ROTORS)]
        self.a: list[list[float]] = [[float(x)] for x in angles]

    def add_step(self, t_s: float, angles: np.ndarray, inside: list[list[tuple[float, float]] | None]) -> None:
        """After a physics step ending at ``t_s``: the rotors' angles then, and ``inside`` the vehicle's
        ``rotor_trace`` (None for a rotor whose angle moved evenly)."""
        for i in range(NUM_ROTORS):
            ts, aa = self.t[i], self.a[i]
            for t, a in inside[i] or ():
                if t > ts[-1] + 1e-12 and t < t_s - 1e-12:
                    ts.append(t)
                    aa.append(a)
            ts.append(t_s)
            aa.append(float(angles[i]))
            if len(ts) > 256:
                k = bisect.bisect_left(ts, t_s - self.horizon_s) - 1
                if k > 0:
                    del ts[:k], aa[:k]

    def add(self, vehicle) -> None:  # type: ignore[no-untyped-def]
        self.add_step(vehicle.state.t_s, vehicle.state.rotor_angle, vehicle.rotor_trace)

    def angles_at(self, t_s: float) -> np.ndarray:
        out = np.empty(NUM_ROTORS)
        for i in range(NUM_ROTORS):
            ts, aa = self.t[i], self.a[i]
            k = bisect.bisect_left(ts, t_s)
            if k <= 0:
                out[i] = aa[0]
            elif k >= len(ts):
                out[i] = aa[-1]
            else:
                t0, t1 = ts[k - 1], ts[k]
                out[i] = aa[k - 1] + (t_s - t0) / (t1 - t0) * (aa[k] - aa[k - 1])
        return out


class FlightAngles:
    """Rotor angles from the flight emulator, on the same clock: the encoders see the simulated rotors.

    ``angles_at(t)`` steps the flight up to t (lock-step), so a board sampling at 50 Hz or 1 kHz reads
    exactly what the physics did in between, collisions included.
    """

    def __init__(self, flight, before_step=None) -> None:  # type: ignore[no-untyped-def]
        self.flight = flight
        self.before_step = before_step  # e.g. the mission: a callable(flight) run before each control step
        self.trace = RotorTrace(flight.t_s, flight.state.rotor_angle)

    def angles_at(self, t_s: float) -> np.ndarray:
        f = self.flight
        while f.t_s < t_s - 1e-9:
            if self.before_step is not None:
                self.before_step(f)
            f.step()
            self.trace.add(f.vehicle)
        return self.trace.angles_at(t_s)


# --- the board ---------------------------------------------------------------------


def quantise(angle_rad: np.ndarray, ppr: int) -> np.ndarray:
    """AMT10E3 in x4 decoding: whole counts, 4*PPR per revolution."""
    return np.floor(angle_rad / TWO_PI * counts_per_rev(ppr)).astype(np.int64)


def _wrap_i32(values: np.ndarray) -> tuple[int, int, int, int]:
    w = ((values + (1 << 31)) % (1 << 32)) - (1 << 31)
    return (int(w[0]), int(w[1]), int(w[2]), int(w[3]))


@dataclass(frozen=True)
class EncoderImperfections:
    """What a real rotor and a real AMT10 add to the ideal angle (``realistic()``: the levels below).

    * ``eccentricity_deg``: a once-per-revolution angle error, the encoder disc off the shaft's axis.
      0.25 deg: the AMT10 datasheet's accuracy (CUI AMT10 series, "accuracy 0.25 degrees"), taken at
      its bound as a pure once-per-revolution error, random phase per rotor.
    * ``bent_blade_ripple``: a once-per-revolution speed ripple from an unbalanced or slightly bent
      blade (relative amplitude, its own phase). 0.3 %: chosen; the seed's steady speeds in 4.3.1.2 and
      4.3.2.2 are printed in 25 rpm steps (0.55 % of 4600 rpm) and hold still between the strikes, so a
      ripple the seed's 50 Hz readout would show is larger than this; at 50 Hz this one moves the
      20 ms speed by at most 0.07 %.
    * ``vibration_deg``: the disc's axial play (0.3 mm, datasheet) under the airframe's blade-pass
      vibration: an angle error at twice the rotation rate. 0.05 deg: chosen.
    * ``count_noise``: edge jitter in counts (standard deviation, before quantisation): the datasheet's
      quadrature duty cycle 49-51 % at 2048 PPR moves an edge by up to 0.04 counts; 0.3 counts is chosen
      to cover the capacitive sensor's noise too.
    * ``latch_jitter_us``: when the board latches the counters against the time it stamps (the
      ESP32's timer interrupt latency): standard deviation, chosen 2 us (at 4400 rpm, 1.2 counts).
    """

    eccentricity_deg: float = 0.0
    bent_blade_ripple: float = 0.0
    vibration_deg: float = 0.0
    count_noise: float = 0.0
    latch_jitter_us: float = 0.0

    @classmethod
    def realistic(cls) -> EncoderImperfections:
        return cls(
            eccentricity_deg=0.25, bent_blade_ripple=0.003, vibration_deg=0.05, count_noise=0.3, latch_jitter_us=2.0
        )

    @property
    def ideal(self) -> bool:
        return (
            not (self.eccentricity_deg or self.bent_blade_ripple or self.vibration_deg or self.count_noise)
            and not self.latch_jitter_us
        )


class _Imperfect:
    """``EncoderImperfections`` applied to one board's four rotors (fixed phases, one random stream)."""

    def __init__(self, model: EncoderImperfections, seed: int) -> None:
        self.model = model
        self.rng = np.random.default_rng(seed + 7_919)
        self.phases = self.rng.uniform(0.0, TWO_PI, size=(3, 4))

    def latch_time(self, t_s: float) -> float:
        j = self.model.latch_jitter_us
        return t_s + (self.rng.normal(0.0, j) * 1e-6 if j else 0.0)

    def measured(self, angles: np.ndarray, ppr: int) -> np.ndarray:
        """The angles the counters see: true angle (signed as the encoders count) plus the errors."""
        m = self.model
        turn = np.abs(angles)  # the errors ride on the rotor's own angle, whichever way it turns
        err = (
            math.radians(m.eccentricity_deg) * np.sin(turn + self.phases[0])
            + m.bent_blade_ripple * np.sin(turn + self.phases[1])
            + math.radians(m.vibration_deg) * np.sin(2.0 * turn + self.phases[2])
        )
        if m.count_noise:
            err = err + self.rng.normal(0.0, m.count_noise, size=np.shape(angles)) * TWO_PI / counts_per_rev(ppr)
        return angles + np.sign(angles) * err


class BoardSim:
    """The firmware's logic on simulated encoders; pure, stepped one sample at a time."""

    def __init__(
        self,
        source: AngleSource,
        rate_hz: int = 50,
        ppr: int = 2048,
        *,
        boot_t_us: int = 350_000,
        jitter_us: float = 0.0,
        seed: int = 0,
        index_wired: bool = True,
        imperfections: EncoderImperfections | None = None,
    ) -> None:
        if ppr not in AMT10E3_PPR:
            raise ValueError(f"ppr={ppr} is not an AMT10E3 DIP setting; choose one of {AMT10E3_PPR}")
        if not RATE_MIN_HZ <= rate_hz <= RATE_MAX_HZ:
            raise ValueError(f"rate_hz={rate_hz} outside {RATE_MIN_HZ}..{RATE_MAX_HZ}")
        self.source = source
        self.rate_hz = rate_hz
        self.ppr = ppr
        self.boot_t_us = boot_t_us
        self.jitter_us = jitter_us
        self._rng = random.Random(seed)
        self.seq = 0
        self.t_s = 0.0  # simulated time since boot of the emulation
        self.config_changed = False
        self._offset: np.ndarray | None = None
        #: The AMT10's index channel: one pulse a revolution, when wing 0 passes the rotor's angle 0 (the
        #: board latches the count then; see firmware core tombo_index_take). Frames only once asked for.
        self.index_wired = index_wired
        self.index_enabled = False
        self._prev_angles: np.ndarray | None = None
        self._latched_raw = np.zeros(4, dtype=np.int64)
        self._index_valid = 0
        self._imperfect = _Imperfect(imperfections, seed) if imperfections and not imperfections.ideal else None

    def _angles(self, t_s: float) -> np.ndarray:
        if self._imperfect is None:
            return self.source.angles_at(t_s)
        return self._imperfect.measured(self.source.angles_at(self._imperfect.latch_time(t_s)), self.ppr)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def _next_seq(self) -> int:
        s = self.seq
        self.seq = (self.seq + 1) & 0xFFFF
        return s

    def board_time_us(self, t_s: float) -> int:
        jitter = self._rng.uniform(-self.jitter_us, self.jitter_us) if self.jitter_us else 0.0
        return int(self.boot_t_us + t_s * 1e6 + jitter) & 0xFFFF_FFFF

    def hello(self) -> Frame:
        flags = HELLO_FLAG_X4 | (HELLO_FLAG_INDEX if self.index_wired else 0)
        return Frame(
            self._next_seq(), self.board_time_us(self.t_s), Hello(ppr=self.ppr, rate_hz=self.rate_hz, flags=flags)
        )

    def _latch_index(self, angles: np.ndarray) -> None:
        """The index pulses passed since the previous sample, in either direction of turning."""
        prev = self._prev_angles
        self._prev_angles = angles.copy()
        if prev is None or not self.index_wired:
            return
        n_prev, n_now = np.floor(prev / TWO_PI), np.floor(angles / TWO_PI)
        for i in range(4):
            if n_now[i] != n_prev[i]:
                crossing = max(n_now[i], n_prev[i]) * TWO_PI  # the last multiple passed, going up or down
                self._latched_raw[i] = math.floor(crossing / TWO_PI * counts_per_rev(self.ppr))
                self._index_valid |= 1 << i

    def index_frame(self) -> Frame | None:
        """The INDEX frame that follows the latest counts frame, once the station asked for them."""
        if not self.index_enabled:
            return None
        offset = self._offset if self._offset is not None else np.zeros(4, dtype=np.int64)
        latched = _wrap_i32(np.where([(self._index_valid >> i) & 1 for i in range(4)], self._latched_raw - offset, 0))
        return Frame(self._next_seq(), self.board_time_us(self.t_s), Index(latched, self._index_valid))

    def sample(self, t_s: float) -> Frame:
        """A counts frame for the rotor angles at simulated time t_s."""
        self.t_s = t_s
        angles = self._angles(t_s)
        self._latch_index(angles)
        raw = quantise(angles, self.ppr)
        if self._offset is None:
            self._offset = raw.copy()  # counters start at zero at boot
        flags = 0
        if self.config_changed:
            flags |= Flag.CONFIG_CHANGED
            self.config_changed = False
        counts = _wrap_i32(raw - self._offset)
        return Frame(self._next_seq(), self.board_time_us(t_s), Counts(counts, flags))

    def step(self) -> Frame:
        return self.sample(self.t_s + self.period_s)

    def sample_many(self, times_s: np.ndarray) -> list[Frame]:
        """Counts frames at several increasing times at once, for a source with ``angles_at_many``
        (the same frames ``sample`` would give, to rounding)."""
        if self._imperfect is None:
            angles = self.source.angles_at_many(times_s)  # type: ignore[attr-defined]
        else:
            latched = np.array([self._imperfect.latch_time(float(t)) for t in times_s])
            angles = self._imperfect.measured(self.source.angles_at_many(latched), self.ppr)  # type: ignore[attr-defined]
        raw = np.floor(angles / TWO_PI * counts_per_rev(self.ppr)).astype(np.int64)
        if self._offset is None:
            self._offset = raw[0].copy()
        wrapped = ((raw - self._offset + (1 << 31)) % (1 << 32)) - (1 << 31)
        frames = []
        for t_s, counts, a in zip(np.asarray(times_s, dtype=float), wrapped.tolist(), angles, strict=True):
            self._latch_index(np.asarray(a))
            flags = 0
            if self.config_changed:
                flags |= Flag.CONFIG_CHANGED
                self.config_changed = False
            frames.append(Frame(self._next_seq(), self.board_time_us(float(t_s)), Counts(tuple(counts), flags)))
        self.t_s = float(times_s[-1])
        return frames

    def handle(self, frame: Frame) -> Frame | None:
        """Answer a station command like tombo_board_handle_command."""
        body = frame.body
        t_us = self.board_time_us(self.t_s)
        match body:
            case SetRate(rate_hz=r):
                if not RATE_MIN_HZ <= r <= RATE_MAX_HZ:
                    return Frame(self._next_seq(), t_us, Status(StatusCode.NACK, 0x10, 6))
                if r > MAX_RATE_AT_921600_BAUD:  # the firmware's tombo_max_rate_hz(921600)
                    return Frame(self._next_seq(), t_us, Status(StatusCode.NACK, 0x10, 8))
                self.config_changed = self.config_changed or r != self.rate_hz
                self.rate_hz = r
                return Frame(self._next_seq(), t_us, Status(StatusCode.ACK, 0x10, 0))
            case SetPpr(ppr=p):
                if p not in AMT10E3_PPR:
                    return Frame(self._next_seq(), t_us, Status(StatusCode.NACK, 0x11, 6))
                if p != self.ppr:
                    self.config_changed = True
                    # Keep the count continuous at the new resolution.
                    angles = self.source.angles_at(self.t_s)
                    self._offset = quantise(angles, p) - np.round(
                        (quantise(angles, self.ppr) - (self._offset if self._offset is not None else 0)) * p / self.ppr
                    ).astype(np.int64)
                self.ppr = p
                return Frame(self._next_seq(), t_us, Status(StatusCode.ACK, 0x11, 0))
            case Ping(token=tok):
                return Frame(self._next_seq(), t_us, Status(StatusCode.PONG, 0x12, tok))
            case HelloRequest():
                return self.hello()
            case IndexEnable(on=on):
                if on > 1:
                    return Frame(self._next_seq(), t_us, Status(StatusCode.NACK, 0x14, 6))
                if on and not self.index_wired:
                    return Frame(self._next_seq(), t_us, Status(StatusCode.NACK, 0x14, 5))
                self.index_enabled = bool(on)
                return Frame(self._next_seq(), t_us, Status(StatusCode.ACK, 0x14, 0))
        return Frame(self._next_seq(), t_us, Status(StatusCode.NACK, int(frame.type), 5))


# --- faults --------------------------------------------------------------------------


@dataclass
class FaultPlan:
    drop_prob: float = 0.0
    corrupt_prob: float = 0.0
    stall_at_s: float | None = None
    stall_s: float = 0.0
    disconnect_at_s: float | None = None
    disconnect_s: float = 1.0
    seed: int = 1


@dataclass
class BoardStats:
    frames_generated: int = 0
    frames_written: int = 0
    frames_dropped_fault: int = 0
    frames_corrupted: int = 0
    frames_dropped_tx_full: int = 0
    frames_dropped_unplugged: int = 0
    frames_stalled: int = 0
    disconnects: int = 0
    commands_rx: int = 0
    last_seq: int = -1  # seq of the last frame written, so a reader can count what never arrived

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


# --- ports -----------------------------------------------------------------------------


class PtyPort:
    """The board's end of a pty; the service opens ``path`` (or the stable ``link``)."""

    def __init__(self, link: str | Path | None = None) -> None:
        self.link = Path(link) if link else None
        self.master: int | None = None
        self.slave: int | None = None
        self.slave_path = ""

    @property
    def path(self) -> str:
        return str(self.link) if self.link else self.slave_path

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self.slave = master, slave
        self.slave_path = os.ttyname(slave)
        if self.link:
            self.link.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.link.with_name(self.link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.slave_path)
            tmp.replace(self.link)

    @property
    def connected(self) -> bool:
        return self.master is not None

    def write(self, data: bytes) -> bool:
        if self.master is None:
            return False
        try:
            n = os.write(self.master, data)
        except BlockingIOError:
            return False
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EAGAIN):
                return False
            raise
        if n < len(data):
            # Partial write on a full buffer: finish it so no frame is cut in half.
            rest = data[n:]
            deadline = time.monotonic() + 0.05
            while rest and time.monotonic() < deadline:
                try:
                    rest = rest[os.write(self.master, rest) :]
                except BlockingIOError:
                    time.sleep(0.0002)
        return True

    def read(self) -> bytes:
        if self.master is None:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def unplug(self) -> None:
        """Like pulling the USB cable: the device goes away, readers get an I/O error."""
        for fd in (self.master, self.slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = None
        if self.link:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()

    def close(self) -> None:
        self.unplug()


class TcpPort:
    """A TCP server that streams to one client at a time (``socket://HOST:PORT``)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.host = host
        self.requested_port = port
        self.server: socket.socket | None = None
        self.client: socket.socket | None = None
        self.port = port

    @property
    def path(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def open(self) -> None:
        srv = socket.create_server((self.host, self.requested_port or self.port), reuse_port=False)
        srv.setblocking(False)
        self.server = srv
        self.port = srv.getsockname()[1]

    @property
    def connected(self) -> bool:
        return self.server is not None

    def _accept(self) -> None:
        if self.server is None or self.client is not None:
            return
        try:
            conn, _ = self.server.accept()
        except BlockingIOError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = conn

    def write(self, data: bytes) -> bool:
        self._accept()
        if self.client is None:
            return False
        try:
            self.client.sendall(data)
        except (BlockingIOError, BrokenPipeError, ConnectionResetError):
            self._drop_client()
            return False
        return True

    def read(self) -> bytes:
        if self.client is None:
            return b""
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            self._drop_client()
            return b""
        if not data:
            self._drop_client()
        return data

    def _drop_client(self) -> None:
        if self.client is not None:
            with contextlib.suppress(OSError):
                self.client.close()
        self.client = None

    def unplug(self) -> None:
        self._drop_client()
        if self.server is not None:
            with contextlib.suppress(OSError):
                self.server.close()
        self.server = None

    def close(self) -> None:
        self.unplug()


Port = PtyPort | TcpPort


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
        self._decoder = FrameDecoder()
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

    def _send(self, frame: Frame) -> None:
        wire = encode_frame(frame)
        if self.faults.corrupt_prob and self._rng.random() < self.faults.corrupt_prob:
            buf = bytearray(wire)
            i = self._rng.randrange(len(buf))
            buf[i] ^= 1 << self._rng.randrange(8)
            wire = bytes(buf)
            self.stats.frames_corrupted += 1
        if self.port.write(wire):
            self.stats.frames_written += 1
            self.stats.last_seq = frame.seq
        else:
            self.stats.frames_dropped_tx_full += 1

    def _poll_commands(self) -> None:
        data = self.port.read()
        if not data:
            return
        for cmd in self._decoder.feed(data):
            self.stats.commands_rx += 1
            reply = self.sim.handle(cmd)
            if reply is not None:
                self._send(reply)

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

    def __init__(  # type: ignore[no-untyped-def]
        self, flight, port: Port, rate_hz: int = 1000, ppr: int = 2048, seed: int = 0, index_wired: bool = True
    ) -> None:
        self.flight = flight
        self.port = port
        self.sim = BoardSim(self, rate_hz=rate_hz, ppr=ppr, seed=seed, index_wired=index_wired)
        self.stats = BoardStats()
        self._decoder = FrameDecoder()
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
        if self.port.write(encode_frame(frame)):
            self.stats.frames_written += 1
            self.stats.last_seq = frame.seq
        else:
            self.stats.frames_dropped_tx_full += 1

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
        data = self.port.read()
        for cmd in self._decoder.feed(data) if data else []:
            reply = self.sim.handle(cmd)
            if reply is not None:
                self._send(reply)
