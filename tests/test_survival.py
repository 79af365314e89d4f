"""Censored recovery statistics: the Kaplan-Meier estimate, its median interval and the restricted mean."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from groundstation.lab.survival import kaplan_meier


def test_a_hand_worked_example_with_two_censored_trials() -> None:
    # 6 trials: recovered at 1, 2, 2, 3 s; two still out when their 5 s records ended.
    s = kaplan_meier([1.0, 2.0, 2.0, 3.0, None, None], horizon_s=5.0)
    assert (s.n, s.events, s.censored) == (6, 4, 2)
    assert s.times_s == (1.0, 2.0, 3.0)
    assert [round(v, 6) for v in s.surviving] == [round(5 / 6, 6), 0.5, round(1 / 3, 6)]
    assert s.median_s() == 2.0
    # area: 1 * 1 + 5/6 * 1 + 1/2 * 1 + 1/3 * 2 = 3.0 (the dropped-trials mean would say 2.0)
    assert math.isclose(s.restricted_mean_s(), 3.0)
    assert s.at(0.5) == 1.0 and s.at(2.5) == 0.5


def test_a_median_never_reached_inside_the_records_is_none() -> None:
    s = kaplan_meier([1.0, None, None], horizon_s=11.0)
    assert s.median_s() is None
    _, hi = s.median_ci95()
    assert hi is None  # the interval's upper end lies beyond the records


@given(st.lists(st.floats(min_value=0.0, max_value=10.0, allow_nan=False), min_size=1, max_size=60))
def test_without_censoring_the_restricted_mean_is_the_plain_mean(times: list[float]) -> None:
    s = kaplan_meier(list(times), horizon_s=10.5)
    assert math.isclose(s.restricted_mean_s(), sum(times) / len(times), rel_tol=1e-9, abs_tol=1e-9)


@given(
    st.lists(st.one_of(st.none(), st.floats(min_value=0.0, max_value=10.0, allow_nan=False)), min_size=2, max_size=60)
)
def test_censoring_never_lowers_the_mean_below_the_recovered_ones(times: list[float | None]) -> None:
    s = kaplan_meier(times, horizon_s=11.0)
    recovered = [t for t in times if t is not None]
    assert all(0.0 <= v <= 1.0 for v in s.surviving)
    assert list(s.surviving) == sorted(s.surviving, reverse=True)
    if recovered:
        assert s.restricted_mean_s() >= sum(recovered) / len(recovered) - 1e-9
    med, (lo, hi) = s.median_s(), s.median_ci95()
    if med is not None and lo is not None:
        assert lo <= med
    if med is not None and hi is not None:
        assert med <= hi
