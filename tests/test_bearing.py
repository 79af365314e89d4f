"""Obstacle bearing from the blade angle: the onset between frames, the blade angle from the index latch,
the wing chosen by the prior, and `tombo-gs bench bearing` as a user runs it."""

from __future__ import annotations

import math
import re
import subprocess

from hypothesis import given
from hypothesis import strategies as st

from groundstation.core.bearing import (
    TWO_PI,
    CountSample,
    _pulse_deficit,
    angle_error_rad,
    blade_angle_rad,
    estimate_bearing,
    find_onset,
)
from groundstation.lab.bench.bearing import run_impact

CPR = 8192


def stream(rate_hz: float, rate_cps: float, onset_s: float | None, pulse_s: float = 0.002, drop_cps: float = 0.0,
           seconds: float = 0.2, index_every: int = CPR, phase_s: float = 0.0) -> list[CountSample]:  # fmt: skip
    """Counts of a rotor turning at ``rate_cps`` that a half-sine pulse slows by ``drop_cps`` at ``onset_s``."""
    out = []
    t = phase_s
    while t <= seconds:
        c = rate_cps * t
        if onset_s is not None:
            c -= drop_cps * pulse_s * _pulse_deficit((t - onset_s) / pulse_s)
        count = math.floor(c)
        out.append(CountSample(t, count, count - count % index_every))
        t += 1.0 / rate_hz
    return out


def test_a_steady_rotor_has_no_onset() -> None:
    assert find_onset(stream(1000, 600_000, None)) is None


def test_the_onset_is_found_between_frames_at_1khz() -> None:
    for onset in (0.1003, 0.1006, 0.1009):
        found = find_onset(stream(1000, 600_000, onset, drop_cps=150_000))
        assert found is not None and abs(found.t_s - onset) < 0.0002, (onset, found)


