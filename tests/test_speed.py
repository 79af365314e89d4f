"""Speeds from counts: the seed's 20 ms windows, 1 kHz frames, and every counter wrap."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from groundstation.core.speed import SpeedEstimator, wrap_delta
from tests.seedframes import frames_for_rpm


def feed(est: SpeedEstimator, frames):  # type: ignore[no-untyped-def]
    return [est.update(f.t_us, f.body.counts) for f in frames]


def test_twenty_ms_windows_read_back_the_seed_speeds() -> None:
    rows = [[4600, 3975, 3650, 4450]] * 3
    ups = feed(SpeedEstimator(), frames_for_rpm(rows))
    assert ups[0].rpm is None  # nothing to compare the first sample with
    for u in ups[1:]:
        assert u.rpm == pytest.approx((4600, 3975, 3650, 4450), abs=0.5)
        assert u.block_rpm == pytest.approx(u.rpm)


def test_one_khz_frames_give_a_sliding_speed_every_frame_and_a_block_speed_every_20_ms() -> None:
    rows = [[5000, 5000, 5000, 5000]] * 200
    ups = feed(SpeedEstimator(window_s=0.02), frames_for_rpm(rows, period_s=0.001))
    sliding = [u for u in ups if u.rpm is not None]
    blocks = [u for u in ups if u.block_rpm is not None]
    assert len(sliding) == 200
    assert len(blocks) == 10
    assert all(u.rpm == pytest.approx((5000,) * 4, abs=5) for u in sliding[25:])
    assert all(u.block_rpm == pytest.approx((5000,) * 4, abs=1) for u in blocks)


def test_one_ms_window_at_one_khz() -> None:
    rows = [[6000, 6000, 6000, 6000]] * 50
    ups = feed(SpeedEstimator(window_s=0.001), frames_for_rpm(rows, period_s=0.001))
    assert sum(u.block_rpm is not None for u in ups) == 50
    assert ups[-1].rpm == pytest.approx((6000,) * 4, abs=30)  # one count is 7.3 rpm at 1 ms


def test_counts_and_board_time_wrap_without_a_glitch() -> None:
    rows = [[7500, 7500, 7500, 7500]] * 10
    frames = frames_for_rpm(rows, t0_us=0xFFFF_FFFF - 50_000)
    # Start the counters just below the int32 limit so they wrap too.
    base = 2**31 - 30_000
    est = SpeedEstimator()
    out = []
    for f in frames:
        counts = tuple(((c + base + 2**31) % 2**32) - 2**31 for c in f.body.counts)
        out.append(est.update(f.t_us, counts))
    assert any(f.t_us < 100_000 for f in frames)  # board time wrapped
    for u in out[1:]:
        assert u.rpm == pytest.approx((7500,) * 4, abs=0.5)


def test_reverse_rotation_reports_the_speed_magnitude() -> None:
    est = SpeedEstimator()
    est.update(0, (0, 0, 0, 0))
    u = est.update(20_000, (-2731, 2731, -2731, 2731))
    assert u.rpm == pytest.approx((1000.3,) * 4, abs=0.5)


def test_board_time_going_backwards_restarts_the_windows() -> None:
    est = SpeedEstimator()
    est.update(1_000_000, (0, 0, 0, 0))
    est.update(1_020_000, (1000, 0, 0, 0))
    u = est.update(500, (5, 5, 5, 5))  # the board rebooted
    assert u.rpm is None
    u = est.update(20_500, (2736, 2736, 2736, 2736))
    assert u.rpm == pytest.approx((1000.0,) * 4, abs=1)


@given(st.integers(0, 2**32 - 1), st.integers(-(2**30), 2**30))
def test_wrap_delta_inverts_modular_addition(before: int, step: int) -> None:
    assert wrap_delta((before + step) % 2**32, before) == step


def test_window_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError):
        SpeedEstimator(window_s=10.0)
