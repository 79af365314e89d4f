"""Every compiled kernel of the emulator compiled (or loaded from numba's cache) before anything starts an
emulator on a deadline: ``make test`` and ``make sim`` run ``python -m emulators.physics.warmup`` first, so that
no emulator compiles mid-test. It flies the physics, so it sits above every physics module (``kernels`` below
them all)."""

from __future__ import annotations

import time

import numpy as np

from emulators.physics.flight import Flight, Setpoint, circle_reference
from emulators.physics.kernels import CONTACT_ROW_LEN, PROP_PARAMS_LEN, full_rk4
from emulators.physics.params import VehicleConfig
from emulators.physics.world import Bar, World


def compile_all() -> float:
    """Compile (or load from the cache) every kernel by flying a few steps of each vehicle kind; seconds."""
    t0 = time.perf_counter()
    for cfg in (VehicleConfig(), VehicleConfig(rotor_model="bldc")):
        f = Flight(cfg)
        f.arm()
        f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
        f.step()
        f.setpoint = Setpoint(reference=circle_reference(0.0, 1.0, 1.0, 1.0))
        f.step()
        f.setpoint = Setpoint(attitude=np.eye(3), thrust_n=10.0)
        f.step()
    # The propeller's fine steps run only through an impact: load them now, not at the first strike (in a
    # HIL session that was a 0.5 s stall of the simulation clock at the worst moment).
    pp = np.ones(PROP_PARAMS_LEN)
    full_rk4(pp, np.zeros(7), 1e-5, 1.0, 0.0, np.zeros((2, CONTACT_ROW_LEN)))
    # The world's queries and a swinging bar: one through the vehicle's centre, a rotor and the airframe.
    f = Flight(VehicleConfig(rotor_model="bldc"), world=World(bars=[Bar(pivot=np.array([0.0, 0.1, -2.0]))]))
    f.state.p[2] = -1.0
    f.step()
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"emulator kernels ready ({compile_all():.1f} s)")
