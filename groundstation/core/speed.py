"""Rotor speeds from cumulative encoder counts and board timestamps.

Counts and board time both wrap (int32, uint32), so every difference is taken
modulo its width. Two estimates come out of the same samples:

* ``rpm``: sliding, over the last ``window_s`` of samples, updated every frame
  (what a live display and the improved detector want);
* ``block_rpm``: non-overlapping windows of ``window_s``, one per window, which
  is exactly what the seed's ESP32 computed at 50 Hz with 20 ms windows, and
  what Algorithm 4.1 expects between two consecutive samples.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from groundstation.core.protocol import DEFAULT_PPR, counts_per_rev

U32 = 1 << 32
NUM_ROTORS = 4
#: Faster than any rotor here turns (the AMT10 is specified to 15 000 rpm, the seed's rotors reach ~8000):
#: a count step implying more is a corrupt frame, not a speed.
MAX_PLAUSIBLE_RPM = 30000.0
#: Board time may advance by at most this many speed windows, or MAX_GAP_S if longer, between two frames
#: (a short window at a slow frame rate spans less than one frame period); after a longer silence (a
#: stall, an unplug, a corrupt timestamp) the estimator starts afresh rather than average across it.
MAX_GAP_WINDOWS = 2.0
MAX_GAP_S = 0.1
_HALF = 1 << 31
_MASK = U32 - 1


def wrap_delta(now: int, before: int, bits: int = 32) -> int:
    """Signed difference now - before of two counters that wrap at 2**bits."""
    span = 1 << bits
    half = span >> 1
    return ((now - before + half) % span) - half


@dataclass(frozen=True, slots=True)
class SpeedUpdate:
    """What one frame adds: the board time, the sliding speed, and a block speed when a window closed."""

    t_s: float
    rpm: tuple[float, ...] | None
    block_rpm: tuple[float, ...] | None
    block_t_s: float | None = None
    #: the estimator started afresh at this frame (the first, or after a gap, a reversal, a corrupt step)
    restarted: bool = False


class SpeedEstimator:
    """Counts + timestamps -> rpm per rotor; pure, one instance per board stream."""

    def __init__(self, counts_per_revolution: int = counts_per_rev(DEFAULT_PPR), window_s: float = 0.02) -> None:
        if counts_per_revolution <= 0:
            raise ValueError("counts_per_revolution must be positive")
        if not 0.0005 <= window_s <= 2.0:
            raise ValueError(f"window_s={window_s} outside 0.5 ms .. 2 s")
        self.counts_per_revolution = counts_per_revolution
        self.window_us = round(window_s * 1e6)
        self._max_gap_us = max(MAX_GAP_WINDOWS * self.window_us, MAX_GAP_S * 1e6)
        self._history: deque[tuple[int, tuple[int, ...]]] = deque()
        self._t_us: int | None = None  # unwrapped board time of the last sample
        self._raw_t: int = 0
        self._counts: tuple[int, ...] = ()
        self._raw_counts: tuple[int, ...] = ()
        self._block_start: tuple[int, tuple[int, ...]] | None = None
        #: restarts: board time gaps longer than MAX_GAP_WINDOWS windows, time going backwards, and count
        #: steps faster than MAX_PLAUSIBLE_RPM; no speed is computed across any of them
        self.gaps = 0
        self.time_reversals = 0
        self.implausible = 0

    @property
    def window_s(self) -> float:
        return self.window_us / 1e6

    @property
    def last_t_s(self) -> float | None:
        """Board time of the newest sample (unwrapped), None before the first."""
        return None if self._t_us is None else self._t_us / 1e6

    def reset(self) -> None:
        """Forget all samples (after a board reset or a reconnect)."""
        self._history.clear()
        self._t_us = None
        self._block_start = None

    def set_counts_per_revolution(self, counts_per_revolution: int) -> None:
        if counts_per_revolution != self.counts_per_revolution:
            self.counts_per_revolution = counts_per_revolution
            self.reset()

    def update(self, t_us: int, counts: Sequence[int], correction: Sequence[float] | None = None) -> SpeedUpdate:
        """``correction``: counts to take off this sample's (a ``PeriodicErrorModel``'s error), if any."""
        if self._t_us is None:
            return self._start(t_us, counts)
        dt = wrap_delta(t_us, self._raw_t)
        if dt <= 0:
            # Board time went backwards or stood still: the board rebooted or a frame repeated.
            self.time_reversals += 1
            return self._start(t_us, counts)
        if dt > self._max_gap_us:
            self.gaps += 1
            return self._start(t_us, counts)
        prev = self._raw_counts
        limit = MAX_PLAUSIBLE_RPM * self.counts_per_revolution * dt / 60e6
        if any(abs(((c - p + _HALF) & _MASK) - _HALF) > limit for c, p in zip(counts, prev, strict=True)):
            self.implausible += 1
            return self._start(t_us, counts)
        self._t_us += dt
        self._raw_t = t_us
        prev_raw = self._raw_counts
        acc = self._counts
        # Unrolled for the four rotors: this runs for every frame (1 kHz and more).
        c0, c1, c2, c3 = counts
        self._counts = (
            acc[0] + ((c0 - prev_raw[0] + _HALF) & _MASK) - _HALF,
            acc[1] + ((c1 - prev_raw[1] + _HALF) & _MASK) - _HALF,
            acc[2] + ((c2 - prev_raw[2] + _HALF) & _MASK) - _HALF,
            acc[3] + ((c3 - prev_raw[3] + _HALF) & _MASK) - _HALF,
        )
        self._raw_counts = (c0, c1, c2, c3)
        if correction is None:
            now = (self._t_us, self._counts)
        else:
            k = self._counts
            now = (self._t_us, (k[0] - correction[0], k[1] - correction[1], k[2] - correction[2], k[3] - correction[3]))  # type: ignore[assignment]  # fractional
        self._history.append(now)

        # Sliding window: base the estimate on the newest sample that is a window old
        # (half a frame of slack, so 50 Hz frames with a 20 ms window use the previous frame).
        oldest_base = self._t_us - self.window_us + dt // 2
        while len(self._history) > 2 and self._history[1][0] <= oldest_base:
            self._history.popleft()
        rpm = self._rpm(self._history[0], now)

        block_rpm = None
        block_t = None
        assert self._block_start is not None
        if self._t_us - self._block_start[0] + dt // 2 >= self.window_us:
            block_rpm = self._rpm(self._block_start, now)
            block_t = self._t_us / 1e6
            self._block_start = now
        return SpeedUpdate(t_s=self._t_us / 1e6, rpm=rpm, block_rpm=block_rpm, block_t_s=block_t)

    def _start(self, t_us: int, counts: Sequence[int]) -> SpeedUpdate:
        """(Re)start from this sample: no speed until the next one (``SpeedUpdate.restarted``)."""
        self._history.clear()
        self._t_us = t_us
        self._raw_t = t_us
        self._counts = tuple(counts)
        self._raw_counts = tuple(counts)
        self._history.append((t_us, self._counts))
        self._block_start = (t_us, self._counts)
        return SpeedUpdate(t_s=t_us / 1e6, rpm=None, block_rpm=None, restarted=True)

    def _rpm(self, old: tuple[int, tuple[int, ...]], new: tuple[int, tuple[int, ...]]) -> tuple[float, ...]:
        dt_us = new[0] - old[0]
        if dt_us <= 0:
            return tuple(0.0 for _ in new[1])
        scale = 60e6 / (self.counts_per_revolution * dt_us)
        n, o = new[1], old[1]
        return (abs(n[0] - o[0]) * scale, abs(n[1] - o[1]) * scale, abs(n[2] - o[2]) * scale, abs(n[3] - o[3]) * scale)


class PeriodicErrorModel:
    """Learns each rotor's once- and twice-per-revolution count error and takes it out of fast speeds.

    An encoder disc off its shaft's axis (the AMT10's 0.25 deg accuracy), a bent or unbalanced blade and the
    disc's vibration add an error that repeats with the shaft angle: at 1 kHz frames and a 2 ms window it
    moves a rotor's speed by up to ~1 %, a third of what ``ours`` fires on. The shaft angle is known to a
    constant from the count itself (count mod counts per revolution), so the error is a function
    e(phi) = a1 sin phi + b1 cos phi + a2 sin 2phi + b2 cos 2phi per rotor, learned in flight by least
    squares with forgetting: each sample's count against the straight line through the samples a quarter
    revolution before and after it (a line cancels the speed, leaves the periodic error and a little of the
    acceleration, which averages out). Frames slower than 8 per revolution (the seed's 50 Hz) are left alone:
    their windows span most of a revolution, where the error mostly cancels anyway."""

    LEARN_EVERY = 4  # frames between two learning steps (per rotor)
    FORGET = 0.999  # per learning step: ~1000 steps of memory (4 s at 1 kHz)
    MIN_STEPS = 200  # learning steps before corrections are applied
    SOLVE_EVERY = 32  # learning steps between two solutions of the normal equations
    KEEP = 64  # frames of history: a quarter revolution must fit in half of it

    def __init__(self, counts_per_revolution: int) -> None:
        self.counts_per_revolution = counts_per_revolution
        self.reset()

    def reset(self) -> None:
        """Forget everything learned (the board rebooted: its counts, and so the phases, start anew)."""
        self._t: deque[float] = deque(maxlen=self.KEEP)
        self._c: deque[tuple[int, ...]] = deque(maxlen=self.KEEP)
        self._g: deque[tuple[tuple[float, float, float, float], ...]] = deque(maxlen=self.KEEP)
        self._a = [[[0.0] * 4 for _ in range(4)] for _ in range(4)]  # per rotor: 4x4 normal matrix
        self._b = [[0.0] * 4 for _ in range(4)]
        self._steps = [0] * 4
        self.theta: list[tuple[float, float, float, float] | None] = [None] * 4
        self._frames = 0

    def forget_history(self) -> None:
        """A gap in the stream: no line is drawn across it; what was learned stays (the phases do)."""
        self._t.clear()
        self._c.clear()
        self._g.clear()

    def _harmonics(self, count: int) -> tuple[float, float, float, float]:
        phi = 2.0 * math.pi * (count % self.counts_per_revolution) / self.counts_per_revolution
        s, c = math.sin(phi), math.cos(phi)
        return (s, c, 2.0 * s * c, c * c - s * s)

    def observe(self, t_s: float, counts: Sequence[int]) -> tuple[tuple[float, float, float, float], ...]:
        """Take a frame's (unwrapped) counts; returns their harmonics for ``error``."""
        g = tuple(self._harmonics(c) for c in counts)
        self._t.append(t_s)
        self._c.append(tuple(counts))
        self._g.append(g)
        self._frames += 1
        if self._frames % self.LEARN_EVERY == 0:
            for i in range(len(counts)):
                self._learn(i)
        return g

    def _learn(self, i: int) -> None:
        n = len(self._c)
        if n < 8:
            return
        per_frame = abs(self._c[-1][i] - self._c[-2][i])
        if per_frame <= 0 or per_frame * 8 > self.counts_per_revolution:
            return  # stopped, or fewer than 8 frames a revolution
        m = round(self.counts_per_revolution / 4 / per_frame)
        if m < 1 or 2 * m >= n:
            return  # too slow to span a quarter revolution in the history kept
        k1, k2, k3 = n - 1 - 2 * m, n - 1 - m, n - 1
        t1, t2, t3 = self._t[k1], self._t[k2], self._t[k3]
        if t3 <= t1:
            return
        w3 = (t2 - t1) / (t3 - t1)
        w1 = 1.0 - w3
        r = self._c[k2][i] - (w1 * self._c[k1][i] + w3 * self._c[k3][i])
        if abs(r) * 8 > self.counts_per_revolution:
            return  # a counter wrap or a corrupt count, not an angle error
        g1, g2, g3 = self._g[k1][i], self._g[k2][i], self._g[k3][i]
        x = [g2[h] - w1 * g1[h] - w3 * g3[h] for h in range(4)]
        a, b, lam = self._a[i], self._b[i], self.FORGET
        for p in range(4):
            b[p] = lam * b[p] + x[p] * r
            row = a[p]
            for q in range(4):
                row[q] = lam * row[q] + x[p] * x[q]
        self._steps[i] += 1
        if self._steps[i] >= self.MIN_STEPS and self._steps[i] % self.SOLVE_EVERY == 0:
            self.theta[i] = _solve4(a, b)

    def error(self, i: int, g: tuple[float, float, float, float]) -> float:
        """Rotor i's learned count error at harmonics ``g`` (0 until learned)."""
        th = self.theta[i]
        if th is None:
            return 0.0
        return th[0] * g[0] + th[1] * g[1] + th[2] * g[2] + th[3] * g[3]


def _solve4(a: list[list[float]], b: list[float]) -> tuple[float, float, float, float] | None:
    """Gaussian elimination with partial pivoting for one 4x4 system (None if singular)."""
    m = [[*row, b[k]] for k, row in enumerate(a)]
    for col in range(4):
        piv = max(range(col, 4), key=lambda r: abs(m[r][col]))
        if abs(m[piv][col]) < 1e-9:
            return None
        m[col], m[piv] = m[piv], m[col]
        for r in range(col + 1, 4):
            f = m[r][col] / m[col][col]
            for c in range(col, 5):
                m[r][c] -= f * m[col][c]
    x = [0.0] * 4
    for r in range(3, -1, -1):
        x[r] = (m[r][4] - sum(m[r][c] * x[c] for c in range(r + 1, 4))) / m[r][r]
    return (x[0], x[1], x[2], x[3])
