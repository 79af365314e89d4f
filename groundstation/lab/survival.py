"""Censored statistics for recovery times: Kaplan-Meier survival, its median with a confidence interval,
and the restricted mean.

Why: a trial that has not recovered when its record ends has a recovery time longer than the record, not
no recovery time. Dropping it (as a plain mean of the recovered does) biases every mean low, and most for
the configurations that recover worst. Here such a trial is right-censored at the record length: it
counts as "not yet recovered" for as long as it was watched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054


@dataclass(frozen=True)
class Survival:
    """The Kaplan-Meier estimate of P(not yet recovered at t) from ``n`` trials, ``events`` of which
    recovered inside their record; the others are censored."""

    n: int
    events: int
    times_s: tuple[float, ...]  # distinct event times, increasing
    surviving: tuple[float, ...]  # S(t) just after each
    #: Greenwood's sum over the event times up to each, sum d / (n (n - d)), for the confidence band
    greenwood: tuple[float, ...]
    horizon_s: float  # the longest record: S is known up to here

    @property
    def censored(self) -> int:
        return self.n - self.events

    def at(self, t_s: float) -> float:
        s = 1.0
        for t, v in zip(self.times_s, self.surviving, strict=True):
            if t > t_s:
                break
            s = v
        return s

    def median_s(self) -> float | None:
        """The first time S falls to 1/2 or below; None if it never does inside the records."""
        return next((t for t, s in zip(self.times_s, self.surviving, strict=True) if s <= 0.5), None)

    def median_ci95(self) -> tuple[float | None, float | None]:
        """Brookmeyer-Crowley style: the times at which the pointwise 95 % band (log-log, Greenwood)
        crosses 1/2. An end is None when the band does not cross inside the records (the upper end then
        lies beyond the longest record)."""
        lower = upper = None
        for t, s, g in zip(self.times_s, self.surviving, self.greenwood, strict=True):
            lo, hi = _band(s, g)
            if lower is None and lo <= 0.5:
                lower = t
            if upper is None and hi <= 0.5:
                upper = t
        return lower, upper

    def restricted_mean_s(self, horizon_s: float | None = None) -> float:
        """The area under S from 0 to the horizon: the mean recovery time with every censored trial
        counted as the record it had (a lower bound only when trials are censored). Equal to the plain
        mean when every trial recovered inside the horizon."""
        end = self.horizon_s if horizon_s is None else horizon_s
        area, last_t, last_s = 0.0, 0.0, 1.0
        for t, s in zip(self.times_s, self.surviving, strict=True):
            if t >= end:
                break
            area += last_s * (t - last_t)
            last_t, last_s = t, s
        return area + last_s * (end - last_t)


def _band(s: float, greenwood: float) -> tuple[float, float]:
    if s <= 0.0:
        return 0.0, 0.0
    if s >= 1.0 or greenwood <= 0.0:
        return s, s
    log_s = math.log(s)
    se = math.sqrt(greenwood) / abs(log_s)
    centre = math.log(-log_s)
    return math.exp(-math.exp(centre + Z95 * se)), math.exp(-math.exp(centre - Z95 * se))


def kaplan_meier(recovered_s: list[float | None], horizon_s: float) -> Survival:
    """``recovered_s``: each trial's recovery time, or None for a trial still out of the band when its
    record (``horizon_s`` long) ended."""
    events = sorted(t for t in recovered_s if t is not None)
    n_at_risk = len(recovered_s)
    times, surv, green = [], [], []
    s, g = 1.0, 0.0
    k = 0
    while k < len(events):
        t = events[k]
        d = 1
        while k + d < len(events) and events[k + d] == t:
            d += 1
        s *= 1.0 - d / n_at_risk
        g += d / (n_at_risk * (n_at_risk - d)) if n_at_risk > d else 0.0
        times.append(t)
        surv.append(s)
        green.append(g)
        n_at_risk -= d
        k += d
    return Survival(len(recovered_s), len(events), tuple(times), tuple(surv), tuple(green), horizon_s)
