"""The one matcher every score goes through: hits, misses, wrong rotors, second rotors, false alarms."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from groundstation.core.detector import CollisionEvent
from groundstation.lab.scoring import MATCH_WINDOW_S, score_detections


def event(t_s: float, propeller: int) -> CollisionEvent:
    return CollisionEvent(t_s=t_s, propeller=propeller, ratio=0.8, rpm=(4400.0,) * 4)


def test_a_detection_on_its_rotor_in_the_window_is_a_hit_with_its_latency() -> None:
    s = score_detections([(10.0, 3)], [event(10.012, 3)])
    assert [(t, p, round(lat, 6)) for t, p, lat in s.matched] == [(10.0, 3, 0.012)]
    assert not s.missed and not s.false_alarms and not s.wrong_rotor and not s.secondary


def test_a_detection_on_the_wrong_rotor_is_a_false_alarm_and_its_impact_is_missed() -> None:
    wrong = event(10.010, 1)
    s = score_detections([(10.0, 3)], [wrong], strikes=[(10.0, 3)])
    assert s.missed == [(10.0, 3)] and s.wrong_rotor == [(10.0, 3, wrong)]
    assert s.false_alarms == [wrong] and not s.matched


def test_a_second_rotor_struck_within_the_collision_is_neither_hit_nor_false_alarm() -> None:
    # The episode counts once, for rotor 3; rotor 1 met the same bar 0.9 s later, inside the episode
    # (strikes closer than 0.5 s apart chain), and its detection matches that strike.
    strikes = [(10.0, 3), (10.3, 3), (10.6, 1), (10.9, 1)]
    late = event(10.92, 1)
    s = score_detections([(10.0, 3)], [event(10.01, 3), late], strikes)
    assert len(s.matched) == 1 and s.secondary == [late] and not s.false_alarms
    # Without the strikes (a record from before they were kept) the same detection is a false alarm.
    assert score_detections([(10.0, 3)], [event(10.01, 3), late]).false_alarms == [late]


def test_a_detection_before_its_impact_or_after_the_window_is_not_a_hit() -> None:
    early, late = event(9.99, 2), event(10.0 + MATCH_WINDOW_S + 0.001, 2)
    s = score_detections([(10.0, 2)], [early, late], strikes=[(10.0, 2)])
    assert s.missed == [(10.0, 2)] and s.false_alarms == [early, late] and not s.wrong_rotor


@given(
    st.lists(st.tuples(st.floats(0.0, 100.0), st.integers(1, 4)), max_size=8),
    st.lists(st.tuples(st.floats(0.0, 100.0), st.integers(1, 4)), max_size=8),
)
def test_every_impact_and_every_detection_is_counted_exactly_once(
    impacts: list[tuple[float, int]], detections: list[tuple[float, int]]
) -> None:
    events = [event(t, p) for t, p in detections]
    s = score_detections(sorted(impacts), events, strikes=sorted(impacts))
    assert len(s.matched) + len(s.missed) == len(impacts)
    assert len(s.matched) + len(s.secondary) + len(s.false_alarms) == len(events)
    assert all(e in s.false_alarms for _, _, e in s.wrong_rotor if e not in s.secondary)