def test_the_blade_angle_counts_from_the_index_pulse() -> None:
    assert blade_angle_rad(CPR * 7 + CPR // 4, CPR * 7, CPR) == math.pi / 2
    assert math.isclose(blade_angle_rad(CPR * 7 + CPR // 4, CPR * 7, CPR, index_angle_rad=math.pi), 1.5 * math.pi)


def test_the_prior_picks_the_wing_on_its_side() -> None:
    # onset at 0.1005 s: wing 0 is then at 0.1005 * 600000 counts past the index (mod one revolution)
    s = stream(1000, 600_000, 0.1005, drop_cps=150_000)
    wing0 = (0.1005 * 600_000 % CPR) / CPR * TWO_PI
    near = estimate_bearing(s, CPR, prior_rad=(wing0,))
    far = estimate_bearing(s, CPR, prior_rad=(wing0 + math.pi,))
    assert near is not None and far is not None
    assert near.wing == 0 and far.wing == 1
    assert angle_error_rad(near.bearing_rad, wing0) < math.radians(6.0)
    assert angle_error_rad(far.bearing_rad, wing0 + math.pi) < math.radians(6.0)


@given(
    st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(-(2**31), 2**31), st.integers(-(2**31), 2**31)), max_size=40)
)
def test_any_stream_gives_an_estimate_or_none_never_an_error(rows: list[tuple[float, int, int]]) -> None:
    samples = [CountSample(t, c, i) for t, c, i in sorted(rows)]
    est = estimate_bearing(samples, CPR, prior_rad=(0.0,))
    assert est is None or 0.0 <= est.bearing_rad < TWO_PI


def test_an_emulated_impact_read_at_1khz_points_at_the_obstacle() -> None:
    """The chapter-4.1 propeller struck by foam and by the padded carbon bar: the estimate is within the
    hub rule's quadrant in most impacts (the bench's distribution is the figure; this pins the path)."""
    results = [run_impact(seed, 1000) for seed in range(12)]
    errors = sorted(r.error_deg for r in results if r.error_deg is not None)
    assert len(errors) == 12
    assert errors[len(errors) // 2] < 15.0


def test_bench_bearing_prints_one_line_per_rate(tombo_gs: list[str]) -> None:
    out = subprocess.run(
        [*tombo_gs, "bench", "bearing", "--impacts", "6", "--workers", "1", "--flights", "1"],
        capture_output=True, text=True, timeout=300, check=True,
    ).stdout  # fmt: skip
    lines = re.findall(r"^bearing error at (\d+) Hz: median ([0-9.]+) deg, p90 ([0-9.]+) deg \(n=(\d+)\)$", out, re.M)
    assert [int(r[0]) for r in lines] == [50, 250, 1000]
    assert all(int(r[3]) == 6 for r in lines)
    # One pass flight per rule, hub rule and bearing, on the same seed.
    rows = re.findall(r"^ours\s+(hub|bearing)\s+1\s+1/1\s+0\s+0\s+([0-9.]+) / ", out, re.M)
    assert [r[0] for r in rows] == ["hub", "bearing"], out
    # One flight's detour is the bench's sample, not its claim (a marginal flight moves with any change to
    # the physics): that the bearing's detour is shorter is the planner's unit test and the 60-flight table.
    assert all(0.0 < float(r[1]) < 5.0 for r in rows), out
    assert re.search(r"^detour with the bearing \(ours\): -?\d+ % shorter \(p50\)$", out, re.M)
    bad = subprocess.run([*tombo_gs, "bench", "bearing", "--flights", "1", "--detectors", "psychic"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert bad.returncode != 0 and "unknown detector 'psychic'" in bad.stderr


def test_a_rotor_its_controller_slows_gets_no_bearing() -> None:
    """After a strike the other rotors rebalance, and a detector may flag one of them: its rate falls a
    few per cent over milliseconds, where a struck Tombo hub loses a quarter. No bearing for that."""
    rate = 600_000.0  # counts per second, hover speed at 2048 PPR
    samples = []
    t, count = 0.0, 0.0
    for k in range(40):
        slowing = 0.0 if k < 20 else min(0.04, 0.004 * (k - 20))  # 4 % in 10 ms: the motor's time constant
        count += rate * (1.0 - slowing) * 0.001
        t += 0.001
        samples.append(CountSample(t, int(count), 0))
    assert find_onset(samples) is not None  # it is a slowing the onset finder sees ...
    assert estimate_bearing(samples, 8192) is None  # ... and not an obstacle's


def test_the_pipeline_gives_each_detection_its_bearing_from_index_frames() -> None:
    """The service's pipeline on a board stream with INDEX frames: four rotors at hover speed, the
    chapter-4.1 propeller of one of them struck (the bench's impact, its fine-grained angle history), the
    others steady. After the detection the pipeline gives the obstacle's bearing from that hub in the body
    frame; without INDEX frames (an old board) the same stream gives the same detection and no bearing."""
    import numpy as np

    from emulators.physics.propeller import PlanarObstacle, PropellerLog, TomboPropeller
    from emulators.physics.world import MATERIALS
    from groundstation.core.detector import make_detector
    from groundstation.core.frames import PROPELLERS, prop_angle_to_body
    from groundstation.core.pipeline import EncoderPipeline
    from groundstation.core.protocol import Counts, Frame, Index

    errors = []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        rotor = int(rng.integers(0, 4))
        spin = PROPELLERS[rotor].spin
        w0 = 4400.0 * TWO_PI / 60.0
        arm = prop_angle_to_body(math.atan2(PROPELLERS[rotor].y_sign, PROPELLERS[rotor].x_sign), spin)
        bearing = (arm + rng.uniform(-1.2, 1.2)) % TWO_PI
        p = TomboPropeller()
        v = p.voltage_for_speed(w0)
        p.spin_up(v)
        p.th1 = rng.uniform(0.0, TWO_PI)
        p.angle_total = p.th1  # the encoder's zero at wing 0's index angle
        t_hit = 0.3 + rng.uniform(0.0, 0.01)
        obs = PlanarObstacle(0.08, bearing, lambda t, t0=t_hit: t0 <= t < t0 + 0.04, contact=MATERIALS["foam"])
        p.log = PropellerLog()
        p.step(0.45, v, obs)
        t_log, a_log = np.array(p.log.t), np.array(p.log.angle)
        results = {True: [], False: []}
        for with_index in (True, False):
            pipe = EncoderPipeline(make_detector("ours"))
            for k in range(1, 450):
                t = k / 1000.0
                steady = w0 * t
                angles = [steady, steady, steady, steady]
                angles[rotor] = float(np.interp(t, t_log, a_log))
                counts = tuple(
                    math.floor(spin_i * a / TWO_PI * CPR) for spin_i, a in zip((1, 1, -1, -1), angles, strict=True)
                )
                latched = tuple(
                    math.floor(spin_i * (a // TWO_PI) * CPR) for spin_i, a in zip((1, 1, -1, -1), angles, strict=True)
                )
                r = pipe.process(Frame(k, 350_000 + k * 1000, Counts(counts)))
                if r.event is not None:
                    results[with_index].append(("event", r.event.propeller))
                if r.bearing is not None:
                    results[with_index].append(("bearing", r.bearing))
                if with_index:
                    pipe.process(Frame(k, 350_000 + k * 1000, Index(latched, 0x0F)))
        events = [x for x in results[True] if x[0] == "event"]
        assert events == [x for x in results[False] if x[0] == "event"]  # the index changes no detection
        assert not [x for x in results[False] if x[0] == "bearing"]
        found = [x[1] for x in results[True] if x[0] == "bearing"]
        if events and events[0][1] == rotor + 1:
            assert found and found[0].propeller == rotor + 1
            truth = prop_angle_to_body(p.impact_obstacles[0][0], spin)
            errors.append(math.degrees(angle_error_rad(found[0].bearing_body_rad, truth)))
    assert len(errors) >= 6, errors
    assert sorted(errors)[len(errors) // 2] < 12.0, errors
