"""Where the board's rotor angles come from: the source protocol, the flight emulator's rotors as a trace, and
the AMT10E3's quantisation."""

from __future__ import annotations

import bisect
import math
from typing import Protocol

import numpy as np

from groundstation.core.protocol import (
    NUM_ROTORS,
    counts_per_rev,
)

TWO_PI = 2.0 * math.pi


class AngleSource(Protocol):
    """Rotor angles in radians at board time t_s; called with increasing t_s."""

    def angles_at(self, t_s: float) -> np.ndarray: ...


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

    def add(self, vehicle) -> None:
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

    def __init__(self, flight, before_step=None) -> None:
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


def quantise(angle_rad: np.ndarray, ppr: int) -> np.ndarray:
    """AMT10E3 in x4 decoding: whole counts, 4*PPR per revolution."""
    return np.floor(angle_rad / TWO_PI * counts_per_rev(ppr)).astype(np.int64)
