"""`tombo-gs bench latency` as a regression test: robust properties of the reaction path, never times.

Real time, a real pty, UDP, the service and the emulated drone as processes: every impact is detected,
every detection's setpoint reaches the socket, the stages come in order, and no frame is lost.
"""

from __future__ import annotations

import subprocess

import pytest

from groundstation.lab.bench.latency import run


@pytest.mark.parametrize(("rate_hz", "detector"), [(1000, "ours"), (50, "seed")])
def test_every_impact_gets_its_setpoint_on_the_socket_with_the_stages_in_order(rate_hz: int, detector: str) -> None:
    r = run(rate_hz=rate_hz, impacts=4, detector=detector, progress=False)
    assert r.detections == 4 and r.setpoints_matched == 4, r.render()
    assert r.frames_lost == 0 and r.frames_received > 0
    for name in (
        "frame read -> decoded",
        "decoded -> detected",
        "detected -> planned",
        "planned -> handed to transport",
    ):
        assert len(r.stages_ms[name]) == 4 and min(r.stages_ms[name]) >= 0.0, (name, r.stages_ms[name])
    assert all(v > 0.0 for v in r.impact_to_socket_ms)
    assert r.render().splitlines()[-1].startswith("impact->setpoint on the socket: p50 ")


def test_bench_latency_command_prints_its_last_line_and_saves_the_histogram(tombo_gs: list[str], tmp_path) -> None:  # type: ignore[no-untyped-def]
    png = tmp_path / "latency.png"
    out = subprocess.run(
        [*tombo_gs, "bench", "latency", "--impacts", "3", "--rate-hz", "250", "--png", str(png)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    last = out.stdout.strip().splitlines()[-1]
    assert last.startswith("impact->setpoint on the socket: p50 ") and last.endswith("(n=3)"), out.stdout
    assert png.stat().st_size > 1000
