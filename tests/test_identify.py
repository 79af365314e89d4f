"""The command model identified from speeds and commands: synthetic rotors whose lag, delay and map are
known, including ones far from the emulated vehicle's."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.core.identify import fit_motor


def rotors(
    tau_s: float, delay_s: float, exponent: float, rate_hz: float = 100.0, seconds: float = 30.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Four rotors following random-walk commands (a controller's small corrections and some steps)
    through ``u^exponent`` and a first-order lag, sampled at 1 kHz with 0.1 % noise; the commands as
    received ``delay_s`` after they were sent at ``rate_hz``."""
    rng = np.random.default_rng(seed)
    dt = 0.0005
    t = np.arange(0.0, seconds, dt)
    steps = rng.normal(0.0, 1.0, size=(len(t), 4)) + np.where(rng.random((len(t), 1)) < 0.0005, 8.0, 0.0) * (
        rng.random((len(t), 4)) - 0.5
    )
    u = np.clip(45.0 + np.cumsum(steps, axis=0) * 0.2, 20.0, 80.0)
    u -= (u - 45.0) * np.minimum(1.0, t / 5.0)[:, None] * 0.5  # stays in range
    w = np.empty_like(u)
    w[0] = 9000.0 * (u[0] / 100.0) ** exponent
    a = dt / tau_s
    for k in range(1, len(t)):
        w[k] = w[k - 1] + a * (9000.0 * (u[k - 1] / 100.0) ** exponent - w[k - 1])
    keep = slice(None, None, 2)  # 1 kHz speeds
    speeds = w[keep] * (1.0 + rng.normal(0.0, 0.001, size=w[keep].shape))
    sent = np.arange(0.0, seconds, 1.0 / rate_hz)
    idx = np.searchsorted(t, sent)
    return t[keep], speeds, sent + delay_s, u[np.clip(idx, 0, len(t) - 1)]


@pytest.mark.parametrize(
    ("tau_s", "delay_s", "exponent", "rate_hz"),
    [(0.06, 0.008, 0.45, 100.0), (0.15, 0.035, 0.6, 50.0), (0.03, 0.0, 0.5, 100.0), (0.1, 0.06, 0.35, 100.0)],
)
def test_the_fit_finds_the_lag_the_delay_and_the_map_it_was_not_told(
    tau_s: float, delay_s: float, exponent: float, rate_hz: float
) -> None:
    t, w, t_rx, u = rotors(tau_s, delay_s, exponent, rate_hz)
    fit = fit_motor(t, w, t_rx, u)
    assert fit is not None and fit.converged, fit
    # The fit's delay counts the hold of each command (half a period on average), as the detector does.
    assert fit.delay_s - 0.5 / rate_hz == pytest.approx(delay_s, abs=0.005), fit
    assert fit.tau_s == pytest.approx(tau_s, rel=0.2), fit
    assert fit.exponent == pytest.approx(exponent, rel=0.2), fit


def test_a_strike_kept_out_of_the_fit_does_not_move_it_and_no_data_is_no_fit() -> None:
    t, w, t_rx, u = rotors(0.06, 0.01, 0.45)
    struck = w.copy()
    span = (t > 12.0) & (t < 12.3)
    struck[span, 2] *= 0.6  # an obstacle brakes rotor 3: nothing the commands explain
    clean = fit_motor(t, struck, t_rx, u, exclude=[(11.95, 13.0)])
    assert clean is not None and clean.tau_s == pytest.approx(0.06, rel=0.2)
    assert fit_motor(t[:1], w[:1], t_rx, u) is None
    assert fit_motor(t, w, t_rx[:1], u[:1]) is None


def test_speeds_that_do_not_follow_the_commands_do_not_converge() -> None:
    t, w, t_rx, u = rotors(0.06, 0.01, 0.45)
    rng = np.random.default_rng(5)
    unrelated = 4400.0 * (1.0 + rng.normal(0.0, 0.005, size=w.shape))
    fit = fit_motor(t, unrelated, t_rx, u)
    assert fit is None or not fit.converged


def test_the_detectors_buffer_hands_the_fit_what_came_in_oldest_first_across_its_wrap() -> None:
    from groundstation.core.identify import MotorData, fit_snapshot

    t, w, t_rx, u = rotors(0.06, 0.01, 0.45, seconds=40.0)
    data = MotorData(window_s=20.0)
    j = 0
    for k in range(len(t)):
        while j < len(t_rx) and t_rx[j] <= t[k]:
            data.add_commands(t_rx[j], u[j])
            j += 1
        data.add_speeds(t[k], w[k])
    snap = data.snapshot()
    assert snap is not None
    ts, _, tcs, _, _ = snap
    assert np.all(np.diff(ts) > 0) and np.all(np.diff(tcs) > 0)
    assert ts[-1] == pytest.approx(t[-1], abs=0.006) and ts[0] == pytest.approx(t[-1] - 20.0, abs=0.02)
    fit = fit_snapshot(snap)
    assert fit is not None and fit.converged and fit.tau_s == pytest.approx(0.06, rel=0.2)
    data.add_speeds(1.0, w[0])  # the board's clock started again: the old flight is dropped
    assert data.snapshot() is None
