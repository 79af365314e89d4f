"""Chapter 3's collision experiment (sections 3.4.2-3.4.3): a 1 m circle at 1 m/s through a free-hanging
foam or carbon bar, four configurations (Tombo / rigid propellers x L1 off / on).

Metrics as the seed defines them: the collision starts at the first impact (the seed reads it off the
IMU's acceleration jump; the emulator knows it exactly and also reports the IMU estimate); recovery
ends when the z error is back within 0.01 m (L1 on) or 0.02 m (L1 off) of its pre-collision mean and
stays there; maximum deviation is the largest position error in between.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from emulators.physics.flight import Flight, Setpoint, circle_reference
from emulators.physics.params import AIRFRAME, VehicleConfig, arena_noise, uncertain_tombo
from emulators.physics.world import BAR_KINDS, World
from groundstation.core.detector import DETECTORS

#: Section 3.4.2-3.4.3 means: recovery time [s], maximum deviation [m].
SEED = {
    "foam": {
        "tombo-off": (4.34, 0.324),
        "rigid-off": (3.71, 0.199),
        "rigid-on": (2.19, 0.146),
        "tombo-on": (1.57, 0.133),
    },
    "carbon": {
        "tombo-off": (4.5, 0.317),
        "rigid-off": (3.00, 0.229),
        "rigid-on": (2.52, 0.166),
        "tombo-on": (2.08, 0.135),
    },
}
CONFIGS = ("tombo-off", "rigid-off", "rigid-on", "tombo-on")
#: The seed's mean recoveries the emulator's arena air and Tombo wander are fitted to (``bench fidelity``,
#: emulators/physics/fitted.json): the foam bar without L1, rigid (the air) and Tombo (the wander). Reports
#: mark these cells fitted: agreement there is no evidence of fidelity.
FIT_BAR = "foam"
FIT_CONFIGS = ("rigid-off", "tombo-off")


def is_fitted(material: str, config: str) -> bool:
    """Whether this cell's mean recovery is one the emulator was fitted to."""
    return material == FIT_BAR and config in FIT_CONFIGS


def vehicle_for(config: str, seed: int = 0, noise: dict[str, float] | None = None) -> VehicleConfig:
    """The chapter-3 vehicle in the flight arena: its slow air disturbances for every configuration, and
    for Tombo propellers the hand-made set's uncertainties including their slow thrust wander.
    ``noise`` overrides the arena's levels (``air_force_n``, ``k_f_wander``) for a calibration fit."""
    prop, l1 = config.split("-")
    on = l1 == "on"
    base = uncertain_tombo(on) if prop == "tombo" else VehicleConfig(l1=on)
    return VehicleConfig(
        **{
            **base.__dict__,
            "propeller": prop,
            "rotor_model": "bldc",
            "airframe": AIRFRAME,
            **arena_noise(prop, seed, **(noise or {})),
        }
    )


@dataclass
class TrialResult:
    config: str
    material: str
    onset_s: float | None
    imu_onset_s: float | None
    recovery_s: float | None
    max_deviation_m: float
    crashed: bool
    #: the detectors on this trial's encoder stream at the seed's 50 Hz: detected on the right propeller
    #: within 150 ms of the first impact, and how long after it (ms)
    seed_detected: bool | None = None
    seed_latency_ms: float | None = None
    ours_detected: bool | None = None
    ours_latency_ms: float | None = None


def run_trial(
    config: str,
    material: str,
    seed: int = 0,
    lap_s: float | None = None,
    detect: bool = False,
    noise: dict[str, float] | None = None,
) -> TrialResult:
    rng = np.random.default_rng(seed)
    radius, speed, alt = 1.0, 1.0, 1.0
    # The bar hangs just outside the circle where the drone passes at t_hit, offset so an outer rotor meets it.
    hit_angle = math.pi / 2 + rng.uniform(-0.1, 0.1)
    offset = 0.2 + rng.uniform(-0.03, 0.03)
    bx, by = (radius + offset) * math.cos(hit_angle), (radius + offset) * math.sin(hit_angle)
    kind = BAR_KINDS[material]
    bar = kind.hanging([bx, by, -(alt + kind.length_m - 0.15)])
    world = World()
    f = Flight(vehicle_for(config, seed, noise), world=world)
    f.arm()
    start = circle_reference(0.0, radius, speed, alt)
    f.setpoint = Setpoint(p=start.p)
    f.run(6.0)
    period = 2 * math.pi * radius / speed
    rec_t: list[float] = []
    rec_a: list[np.ndarray] = []
    # A warm-up lap without the bar, so the pre-collision mean is steady tracking, not the entry transient.
    for k in range(round(period / f.ts)):
        f.setpoint = Setpoint(reference=circle_reference(k * f.ts, radius, speed, alt))
        f.step()
        if detect and k * f.ts > period - 1.0:  # the encoders' last second before the bar lap
            rec_t.append(f.t_s)
            rec_a.append(f.state.rotor_angle.copy())
    world.bars.append(bar)
    # Then the bar lap: the drone meets the bar once. It flies on for AFTER_ONSET_S, longer than the
    # seed's slowest mean recovery; the bar is taken out of the arena once the drone is well past it,
    # so that a second lap cannot strike it again and cut the recovery short.
    n = round((lap_s or period * 0.95) / f.ts)
    t_rel, z_err, err, acc = [], [], [], []
    onset = None
    k = 0
    while k < n or (onset is not None and k * f.ts < onset + AFTER_ONSET_S):
        t = k * f.ts
        k += 1
        if onset is not None and bar in world.bars and t > onset + BAR_REMOVED_AFTER_S and not f.state.in_contact:
            world.bars.remove(bar)
        ref = circle_reference(t, radius, speed, alt)
        f.setpoint = Setpoint(reference=ref)
        f.step()
        if detect:
            rec_t.append(f.t_s)
            rec_a.append(f.state.rotor_angle.copy())
        e = f.state.p - ref.p
        t_rel.append(t)
        z_err.append(e[2])
        err.append(float(np.linalg.norm(e)))
        acc.append(float(np.linalg.norm(f.state.accel_body)))
        if onset is None and any(p.impacts for p in f.vehicle.props):
            onset = t
        if _lost(f):
            break
    crashed = bool(_lost(f) or f.state.in_contact)
    if onset is None:
        return TrialResult(config, material, None, None, None, 0.0, crashed)
    detections = _detect(f, rec_t, rec_a, seed) if detect else {}
    tt = np.array(t_rel)
    z = np.array(z_err)
    before = (tt > onset - 1.0) & (tt < onset)
    z0 = float(z[before].mean())
    thr = 0.01 if config.endswith("on") else 0.02
    rec, recovery_end = recovery_time(tt, z, onset, z0, thr)
    window = (tt >= onset) & (tt <= (recovery_end if recovery_end is not None else tt[-1]))
    max_dev = float(np.array(err)[window].max()) if window.any() else 0.0
    a = np.array(acc)
    jump = np.where((tt >= onset - 0.5) & (np.abs(a - np.median(a[before])) > 3.0))[0]
    imu_onset = float(tt[jump[0]]) if jump.size else None
    return TrialResult(config, material, onset, imu_onset, rec, max_dev, crashed, **detections)


