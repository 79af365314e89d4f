"""SeedDetector against the seed's own recorded sequences (sections 4.3.1.2, 4.3.2.2) and eq. 4.40."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from groundstation.core.detector import RotorResidualDetector, SeedDetector, make_detector
from groundstation.core.pipeline import EncoderPipeline
from tests.seedframes import (
    HOVER_P1_MILD,
    HOVER_P1_STRONG,
    HOVER_P3,
    RIGID_P1,
    TOMBO_P3,
    steady,
    wire_for_rpm,
    with_rotor,
)

DT = 0.02  # the seed's 50 Hz speed samples


def run(detector, rows, t0=0.0):  # type: ignore[no-untyped-def]
    """Feed rows at 50 Hz; return [(sample index, event)]."""
    hits = []
    for k, row in enumerate(rows):
        event = detector.update(t0 + k * DT, row)
        if event is not None:
            hits.append((k, event))
    return hits


def impact(rotor: int, sequence: list[int], before: int = 10, after: int = 10) -> list[list[float]]:
    base = float(sequence[0])
    rows = steady(base, before) + with_rotor(steady(base, len(sequence)), rotor, sequence) + steady(base, after)
    return rows


def test_hover_impact_on_propeller_3_is_detected_at_the_first_drop() -> None:
    rows = impact(3, HOVER_P3)
    hits = run(SeedDetector(), rows)
    assert len(hits) == 1
    k, event = hits[0]
    assert rows[k][2] == 3975  # the first drop, 4600 -> 3975
    assert event.propeller == 3
    assert event.ratio == pytest.approx(3975 / 4600)
    assert event.ratio == pytest.approx(0.86, abs=0.005)


def test_mild_hover_impact_on_propeller_1_goes_undetected_like_the_seeds() -> None:
    assert run(SeedDetector(), impact(1, HOVER_P1_MILD)) == []


def test_strong_hover_impact_on_propeller_1_is_detected_on_the_second_drop() -> None:
    rows = impact(1, HOVER_P1_STRONG)
    hits = run(SeedDetector(), rows)
    assert len(hits) == 1
    k, event = hits[0]
    assert rows[k][0] == 3925  # 4475/4775 = 0.94 does not fire, 3925/4475 = 0.88 does
    assert event.propeller == 1
    assert event.ratio == pytest.approx(0.877, abs=0.001)


def test_the_three_hover_impacts_of_one_flight_give_two_detections() -> None:
    rows = impact(3, HOVER_P3, after=60) + impact(1, HOVER_P1_MILD, after=60) + impact(1, HOVER_P1_STRONG)
    hits = run(SeedDetector(), rows)
    assert [e.propeller for _, e in hits] == [3, 1]


def test_rigid_propeller_fracture_is_detected_on_propeller_1() -> None:
    rows = impact(1, RIGID_P1)
    hits = run(SeedDetector(), rows)
    assert len(hits) == 1
    k, event = hits[0]
    # 5000/5550 = 0.9009 is just above r = 0.9 (the seed prints it rounded to 0.9); 1425/5000 fires.
    assert rows[k][0] == 1425
    assert event.propeller == 1
    assert event.ratio == pytest.approx(0.285, abs=0.001)


def test_tombo_impact_in_flight_is_detected_on_propeller_3_at_the_first_drop() -> None:
    rows = impact(3, TOMBO_P3)
    hits = run(SeedDetector(), rows)
    assert len(hits) == 1
    k, event = hits[0]
    assert rows[k][2] == 3900
    assert event.propeller == 3
    assert event.ratio == pytest.approx(0.876, abs=0.001)


def test_no_detection_while_mean_speed_is_at_or_below_3800_rpm() -> None:
    # Disarming: large drops, but the mean is under n_QuadrotorWeight (eq. 4.40).
    rows = [[3700.0] * 4, [3000.0] * 4, [2000.0] * 4, [500.0] * 4, [0.0] * 4]
    assert run(SeedDetector(), rows) == []
    # Spin-up from rest passes through 0 -> ratios are infinite, never a detection.
    assert run(SeedDetector(), [[v] * 4 for v in (0, 500, 1500, 3000, 4500, 4600)]) == []
    # One rotor drops hard, but the mean of the current speeds is 3775 (not above 3800).
    assert run(SeedDetector(), [[3900.0] * 4, [3400.0, 3900.0, 3900.0, 3900.0]]) == []
    # Exactly 3800 is not above it either; a little more is.
    assert run(SeedDetector(), [[4000.0] * 4, [3400.0, 4000.0, 4000.0, 3800.0]]) == []
    hits = run(SeedDetector(), [[4000.0] * 4, [3400.0, 4000.0, 4000.0, 3801.0]])
    assert len(hits) == 1 and hits[0][1].propeller == 1


def test_holdoff_blinds_the_detector_for_one_second() -> None:
    det = SeedDetector()
    assert det.update(0.00, [4600] * 4) is None
    assert det.update(0.02, [4000, 4600, 4600, 4600]).propeller == 1  # type: ignore[union-attr]
    assert det.update(0.04, [4600] * 4) is None
    assert det.update(0.50, [4600, 4600, 3000, 4600]) is None  # inside the hold-off
    assert det.update(1.00, [4600] * 4) is None
    event = det.update(1.04, [4600, 3900, 4600, 4600])
    assert event is not None and event.propeller == 2


def test_ratio_equal_to_threshold_fires() -> None:
    det = SeedDetector()
    det.update(0.0, [5000.0] * 4)
    event = det.update(0.02, [4500.0, 5000.0, 5000.0, 5000.0])  # 4500/5000 == 0.9 exactly
    assert event is not None and event.ratio == pytest.approx(0.9)


def test_smallest_ratio_names_the_propeller_when_several_fire() -> None:
    det = SeedDetector()
    det.update(0.0, [5000.0] * 4)
    event = det.update(0.02, [4400.0, 5000.0, 4000.0, 4450.0])
    assert event is not None and event.propeller == 3
    assert event.ratios == pytest.approx((0.88, 1.0, 0.8, 0.89))


def test_event_carries_its_reasons() -> None:
    det = SeedDetector(n_min_rpm=3000, r_collision=0.8, holdoff_s=0.5)
    det.update(0.0, [5000.0] * 4)
    event = det.update(0.02, [3900.0, 5000.0, 5000.0, 5000.0])
    assert event is not None
    assert event.thresholds == {"n_min_rpm": 3000.0, "r_collision": 0.8, "holdoff_s": 0.5}
    assert event.mean_rpm == pytest.approx(4725.0)
    assert event.detector == "seed"
    d = event.as_dict()
    assert d["propeller"] == 1 and d["rpm"] == [3900.0, 5000.0, 5000.0, 5000.0]


def test_parameters_are_checked_against_their_bounds() -> None:
    with pytest.raises(ValueError, match="r_collision"):
        SeedDetector(r_collision=1.5)
    with pytest.raises(ValueError, match="holdoff_s"):
        SeedDetector(holdoff_s=-1)
    det = SeedDetector()
    with pytest.raises(ValueError):
        det.reconfigure(r_collision=0.8, holdoff_s=float("nan"))
    assert det.config()["r_collision"] == 0.9  # nothing applied when one value is bad
    with pytest.raises(ValueError, match="unknown"):
        det.reconfigure(bogus=1.0)
    with pytest.raises(ValueError, match="unknown detector"):
        make_detector("nope")


@pytest.mark.parametrize(
    ("rotor", "sequence", "expected"),
    [(3, HOVER_P3, [3]), (1, HOVER_P1_MILD, []), (1, HOVER_P1_STRONG, [1]), (1, RIGID_P1, [1]), (3, TOMBO_P3, [3])],
)
def test_seed_sequences_through_the_wire_give_the_same_detections(rotor, sequence, expected) -> None:  # type: ignore[no-untyped-def]
    """Counts on the wire -> decoder -> 20 ms speeds -> SeedDetector: quantisation changes nothing."""
    pipe = EncoderPipeline(SeedDetector())
    results = pipe.feed(wire_for_rpm(impact(rotor, sequence)))
    assert [r.event.propeller for r in results if r.event is not None] == expected


@pytest.mark.parametrize(("rotor", "sequence"), [(3, HOVER_P3), (1, HOVER_P1_STRONG), (1, RIGID_P1), (3, TOMBO_P3)])
def test_our_detector_still_catches_the_seeds_recorded_impacts(rotor, sequence) -> None:  # type: ignore[no-untyped-def]
    hits = run(RotorResidualDetector(), impact(rotor, sequence))
    assert hits, "missed"
    assert hits[0][1].propeller == rotor


def test_our_detector_sees_a_second_collision_on_another_rotor_during_recovery() -> None:
    rows = impact(3, TOMBO_P3, after=0)
    second = with_rotor(steady(4450.0, 12), 1, [4450, 3900, 3300, 2900, 3500, 4450])
    rows = rows[:14] + second + steady(4450.0, 10)
    seed_hits = run(SeedDetector(), rows)
    ours = run(RotorResidualDetector(), rows)
    assert [e.propeller for _, e in seed_hits] == [3]  # blind for 1 s
    assert [e.propeller for _, e in ours] == [3, 1]


def test_our_detector_ignores_a_collective_thrust_change() -> None:
    # The controller drops all four rotors by 12 % in 20 ms (a descent command): not an impact.
    rows = steady(4600.0, 10) + steady(4050.0, 10)
    assert run(RotorResidualDetector(), rows) == []


@given(st.lists(st.floats(min_value=0, max_value=9000, allow_nan=False), min_size=4, max_size=4), st.integers(1, 50))
def test_detectors_never_fire_on_constant_speeds(row, n) -> None:  # type: ignore[no-untyped-def]
    for det in (SeedDetector(), RotorResidualDetector()):
        assert run(det, [row] * n) == []


def test_ratio_for_a_stopped_rotor_is_not_a_number_error() -> None:
    det = SeedDetector()
    det.update(0.0, [0.0, 5000.0, 5000.0, 5000.0])
    assert det.update(0.02, [0.0, 5000.0, 5000.0, 5000.0]) is None
    det2 = SeedDetector()
    det2.update(0.0, [0.0, 6000.0, 6000.0, 6000.0])
    e = det2.update(0.02, [0.0, 6000.0, 5000.0, 6000.0])
    assert e is not None and e.propeller == 3 and math.isinf(e.ratios[0])


def test_our_detector_ignores_a_hard_pitch_and_roll_manoeuvre() -> None:
    """Roll, pitch and collective commands move rotors in pairs: 1 and 3 (front) down 20 %, 2 and 4 up
    20 %, then a roll on top. No single-rotor pattern, no detection; Algorithm 4.1 fires on it."""
    rows = steady(4400.0, 10)
    rows += [[4400 * 0.8, 4400 * 1.2, 4400 * 0.8, 4400 * 1.2]] * 5
    rows += [[4400 * 0.7, 4400 * 1.3, 4400 * 0.9, 4400 * 1.1]] * 5 + steady(4400.0, 10)
    assert run(RotorResidualDetector(), rows) == []
    assert run(SeedDetector(), rows) != []


def test_our_detector_does_not_blame_the_diagonal_the_controller_slows() -> None:
    """After a strike on rotor 3 the controller slows rotor 4 (its diagonal) by 20 % to rebalance: one
    detection, on 3."""
    rows = steady(4400.0, 10)
    rows += [[4400, 4400, 3700, 4400]] * 2 + [[4500, 4500, 3500, 3500]] * 3 + [[4450, 4450, 4000, 3900]] * 3
    rows += steady(4400.0, 20)
    assert [e.propeller for _, e in run(RotorResidualDetector(), rows)] == [3]


def test_the_detector_bench_can_fly_in_the_arena_air() -> None:
    from emulators.physics.params import ARENA_AIR_FORCE_N
    from groundstation.lab.bench.detection import fly, vehicle

    assert vehicle().air_force_n == 0.0 and vehicle(arena_air=True, seed=3).air_force_n == ARENA_AIR_FORCE_N
    calm, windy = fly("hover", 2), fly("hover", 2, arena_air=True)
    assert calm.impacts and windy.impacts  # the bar still strikes
    assert not np.allclose(calm.angles[-1], windy.angles[-1])  # and the rotors worked against the air


# --- ours with the autopilot's motor commands ------------------------------------------------------

HOVER_PCT = 40.0


def hover_commands(det: RotorResidualDetector, t0: float, t1: float, pct=(HOVER_PCT,) * 4, every_s=0.01) -> None:  # type: ignore[no-untyped-def]
    """Commands at 100 Hz, each received 8 ms after it was issued (the detector's default link delay)."""
    for k in range(round((t1 - t0) / every_s)):
        det.autopilot_sample(t0 + k * every_s + det.autopilot_delay_s, pct)


@pytest.mark.parametrize(("rotor", "sequence"), [(3, HOVER_P3), (1, HOVER_P1_STRONG), (1, RIGID_P1), (3, TOMBO_P3)])
def test_ours_with_steady_commands_catches_the_seeds_recorded_impacts_at_the_same_sample(rotor, sequence) -> None:  # type: ignore[no-untyped-def]
    """The seed's sequences (4.3.1.2, 4.3.2.2) against a command held at hover, fed as it would arrive: the
    same propeller, no later than on the speeds alone (the commands cost no latency; their lower threshold
    may fire a sample sooner)."""
    rows = impact(rotor, sequence)
    alone = run(RotorResidualDetector(), rows)
    det = RotorResidualDetector()
    hits = []
    for k, row in enumerate(rows):
        hover_commands(det, k * DT, (k + 1) * DT)
        if (event := det.update(k * DT, row)) is not None:
            hits.append((k, event))
    assert det.status["autopilot"] == "commands"
    assert hits and hits[0][1].propeller == rotor and hits[0][0] <= alone[0][0]


def motor_response(commands_pct, dt_s: float, tau_s: float = 0.04, k_rpm: float = 870.0) -> list[list[float]]:  # type: ignore[no-untyped-def]
    """Rotor speeds of a first-order motor whose steady speed is k * command^0.45 (hover 40 % -> ~4400 rpm)."""
    w = [k_rpm * HOVER_PCT**0.45] * 4
    rows = []
    for u in commands_pct:
        w = [
            wi + (k_rpm * max(ui, 1.0) ** 0.45 - wi) * (1.0 - math.exp(-dt_s / tau_s))
            for wi, ui in zip(w, u, strict=True)
        ]
        rows.append(list(w))
    return rows


def test_a_drop_the_command_explains_is_a_manoeuvre_and_the_same_drop_without_commands_is_a_strike() -> None:
    """The controller cuts rotor 3's command alone (40 -> 28 %, a yaw-and-roll correction): on speeds alone
    that is exactly a strike's pattern; with the command it is a manoeuvre. The command reaches the detector
    10 ms after it was issued and the drop takes ~16 ms to reach the threshold. (A cut deep enough to reach
    it sooner than its command arrives is still taken for a strike: the link's blind span, the false alarms
    left in ``bench detector``.)"""
    dt = 0.001
    commands = [[HOVER_PCT] * 4] * 1000 + [[HOVER_PCT, HOVER_PCT, 28.0, HOVER_PCT]] * 300
    rows = motor_response(commands, dt)
    speeds_only = RotorResidualDetector()
    fired_alone = [(k, e.propeller) for k, row in enumerate(rows) if (e := speeds_only.update(k * dt, row)) is not None]
    assert fired_alone and fired_alone[0][1] == 3  # what the speeds alone make of it
    det = RotorResidualDetector()
    fired = []
    for k, row in enumerate(rows):
        if k % 10 == 0:  # 100 Hz, received 8 ms after issue
            issued = k - 8
            if issued >= 0:
                det.autopilot_sample(k * dt, commands[issued])
        if (e := det.update(k * dt, row)) is not None:
            fired.append((k, e.propeller))
    assert fired == []


def test_a_rotor_commanded_to_its_floor_or_ceiling_is_not_named_struck() -> None:
    det = RotorResidualDetector()
    rows = steady(4400.0, 10) + with_rotor(steady(4400.0, 4), 3, [3800, 3300, 3000, 2900]) + steady(4400.0, 5)
    hits = []
    for k, row in enumerate(rows):
        hover_commands(det, k * DT, (k + 1) * DT, pct=(HOVER_PCT, HOVER_PCT, 0.0 if k >= 9 else HOVER_PCT, HOVER_PCT))
        if (event := det.update(k * DT, row)) is not None:
            hits.append(event.propeller)
    assert 3 not in hits


def test_without_fresh_commands_ours_falls_back_to_the_speeds_and_says_so() -> None:
    det = RotorResidualDetector()
    assert det.status["autopilot"] == "speeds only"
    hover_commands(det, 0.0, 0.2)
    rows = impact(3, TOMBO_P3)
    # The commands stopped at 0.2 s; by the impact (0.2 s + 10 samples) they are older than autopilot_stale_s.
    hits = run(det, rows, t0=0.2 + det.autopilot_stale_s)
    assert hits and hits[0][1].propeller == 3
    assert [k for k, _ in hits] == [k for k, _ in run(RotorResidualDetector(), rows, t0=0.2 + det.autopilot_stale_s)]
    assert det.status["command_samples"] == 20
    assert det.status["autopilot"] == "speeds only"  # the link stopped: the status says so too


def test_the_status_says_commands_only_while_they_are_fresh() -> None:
    det = RotorResidualDetector()
    hover_commands(det, 0.0, 0.2)
    det.update(0.15, [4400.0] * 4)
    assert det.status["autopilot"] == "commands"
    det.update(0.2 + det.autopilot_stale_s + 0.05, [4400.0] * 4)
    assert det.status["autopilot"] == "speeds only"


def test_a_command_older_than_the_newest_is_ignored() -> None:
    det = RotorResidualDetector()
    det.autopilot_sample(1.0, [40.0] * 4)
    det.autopilot_sample(0.99, [0.0] * 4)  # overtaken on the link
    assert det.status["command_samples"] == 1
    assert det.commands.filtered(2.0, det.motor_tau_s) == pytest.approx([40.0**0.45] * 4)


def _strike(rows: list[list[float]], rotor: int, at: int, depth: float = 0.2, length: int = 60) -> None:
    """A strike on ``rotor`` at sample ``at`` (1 kHz): 20 % lost within 8 ms, recovered over ``length``."""
    for k in range(length):
        share = min(1.0, k / 8.0) * (1.0 - max(0.0, k - 8) / (length - 8))
        rows[at + k][rotor - 1] *= 1.0 - depth * share


def test_on_a_slow_link_the_rotors_rebalancing_after_a_strike_wait_for_their_commands() -> None:
    """Commands at 50 Hz, 40 ms late (a telemetry radio). The controller answers a strike on rotor 3 by
    slowing its diagonal, rotor 4, at once; its commands come 40 ms later. On speeds alone the diagonal's
    drop reads as a second strike; with the late commands it waits for them, and they explain it. A real
    second strike in that window, on rotor 1, is still reported, once its moment's commands have come:
    its 20 % in 8 ms is no more than a motor with a 40 ms lag could brake by itself."""
    dt, late_s = 0.001, 0.040
    commands = [[HOVER_PCT] * 4] * 1000 + [[HOVER_PCT, HOVER_PCT, HOVER_PCT, 12.0]] * 150 + [[HOVER_PCT] * 4] * 850
    rows = motor_response(commands, dt, tau_s=0.03)
    _strike(rows, 3, 995)
    _strike(rows, 1, 1300)
    det = RotorResidualDetector(autopilot_delay_s=late_s)
    fired = []
    for k, row in enumerate(rows):
        if k % 20 == 0 and k * dt >= late_s:  # 50 Hz, each received 40 ms after it was issued
            det.autopilot_sample(k * dt, commands[k - round(late_s / dt)])
        if (e := det.update(k * dt, row)) is not None:
            fired.append((round(e.t_s, 3), e.propeller))
    assert [p for _, p in fired] == [3, 1], fired
    assert fired[0][0] <= 1.005  # the first strike: no commands were on their way, no wait
    assert 1.300 < fired[1][0] <= 1.300 + det.max_defer_s  # the second waited for its commands, at most that long
    # The diagonal's drop would have passed every check had its commands not been awaited: it waited, and
    # they explained it.
    assert det.deferred_fired == 1 and det.deferred_dropped >= 1, (det.deferred_fired, det.deferred_dropped)


def test_a_heavy_rotor_struck_while_the_escs_are_at_their_limits_is_named_at_once_and_the_braking_is_not() -> None:
    """A heavy rotor (lag 140 ms) in a manoeuvre hard enough to put rotor 1's ESC at its floor and rotor 2's
    at its ceiling: the mixer clips them, the modes no longer separate a manoeuvre from a strike, and
    rotor 1 brakes as fast as its motor can. Nothing is named on the model's word while an ESC is at a
    limit; a strike on rotor 3 then (20 % in 8 ms, faster than any motor brakes itself) is named within
    a few milliseconds all the same."""
    dt, tau_s = 0.001, 0.14
    hard = [0.0, 100.0, HOVER_PCT, HOVER_PCT]
    commands = [[HOVER_PCT] * 4] * 1000 + [hard] * 400 + [[HOVER_PCT] * 4] * 600
    rows = motor_response(commands, dt, tau_s=tau_s)
    clean = [list(r) for r in rows]
    _strike(rows, 3, 1200)

    def fired_on(speeds: list[list[float]]) -> list[tuple[float, int]]:
        det = RotorResidualDetector(motor_tau_s=tau_s)
        out = []
        for k, row in enumerate(speeds):
            if k % 10 == 0 and k * dt >= det.autopilot_delay_s:
                det.autopilot_sample(k * dt, commands[k - round(det.autopilot_delay_s / dt)])
            if (e := det.update(k * dt, row)) is not None:
                out.append((round(e.t_s, 3), e.propeller))
        return out

    assert fired_on(clean) == []
    struck = fired_on(rows)
    assert [p for _, p in struck] == [3], struck
    assert 1.200 < struck[0][0] <= 1.210


def test_a_moment_decided_again_later_still_sees_the_esc_limit_it_was_in() -> None:
    """Rotor 4 is at its floor from 1.00 to 1.09 s and again from 1.50 s; rotor 1 at its ceiling at 1.04 s
    alone; one command arrives out of order. A moment at 1.05 s, decided again once newer commands (still
    at the floor) have come, is inside the first limit: every command of a span counts, not only the
    newest, which lies after the moment. Each run of commands at a limit is one span."""
    det = RotorResidualDetector()

    def send(t: float, rotor_1: float, rotor_4: float) -> None:
        det.autopilot_sample(t + det.autopilot_delay_s, [rotor_1, HOVER_PCT, HOVER_PCT, rotor_4])

    for k in range(80):
        t = round(0.8 + k * 0.01, 3)
        rotor_4 = 0.0 if 1.0 <= t < 1.095 or t >= 1.5 else HOVER_PCT
        send(t, 100.0 if t == 1.04 else HOVER_PCT, rotor_4)
        if t == 1.2:
            send(1.05, HOVER_PCT, HOVER_PCT)  # late: dropped, it neither ends nor starts a span
    spans_4 = [(round(a, 3), round(b, 3)) for a, b in det._limited[3]]
    assert spans_4 == [(1.0, 1.09), (1.5, 1.59)], spans_4
    assert [(round(a, 3), round(b, 3)) for a, b in det._limited[0]] == [(1.04, 1.04)]
    span_s = det.horizon_s + 2.0 * det.motor_tau_s
    assert det._esc_limited(1.05, span_s)
    assert det._esc_limited(0.99, span_s) is False  # before the limit began
    assert det._esc_limited(1.09 + span_s + 0.001, span_s) is False  # a span past its last command
    assert det._esc_limited(1.55, span_s)


def test_a_vehicle_with_slower_rotors_flies_attitude_gains_retuned_for_them() -> None:
    """The S5's gains on rotors with 2.5 times its inertia limit-cycle at hover; the variant's vehicle is
    retuned by the lag it measures (K_Omega / r, K_R / r^2), and faster rotors keep the S5's gains."""
    from dataclasses import replace

    from emulators.physics.params import S5_GAINS
    from emulators.physics.retune import lag_ratio
    from groundstation.lab.bench.detection import vehicle

    heavy, light = vehicle(rotor_inertia_scale=2.5), vehicle(rotor_inertia_scale=0.5)
    r = lag_ratio(replace(heavy, gains=S5_GAINS))
    assert 2.2 < r < 2.8, r  # the lag follows the inertia
    assert heavy.gains.k_omega[0] == pytest.approx(S5_GAINS.k_omega[0] / r)
    assert heavy.gains.k_r[0] == pytest.approx(S5_GAINS.k_r[0] / r**2)
    assert heavy.gains.k_r[2] == pytest.approx(S5_GAINS.k_r[2] / r)
    assert lag_ratio(light) < 0.6 and light.gains == S5_GAINS


def test_the_retune_stops_the_heavy_rotors_hover_limit_cycle() -> None:
    """Hovering at 1 m on rotors with 2.5 times the inertia: on the S5's gains the motor commands swing by
    several % (a limit cycle, before anything strikes it); on the retuned gains they hold still."""
    from dataclasses import replace

    from emulators.physics.flight import Flight, Setpoint
    from emulators.physics.params import S5_GAINS
    from groundstation.lab.bench.detection import vehicle

    def command_swing_pct(config) -> float:  # type: ignore[no-untyped-def]
        f = Flight(config)
        f.arm()
        f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
        u = []
        for _ in range(round(5.0 / f.ts)):
            f.step()
            if f.t_s >= 3.0:
                u.append(f.throttle.copy())
        return float(np.std(np.array(u), axis=0).mean())

    retuned = vehicle(rotor_inertia_scale=2.5)
    assert command_swing_pct(replace(retuned, gains=S5_GAINS)) > 4.0
    assert command_swing_pct(retuned) < 2.0
