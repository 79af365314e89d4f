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
        [*tombo_gs, "bench", "bearing", "--impacts", "6", "--workers", "1"],
        capture_output=True, text=True, timeout=300, check=True,
    ).stdout  # fmt: skip
    lines = re.findall(r"^bearing error at (\d+) Hz: median ([0-9.]+) deg, p90 ([0-9.]+) deg \(n=(\d+)\)$", out, re.M)
    assert [int(r[0]) for r in lines] == [50, 250, 1000]
    assert all(int(r[3]) == 6 for r in lines)
