"""The one match window, matcher and repeat-contact rule: every score (sim summary, benches) uses these."""

from __future__ import annotations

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
