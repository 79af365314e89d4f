"""The flight's records on their way into the store: written now when the store works, kept in memory
in order when it does not (disk full, read-only, locked), and written when it works again.

The flight service never writes to ``Store`` directly: a store that raises must cost the flight
nothing but a log line (and the configured ``on_store_failure`` action, which the flight service runs),
and must lose nothing the station detected. Rows that refer to an earlier one (a reaction to its event,
the speeds around a detection) carry a ``Ref`` whose id is filled in when that row is written, so the
kept rows keep their links when they are written late.
"""

from __future__ import annotations

import logging
import sqlite3
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from groundstation.core.detector import CollisionEvent
from groundstation.io.store import Store

log = logging.getLogger("tombo.recorder")

#: A failing store is logged at most this often [s], with what is kept and what is lost.
TROUBLE_LOG_S = 5.0
#: Rows kept in memory while the store fails; past this new rows are dropped and counted as lost (a
#: day of collisions is a few thousand rows, each with its speed windows: tens of kB).
MAX_PENDING = 20_000
#: Rows written per flush of the store watch: a store that works again is caught up over a few turns
#: of the event loop, not in one that the reactions would wait behind.
FLUSH_BATCH = 200

#: What a failing store raises that may clear (full, read-only, locked, an I/O error): the row waits.
TEMPORARY = (sqlite3.OperationalError, OSError)
#: What never clears for that row (a constraint, a closed connection, a bad value): logged, dropped.
PERMANENT = (sqlite3.Error, TypeError, ValueError)


@dataclass
class Ref:
    """A row's id once it is in the store (None while it waits in memory)."""

    id: int | None = None


class Recorder:
    """One flight's writes to one store, in order, never raising into the caller."""

    def __init__(self, store: Store, flight: int, on_failure: Callable[[str], None] | None = None) -> None:
        """``on_failure`` is called once each time the store starts failing, with the reason (the flight
        service's ``on_store_failure`` action)."""
        self.store = store
        self.flight = flight
        self.on_failure = on_failure
        self._pending: deque[tuple[str, Callable[[], None]]] = deque()
        self.failing: str | None = None
        self.failed_since_s: float | None = None  # monotonic
        self.failures = 0  # how many times the store started failing
        self.written_late = 0
        self.lost = 0
        self._logged_s = 0.0

    # --- state ------------------------------------------------------------------------------

    @property
    def pending(self) -> int:
        return len(self._pending)

    def pending_events(self) -> int:
        return sum(1 for kind, _ in self._pending if kind == "event")

    def as_dict(self) -> dict[str, Any]:
        return {
            "ok": self.failing is None,
            "failing": self.failing,
            "pending": self.pending,
            "failures": self.failures,
            "written_late": self.written_late,
            "lost": self.lost,
        }

    # --- writes -----------------------------------------------------------------------------

    def add_event(
        self,
        event: CollisionEvent,
        position_enu: list[float] | None,
        speeds: list[list[float]],
        stages_ms: dict[str, float | None],
    ) -> Ref:
        ref = Ref()
        wall = time.time()

        def write() -> None:
            ref.id = self.store.add_event(self.flight, event, position_enu, speeds, stages_ms, wall)

        self._write("event", write)
        return ref

    def set_event_speeds(self, ref: Ref, speeds: list[list[float]]) -> None:
        def write() -> None:
            if ref.id is not None:
                self.store.set_event_speeds(ref.id, speeds)

        self._write("speeds", write)

    def add_reaction(self, ref: Ref | None, kind: str, waypoints: list[list[float]], hold: bool, reason: str) -> None:
        wall = time.time()

        def write() -> None:
            event = None if ref is None else ref.id
            self.store.add_reaction(self.flight, event, kind, waypoints, hold, reason, wall)

        self._write("reaction", write)

    def add_obstacle(self, t_s: float, propeller: int, xyz: list[float], confidence: float, hits: int) -> None:
        self._write("obstacle", lambda: self.store.add_obstacle(self.flight, t_s, propeller, xyz, confidence, hits))

    def add_incident(self, link: str, kind: str, detail: str) -> None:
        wall = time.time()
        self._write("incident", lambda: self.store.add_link_incident(self.flight, link, kind, detail, wall))

    def end_flight(self) -> None:
        self._write("end", lambda: self.store.end_flight(self.flight))

    # --- the queue --------------------------------------------------------------------------

    def _write(self, kind: str, write: Callable[[], None]) -> None:
        if self._pending:  # rows go in in order: behind the ones still waiting (the store watch writes them)
            self._keep(kind, write)
            return
        try:
            write()
        except TEMPORARY as exc:
            self._keep(kind, write)
            self._failed(exc)
        except PERMANENT as exc:
            self._dropped(kind, exc)

    def _dropped(self, kind: str, exc: BaseException) -> None:
        self.lost += 1
        log.error("a %s row could not be stored and never will be (%s: %s): dropped", kind, type(exc).__name__, exc,
                  exc_info=exc)  # fmt: skip

    def _keep(self, kind: str, write: Callable[[], None]) -> None:
        if len(self._pending) >= MAX_PENDING:
            self.lost += 1
            return
        self._pending.append((kind, write))

    def flush(self, batch: int | None = FLUSH_BATCH) -> bool:
        """Write what waits, in order, ``batch`` rows at most (None: all); True when nothing waits any more.
        Called by the flight service's store watch, and once more at the end of the flight."""
        written = 0
        while self._pending and (batch is None or written < batch):
            kind, write = self._pending[0]
            try:
                write()
            except TEMPORARY as exc:
                self._failed(exc)
                return False
            except PERMANENT as exc:
                self._dropped(kind, exc)
            self._pending.popleft()
            written += 1
            self.written_late += 1
        if self._pending:
            return False
        if self.failing is not None:
            down = time.monotonic() - (self.failed_since_s or time.monotonic())
            log.warning(
                "the store works again after %.1f s: %d kept records written (%s)",
                down,
                self.written_late,
                self.store.path,
            )
            self.failing = None
            self.failed_since_s = None
            self.add_incident("store", "restored", f"writable again after {down:.1f} s; kept records written")
        return True

    def _failed(self, exc: BaseException) -> None:
        reason = f"{type(exc).__name__}: {exc}"
        first = self.failing is None
        now = time.monotonic()
        if first:
            self.failures += 1
            self.failed_since_s = now
        self.failing = reason
        if first or now - self._logged_s >= TROUBLE_LOG_S:
            self._logged_s = now
            log.error(
                "the store %s cannot be written (%s): %d records kept in memory (%d detections), %d lost; detection "
                "and reactions go on — free the disk (df -h %s) or fix its permissions",
                self.store.path,
                reason,
                self.pending,
                self.pending_events(),
                self.lost,
                self.store.path.parent,
            )
        if first and self.on_failure is not None:
            self.on_failure(reason)
