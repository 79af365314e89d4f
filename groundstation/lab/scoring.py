"""The one match window, matcher and repeat-contact rule: every score (sim summary, benches) uses these."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from groundstation.core.detector import CollisionEvent

#: A detection counts for an impact if it comes this soon after it, on the same propeller.
MATCH_WINDOW_S = 0.15


def match_detections(
    impacts: list[tuple[float, int]], detections: list[CollisionEvent], window_s: float = MATCH_WINDOW_S
) -> tuple[list[tuple[float, int, float]], list[tuple[float, int]], list[CollisionEvent]]:
    """Pair each impact with the first detection on its propeller within ``window_s`` after it."""
    unused = list(detections)
    matched: list[tuple[float, int, float]] = []
    missed: list[tuple[float, int]] = []
    for t, prop in impacts:
        hit = next((e for e in unused if e.propeller == prop and t <= e.t_s <= t + window_s), None)
        if hit is None:
            missed.append((t, prop))
        else:
            unused.remove(hit)
            matched.append((t, prop, hit.t_s - t))
    return matched, missed, unused


@dataclass
class Scored:
    """A flight's detections against its truth: what every score (sim summary, benches) reports."""

    #: (impact time, propeller, latency) of each impact detected on its propeller in the window
    matched: list[tuple[float, int, float]] = field(default_factory=list)
    #: impacts with no detection on their propeller in the window (wrong-rotor ones included)
    missed: list[tuple[float, int]] = field(default_factory=list)
    #: impacts seen in the window only on another rotor: (impact time, propeller, the detection)
    wrong_rotor: list[tuple[float, int, CollisionEvent]] = field(default_factory=list)
    #: detections of a rotor that really was struck just before, inside an episode counted for another
    #: rotor (the next rotor meeting the same obstacle): neither a hit nor a false alarm
    secondary: list[CollisionEvent] = field(default_factory=list)
    #: detections that match no strike of their rotor, the wrong-rotor ones included
    false_alarms: list[CollisionEvent] = field(default_factory=list)


def score_detections(
    impacts: list[tuple[float, int]],
    detections: Sequence[CollisionEvent],
    strikes: Sequence[tuple[float, int]] = (),
    window_s: float = MATCH_WINDOW_S,
) -> Scored:
    """Score ``detections`` against the flight's collisions (``impacts``: one per contact episode, the
    rotor struck first) and every wing strike before the episodes were merged (``strikes``).

    A detection on the wrong rotor is a false alarm and its impact is missed, unless that rotor was
    itself struck just before it (a second rotor meeting the obstacle within the episode): that one is
    ``secondary``. Times are on one clock; ``strikes`` may be empty (old records), then nothing is
    secondary."""
    matched, missed, unused = match_detections(impacts, list(detections), window_s)
    out = Scored(matched=matched, missed=missed)
    for t, prop in missed:
        seen = next((e for e in unused if t <= e.t_s <= t + window_s), None)
        if seen is not None:
            out.wrong_rotor.append((t, prop, seen))
    for e in unused:
        real = any(p == e.propeller and t <= e.t_s <= t + window_s for t, p in strikes)
        (out.secondary if real else out.false_alarms).append(e)
    return out


def repeat_contacts(
    strikes: list[tuple[float, int]], detected_t_s: list[float], merge_s: float = 0.5
) -> list[tuple[float, int]]:
    """Contact episodes with an obstacle that begin after a collision with that obstacle was detected
    (a strike within ``merge_s`` of the previous one on the same obstacle is the same episode: the
    vehicle bouncing off it before it is clear). What the collision map exists to prevent."""
    out: list[tuple[float, int]] = []
    episodes: dict[int, list[list[float]]] = {}  # per obstacle: [start, last strike] of each episode
    for t, k in sorted(strikes):
        eps = episodes.setdefault(k, [])
        if eps and t - eps[-1][1] <= merge_s:
            eps[-1][1] = t
            continue
        if eps and any(eps[0][0] - 0.05 <= d <= t for d in detected_t_s):
            out.append((t, k))
        eps.append([t, t])
    return out
