"""kill -9 of the service mid-flight, again and again: nothing it reported is lost, the store stays whole,
the raw frame log replays, and the service started next goes on recording the same flight.

Three processes as beside a real drone: the emulated PX4 (UDP), the emulated board (pty, scripted strikes
every 2.5 s) and `tombo-gs run`, which is killed at a random moment after it has reported new events on
its REST API. ``tombo-gs bench soak`` does the same with more kills.
"""

from __future__ import annotations

import json
import os
import random
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

from groundstation.lab.bench.soak import reported_events
from groundstation.lab.net import free_port, free_udp_port
from tests.conftest import emulated_drone_and_board

KILLS = 2


MISSION = Path(__file__).resolve().parents[2] / "scenarios" / "hover_mission.toml"


def _start_run(tombo_gs: list[str], board: str, mav_port: int, api_port: int, store: Path) -> subprocess.Popen[str]:
    """`run` flying the hover mission (take off, hover 20 s, land): killed, the vehicle holds where it is
    (PX4's offboard loss), and the next `run` flies the mission again from where the vehicle is."""
    return subprocess.Popen(
        [
            *tombo_gs, "run", "--serial", board, "--mavlink", f"udpin://0.0.0.0:{mav_port}", "--store", str(store),
            "--api-port", str(api_port), "--no-bus", "--viewer", "none", "--no-preflight", "--mission", str(MISSION),
        ],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_kill_9_mid_flight_loses_nothing_and_the_restart_goes_on_with_the_same_flight(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    rng = random.Random(5)
    mav_port = free_udp_port()
    drone, board, pty = emulated_drone_and_board(tombo_gs, mav_port, 300)
    store = tmp_path / "gs.sqlite"
    reported: dict[int, tuple[float, int]] = {}  # event id -> (t_s, propeller), as the API said
    run: subprocess.Popen[str] | None = None
    try:
        for kill in range(KILLS + 1):
            api_port = free_port()
            run = _start_run(tombo_gs, pty, mav_port, api_port, store)
            seen_before = len(reported)
            deadline = time.monotonic() + 40.0
            while time.monotonic() < deadline:
                events = reported_events(api_port)
                if events is not None:
                    for e in events:
                        reported[int(e["id"])] = (float(e["t_s"]), int(e["propeller"]))  # type: ignore[arg-type]
                    if len(reported) > seen_before:
                        break
                time.sleep(0.1)
            if len(reported) <= seen_before:
                run.kill()
                err = run.communicate(timeout=10)[1]
                raise AssertionError(
                    f"run {kill}: no new event reported in 40 s (board alive: {board.poll() is None}, drone alive: "
                    f"{drone.poll() is None}, run's exit code {run.returncode}); its log:\n{err[-4000:]}"
                )
            if kill < KILLS:
                time.sleep(rng.uniform(0.0, 2.0))  # a random moment: between events, or while one is stored
                os.kill(run.pid, signal.SIGKILL)
                run.wait(10)
            else:
                run.send_signal(signal.SIGINT)
                run.wait(30)
            assert run.stderr is not None
            err = run.stderr.read()
            run.stderr.close()
            if kill > 0:
                assert "was never closed" in err, err[-2000:]
            with sqlite3.connect(store) as db:
                assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
                stored = {i: (t, p) for i, t, p in db.execute("SELECT id, t_s, propeller FROM events")}
            missing = {i: e for i, e in reported.items() if stored.get(i) != e}
            assert not missing, f"after kill {kill}: reported but not stored: {missing}"
    finally:
        if run is not None and run.poll() is None:  # a failed check: stop it, so that nothing outlives the test
            run.kill()
            run.wait(10)
        if run is not None and run.stderr is not None and not run.stderr.closed:
            run.stderr.close()
        for proc in (drone, board):
            proc.terminate()
            proc.wait(10)
        board.stdout.close()
    with sqlite3.connect(store) as db:
        flights = db.execute("SELECT flight_id, ended_s FROM flights").fetchall()
        restarts = db.execute("SELECT COUNT(*) FROM link_incidents WHERE kind = 'restarted'").fetchone()[0]
    assert len(flights) == 1 and flights[0][1] is not None, flights  # one flight, closed by the last stop
    assert restarts == KILLS
    replay = subprocess.run(
        [*tombo_gs, "replay", str(tmp_path / "frames.tomboraw"), "--json"], capture_output=True, text=True, timeout=120
    )
    assert replay.returncode == 0, replay.stderr[-2000:]
    summary = json.loads(replay.stdout.strip().splitlines()[-1])["summary"]
    assert summary["frames"] > 200 * 5  # seconds of 200 Hz frames from every run, up to the last whole one
    assert summary["detections"] >= len(reported)  # every reported event is in the bytes that were kept
