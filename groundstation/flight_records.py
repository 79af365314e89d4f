"""What a flight leaves behind, written after the command that answered it: each detection with its stage times
and the speeds around it, each reaction and the obstacle it planned round, stored (``Recorder``) and published;
the recent speed windows; the detected -> handed latency histogram."""

from __future__ import annotations

import asyncio
import logging
import math
from collections import deque
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import Any

import numpy as np

from groundstation.core.detector import CollisionEvent
from groundstation.core.mission import Output
from groundstation.core.pipeline import FrameResult, ObstacleBearing
from groundstation.core.reactions import Plan
from groundstation.io.bus import BusLike
from groundstation.recorder import Recorder, Ref
from groundstation.service import StageStamps

log = logging.getLogger("tombo.flight")

#: How long after a detection the stored speed window reaches (section 4.3.2.2's sequences span ~0.2 s).
SPEEDS_AFTER_S = 0.5
#: Detection -> setpoint-handed latencies kept for the histogram on the bus and in /status.
LATENCY_WINDOW = 1000


@dataclass
class ReactionRecord:
    event: CollisionEvent
    x_c: list[float]
    plan: Plan
    mode: str
    stages_ms: dict[str, float | None]


class FlightRecords:
    """The flight's records, fed by the flight service after each hand-over (never before it)."""

    def __init__(self, records: Recorder, bus: BusLike, own: Callable[[Coroutine[Any, Any, None]], None]) -> None:
        """``own`` starts a task the flight service keeps and awaits on stop (the speed window stored later)."""
        self.records = records
        self.bus = bus
        self._start_owned = own
        self.reactions: list[ReactionRecord] = []
        self.latencies_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        #: 20 ms window speeds [t_s, rpm x4] of the last second, for the stored window around a detection
        self.recent_speeds: deque[tuple[float, ...]] = deque(maxlen=50)
        self._latency: dict[str, Any] = {"n": 0}

    def speeds(self, result: FrameResult) -> None:
        sp = result.speed
        if sp is not None and sp.block_rpm is not None and sp.block_t_s is not None:
            self.recent_speeds.append((round(sp.block_t_s, 4), *(round(v, 1) for v in sp.block_rpm)))

    def bearing(self, bearing: ObstacleBearing, x_now: list[float], out: Output) -> None:
        """After its setpoint left: the located obstacle and the detour planned from it (``out``, with where the
        vehicle was), stored and published."""
        for notice in out.notices:
            log.info("%s", notice)
        if out.reaction is None:
            return
        mode, plan = out.reaction
        event = next(
            (r.event for r in reversed(self.reactions)
             if r.event.t_s == bearing.detected_t_s and r.event.propeller == bearing.propeller),
            None,
        )  # fmt: skip
        if event is not None:
            self.reactions.append(ReactionRecord(event, x_now, plan, mode, {}))
        extra = {"obstacle_sigma_m": None if plan.obstacle is None else plan.obstacle.sigma_m}
        self.store_and_publish(None, mode, plan, bearing.detected_t_s, bearing.propeller, x_now, extra)
        log.info(
            "obstacle of propeller %d located from its bearing at %s (+-%.3f m): detour via %s",
            bearing.propeller,
            None if plan.obstacle is None else np.round(plan.obstacle.position, 3).tolist(),
            math.nan if plan.obstacle is None or plan.obstacle.sigma_m is None else plan.obstacle.sigma_m,
            [np.round(w, 3).tolist() for w in plan.waypoints],
        )

    def store_and_publish(
        self,
        event_id: Ref | None,
        mode: str,
        plan: Plan,
        t_s: float,
        propeller: int,
        x_c: list[float] | None,
        extra: dict[str, Any],
    ) -> None:
        """A reaction into the store (with the obstacle it planned round) and onto reaction/setpoint."""
        wps = [[float(v) for v in w] for w in plan.waypoints]
        self.records.add_reaction(event_id, mode, wps, plan.hold, plan.reason)
        obstacle = None if plan.obstacle is None else [float(v) for v in plan.obstacle.position]
        if plan.obstacle is not None:
            ob = plan.obstacle
            self.records.add_obstacle(ob.t_s, ob.propeller, [float(v) for v in ob.position], ob.confidence, ob.hits)
        self.bus.publish(
            "reaction/setpoint",
            {
                "kind": mode,
                "waypoints": wps,
                "hold": plan.hold,
                "reason": plan.reason,
                "t_s": t_s,
                "propeller": propeller,
                "x_c": x_c,
                "obstacle": obstacle,
                **extra,
            },
        )

    def detection(
        self, event: CollisionEvent, x_c: list[float] | None, out: Output, stamps: StageStamps | None
    ) -> None:
        """After the setpoint left: store the event with its stage times, the reaction, the map; publish."""
        stages = stamps.as_ms() if stamps is not None else {}
        before = [list(row) for row in self.recent_speeds]
        event_id = self.records.add_event(event, x_c, before, stages)
        self._start_owned(self._complete_speeds_later(event_id, event.t_s, before))
        handed, detected = stages.get("handed"), stages.get("detected")
        if handed is not None and detected is not None:
            self.latencies_ms.append(handed - detected)
        self._latency = self._summarise_latency()
        for notice in out.notices:
            log.warning("%s", notice)
        if out.reaction is None:
            self._publish_latency()
            return
        mode, plan = out.reaction
        self.store_and_publish(event_id, mode, plan, event.t_s, event.propeller, x_c, {"stages_ms": stages})
        self.reactions.append(ReactionRecord(event, x_c or [], plan, mode, stages))
        self._publish_latency()
        log.info(
            "collision on propeller %d at %s: %s via %s (detected -> handed %.3f ms)",
            event.propeller,
            np.round(x_c or [0, 0, 0], 3).tolist(),
            mode,
            [np.round(w, 3).tolist() for w in plan.waypoints],
            (stages.get("handed") or math.nan) - (stages.get("detected") or 0.0),
        )

    def latency_summary(self) -> dict[str, Any]:
        """Detected -> handed over the last LATENCY_WINDOW detections (computed once per detection: the
        REST status and the bus read it often)."""
        return self._latency

    def _summarise_latency(self) -> dict[str, Any]:
        lat = np.asarray(self.latencies_ms, dtype=float)
        if lat.size == 0:
            return {"n": 0}
        edges = [0.0, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, math.inf]
        counts, _ = np.histogram(lat, bins=edges)
        return {
            "n": int(lat.size),
            "p50_ms": round(float(np.percentile(lat, 50)), 4),
            "p99_ms": round(float(np.percentile(lat, 99)), 4),
            "max_ms": round(float(lat.max()), 4),
            "histogram": {"edges_ms": edges[:-1], "counts": [int(c) for c in counts]},
        }

    def _publish_latency(self) -> None:
        self.bus.publish("detector/latency", {"stage": "detected->handed", **self.latency_summary()})

    async def _complete_speeds_later(self, event_id: Ref, t_s: float, before: list[list[float]]) -> None:
        """Store the window once the board's clock has passed SPEEDS_AFTER_S after the detection (it can
        lag the wall clock); checked every 0.1 s for 3 s, then stored with what there is."""
        for _ in range(30):
            after = [r for r in self.recent_speeds if r[0] > t_s]
            if after and after[-1][0] >= t_s + SPEEDS_AFTER_S:
                break
            await asyncio.sleep(0.1)
        last = before[-1][0] if before else -math.inf
        after_rows = [list(r) for r in self.recent_speeds if r[0] > max(t_s, last)]
        self.records.set_event_speeds(event_id, before + after_rows)
