"""Section 4.1.2's bench, emulated: one propeller struck by the falling force gauge, its speed read as the
bench's 250 Hz encoder reads it (Table 4.3's minimum speeds), and section 4.3.2.2's struck-rotor windows."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from emulators.physics.params import BENCH_ENCODER_WINDOW_S
from emulators.physics.propeller import TWO_PI, PlanarObstacle, PropellerLog, TomboPropeller
from groundstation.core import protocol

#: "Recovered its shape" as the seed's high-speed video shows it: wings back within ~9 degrees.
SHAPE_RECOVERED_RAD = 0.15


@dataclass(frozen=True)
class EncoderMinimum:
    """The lowest window speed an encoder reports after an impact, over the window phases it can have."""

    mean_rad_s: float  # over phases: what one bench run reads on average
    low_rad_s: float
    high_rad_s: float
    t_min_s: float  # mean time from the impact to the end of the slowest window


def encoder_window_minimum(
    t_s: list[float],
    angle_rad: list[float],
    t_impact_s: float,
    window_s: float = BENCH_ENCODER_WINDOW_S,
    counts_per_rev: int = protocol.counts_per_rev(protocol.DEFAULT_PPR),
    phases: int = 40,
) -> EncoderMinimum:
    """Why not the instantaneous minimum: the seed's bench read the speed from encoder counts in 4 ms
    windows whose phase to the impact was chance, so a dip shorter than a window shows shallower. Each
    phase places windows from one window before the impact to the end of the log; counts are whole."""
    count_rad = TWO_PI / counts_per_rev

    def count_at(x: float) -> int:
        # angle_rad is sampled at t_s (increasing); linear between samples.
        k = bisect.bisect_right(t_s, x) - 1
        if k + 1 >= len(t_s):
            return math.floor(angle_rad[-1] / count_rad)
        f = (x - t_s[k]) / (t_s[k + 1] - t_s[k])
        return math.floor((angle_rad[k] + f * (angle_rad[k + 1] - angle_rad[k])) / count_rad)

    minima: list[tuple[float, float]] = []
    for p in range(phases):
        start = t_impact_s - window_s + window_s * p / phases
        k_start = count_at(start)
        best = (math.inf, 0.0)
        while start + window_s <= t_s[-1]:
            end = start + window_s
            k_end = count_at(end)
            speed = (k_end - k_start) * count_rad / window_s
            if speed < best[0]:
                best = (speed, end - t_impact_s)
            start, k_start = end, k_end
        minima.append(best)
    speeds = [m[0] for m in minima]
    return EncoderMinimum(
        mean_rad_s=sum(speeds) / len(speeds),
        low_rad_s=min(speeds),
        high_rad_s=max(speeds),
        t_min_s=sum(m[1] for m in minima) / len(minima),
    )


@dataclass
class ImpactResult:
    w0: float
    min_w: float  # the hub's instantaneous minimum (the model's own)
    t_min_s: float
    impacts: int
    impact_times_s: list[float]
    peak_force_n: float
    shape_recovery_s: float
    speed_recovery_s: float
    encoder_min: EncoderMinimum  # as the bench's 250 Hz encoder reads it: Table 4.3's measure


def impact_experiment(
    w0_rad_s: float,
    present_s: float = 0.025,
    radius_m: float | None = None,
    duration_s: float = 1.2,
    propeller: TomboPropeller | None = None,
) -> ImpactResult:
    """Section 4.1.2's bench test: the propeller free-runs at w0, an obstacle enters the disc for present_s."""
    p = propeller or TomboPropeller()
    v = p.voltage_for_speed(w0_rad_s)
    p.spin_up(v)
    p.w1 = w0_rad_s
    r = radius_m if radius_m is not None else p.links.l1 + p.contact_params.l_c
    # Enter the disc just ahead of wing 2, so the first impact comes within a few degrees.
    t_in = 0.0005
    obs = PlanarObstacle(r, 0.6, lambda t: t_in <= t < t_in + present_s)
    p.th1 = 0.0
    p.log = PropellerLog()
    p.step(duration_s, v, obs)
    log = p.log
    w = log.w1
    k_min = min(range(len(w)), key=w.__getitem__)
    t_min = log.t[k_min]
    first = p.impact_times[0] if p.impact_times else t_in
    deformed = [
        t for t, a, b in zip(log.t, log.theta2, log.theta3, strict=True) if max(abs(a), abs(b)) > SHAPE_RECOVERED_RAD
    ]
    shape_rec = (deformed[-1] - first) if deformed else 0.0
    rec = next((t for t, x in zip(log.t, w, strict=True) if t > t_min and x >= 0.98 * w0_rad_s), log.t[-1])
    return ImpactResult(
        w0=w0_rad_s,
        min_w=w[k_min],
        t_min_s=t_min - first,
        impacts=p.impacts,
        impact_times_s=[t - first for t in p.impact_times],
        peak_force_n=p.peak_force_n,
        shape_recovery_s=shape_rec,
        speed_recovery_s=rec - first,
        encoder_min=encoder_window_minimum(log.t, log.angle, first),
    )


def window_speeds(
    w0_rad_s: float, collision_fraction: float, window_s: float = 0.02, windows_after: int = 3, present_s: float = 0.025
) -> list[float]:
    """Section 4.2.3: encoder speeds (rpm, 20 ms windows) around an impact that covers ``collision_fraction``
    of its window (0.1 = the impact comes 18 ms into a 20 ms window). Returns the window before, the one
    with the impact, and ``windows_after - 1`` more."""
    p = TomboPropeller()
    v = p.voltage_for_speed(w0_rad_s)
    p.spin_up(v)
    p.w1 = w0_rad_s
    r = p.links.l1 + p.contact_params.l_c
    # With the wings straight, wing 2's strike point is at the hub angle: it reaches 0.6 rad at t_hit.
    t_hit = 0.6 / w0_rad_s
    t_window_start = t_hit - (1.0 - collision_fraction) * window_s
    t_in = t_hit - 0.0002
    obs = PlanarObstacle(r, 0.6, lambda t: t_in <= t < t_in + present_s)
    # Start one window before the impact's window, with θ1(t) = w0 t.
    t0 = t_window_start - window_s
    p.t = t0
    p.th1 = (w0_rad_s * t0) % TWO_PI
    speeds = []
    for _ in range(windows_after + 1):
        before = p.angle_total
        p.step(window_s, v, obs)
        speeds.append((p.angle_total - before) / window_s * 60.0 / TWO_PI)
    return speeds
