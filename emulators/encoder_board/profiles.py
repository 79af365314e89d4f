"""Scripted rpm profiles (hover, collision, the seed's hover, arming) and the rotor angles they give, for an
encoder board without a flight emulator behind it."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from emulators.encoder_board.angles import TWO_PI
from groundstation.core.frames import SPIN
from groundstation.core.protocol import (
    NUM_ROTORS,
)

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
