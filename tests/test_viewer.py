"""The Rerun view: bus messages become the entities a researcher looks at; bad messages are dropped."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from groundstation.core.frames import ARM_LENGTH_M
from groundstation.io.viewer import FlightView, open_recording, propeller_points_enu
from tests.conftest import rrd_entities


def test_propeller_hubs_sit_on_the_arms_of_the_quad_x_frame() -> None:
    # Facing north (ENU yaw 90 deg), level: front-right is north-east, rear-left south-west.
    hubs = propeller_points_enu([1.0, 2.0, 1.0], {"roll": 0.0, "pitch": 0.0, "yaw": math.pi / 2})
    d = ARM_LENGTH_M / math.sqrt(2.0)
    np.testing.assert_allclose(hubs[0], [1.0 + d, 2.0 + d, 1.0], atol=1e-12)  # 1 front-right
    np.testing.assert_allclose(hubs[1], [1.0 - d, 2.0 - d, 1.0], atol=1e-12)  # 2 rear-left
    np.testing.assert_allclose(hubs[2], [1.0 - d, 2.0 + d, 1.0], atol=1e-12)  # 3 front-left
    np.testing.assert_allclose(hubs[3], [1.0 + d, 2.0 - d, 1.0], atol=1e-12)  # 4 rear-right
    # Rolled right (PX4: positive roll lowers the right side): the right rotors go down.
    rolled = propeller_points_enu([0.0, 0.0, 1.0], {"roll": 0.3, "pitch": 0.0, "yaw": math.pi / 2})
    assert rolled[0][2] < 1.0 and rolled[3][2] < 1.0 and rolled[1][2] > 1.0 and rolled[2][2] > 1.0


def test_a_flight_in_messages_becomes_the_view_entities_and_bad_messages_are_dropped(tmp_path: Path) -> None:
    rrd = tmp_path / "view.rrd"
    view = FlightView(open_recording("rrd", rrd))
    for k in range(50):
        t = k * 0.02
        rpm = [4400.0, 4400.0, 3500.0 if k == 30 else 4400.0, 4400.0]
        view.handle("tombo7", "encoders", {"t_s": t, "rpm": rpm})
        view.handle(
            "tombo7",
            "state",
            {
                "t_s": t,
                "position": [0.0, 0.01 * k, 1.0],
                "velocity": [0.0, 0.5, 0.0],
                "attitude": {"roll": 0.0, "pitch": 0.0, "yaw": math.pi / 2},
                "armed": True,
                "mode": "OFFBOARD",
                "target": [0.0, 1.0, 1.0],
            },
        )
    view.handle("tombo7", "detector/event", {"t_s": 0.6, "propeller": 3, "ratio": 0.8, "detector": "seed"})
    view.handle(
        "tombo7",
        "reaction/setpoint",
        {
            "t_s": 0.6, "kind": "hover", "waypoints": [[0.5, -0.2, 1.0]], "hold": False, "propeller": 3,
            "x_c": [0.0, 0.3, 1.0], "obstacle": [-0.2, 0.5, 1.0],
        },
    )  # fmt: skip
    accepted = view.messages
    view.handle("tombo7", "detector/event", {"t_s": 0.7, "propeller": 9, "ratio": 0.8, "detector": "seed"})
    view.handle("tombo7", "state", {"t_s": 0.7, "position": "nowhere"})
    view.handle("tombo7", "encoders", {"t_s": 0.8})
    assert view.rejected == 3 and view.messages == accepted
    view.rec.flush()
    entities = rrd_entities(rrd)
    for entity in (
        "/world/tombo7/vehicle", "/world/tombo7/propellers", "/world/tombo7/trajectory", "/world/tombo7/setpoints",
        "/world/tombo7/collisions/3", "/world/tombo7/obstacles", "/rpm/tombo7/p3", "/ratio/tombo7/p3",
        "/ratio/tombo7/threshold", "/position/tombo7/z", "/position/tombo7/error", "/events/tombo7",
    ):  # fmt: skip
        assert entity in entities


def test_unknown_viewer_mode_is_a_config_error() -> None:
    from groundstation.core.errors import ConfigError

    with pytest.raises(ConfigError, match="viewer must be one of"):
        open_recording("hologram")


def test_view_command_subscribes_over_zenoh_and_records_one_vehicle(tmp_path: Path, tombo_gs: list[str]) -> None:
    """`tombo-gs view --viewer rrd` in its own process, fed by a publisher through a real Zenoh session."""
    import subprocess
    import time

    from groundstation.io.bus import Bus, BusConfig
    from groundstation.io.viewer import is_ready_line
    from groundstation.lab.net import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    buses = [Bus("tombo1", BusConfig(listen=[endpoint])), Bus("other", BusConfig(listen=[], connect=[endpoint]))]
    rrd = tmp_path / "live.rrd"
    viewer = subprocess.Popen(
        [*tombo_gs, "view", "--viewer", "rrd", "--save", str(rrd), "--zenoh-connect", endpoint, "--duration", "6"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # The viewer's interpreter and Rerun import, then its subscription: it says when (a JSON line).
        assert viewer.stdout is not None
        first = viewer.stdout.readline()
        assert is_ready_line(first) and json.loads(first)["selector"] == "tombo/tombo1/**", first
        for k in range(100):
            for bus in buses:
                bus.publish("encoders", {"t_s": k * 0.02, "rpm": [4400.0, 4410.0, 4420.0, 4430.0]})
            time.sleep(0.01)
        buses[0].publish("detector/event", {"t_s": 2.0, "propeller": 2, "ratio": 0.85, "detector": "seed"})
        out, err = viewer.communicate(timeout=30)
    finally:
        for bus in buses:
            bus.close()
    assert viewer.returncode == 0, err[-2000:]
    assert f"recording: {rrd}" in out
    entities = rrd_entities(rrd)
    assert {"/rpm/tombo1/p1", "/ratio/tombo1/p4", "/events/tombo1"} <= entities
    assert not any("/other" in e for e in entities)  # --vehicle (default tombo1) selects one vehicle


def test_view_serves_the_web_viewer_on_localhost(tombo_gs: list[str]) -> None:
    import subprocess
    import time
    import urllib.request

    from groundstation.lab.net import free_port

    port = free_port()
    viewer = subprocess.Popen(
        [*tombo_gs, "view", "--viewer", "web", "--web-port", str(port), "--duration", "8",
         "--zenoh-connect", f"tcp/127.0.0.1:{free_port()}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    status = None
    deadline = time.monotonic() + 7
    while time.monotonic() < deadline and status is None:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1) as r:
                status = r.status
        except OSError:
            time.sleep(0.3)
    _, err = viewer.communicate(timeout=30)
    assert status == 200 and viewer.returncode == 0, err[-2000:]
    assert f"Rerun web viewer on http://127.0.0.1:{port}" in err


class _CountingRecording:
    """Forwards to a real Rerun recording and counts the path points logged (a spy on Rerun's API)."""

    def __init__(self, rec: object) -> None:
        self.rec = rec
        self.path_logs: list[tuple[str, list[list[float]]]] = []

    def log(self, entity: str, archetype: object, **kw: object) -> None:
        if "/trajectory" in entity:
            strips = archetype.strips.as_arrow_array().to_pylist()  # type: ignore[attr-defined]
            self.path_logs.append((entity, strips[0]))
        self.rec.log(entity, archetype, **kw)  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> object:
        return getattr(self.rec, name)


def test_a_long_flight_logs_its_path_in_strips_not_all_of_it_every_time(tmp_path: Path) -> None:
    from groundstation.io.viewer import TRAJECTORY_CHUNK_POINTS

    spy = _CountingRecording(open_recording("rrd", tmp_path / "long.rrd"))
    view = FlightView(spy)
    n = 3 * TRAJECTORY_CHUNK_POINTS + 40
    for k in range(n):  # a 2 cm step per state message: every message adds a point
        att = {"roll": 0.0, "pitch": 0.0, "yaw": 0.0}
        view.handle("tombo1", "state", {"t_s": k * 0.02, "position": [0.02 * k, 0.0, 1.0], "attitude": att})
    assert view.rejected == 0
    logged = sum(len(p) for _, p in spy.path_logs)
    assert logged <= n * TRAJECTORY_CHUNK_POINTS  # re-logging the whole path would be ~n^2 / 2 = 320 000
    full = [p for e, p in spy.path_logs if e != "world/tombo1/trajectory"]
    assert len(full) == 3 and all(len(p) == TRAJECTORY_CHUNK_POINTS for p in full)
    # the strips join up into the whole path, in order: each starts where the one before ended
    open_strip = spy.path_logs[-1][1]
    xs = [pt[0] for strip in [*full, open_strip] for pt in strip[1:]]
    assert xs == pytest.approx([0.02 * k for k in range(1, n)])
