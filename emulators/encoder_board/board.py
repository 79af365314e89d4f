"""The board itself, pure: angles sampled on its own clock into wrapping int32 counts, with the encoders'
imperfections, framed as the firmware frames them, and the station's commands answered."""

from __future__ import annotations

import math
import random
from dataclasses import asdict, dataclass

import numpy as np

from emulators.encoder_board.angles import TWO_PI, AngleSource, quantise
from groundstation.core.protocol import (
    AMT10E3_PPR,
    HELLO_FLAG_INDEX,
    HELLO_FLAG_X4,
    RATE_MAX_HZ,
    RATE_MIN_HZ,
    Counts,
    Flag,
    Frame,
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
)

#: What a 921600 baud UART carries of 30-byte frames (firmware core: tombo_max_rate_hz) [Hz].
MAX_RATE_AT_921600_BAUD = 921600 // (10 * 30)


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

    def _many(self, times_s: np.ndarray) -> np.ndarray:
        many = getattr(self.source, "angles_at_many", None)
        if many is None:
            raise TypeError(f"{type(self.source).__name__} has no angles_at_many: sample one time at a time")
        return np.asarray(many(times_s))

    def sample_many(self, times_s: np.ndarray) -> list[Frame]:
        """Counts frames at several increasing times at once, for a source with ``angles_at_many``
        (the same frames ``sample`` would give, to rounding)."""
        if self._imperfect is None:
            angles = self._many(times_s)
        else:
            latched = np.array([self._imperfect.latch_time(float(t)) for t in times_s])
            angles = self._imperfect.measured(self._many(latched), self.ppr)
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