#: Past this tilt the vehicle is out of control (as the reaction bench's crash rule).
LOST_TILT_RAD = math.radians(70.0)


def _lost(f: Flight) -> bool:
    """A broken blade or a tilt past LOST_TILT_RAD ends the trial as a crash: what follows is a tumble (and,
    flown on, an explicit integrator spun up to hundreds of rad/s, which is not a result)."""
    return any(getattr(p, "broken", False) for p in f.vehicle.props) or f.state.r[2, 2] < math.cos(LOST_TILT_RAD)


#: How long the trial records after the first impact [s], and when the bar is taken away [s].
AFTER_ONSET_S = 12.0
BAR_REMOVED_AFTER_S = 1.5
#: How long the z error must stay inside the band for the vehicle to count as recovered: longer than
#: half a period of the L1-off altitude ringing (~0.9 s), so a zero crossing is not taken for recovery.
RECOVERY_DWELL_S = 1.0
#: A trial still out of the band when its record ends is known not to have recovered up to the record's
#: end less the dwell it would have needed: its recovery time is censored there, not dropped.
CENSOR_AT_S = AFTER_ONSET_S - RECOVERY_DWELL_S


def recovery_time(
    t: np.ndarray, z_err: np.ndarray, onset_s: float, z0: float, threshold_m: float, dwell_s: float = RECOVERY_DWELL_S
) -> tuple[float | None, float | None]:
    """Section 3.4.2's recovery: from the collision to the moment the altitude error is back within
    ``threshold_m`` of its pre-collision mean (and stays there for ``dwell_s``). Returns the recovery
    time and the instant it ends; (None, None) if the record ends first; 0 if z never left the band."""
    after = t >= onset_s
    ts, out = t[after], np.abs(z_err[after] - z0) > threshold_m
    if not out.any():
        return 0.0, onset_s
    k = int(np.argmax(out))  # first sample outside the band
    while k < len(ts):
        nxt = np.flatnonzero(~out[k:])
        if not nxt.size:
            return None, None
        start = k + int(nxt[0])  # back inside
        again = np.flatnonzero(out[start:])
        end_inside = ts[start + int(again[0])] if again.size else ts[-1]
        if end_inside - ts[start] >= dwell_s:
            return float(ts[start] - onset_s), float(ts[start])
        if not again.size:
            return None, None
        k = start + int(again[0])
    return None, None


def _detect(f: Flight, t: list[float], angles: list[np.ndarray], seed: int) -> dict[str, Any]:
    """Both detectors on the trial's encoder stream at 50 Hz (the emulated board samples the recorded
    rotor angles), scored against the first impact."""
    from emulators.scenario import collisions
    from groundstation.lab.bench.detection import RecordedFlight, score

    flight = RecordedFlight(
        "campaign", seed, np.array(t) - t[0], np.array(angles), [], t[-1] - t[0],
    )  # fmt: skip
    flight.impacts = [(ti - t[0], p) for ti, p in collisions(f)][:1]
    flight.strikes = sorted((ti - t[0], i + 1) for i, p in enumerate(f.vehicle.props) for ti in p.impact_times)
    out: dict[str, object] = {}
    for det in DETECTORS:
        s = score(flight, det, 50)
        out[f"{det}_detected"] = s.detected == 1
        out[f"{det}_latency_ms"] = round(s.latencies_s[0] * 1e3, 1) if s.latencies_s else None
    return out
