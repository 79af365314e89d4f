"""The SQLite store on a real file: WAL, migrations, events, reactions, obstacles, incidents, durability."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

from groundstation.core.detector import CollisionEvent
from groundstation.io.store import MIGRATIONS, Store


def event(t: float, prop: int) -> CollisionEvent:
    return CollisionEvent(t_s=t, propeller=prop, ratio=0.86, rpm=(4600.0, 4600.0, 3975.0, 4600.0))


def test_store_is_wal_and_migrated(tmp_path: Path) -> None:
    s = Store(tmp_path / "gs.sqlite")
    assert s.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert s.schema_version == len(MIGRATIONS)
    s.close()
    again = Store(tmp_path / "gs.sqlite")  # re-opening does not re-run migrations
    assert again.schema_version == len(MIGRATIONS)


def test_events_reactions_obstacles_and_incidents_round_trip(tmp_path: Path) -> None:
    s = Store(tmp_path / "gs.sqlite")
    f = s.start_flight("20261214-1", "tombo1", raw_log="runs/x/frames.tomboraw", config={"d": 0.5})
    e = s.add_event(f, event(3.39, 3), position_enu=[0.0, 0.014, 1.093], speeds=[[4600, 4600, 4600, 4600]])
    s.add_reaction(f, e, "hover", [[-0.5, -0.486, 1.093]], hold=False, reason="recover")
    s.add_obstacle(f, 3.39, 3, [0.16, 0.18, 1.093], 1.0, 1)
    s.add_link_incident(f, "mavlink", "silence", "no heartbeat for 2.1 s")
    got = s.events(f)
    assert got[0]["propeller"] == 3 and got[0]["position"] == [0.0, 0.014, 1.093]
    assert s.reactions(f)[0]["waypoints"] == [[-0.5, -0.486, 1.093]]
    assert s.link_incidents(f)[0]["kind"] == "silence"
    for k in range(5):
        s.add_event(f, event(4.0 + k, 1))
    page = s.events(f, since_id=2, limit=2)
    assert [ev["id"] for ev in page] == [3, 4]


def test_an_event_is_on_disk_even_if_the_process_dies_right_after(tmp_path: Path) -> None:
    db = tmp_path / "gs.sqlite"
    code = f"""
import os
from groundstation.io.store import Store
from groundstation.core.detector import CollisionEvent
s = Store({str(db)!r})
f = s.start_flight("crash", "tombo1")
s.add_event(f, CollisionEvent(t_s=1.0, propeller=2, ratio=0.8, rpm=(1.0, 1.0, 1.0, 1.0)))
os._exit(9)  # no close, no flush: like a kill -9
"""
    subprocess.run([sys.executable, "-c", code], check=False)
    rows = sqlite3.connect(db).execute("SELECT propeller FROM events").fetchall()
    assert rows == [(2,)]
