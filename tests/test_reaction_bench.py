"""The reaction benchmark: detector and planner in the loop on emulated hover strikes."""

from __future__ import annotations

import csv
import subprocess
from pathlib import Path

import numpy as np

from groundstation.lab.bench.reaction import ACCEPT_RADIUS_M, _LiveRotors, run_reaction_trial


def test_a_detected_hover_strike_sends_the_vehicle_to_x_r_and_it_gets_there() -> None:
    r = run_reaction_trial(0, "ours", rate_hz=1000)
    assert r.impact_s is not None and r.propeller in (1, 3)  # the bar hangs beside a front rotor
    assert r.detected and r.detected_propeller == r.propeller
    assert r.latency_ms is not None and 0.0 < r.latency_ms < 10.0
    assert r.reached and r.time_to_reach_s is not None and 0.3 < r.time_to_reach_s < 5.0
    assert not r.crashed and r.repeat_contacts == 0


def test_a_reaction_that_never_arrives_is_not_counted_as_reached() -> None:
    late = run_reaction_trial(0, "ours", rate_hz=1000, link_delay_s=10.0, after_s=3.0)
    assert late.detected  # seen, but the setpoint never left the ground station within the record
    assert not late.reached and late.time_to_reach_s is None
    assert ACCEPT_RADIUS_M == 0.1


def test_live_rotors_interpolate_between_physics_steps() -> None:
    live = _LiveRotors(0.0, np.zeros(4))
    live.add(0.0025, np.full(4, 1.0))
    assert np.allclose(live.angles_at(0.00125), 0.5)
    assert np.allclose(live.angles_at(0.01), 1.0)  # not beyond what the physics has produced


def test_bench_reaction_command_prints_the_outcome_and_writes_every_trial(tombo_gs: list[str], tmp_path: Path) -> None:
    out_csv = tmp_path / "reaction.csv"
    out = subprocess.run(
        [*tombo_gs, "bench", "reaction", "--trials", "2", "--detectors", "ours", "--flights", "hover", "--workers", "1",
         "--csv", str(out_csv)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "Reaction outcome, 1000 Hz encoders, 2 trials" in out.stdout and "hover  ours" in out.stdout
    with out_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["seed"] for r in rows] == ["0", "1"] and all(r["detector"] == "ours" for r in rows)
    bad = subprocess.run([*tombo_gs, "bench", "reaction", "--detectors", "psychic"], capture_output=True, text=True)
    assert bad.returncode != 0 and "unknown detector 'psychic'" in bad.stderr
