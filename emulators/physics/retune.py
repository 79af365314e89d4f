"""A vehicle's attitude gains retuned for its rotors' lag, as a lab retunes a vehicle before flying it.

The S5's gains (``params.S5_GAINS``) place the attitude poles for its 56 ms rotors. A vehicle whose
rotors lag more, flown on them, limit-cycles: with 2.5 times the rotor inertia the emulated S5 hovers
with its motor commands swinging before anything strikes it, and the controller's answer to a strike
drives its ESCs to their floor and ceiling. No lab flies that; PX4's tuning guide has the rate gains
lowered until the oscillation stops. This is that retune as a rule: the attitude loop
(J s^2 + K_Omega s + K_R) keeps its damping and its bandwidth's ratio to the rotors' (K_Omega / r,
K_R / r^2 on roll and pitch; on yaw, whose rate loop ``params`` sets from the rotors' lag, K_Omega and
K_R / r), where r is the rotors' lag over the nominal rotor's, both measured on the physics. Faster
rotors keep their gains: a vehicle that flies well is not retuned.

``retuned_for_rotors`` takes a configuration whose gains were tuned for the nominal rotor (every
caller builds one from the scenario or the S5's), once: the lag it measures is the rotors', whatever
the gains, so a second application would lower them again.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

from emulators.physics.params import ControlGains, VehicleConfig

#: how long after the step the speed is followed, per unit of the rotor's inertia over its KV scale [s]
_FOLLOW_S = 1.0


def rotor_lag_s(config: VehicleConfig, step_pct: tuple[float, float] = (42.0, 46.0)) -> float:
    """A rotor's lag about hover as the physics answers: the 63 % rise time of its speed after a small
    command step (the physics' own answer, not a parameter of it). Only what moves the rotor is kept
    in the cache key: the controller, the air and the seeds do not."""
    rotor_only = replace(
        config, air_force_n=0.0, k_f_wander=0.0, noise_seed=0, gains=ControlGains(), l1=True, air_tau_s=1.0,
        k_f_wander_tau_s=1.0,
    )  # fmt: skip
    return _lag_s(rotor_only, step_pct)


@lru_cache(maxsize=32)
def _lag_s(config: VehicleConfig, step_pct: tuple[float, float]) -> float:
    from emulators.physics.vehicle import Vehicle

    motor = Vehicle(config)
    dt, before_s = 0.00025, 1.5
    after_s = _FOLLOW_S * max(1.0, config.rotor_inertia_scale / config.motor_kv_scale)
    w = []
    for k in range(int((before_s + after_s) / dt)):
        motor.step(dt, [step_pct[0] if k * dt < before_s else step_pct[1]] * 4)
        w.append(motor.state.rotor_w[0])
    k0 = int(before_s / dt)
    w0, w1 = w[k0 - 1], w[-1]
    rise = next((k for k in range(k0, len(w)) if (w[k] - w0) >= 0.632 * (w1 - w0)), None)
    if rise is None or not w1 > w0:
        raise ValueError(
            f"the rotor (inertia x{config.rotor_inertia_scale:g}, KV x{config.motor_kv_scale:g}) did not answer "
            f"a {step_pct[0]:g} -> {step_pct[1]:g} % step: choose scales nearer 1"
        )
    return (rise - k0 + 1) * dt


def lag_ratio(config: VehicleConfig) -> float:
    """The rotors' lag over that of the same vehicle with the nominal rotor."""
    if config.rotor_inertia_scale == 1.0 and config.motor_kv_scale == 1.0:
        return 1.0
    nominal = replace(config, rotor_inertia_scale=1.0, motor_kv_scale=1.0)
    return rotor_lag_s(config) / rotor_lag_s(nominal)


def retuned_for_rotors(config: VehicleConfig) -> VehicleConfig:
    """``config`` with its attitude gains lowered for rotors slower than the nominal (see the module)."""
    r = lag_ratio(config)
    if r <= 1.0:
        return config
    g = config.gains
    k_r = (g.k_r[0] / r**2, g.k_r[1] / r**2, g.k_r[2] / r)
    k_omega = (g.k_omega[0] / r, g.k_omega[1] / r, g.k_omega[2] / r)
    return replace(config, gains=replace(g, k_r=k_r, k_omega=k_omega))
