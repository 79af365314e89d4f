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

    def update(self, t_us: int, counts: Sequence[int]) -> SpeedUpdate:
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
        now = (self._t_us, self._counts)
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
