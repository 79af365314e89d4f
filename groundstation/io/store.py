"""SQLite store (WAL): flights, collision events with the speeds around them, reactions, the collision
map and link incidents, plus the path of each flight's raw frame log.

Events are written (and committed) before anything is published, so what the service reported is on
disk even if it dies the next instant. Schema changes are numbered migrations applied at open.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path
from typing import Any

from groundstation.core.detector import CollisionEvent

MIGRATIONS: list[str] = [
    """
    CREATE TABLE flights (
        id INTEGER PRIMARY KEY,
        flight_id TEXT UNIQUE NOT NULL,
        vehicle_id TEXT NOT NULL,
        started_s REAL NOT NULL,
        ended_s REAL,
        raw_log TEXT,
        config_json TEXT
    );
    CREATE TABLE events (
        id INTEGER PRIMARY KEY,
        flight INTEGER NOT NULL REFERENCES flights(id),
        t_s REAL NOT NULL,
        wall_s REAL NOT NULL,
        propeller INTEGER NOT NULL,
        ratio REAL NOT NULL,
        detector TEXT NOT NULL,
        confidence REAL NOT NULL,
        position_json TEXT,
        event_json TEXT NOT NULL,
        speeds_json TEXT
    );
    CREATE TABLE reactions (
        id INTEGER PRIMARY KEY,
        flight INTEGER NOT NULL REFERENCES flights(id),
        event INTEGER REFERENCES events(id),
        wall_s REAL NOT NULL,
        kind TEXT NOT NULL,
        waypoints_json TEXT NOT NULL,
        hold INTEGER NOT NULL,
        reason TEXT
    );
    CREATE TABLE obstacles (
        id INTEGER PRIMARY KEY,
        flight INTEGER NOT NULL REFERENCES flights(id),
        t_s REAL NOT NULL,
        propeller INTEGER NOT NULL,
        x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
        confidence REAL NOT NULL,
        hits INTEGER NOT NULL
    );
    CREATE TABLE link_incidents (
        id INTEGER PRIMARY KEY,
        flight INTEGER NOT NULL REFERENCES flights(id),
        wall_s REAL NOT NULL,
        link TEXT NOT NULL,
        kind TEXT NOT NULL,
        detail TEXT
    );
    CREATE INDEX events_flight ON events(flight, t_s);
    """,
    # 2: each detection's stage times on its way to the autopilot (ms after the frame was read)
    """
    ALTER TABLE events ADD COLUMN stages_json TEXT;
    """,
]


def _row_id(cur: sqlite3.Cursor) -> int:
    """The id of the row an INSERT just wrote (sqlite3 types it Optional: None only after other statements)."""
    if cur.lastrowid is None:
        raise RuntimeError("an INSERT that wrote no row")
    return int(cur.lastrowid)


class Store:
    def __init__(self, path: str | Path, busy_timeout_s: float = 5.0) -> None:
        """``busy_timeout_s``: how long a write waits for another connection's lock before it fails (the
        flight service's store is written on the event loop: it waits a few ms, then keeps the row)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=busy_timeout_s)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.execute("PRAGMA foreign_keys=ON")
        self._migrate()

    def _migrate(self) -> None:
        version = self.db.execute("PRAGMA user_version").fetchone()[0]
        for n, sql in enumerate(MIGRATIONS[version:], start=version + 1):
            self.db.executescript("BEGIN;" + sql + f"PRAGMA user_version = {n}; COMMIT;")

    @property
    def schema_version(self) -> int:
        return int(self.db.execute("PRAGMA user_version").fetchone()[0])

    def close(self) -> None:
        self.db.close()

    def start_flight(self, flight_id: str, vehicle_id: str, raw_log: str | None = None, config: Any = None) -> int:
        cur = self.db.execute(
            "INSERT INTO flights (flight_id, vehicle_id, started_s, raw_log, config_json) VALUES (?, ?, ?, ?, ?)",
            (flight_id, vehicle_id, time.time(), raw_log, json.dumps(config, default=str) if config else None),
        )
        return _row_id(cur)

    def unfinished_flight(self, vehicle_id: str) -> tuple[int, str] | None:
        """The vehicle's newest flight that was never ended: its service stopped without closing it
        (kill -9, a crash, power lost)."""
        row = self.db.execute(
            "SELECT id, flight_id FROM flights WHERE vehicle_id = ? AND ended_s IS NULL ORDER BY id DESC LIMIT 1",
            (vehicle_id,),
        ).fetchone()
        return None if row is None else (int(row[0]), str(row[1]))

    def open_flight(
        self, flight_id: str, vehicle_id: str, raw_log: str | None = None, config: Any = None
    ) -> tuple[int, str, bool]:
        """(row, flight id, resumed): the vehicle's unfinished flight in this store if there is one, so a
        service restarted after a crash goes on recording the same flight; else a new one."""
        unfinished = self.unfinished_flight(vehicle_id)
        if unfinished is not None:
            return unfinished[0], unfinished[1], True
        return self.start_flight(flight_id, vehicle_id, raw_log, config), flight_id, False

    def end_flight(self, flight: int) -> None:
        self.db.execute("UPDATE flights SET ended_s = ? WHERE id = ?", (time.time(), flight))

    def add_event(
        self,
        flight: int,
        event: CollisionEvent,
        position_enu: list[float] | None = None,
        speeds: list[list[float]] | None = None,
        stages_ms: dict[str, float | None] | None = None,
        wall_s: float | None = None,
    ) -> int:
        """``wall_s``: when it happened (default now; a row written late keeps its own time)."""
        cur = self.db.execute(
            "INSERT INTO events (flight, t_s, wall_s, propeller, ratio, detector, confidence, position_json,"
            " event_json, speeds_json, stages_json) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                flight,
                event.t_s,
                time.time() if wall_s is None else wall_s,
                event.propeller,
                event.ratio,
                event.detector,
                event.confidence,
                json.dumps(position_enu) if position_enu is not None else None,
                json.dumps(event.as_dict()),
                json.dumps(speeds) if speeds is not None else None,
                json.dumps(stages_ms) if stages_ms is not None else None,
            ),
        )
        return _row_id(cur)

    def event_stages(self, event_id: int) -> dict[str, float | None] | None:
        """Ms after the frame was read: decoded, detected, planned, handed (the setpoint to the transport)."""
        row = self.db.execute("SELECT stages_json FROM events WHERE id = ?", (event_id,)).fetchone()
        return json.loads(row[0]) if row and row[0] else None

    def set_event_speeds(self, event_id: int, speeds: list[list[float]]) -> None:
        """The speeds around a detection, once the ones after it have arrived ([t_s, rpm1..rpm4] rows)."""
        self.db.execute("UPDATE events SET speeds_json = ? WHERE id = ?", (json.dumps(speeds), event_id))

    def event_speeds(self, event_id: int) -> list[list[float]] | None:
        row = self.db.execute("SELECT speeds_json FROM events WHERE id = ?", (event_id,)).fetchone()
        return json.loads(row[0]) if row and row[0] else None

    def add_reaction(
        self,
        flight: int,
        event_id: int | None,
        kind: str,
        waypoints: list[list[float]],
        hold: bool,
        reason: str,
        wall_s: float | None = None,
    ) -> int:
        cur = self.db.execute(
            "INSERT INTO reactions (flight, event, wall_s, kind, waypoints_json, hold, reason)"
            " VALUES (?, ?, ?, ?, ?, ?, ?)",
            (
                flight,
                event_id,
                time.time() if wall_s is None else wall_s,
                kind,
                json.dumps(waypoints),
                int(hold),
                reason,
            ),
        )
        return _row_id(cur)

    def add_obstacle(
        self, flight: int, t_s: float, propeller: int, xyz: list[float], confidence: float, hits: int
    ) -> None:
        self.db.execute(
            "INSERT INTO obstacles (flight, t_s, propeller, x, y, z, confidence, hits) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (flight, t_s, propeller, *xyz, confidence, hits),
        )

    def add_link_incident(self, flight: int, link: str, kind: str, detail: str, wall_s: float | None = None) -> None:
        self.db.execute(
            "INSERT INTO link_incidents (flight, wall_s, link, kind, detail) VALUES (?, ?, ?, ?, ?)",
            (flight, time.time() if wall_s is None else wall_s, link, kind, detail),
        )

    def events(self, flight: int | None = None, since_id: int = 0, limit: int = 100) -> list[dict[str, Any]]:
        q = "SELECT id, flight, t_s, propeller, ratio, detector, confidence, position_json FROM events WHERE id > ?"
        args: list[Any] = [since_id]
        if flight is not None:
            q += " AND flight = ?"
            args.append(flight)
        q += " ORDER BY id LIMIT ?"
        args.append(limit)
        rows = self.db.execute(q, args).fetchall()
        keys = ("id", "flight", "t_s", "propeller", "ratio", "detector", "confidence", "position")
        return [dict(zip(keys, (*r[:7], json.loads(r[7]) if r[7] else None), strict=True)) for r in rows]

    def reactions(self, flight: int) -> list[dict[str, Any]]:
        rows = self.db.execute(
            "SELECT id, event, kind, waypoints_json, hold, reason FROM reactions WHERE flight = ? ORDER BY id",
            (flight,),
        ).fetchall()
        return [
            {"id": r[0], "event": r[1], "kind": r[2], "waypoints": json.loads(r[3]), "hold": bool(r[4]), "reason": r[5]}
            for r in rows
        ]

    def link_incidents(self, flight: int) -> list[dict[str, Any]]:
        rows = self.db.execute(
            "SELECT link, kind, detail FROM link_incidents WHERE flight = ? ORDER BY id", (flight,)
        ).fetchall()
        return [{"link": r[0], "kind": r[1], "detail": r[2]} for r in rows]
