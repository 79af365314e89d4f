"""Obstacle bearing from the blade angle at impact: where the obstacle is around a struck rotor's hub, not
only which rotor was struck (the seed's first item of future work, section 6.3).

Why it can work: an encoder with an index channel gives each blade's absolute angle at every count (the
board latches the count at the index pulse), and a Tombo wing slows the moment it meets the obstacle, so
the wing's angle when the rotor starts to slow points from the hub at the obstacle. Two wings make two
candidates 180 degrees apart; which half-disc an obstacle outside the airframe can reach, and where the
vehicle is going, tell them apart.

The onset is found between frames: before it the counts follow the pre-impact speed; after it they fall
behind by a deficit D(t) that grows as the hub slows. The frames around the onset are fitted with the
deficit a half-sine force pulse leaves (eq. 4.8's Maxwell contact is about one): it starts as a cube of
the time since the contact, while the pulse acts, and grows linearly once the hub has slowed; its start
is the onset, at any frame rate, though frames longer than the pulse see only its linear part.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi
#: The rate must fall this far below the pre-impact rate for a frame interval to hold the onset.
ONSET_DROP = 0.02
#: A deficit smaller than this many counts is count noise, not the impact.
MIN_DEFICIT_COUNTS = 6.0
#: The baseline intervals' rates must agree within this fraction (a rotor turning steadily).
BASELINE_SPREAD = 0.05
#: Frame intervals before the onset that set the pre-impact rate.
BASELINE_INTERVALS = 4
#: An obstacle's blade stops the hub hard: by the last frame fitted the rate is this far below the
#: pre-impact rate (a quarter, in the emulated pass flights' strikes). A rotor its controller slowed -- the
#: other rotors rebalancing after a strike, which a detector may flag -- falls 2-3 %: no bearing for that.
MIN_IMPACT_DROP = 0.08


@dataclass(frozen=True)
class CountSample:
    """One rotor's cumulative encoder count at board time ``t_s`` (as a COUNTS frame carries it), with the
    count latched at the last index pulse before it."""

    t_s: float
    count: int
    index_count: int


@dataclass(frozen=True)
class Onset:
    t_s: float
    count: float  # the cumulative count at the onset (fractional: interpolated)
    rate_cps: float  # pre-impact rate, counts per second
    #: the fitted pulse: its length [s], and the fit's rms residual over the largest deficit fitted
    pulse_s: float = math.nan
    misfit: float = math.nan
    #: how far the rate fell below the pre-impact rate by the last frame fitted (a fraction)
    drop: float = math.nan


@dataclass(frozen=True)
class BearingEstimate:
    """From the hub, in the propeller's plane, as an angle in the rotor's spin sense from the blade angle
    the index marks (add the rotor's mounting angle for the body frame)."""

    bearing_rad: float
    sigma_rad: float
    wing: int  # 0: the wing the index marks, 1: the other
    candidates: tuple[float, float]
    onset: Onset
    ambiguous: bool  # the prior could not tell the two wings apart


def find_onset(samples: Sequence[CountSample]) -> Onset | None:
    """The first moment the counts fall behind the pre-impact rate. ``samples`` start before the impact
    (at least ``BASELINE_INTERVALS`` intervals of steady rotation) and run past it."""
    if len(samples) < BASELINE_INTERVALS + 5:
        return None
    rates = [(b.count - a.count) / (b.t_s - a.t_s) for a, b in itertools.pairwise(samples) if b.t_s > a.t_s]
    if len(rates) != len(samples) - 1:
        return None  # time did not advance: not a stream to read
    if not all(math.isfinite(r) for r in rates):
        return None  # times a hair apart (a damaged stream's): rates beyond any rotor's
    base = sorted(rates[:BASELINE_INTERVALS])[BASELINE_INTERVALS // 2]
    if base <= 0.0 or any(abs(r - base) > BASELINE_SPREAD * base for r in rates[:BASELINE_INTERVALS]):
        return None  # not a steadily turning rotor before it: no onset to time
    if any(abs(r) > base * 2.0 for r in rates):
        # A struck hub may bounce back for a moment, but never faster than it turned, nor run far ahead:
        # a damaged stream, not an impact.
        return None
    k = next((j for j in range(BASELINE_INTERVALS + 2, len(rates)) if rates[j] < base * (1.0 - ONSET_DROP)), None)
    if k is None:
        return None
    # The intervals before the first one past the threshold may already hold the onset (the deficit
    # starts as a cube: too small to cross it at first): the reference is two frames before that one.
    ref = samples[max(0, k - 2)]

    def deficit(s: CountSample) -> float:
        return base * (s.t_s - ref.t_s) - (s.count - ref.count)

    # Every frame from the reference on until four have fallen clearly behind: the small deficits near
    # the onset are what pins it, so they are fitted too.
    fit: list[CountSample] = []
    clear = 0
    for s in samples[samples.index(ref) + 1 :]:
        fit.append(s)
        clear += deficit(s) >= MIN_DEFICIT_COUNTS
        if clear == 4:
            break
    first_clear = next((s.t_s for s in fit if deficit(s) >= MIN_DEFICIT_COUNTS), None)
    if first_clear is None:
        return None
    deficits = [deficit(s) for s in fit]
    t_on, pulse_s, res = _pulse_origin([s.t_s for s in fit], deficits, ref.t_s, first_clear)
    t_on = min(first_clear, max(ref.t_s, t_on))
    misfit = math.sqrt(res / len(fit)) / max(max(deficits), 1e-9)
    a, b = fit[-2] if len(fit) >= 2 else ref, fit[-1]
    drop = 1.0 - (b.count - a.count) / (b.t_s - a.t_s) / base
    return Onset(t_on, ref.count + base * (t_on - ref.t_s), base, pulse_s, misfit, drop)


def _pulse_deficit(s: float | np.ndarray) -> np.ndarray:
    """The count deficit after a half-sine force pulse of unit length that leaves the hub one unit of speed
    slower, at ``s`` pulse lengths after it began: the speed deficit rises as (1 - cos pi s) / 2 while the
    pulse acts (eq. 4.8's Maxwell pulse is about a half sine) and then holds. Elementwise."""
    s = np.asarray(s, dtype=float)
    return np.where(s <= 0.0, 0.0, np.where(s >= 1.0, s - 0.5, 0.5 * (s - np.sin(np.pi * s) / np.pi)))


#: The pulse lengths the fit tries [s]: from a hard obstacle's to a soft foam's.
PULSE_GRID_S = tuple(0.0004 * 1.25**j for j in range(16))


def _pulse_origin(t: list[float], d: list[float], t_min: float, t_max: float) -> tuple[float, float, float]:
    """When the pulse began: the (start, length) whose deficit curve, scaled by least squares, fits the
    deficits ``d`` at ``t`` best (the start between ``t_min`` and ``t_max``); with that length and the
    fit's sum of squared residuals. The whole grid at once (numpy): it runs on the frame path, a few
    frames after a detection, and a loop over it took 17 ms -- 17 frames at 1 kHz held up behind it."""
    steps = 120
    lengths = np.asarray(PULSE_GRID_S)[:, None, None]
    starts = (t_min + (t_max - t_min) * np.arange(steps + 1) / steps)[None, :, None]
    x = np.asarray(t, dtype=float)[None, None, :]
    y = np.asarray(d, dtype=float)[None, None, :]
    # A stream of nonsense counts (a corrupted board's) can overflow the sums: those candidates end at an
    # infinite residual below, and the fit picks among the others (or none fits).
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        g = _pulse_deficit((x - starts) / lengths) * lengths
        gg = (g * g).sum(axis=2)
        gy = (g * y).sum(axis=2)
        scale = np.where(gg > 0.0, gy / gg, 0.0)
        res = ((scale[:, :, None] * g - y) ** 2).sum(axis=2)
    res = np.where((gg > 0.0) & (scale > 0.0), res, np.inf)
    k = int(np.argmin(res))  # the first of equal minima, in (length, start) order, as a loop would keep
    i, j = divmod(k, steps + 1)
    if not np.isfinite(res[i, j]):
        return t_min + 0.5 * (t_max - t_min), math.nan, math.inf
    return float(starts[0, j, 0]), float(PULSE_GRID_S[i]), float(res[i, j])


def blade_angle_rad(count: float, index_count: int, counts_per_rev: int, index_angle_rad: float = 0.0) -> float:
    """The angle of the wing the index marks, at a cumulative ``count``: the counts since the index pulse."""
    return (index_angle_rad + TWO_PI * (count - index_count) / counts_per_rev) % TWO_PI


def estimate_bearing(
    samples: Sequence[CountSample],
    counts_per_rev: int,
    prior_rad: Sequence[float] = (),
    index_angle_rad: float = 0.0,
) -> BearingEstimate | None:
    """The obstacle's bearing from the hub. ``prior_rad``: directions (in the same frame) an obstacle is
    likely to lie in -- the arm's outward direction (an obstacle outside the airframe meets the outer
    half-disc first), the direction of travel -- which pick one of the two wings."""
    onset = find_onset(samples)
    if onset is None or not onset.drop >= MIN_IMPACT_DROP:
        return None
    before = [s for s in samples if s.t_s <= onset.t_s]
    index_count = (before[-1] if before else samples[0]).index_count
    wing0 = blade_angle_rad(onset.count, index_count, counts_per_rev, index_angle_rad)
    candidates = (wing0, (wing0 + math.pi) % TWO_PI)
    scores = [sum(math.cos(c - p) for p in prior_rad) for c in candidates]
    wing = 0 if scores[0] >= scores[1] else 1
    margin = abs(scores[0] - scores[1]) / max(1, len(prior_rad))
    # Timing of the onset: at the pre-impact speed, an error of a fraction of the frame interval. The
    # interval before the onset bounds it; the fit usually lands within a tenth of it.
    interval = before[-1].t_s - before[-2].t_s if len(before) >= 2 else 0.0
    sigma = min(math.pi / 2.0, 0.1 * onset.rate_cps * interval * TWO_PI / counts_per_rev + math.radians(5.0))
    return BearingEstimate(
        bearing_rad=candidates[wing],
        sigma_rad=sigma,
        wing=wing,
        candidates=candidates,
        onset=onset,
        ambiguous=margin < 0.2,
    )


def angle_error_rad(a: float, b: float) -> float:
    return abs((a - b + math.pi) % TWO_PI - math.pi)
