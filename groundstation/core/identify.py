"""The vehicle's motors and command link identified from the station's own data: how the rotors' speeds
follow the autopilot's motor commands (the exponent of the steady map, the motors' lag) and how late
the commands arrive, for the detector's command model (``command_model.CommandModel``).

The model is the detector's: a command ``u`` asks for a steady speed ``~ u^exponent``; the rotor follows
it through a first-order lag ``tau_s``; a command received at ``t_rx`` was sent at ``t_rx - delay_s``.
It is fitted where the detector uses it, on relative speed changes over a short horizon (20 ms): the
level of the speed (battery sag, the propellers' thrust wander) drops out, what a manoeuvre does to
each rotor stays. For each candidate lag the commands' log is passed through the lag once, for each
candidate delay it is read that much later, and the exponent is the least-squares slope of the
measured log-speed changes on the predicted ones; the pair that explains most wins. Strikes are
kept out by the caller (``exclude``), and so are rotors at their ESC's floor or ceiling.

Hovering alone excites too little to tell lag from delay (its R^2 stays near 0 on the emulated S5):
the fit needs manoeuvres, a takeoff, steps, turns; ``MotorFit.converged`` says whether it has them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: The search grid: link delays 0..120 ms, motor lags 10..400 ms (log-spaced).
DELAYS_S = tuple(float(d) for d in np.arange(0.0, 0.1201, 0.0025))
TAUS_S = tuple(float(t) for t in np.geomspace(0.01, 0.4, 25))
#: A fit counts once it explains this share of the speed changes over this many samples (chosen: hover
#: alone stays below 0.1, flights with manoeuvres give 0.5-0.9 on the emulated vehicles).
MIN_R2 = 0.4
MIN_SAMPLES = 400
#: A motor's steady speed goes about as the square root of its command (thrust ~ speed^2, ~ linear in the
#: command); a fitted exponent outside this range is a spurious fit (speeds that follow something else,
#: e.g. a bench profile ramping while the vehicle takes off), not a motor (chosen).
EXPONENT_RANGE = (0.25, 1.0)
#: Rotors below this speed (taking off, landing) and commands outside these bounds (ESC at a limit) are
#: left out: their speed does not follow the map.
MIN_RPM = 1500.0
COMMAND_RANGE_PCT = (5.0, 95.0)
#: Only changes below this (relative, over the horizon) are fitted: a bigger one, a hard manoeuvre's,
#: may run into the ESC's current limit, where the rotor follows slower than its lag (chosen).
SMALL_SIGNAL = 0.03


@dataclass(frozen=True, slots=True)
class MotorFit:
    """The identified command model, with how well it explains the data."""

    delay_s: float  # how much older a command is than its receipt (link, PX4's send cycle)
    tau_s: float  # the motors' first-order lag
    exponent: float  # steady speed ~ command^exponent
    r2: float  # share of the variance of the speed changes the fit explains
    samples: int  # speed changes used (times rotors)

    @property
    def converged(self) -> bool:
        lo, hi = EXPONENT_RANGE
        return self.r2 >= MIN_R2 and self.samples >= MIN_SAMPLES and lo <= self.exponent <= hi

    def as_dict(self) -> dict[str, float | int | bool]:
        return {
            "delay_ms": round(self.delay_s * 1e3, 1),
            "tau_ms": round(self.tau_s * 1e3, 1),
            "exponent": round(self.exponent, 3),
            "r2": round(self.r2, 3),
            "samples": self.samples,
            "converged": self.converged,
        }


def _lagged_at_knots(t_cmd: np.ndarray, x: np.ndarray, tau_s: float) -> np.ndarray:
    """The lag's state at each command's time, just before it applies (the previous command held since)."""
    y = np.empty_like(x)
    y[0] = x[0]
    decay = np.exp(-np.diff(t_cmd) / tau_s)
    for k in range(1, len(t_cmd)):
        y[k] = x[k - 1] + (y[k - 1] - x[k - 1]) * decay[k - 1]
    return y


def _lagged(t_cmd: np.ndarray, x: np.ndarray, y: np.ndarray, tau_s: float, t: np.ndarray) -> np.ndarray:
    k = np.clip(np.searchsorted(t_cmd, t, side="right") - 1, 0, len(t_cmd) - 1)
    a = np.exp(-np.maximum(t - t_cmd[k], 0.0) / tau_s)[:, None]
    return x[k] + (y[k] - x[k]) * a


def fit_motor(
    t_s: Sequence[float] | np.ndarray,
    rpm: Sequence[Sequence[float]] | np.ndarray,
    t_rx_s: Sequence[float] | np.ndarray,
    command_pct: Sequence[Sequence[float]] | np.ndarray,
    *,
    horizon_s: float = 0.02,
    step_s: float = 0.005,
    exclude: Sequence[tuple[float, float]] = (),
    delays_s: Sequence[float] = DELAYS_S,
    taus_s: Sequence[float] = TAUS_S,
) -> MotorFit | None:
    """Fit the command model to speeds (``t_s``, ``rpm``: n x 4, one clock) and the commands as received
    (``t_rx_s`` ascending on the same clock, ``command_pct``: m x 4), every ``step_s``, leaving out the
    spans in ``exclude`` (start, end: strikes and their recovery). None when there is too little data."""
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(rpm, dtype=float)
    tc = np.asarray(t_rx_s, dtype=float)
    u = np.asarray(command_pct, dtype=float)
    if len(t) < 2 or len(tc) < 2 or w.ndim != 2 or u.ndim != 2:
        return None
    grid = np.arange(t[0] + horizon_s, t[-1], step_s)
    keep = np.ones(len(grid), dtype=bool)
    for lo, hi in exclude:
        keep &= (grid < lo) | (grid > hi)
    grid = grid[keep & (grid - horizon_s >= tc[0])]
    if len(grid) < 2:
        return None
    now = np.stack([np.interp(grid, t, w[:, i]) for i in range(w.shape[1])], axis=1)
    then = np.stack([np.interp(grid - horizon_s, t, w[:, i]) for i in range(w.shape[1])], axis=1)
    lo_pct, hi_pct = COMMAND_RANGE_PCT
    k = np.clip(np.searchsorted(tc, grid, side="right") - 1, 0, len(tc) - 1)
    usable = (now > MIN_RPM) & (then > MIN_RPM) & (u[k] > lo_pct) & (u[k] < hi_pct)
    measured = np.log(np.maximum(now, 1.0)) - np.log(np.maximum(then, 1.0))
    usable &= np.abs(measured) < SMALL_SIGNAL  # a large change may meet the ESC's current limit
    if usable.sum() < 2:
        return None
    measured = np.where(usable, measured, 0.0)
    log_u = np.log(np.clip(u, lo_pct, 100.0))

    def search(taus: Sequence[float], delays: Sequence[float]) -> tuple[float, float, float, float] | None:
        best: tuple[float, float, float, float] | None = None  # (sse, delay, tau, exponent)
        for tau in taus:
            y = _lagged_at_knots(tc, log_u, tau)
            for delay in delays:
                z = _lagged(tc, log_u, y, tau, grid + delay) - _lagged(tc, log_u, y, tau, grid + delay - horizon_s)
                z = np.where(usable, z, 0.0)
                zz = float((z * z).sum())
                if zz <= 0.0:
                    continue
                e = float((z * measured).sum()) / zz
                sse = total - e * e * zz
                if best is None or sse < best[0]:
                    best = (sse, delay, tau, e)
        return best

    total = float((measured * measured).sum())
    coarse = search(taus_s, delays_s)
    if coarse is None or total <= 0.0:
        return None
    # ... then finer about the best pair: 0.5 ms and 3 % steps across the coarse grid's spacing.
    _, d0, tau0, _ = coarse
    taus = [tau0 * f for f in np.arange(0.88, 1.121, 0.03)]
    lowest = min(delays_s)  # a grid of delays only (a link) stays non-negative; one of offsets (alignment) not
    fine = search(taus, [d for d in np.arange(d0 - 2.5e-3, d0 + 2.51e-3, 5e-4) if d >= min(lowest, 0.0)])
    sse, delay, tau, e = min(coarse, fine or coarse)
    return MotorFit(float(delay), float(tau), e, 1.0 - sse / total, int(usable.sum()))


class _Ring:
    """A fixed-size ring of (time, four values) rows in numpy arrays: a row in costs no allocation, a copy
    out is one slice, so the hot path can feed it and the loop can hand it to a worker at once."""

    def __init__(self, capacity: int, width: int = 4) -> None:
        self.t = np.zeros(capacity)
        self.v = np.zeros((capacity, width))
        self.n = 0  # rows ever added
        self.capacity = capacity

    def add(self, t_s: float, values: Sequence[float]) -> None:
        k = self.n % self.capacity
        self.t[k] = t_s
        self.v[k] = values
        self.n += 1

    @property
    def last_t(self) -> float:
        return float(self.t[(self.n - 1) % self.capacity]) if self.n else -np.inf

    def rows(self) -> tuple[np.ndarray, np.ndarray]:
        """Oldest first."""
        if self.n <= self.capacity:
            return self.t[: self.n].copy(), self.v[: self.n].copy()
        k = self.n % self.capacity
        return np.concatenate([self.t[k:], self.t[:k]]), np.concatenate([self.v[k:], self.v[:k]])

    def clear(self) -> None:
        self.n = 0


class MotorData:
    """The last ``window_s`` of fast speeds (one sample per ``step_s``) and of the commands as received,
    kept by the detector as they come, for ``fit_motor`` off the hot path (``snapshot``); spans around
    detections are kept out of the fit (``exclude``)."""

    #: commands kept: ``window_s`` at up to 200 Hz
    COMMAND_RATE_HZ = 200.0

    def __init__(self, window_s: float = 30.0, step_s: float = 0.005) -> None:
        self.window_s, self.step_s = window_s, step_s
        self._speeds = _Ring(int(window_s / step_s) + 1)
        self._commands = _Ring(int(window_s * self.COMMAND_RATE_HZ) + 1)
        self._excluded: list[tuple[float, float]] = []
        self.commands_added = 0

    def add_speeds(self, t_s: float, rpm: Sequence[float]) -> None:
        last = self._speeds.last_t
        if t_s - last < self.step_s - 1e-9:
            if t_s < last:  # the board restarted its clock: what came before is another flight
                self.clear()
            else:
                return
        self._speeds.add(t_s, rpm)

    def add_commands(self, t_rx_s: float, command_pct: Sequence[float]) -> None:
        if t_rx_s <= self._commands.last_t:
            return  # reordered by the link: the detector keeps the newest too
        self._commands.add(t_rx_s, command_pct)
        self.commands_added += 1

    def recent_commands(self, seconds: float) -> tuple[np.ndarray, np.ndarray]:
        """The commands received in the last ``seconds`` before the newest, oldest first."""
        tc, u = self._commands.rows()
        keep = tc >= (tc[-1] - seconds if len(tc) else 0.0)
        return tc[keep], u[keep]

    def exclude(self, start_s: float, end_s: float) -> None:
        self._excluded = [e for e in self._excluded if e[1] > end_s - 2.0 * self.window_s] + [(start_s, end_s)]

    def clear(self) -> None:
        self._speeds.clear()
        self._commands.clear()
        self._excluded = []

    def snapshot(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[tuple[float, float]]] | None:
        """(t_s, rpm, t_rx_s, command_pct, exclude) as ``fit_motor`` takes them; None without both."""
        if self._speeds.n < 2 or self._commands.n < 2:
            return None
        t, w = self._speeds.rows()
        tc, u = self._commands.rows()
        return t, w, tc, u, list(self._excluded)


def fit_snapshot(
    snapshot: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[tuple[float, float]]],
) -> MotorFit | None:
    """``fit_motor`` on a ``MotorData.snapshot`` (one picklable call for a worker process)."""
    t, w, tc, u, exclude = snapshot
    return fit_motor(t, w, tc, u, exclude=exclude)


#: How far the refinement of ``align_commands`` looks either side of the spin-up's offset [s].
ALIGN_SEARCH_S = 0.3


def align_commands(
    t_s: np.ndarray, rpm: np.ndarray, t_cmd_s: np.ndarray, command_pct: np.ndarray
) -> tuple[float, MotorFit | None]:
    """The offset that puts commands logged on another clock (PX4's boot time in its ULog) onto the
    speeds' clock: first where the rotors spin up against where the commands leave zero, then the delay
    ``fit_motor`` finds within ``ALIGN_SEARCH_S`` of it. (offset, the fit on the aligned data); a log in
    which the rotors never spin up, or the commands never start, is a ValueError."""
    spinning = np.nonzero(np.mean(rpm, axis=1) > MIN_RPM)[0]
    started = np.nonzero(np.max(command_pct, axis=1) > 0.0)[0]
    if not len(spinning) or not len(started):
        raise ValueError("the rotors never spin up, or the logged commands never leave zero: nothing to align on")
    coarse = float(t_s[spinning[0]] - t_cmd_s[started[0]])
    delays = tuple(float(d) for d in np.arange(-ALIGN_SEARCH_S, ALIGN_SEARCH_S + 1e-9, 0.0025))
    fit = fit_motor(t_s, rpm, t_cmd_s + coarse, command_pct, delays_s=delays)
    if fit is None:
        return coarse, None
    # The fit reads a command ``delay`` after it is stamped: its moment on the speeds' clock is that much later.
    return coarse - fit.delay_s, MotorFit(0.0, fit.tau_s, fit.exponent, fit.r2, fit.samples)


class SpeedLog:
    """A detector that only keeps the fast speeds the pipeline hands ``ours`` (its speed window): what a
    replay aligns a PX4 log's commands against."""

    name = "speeds"

    def __init__(self, speed_window_s: float) -> None:
        self.speed_window_s = speed_window_s
        self.t_s: list[float] = []
        self.rpm: list[tuple[float, ...]] = []

    def update(self, t_s: float, rpm: Sequence[float]) -> None:
        self.t_s.append(t_s)
        self.rpm.append(tuple(rpm))

    def config(self) -> dict[str, float]:
        return {}

    def reconfigure(self, **values: float) -> None:
        pass

    def reset(self) -> None:
        pass

    def forget_samples(self) -> None:
        pass
