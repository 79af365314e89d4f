"""The reaction benchmark: detector and planner in the loop on emulated hover strikes."""

from __future__ import annotations

import csv
import itertools
import subprocess
from pathlib import Path

import numpy as np
import pytest

from emulators.encoder_board import RotorTrace
from groundstation.lab.bench.reaction import run_pass_trial, run_reaction_trial
from groundstation.lab.bench.reaction_outcome import ACCEPT_RADIUS_M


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


def test_rotor_trace_interpolates_between_physics_steps_and_follows_the_propeller_model_inside_one() -> None:
    live = RotorTrace(0.0, np.zeros(4))
    # Rotor 0 was struck inside the step: it turned 0.9 rad in the first fifth and then almost stopped.
    live.add_step(0.0025, np.full(4, 1.0), [[(0.0005, 0.9), (0.001, 0.95)], None, None, None])
    assert np.allclose(live.angles_at(0.00125), [0.95 + 0.05 * 0.25 / 1.5, 0.5, 0.5, 0.5])
    assert live.angles_at(0.00025)[0] == pytest.approx(0.45)
    assert np.allclose(live.angles_at(0.01), 1.0)  # not beyond what the physics has produced


def test_a_struck_rotor_in_flight_leaves_its_fine_steps_for_the_board() -> None:
    """The flight's vehicle keeps the propeller model's own steps of a struck rotor (50 us through the
    impact), so the 1 kHz board reads the deceleration where it happened."""
    from emulators.physics.flight import Flight, Setpoint
    from emulators.physics.world import Bar, World
    from groundstation.lab.bench.detection import hover_bar, vehicle

    world = World()
    f = Flight(vehicle(), world=world)
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(5.0)
    world.bars.append(hover_bar(np.random.default_rng(1000)))
    assert isinstance(world.bars[0], Bar)
    finest = 1.0
    for _ in range(2000):
        f.step()
        for trace in f.vehicle.rotor_trace:
            if trace and len(trace) > 1:
                finest = min(finest, min(b[0] - a[0] for a, b in itertools.pairwise(trace)))
        if any(p.impact_times for p in f.vehicle.props):
            break
    assert any(p.impact_times for p in f.vehicle.props)
    assert finest <= 6e-5  # the propeller model's FULL_DT, not the physics' 2.5 ms


def test_the_bearing_shortens_the_pass_detour_on_one_flight_and_points_at_the_obstacle() -> None:
    """One pass flight past the heavy bar, flown with the hub rule and with the blade's bearing (the board's
    index latches, the pipeline's estimate, the sequencer's new detour): both reach the target without a
    crash, the bearing's detour is shorter, and its first bearing is within 30 deg of where the physics
    says the bar met the blade."""
    hub = run_pass_trial(1, map_rule="hub")
    bearing = run_pass_trial(1, map_rule="bearing")
    assert hub.bearings == 0 and bearing.bearings >= 1
    assert hub.detected and bearing.detected and hub.latency_ms == bearing.latency_ms  # same detection
    assert hub.reached and bearing.reached and not hub.crashed and not bearing.crashed
    assert bearing.detour_m is not None and hub.detour_m is not None and bearing.detour_m < 0.7 * hub.detour_m
    assert bearing.bearing_error_deg is not None and bearing.bearing_error_deg < 30.0


def _bench_reaction(
    tombo_gs: list[str], out_csv: Path, trials: int, flights: str, timeout_s: float, *extra: str
) -> tuple[str, list[dict[str, str]]]:
    """`bench reaction` with our detector on one worker, its stdout and the trials it wrote."""
    out = subprocess.run(
        [*tombo_gs, "bench", "reaction", "--trials", str(trials), "--detectors", "ours", "--flights", flights,
         "--workers", "1", "--csv", str(out_csv), *extra],
        capture_output=True, text=True, timeout=timeout_s,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    with out_csv.open() as fh:
        return out.stdout, list(csv.DictReader(fh))


def test_bench_reaction_command_prints_the_outcome_and_writes_every_trial(tombo_gs: list[str], tmp_path: Path) -> None:
    stdout, rows = _bench_reaction(tombo_gs, tmp_path / "reaction.csv", 2, "hover", 120)
    assert "Reaction outcome, 1000 Hz encoders, 2 trials" in stdout and "hover  ours" in stdout
    assert [r["seed"] for r in rows] == ["0", "1"] and all(r["detector"] == "ours" for r in rows)
    bad = subprocess.run([*tombo_gs, "bench", "reaction", "--detectors", "psychic"], capture_output=True, text=True)
    assert bad.returncode != 0 and "unknown detector 'psychic'" in bad.stderr


def test_bench_reaction_flies_the_configured_map_rule(tombo_gs: list[str], tmp_path: Path) -> None:
    """The pass flights fly what a session flies: the configuration's map rule (bearing) unless told."""
    stdout, (row,) = _bench_reaction(tombo_gs, tmp_path / "pass.csv", 1, "pass", 180)
    assert "pass flights map a strike by the bearing rule" in stdout
    assert row["map_rule"] == "bearing" and int(row["bearings"]) >= 1
    assert row["bar"] == "heavy" and 0.22 <= float(row["bar_offset_m"]) <= 0.28
    # ours reads the autopilot's motor commands as a session's detector does: ~100 a second of flight
    flown_s = float(row["impact_s"]) - 6.0 + float(row["time_to_reach_s"] or 0.0)
    assert "ours is fed the motor commands at 100 Hz" in stdout and int(row["commands_fed"]) >= 80 * flown_s
    bad = subprocess.run([*tombo_gs, "bench", "reaction", "--map-rule", "psychic"], capture_output=True, text=True)
    assert bad.returncode != 0 and "invalid choice: 'psychic'" in bad.stderr


def test_bench_reaction_flies_past_the_bar_it_is_told(tombo_gs: list[str], tmp_path: Path) -> None:
    """``--bar foam``: section 3.4.2's light foam bar instead of the heavy one; it is struck and said so."""
    stdout, (row,) = _bench_reaction(tombo_gs, tmp_path / "foam.csv", 1, "pass", 180, "--bar", "foam")
    assert "meet the foam bar" in stdout
    assert row["bar"] == "foam" and row["impact_s"] and row["yaw_dev_deg"]
    bad = subprocess.run([*tombo_gs, "bench", "reaction", "--bar", "glass"], capture_output=True, text=True)
    assert bad.returncode != 0 and "invalid choice: 'glass'" in bad.stderr
