"""The encoder board unplugged and plugged back again and again during an emulated flight.

Each unplug closes the board's pty and removes its path, as pulling a USB cable does; the board comes
back at the same path. The service must be reading it again within 0.5 s of the device reappearing
(it watches the path), detection must resume, and the flight must go on. `tombo-gs bench soak` runs 100.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

#: The default scenario's first half: take off, hover, a bar swings into propeller 3 (the hover reaction).
SCENARIO = """
[scenario]
name = "replugs in a hover with a strike"
duration_s = 14.0
seed = 1
[vehicle]
propeller = "tombo"
uncertain = true
[encoder]
rate_hz = 1000
[[bars]]
pivot = [-0.45, 0.13, 2.2]
length_m = 1.6
material = "foam"
release_deg = [0.0, 0.0]
release_s = 3.0
release_after_hover = true
swing_rate_dps = [-60.0, 0.0]
[[mission]]
do = "takeoff"
altitude_m = 1.0
[[mission]]
do = "hover"
seconds = 7.0
"""


def test_a_flight_with_the_board_replugged_every_second_reconnects_each_time_within_half_a_second(
    tombo_gs: list[str], tmp_path: Path
) -> None:
    scenario = tmp_path / "replugs.toml"
    scenario.write_text(SCENARIO)
    out = subprocess.run(
        [*tombo_gs, "sim", "--scenario", str(scenario), "--quiet",
         "--log-level", "INFO", "--no-bus", "--api-port", "0", "--viewer", "none",
         "--replug-every", "0.5", "--replug-down", "0.2"],
        capture_output=True, text=True, timeout=180, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    m = re.search(r"unplugged (\d+) times: reconnected (\d+), worst (\d+) ms", out.stdout)
    assert m, out.stdout
    unplugs, reconnected, worst_ms = map(int, m.groups())
    # The flight lasts as long as its mission (take-off, 7 s of hover): 8-10 unplugs of 0.2 s every 0.7 s
    # from 3 s of flight time, depending on how long the take-off took.
    assert unplugs >= 8 and reconnected == unplugs and worst_ms <= 500, out.stdout
    # Detection resumed between the unplugs: the station detected strikes after the first unplug (at 3 s of
    # flight time) and reacted. Which propeller Algorithm 4.1 names for this hover strike is not the link's
    # business: since L1 stopped winding up (session 10) the yaw correction slows the struck rotor's
    # diagonal partner more than the strike slows the struck one within a 20 ms window, and the seed's
    # argmin names the partner (the detector issue, #18, takes that on).
    detections = int(re.search(r"^detections: (\d+)$", out.stdout, re.M).group(1))  # type: ignore[union-attr]
    assert detections >= 1 and "hover reaction to propeller" in out.stdout, out.stdout
    assert "vehicle: CRASHED" not in out.stdout


def test_the_service_survives_the_autopilot_restarting_mid_flight(tombo_gs: list[str], tmp_path: Path) -> None:
    """The emulated PX4 dies in flight (kill -9) and a new one comes up on the same link, as a flight
    controller that reboots: the service records the silence and the return, keeps reading the board and
    detecting, and stops cleanly afterwards."""
    import os
    import signal
    import sqlite3
    import time

    from groundstation.lab.net import free_udp_port
    from tests.conftest import emulated_drone_and_board

    port = free_udp_port()

    def drone() -> subprocess.Popen[bytes]:
        return subprocess.Popen([*tombo_gs, "emulate", "drone", "--udp", str(port), "--log-level", "WARNING"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip

    first, board, pty = emulated_drone_and_board(tombo_gs, port, 120)
    store = tmp_path / "gs.sqlite"
    root = Path(__file__).resolve().parents[2]
    run = subprocess.Popen(
        [*tombo_gs, "run", "--serial", pty, "--mavlink", f"udpin://0.0.0.0:{port}", "--store", str(store),
         "--mission", str(root / "scenarios" / "hover_mission.toml"), "--no-bus", "--api-port", "0",
         "--no-preflight"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    second = None
    try:
        assert run.stderr is not None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "start offboard" not in run.stderr.readline():
            pass
        time.sleep(2.0)
        os.kill(first.pid, signal.SIGKILL)
        first.wait(10)
        time.sleep(2.0)
        second = drone()
        time.sleep(8.0)
        assert run.poll() is None, "the service died with the autopilot"
        run.send_signal(signal.SIGINT)
        _, err = run.communicate(timeout=40)
    finally:
        for proc in (p for p in (first, second, board, run) if p is not None):
            if proc.poll() is None:
                proc.terminate()
                proc.wait(10)
        board.stdout.close()
    assert run.returncode == 0, err[-3000:]
    with sqlite3.connect(store) as db:
        kinds = [k for (k,) in db.execute("SELECT kind FROM link_incidents WHERE link = 'mavlink' ORDER BY id")]
        events = db.execute("SELECT COUNT(*) FROM events").fetchone()[0]
    assert kinds[:2] == ["silence", "restored"], kinds
    assert events >= 3  # the board was read and strikes detected before, during and after
