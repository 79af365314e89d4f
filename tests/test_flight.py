"""The emulated drone's physics and controller, lock-step: hover, steps, L1 under chapter-3 uncertainties."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from emulators.physics.control import Allocator
from emulators.physics.flight import Flight, Setpoint, circle_reference
from emulators.physics.params import AIRFRAME, THRUST_RIGID, THRUST_TOMBO, TOMBO, VehicleConfig, uncertain_tombo
from emulators.physics.vehicle import Vehicle
from groundstation.core.frames import mixer_matrix
from groundstation.lab.bench.drone import tracking_rmse


def hover(config: VehicleConfig | None = None, seconds: float = 8.0) -> Flight:
    f = Flight(config or VehicleConfig(), log=True)
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(seconds)
    return f


def test_thrust_curve_is_table_3_3_and_inverts() -> None:
    assert float(THRUST_TOMBO.thrust_n(30.0)) == pytest.approx(0.0007729 * 900 + 0.05808 * 30)
    assert float(THRUST_RIGID.thrust_n(10.0)) == pytest.approx(0.003969 * 100 + 0.01729 * 10)
    for curve in (THRUST_TOMBO, THRUST_RIGID):
        x = np.linspace(0.0, 100.0, 41)
        # The two fits of Table 3.3 do not meet exactly at 22.5 % (Tombo: 1.705 N vs 1.698 N), so the
        # inverse is exact everywhere but within 0.1 % of throttle around the split.
        assert curve.throttle_pct(curve.thrust_n(x)) == pytest.approx(x, abs=0.1)
    # Close to Table 3.2's measured points (Tombo at 30 % made 2.45 N, rigid at 30 % 3.46 N).
    assert float(THRUST_TOMBO.thrust_n(30.0)) == pytest.approx(2.45, rel=0.05)
    assert float(THRUST_RIGID.thrust_n(30.0)) == pytest.approx(3.46, rel=0.05)


def test_mixer_follows_eq_3_8() -> None:
    a = mixer_matrix(0.345, 0.26, TOMBO.c_mf)
    assert a[0].tolist() == [1, 1, 1, 1]
    assert a[1] == pytest.approx([-0.1725, 0.1725, 0.1725, -0.1725])
    assert a[2] == pytest.approx([0.13, -0.13, 0.13, -0.13])
    assert a[3] == pytest.approx([TOMBO.c_mf, TOMBO.c_mf, -TOMBO.c_mf, -TOMBO.c_mf])


def test_allocation_reproduces_the_commanded_thrust_and_moment() -> None:
    alloc = Allocator(VehicleConfig())
    throttle, f = alloc.throttle(12.0, np.array([0.05, -0.03, 0.01]))
    a = mixer_matrix(AIRFRAME.l_m, AIRFRAME.d_m, TOMBO.c_mf)
    assert a @ f == pytest.approx([12.0, 0.05, -0.03, 0.01])
    assert THRUST_TOMBO.thrust_n(throttle) == pytest.approx(f)


def test_disarmed_vehicle_rests_on_the_ground_and_never_falls_through() -> None:
    v = Vehicle()
    for _ in range(2000):
        v.step(0.00125, np.zeros(4))
    assert v.state.p[2] == 0.0 and v.state.on_ground
    assert np.all(v.state.rotor_w == 0.0)


def test_hover_holds_the_setpoint_within_2_cm_rms() -> None:
    f = hover(seconds=10.0)
    t, p, _ = f.log.arrays()  # type: ignore[union-attr]
    err = p[t > 5.0] - np.array([0.0, 0.0, -1.0])
    rms = math.sqrt(float(np.mean(np.sum(err**2, axis=1))))
    assert rms < 0.02
    assert not f.state.on_ground
    # Rotor speeds near the seed's hover speeds (~4000-4700 rpm) and the motors spin the right way.
    assert np.all((f.state.rotor_rpm > 3500) & (f.state.rotor_rpm < 5000))
    assert np.sign(np.diff(f.vehicle.state.rotor_angle[[0, 2]])) != 0


def test_step_response_settles_without_large_overshoot() -> None:
    f = hover(seconds=6.0)
    f.log = None
    f.setpoint = Setpoint(p=np.array([2.0, 0.0, -1.0]))
    xs = []
    for _ in range(int(6.0 / f.ts)):
        f.step()
        xs.append(f.state.p[0])
    xs_arr = np.array(xs)
    assert xs_arr.max() < 2.0 * 1.1  # < 10 % overshoot
    assert abs(xs_arr[-1] - 2.0) < 0.03
    rise = np.argmax(xs_arr > 1.8) * f.ts
    assert 0.5 < rise < 3.0


def circle_rmse(config: VehicleConfig) -> np.ndarray:
    """The 1 m/s circle of Table 3.5, flown by the same code as ``tombo-gs bench l1``."""
    return tracking_rmse(config, lambda t: circle_reference(t, 1.0, 1.0, 1.0), seconds=16.0)


def test_l1_cuts_z_error_by_five_times_under_tombo_uncertainties_like_table_3_5() -> None:
    off = circle_rmse(uncertain_tombo(l1=False))
    on = circle_rmse(uncertain_tombo(l1=True))
    assert off[2] / on[2] >= 5.0
    assert on[0] <= off[0] * 1.05 and on[1] <= off[1] * 1.05


def test_battery_sags_under_load() -> None:
    f = hover(seconds=5.0)
    assert f.state.voltage < AIRFRAME.v_nom - 0.1
    assert f.state.current_a > 5.0


def test_external_force_is_rejected_better_with_l1() -> None:
    errs = []
    for l1 in (False, True):
        f = hover(VehicleConfig(l1=l1), seconds=4.0)
        f.vehicle.external_force_ned = np.array([0.0, 0.0, 2.0])  # 2 N pushing down
        f.run(4.0)
        errs.append(abs(f.state.p[2] + 1.0))
    assert errs[1] < errs[0] / 3


def test_the_rotation_update_is_a_rotation_and_rotates_about_its_axis() -> None:
    """The rigid body's attitude step (Rodrigues, compiled): orthonormal, det +1, and a turn of theta
    about z maps x to (cos theta, sin theta); tiny angles take the first-order branch."""
    from emulators.physics.kernels import expm_so3

    for w in ((0.3, -0.2, 0.9), (1e-10, 0.0, -1e-10), (0.0, 0.0, math.pi / 2)):
        r = expm_so3(*w)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and abs(np.linalg.det(r) - 1.0) < 1e-12
    assert np.allclose(expm_so3(0.0, 0.0, 0.4) @ [1.0, 0.0, 0.0], [math.cos(0.4), math.sin(0.4), 0.0])


def test_the_compiled_kernels_compute_exactly_what_their_python_does() -> None:
    """numba compiles the emulator's inner loops; with NUMBA_DISABLE_JIT=1 the same functions run as plain
    Python. A flight through a bar strike (controller, rigid body, rotors, the propeller's fine steps
    through the impact) ends in the same state to the last bit both ways: nothing reassociated, no term
    dropped by the compiler."""
    code = (
        "import numpy as np\n"
        "from emulators.physics.flight import Flight, Setpoint\n"
        "from emulators.physics.params import VehicleConfig\n"
        "from emulators.physics.world import Bar, World\n"
        "world = World(bars=[Bar(pivot=np.array([0.6, -0.17, -2.2]), material='foam', mass_kg=0.15)])\n"
        "f = Flight(VehicleConfig(rotor_model='bldc'), world=world)\n"
        "f.arm(); f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0])); f.run(3.0)\n"
        "f.setpoint = Setpoint(p=np.array([1.2, 0.0, -1.0])); f.run(1.5)\n"
        "s = f.state\n"
        "print(repr([*s.p.tolist(), *s.v.tolist(), *s.omega.tolist(), *s.rotor_w.tolist()]))\n"
        "print(sum(p.impacts for p in f.vehicle.props))\n"
    )
    runs = {}
    for jit in ("0", "1"):
        env = {**os.environ, "NUMBA_DISABLE_JIT": "0" if jit == "1" else "1"}
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        runs[jit] = out.stdout.split()
    assert runs["0"] == runs["1"]
    assert int(runs["1"][-1]) >= 1  # the bar was struck


def test_l1_does_not_wind_up_against_a_saturated_mixer() -> None:
    """Algorithm 3.1's predictor is driven by the input the vehicle gets. When the mixer saturates (a struck
    rigid rotor, the vehicle knocked over) that is less than u_c + u_ad; a predictor fed the demand took
    the shortfall for an uncertainty and wound up: this chapter-3 carbon trial (rigid, L1 on, seed 20)
    coned at 45 deg tilt with a yaw estimate of 1.2 N m and ended 9.9 m off the circle."""
    from groundstation.lab.bench.chapter3 import run_trial

    r = run_trial("rigid-on", "carbon", seed=20)
    assert r.onset_s is not None and not r.crashed
    assert r.recovery_s is not None and r.max_deviation_m < 0.6


def test_the_s5_rotor_answers_like_its_yaw_loop_assumes_and_the_yaw_loop_is_half_as_fast() -> None:
    """S5_ROTOR_TAU_S is what the chapter-4.1 rotor does about hover (63 % of a small voltage step), and the
    S5's yaw rate loop is set to half that bandwidth, with PX4's yaw angle gain on top."""
    from emulators.physics.params import PX4_MC_YAW_P, S5_AIRFRAME, S5_GAINS, S5_ROTOR_TAU_S
    from emulators.physics.propeller import TomboPropeller

    prop = TomboPropeller()
    prop.spin_up(prop.voltage_for_speed(460.0))
    w0, target, t_s, dt = prop.w1, 500.0, 0.0, 0.0005
    v = prop.voltage_for_speed(target)
    while prop.w1 - w0 < 0.632 * (target - w0) and t_s < 1.0:
        prop.free_step(dt, v)
        t_s += dt
    assert t_s == pytest.approx(S5_ROTOR_TAU_S, rel=0.1)
    bandwidth = S5_GAINS.k_omega[2] / S5_AIRFRAME.inertia_kgm2[2]
    assert bandwidth == pytest.approx(0.5 / S5_ROTOR_TAU_S)
    assert S5_GAINS.k_r[2] == pytest.approx(PX4_MC_YAW_P * S5_GAINS.k_omega[2])


def test_a_heavier_rotor_answers_its_command_later_and_a_weaker_motor_turns_slower() -> None:
    """The held-out vehicles of ``bench detector --variants``: the ESC maps a command as for the nominal
    rotor, so 2.5 times the inertia is ~2.5 times the lag, and 0.8 times the KV a slower rotor at the
    same command."""
    from emulators.physics.params import VehicleConfig
    from emulators.physics.vehicle import Vehicle

    def step(**scales: float) -> tuple[float, float]:
        v = Vehicle(VehicleConfig(rotor_model="bldc", **scales))
        dt, w = 0.0025, []
        for k in range(int(1.5 / dt)):
            v.step(dt, [40.0 if k * dt < 1.0 else 50.0] * 4)
            w.append(v.state.rotor_w[0])
        w0, w1 = w[int(0.99 / dt)], w[-1]
        rise = next(k for k in range(int(1.0 / dt), len(w)) if w[k] - w0 >= 0.632 * (w1 - w0))
        return (rise - int(1.0 / dt)) * dt, w0

    tau, w40 = step()
    tau_heavy, w40_heavy = step(rotor_inertia_scale=2.5)
    tau_light, _ = step(rotor_inertia_scale=0.5)
    _, w40_weak = step(motor_kv_scale=0.8)
    assert 2.0 < tau_heavy / tau < 3.0 and 0.4 < tau_light / tau < 0.6, (tau, tau_heavy, tau_light)
    assert abs(w40_heavy / w40 - 1.0) < 0.01  # inertia changes the lag, not the steady speed
    assert w40_weak < 0.99 * w40


async def test_safety_commands_have_one_retry_loop_that_says_each_try_and_raises_the_last(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The Commander's Hold/Land and the stop's hold or land go through ``retry_command``: a command that
    fails twice is acknowledged on its third try; one that never succeeds raises its last error."""
    from groundstation.commander import SAFETY_TRIES, retry_command
    from groundstation.io.autopilot import AutopilotCommandError

    calls: list[int] = []

    async def flaky() -> None:
        calls.append(len(calls))
        if len(calls) < 3:
            raise AutopilotCommandError("hold", f"no ack {len(calls)}")

    seen: list[BaseException] = []
    assert await retry_command(flaky, on_error=seen.append) == 3 and len(seen) == 2 and len(calls) == 3

    async def dead() -> None:
        raise ConnectionError("link down")

    with pytest.raises(ConnectionError, match="link down"):
        await retry_command(dead, errors=(Exception,), what="could not command land on shutdown")
    tries = [r.getMessage() for r in caplog.records if "could not command land on shutdown" in r.getMessage()]
    assert len(tries) == SAFETY_TRIES and tries[-1].endswith(f"(try {SAFETY_TRIES}/{SAFETY_TRIES})")
    with pytest.raises(AutopilotCommandError):  # an error outside ``errors`` is not retried
        calls.clear()
        await retry_command(flaky, errors=(ConnectionError,))
    assert len(calls) == 1
