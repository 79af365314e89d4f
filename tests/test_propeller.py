"""The chapter-4.1 propeller model: free run, energy, contact, hand-over, and the seed's own numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulators.physics.impact_bench import encoder_window_minimum, impact_experiment, window_speeds
from emulators.physics.params import MOTOR, TOMBO_LINKS, scaled_rotor
from emulators.physics.propeller import PlanarObstacle, PropellerLog, RigidPropeller, TomboPropeller

RPM = 60.0 / (2.0 * math.pi)


@pytest.mark.parametrize(("voltage", "speed"), [(1.83, 157.0), (4.3, 313.0)])
def test_free_run_speed_matches_the_seeds_operating_points(voltage: float, speed: float) -> None:
    p = TomboPropeller()
    assert p.free_run_speed(voltage) == pytest.approx(speed, rel=0.03)
    p.spin_up(voltage)
    w_start = p.w1
    p.step(0.5, voltage)
    assert p.w1 == pytest.approx(w_start, rel=1e-3)  # it is a steady state
    assert p.voltage_for_speed(p.free_run_speed(voltage)) == pytest.approx(voltage)


def test_without_contact_the_spring_holds_only_the_drag_deflection_and_gains_no_energy() -> None:
    p = TomboPropeller()
    p.spin_up(4.3)
    p._to_full()  # force the full three-link model, starting at the drag equilibrium
    start = p.spring_energy()
    energies = []
    for _ in range(5000):
        p._rk4_full(p.FULL_DT, 4.3, None)
        energies.append(p.spring_energy())
    assert abs(p.th2) < 0.05  # a 1.5 degree lag under drag at 313 rad/s
    assert max(energies) <= start * 1.001
    assert abs(p.w2) < 1e-3


def test_wing_released_from_a_deflection_returns_and_loses_energy() -> None:
    p = TomboPropeller()
    p.spin_up(1.83)
    p.rigid = False
    p.th2 = 0.8
    e0 = p.spring_energy()
    p.step(0.3, 1.83)
    assert p.spring_energy() < 0.01 * e0
    assert p.rigid  # handed back to the rigid integrator once the shape recovered


def test_hand_over_between_integrators_is_continuous() -> None:
    a, b = TomboPropeller(), TomboPropeller()
    for p in (a, b):
        p.spin_up(1.0)
    va, vb = 3.0, 3.0
    a.step(0.2, va)  # rigid all the way
    b._to_full()
    for _ in range(round(0.1 / b.FULL_DT)):  # 0.1 s in the full model, then back to rigid for the rest
        b._rk4_full(b.FULL_DT, vb, None)
    b.rigid = True
    b.step(0.1, vb)
    # The full model lets the wings lag while the hub accelerates: a 0.1 % difference, no jump.
    assert b.w1 == pytest.approx(a.w1, rel=1e-3)
    assert b.i == pytest.approx(a.i, rel=1e-2)
    assert b.angle_total == pytest.approx(a.angle_total, rel=1e-3)


def test_contact_force_only_pushes_and_only_while_touching() -> None:
    p = TomboPropeller()
    v = p.voltage_for_speed(200.0)
    p.spin_up(v)
    p.log = PropellerLog()
    p.step(0.2, v, PlanarObstacle(0.1, 0.6, lambda t: 0.0005 <= t < 0.02))
    forces = p.log.force
    assert min(forces) >= 0.0
    touching = [t for t, f in zip(p.log.t, forces, strict=True) if f > 0.0]
    assert touching and touching[0] >= p.impact_times[0] - 1e-9
    assert touching[-1] - p.impact_times[-1] < 0.003  # a pulse lasts about 2 ms
    assert p.peak_force_n > 10.0


def test_effective_mass_is_a_few_grams() -> None:
    m = TomboPropeller().effective_mass(0)
    assert 0.001 < m < 0.01


@pytest.mark.parametrize(
    ("fraction", "seed"),
    [(0.1, [4500, 4366, 1710, 1624]), (0.5, [4500, 3487, 1357]), (1.0, [4500, 1901, 1557])],
)
def test_section_4_2_3_sequences_within_five_percent(fraction: float, seed: list[int]) -> None:
    ours = window_speeds(4500.0 / RPM, fraction, windows_after=len(seed) - 1)
    for o, s in zip(ours, seed, strict=True):
        assert o == pytest.approx(s, rel=0.05)


@pytest.mark.parametrize(
    ("w0", "seed_min"), [(105.0, 41.0), (157.0, 70.0), (209.0, 85.0), (262.0, 62.0), (314.0, 88.0)]
)
def test_table_4_3_minimum_speed_within_fifteen_percent(w0: float, seed_min: float) -> None:
    """Read as the seed's bench read it: its encoder at 250 Hz, at a phase to the impact left to chance."""
    r = impact_experiment(w0)
    assert r.encoder_min.mean_rad_s == pytest.approx(seed_min, rel=0.15)
    # A window averages the dip: never below the model's own instantaneous minimum.
    assert r.min_w <= r.encoder_min.low_rad_s <= r.encoder_min.mean_rad_s <= r.encoder_min.high_rad_s


def test_encoder_window_minimum_of_a_steady_spin_is_its_speed() -> None:
    t = [k * 1e-4 for k in range(2001)]
    angle = [150.0 * x for x in t]
    m = encoder_window_minimum(t, angle, t_impact_s=0.05)
    assert m.low_rad_s == pytest.approx(150.0, abs=0.5)  # whole counts: 0.19 rad/s at 2048 PPR and 4 ms
    assert m.high_rad_s == pytest.approx(150.0, abs=0.5)


def test_encoder_window_minimum_reads_a_short_dip_shallower() -> None:
    # 200 rad/s with a 2 ms stop: a 4 ms window can at best see half of it, and its phase decides.
    t = [k * 1e-5 for k in range(20001)]
    speed = [0.0 if 0.1 <= x < 0.102 else 200.0 for x in t]
    angle = [0.0]
    for k in range(1, len(t)):
        angle.append(angle[-1] + 0.5 * (speed[k] + speed[k - 1]) * (t[k] - t[k - 1]))
    m = encoder_window_minimum(t, angle, t_impact_s=0.1)
    assert m.low_rad_s == pytest.approx(100.0, abs=2.0)  # the window centred on the dip
    assert m.high_rad_s == pytest.approx(150.0, abs=2.0)  # the dip split across two windows
    assert 100.0 < m.mean_rad_s < 150.0
    assert 0.002 <= m.t_min_s <= 0.006


def test_faster_impacts_hit_harder_and_come_twice() -> None:
    slow, fast = impact_experiment(105.0), impact_experiment(314.0)
    assert fast.peak_force_n > 2.0 * slow.peak_force_n
    assert slow.impacts == 1 and fast.impacts == 2


def test_rigid_propeller_breaks_and_stops_like_the_seeds() -> None:
    p = RigidPropeller()
    w0 = 5550.0 / RPM
    v = p.voltage_for_speed(w0)
    p.spin_up(v)
    p.log = PropellerLog()
    speeds = []
    for _ in range(10):
        p.step(0.02, v, PlanarObstacle(0.1, 0.6, lambda t: 0.0005 <= t < 0.03))
        speeds.append(p.w1 * RPM)
    assert p.broken and p.thrust_scale == 0.0
    assert min(speeds[:4]) < 300.0  # 5550 -> ~0 rpm within 0.04-0.06 s
    tombo = TomboPropeller()
    tombo.spin_up(tombo.voltage_for_speed(w0))
    tombo.step(0.2, tombo.voltage_for_speed(w0), PlanarObstacle(0.1, 0.6, lambda t: 0.0005 <= t < 0.03))
    assert tombo.impacts >= 1  # the Tombo blade takes the same hit and keeps turning
    assert tombo.w1 * RPM > 2000.0


def test_a_crushing_foam_holds_the_blade_at_its_crush_force_and_lets_it_cut_through() -> None:
    """The free foam bar crushes (world.FOAM.crush_n); the heavy bar's pad on a rigid core does not. At the
    seed's hover speed the same strike on the padded core peaks far above the crush force, takes more of the
    rotor's speed, and each pulse runs its half period (the yielding pad's is ~30 ms, cut short as the blade
    passes), where the blade cuts across the foam bar's 52 mm in 1-3 ms as the rotor slows."""
    from emulators.physics.world import FOAM, PADDED

    assert FOAM.crush_n is not None and PADDED.crush_n is None
    w0 = 4450.0 / RPM
    runs = {}
    for name, material in (("foam", FOAM), ("padded", PADDED)):
        p = TomboPropeller()
        v = p.voltage_for_speed(w0)
        p.spin_up(v)
        p.log = PropellerLog()
        p.step(0.1, v, PlanarObstacle(0.1, 0.6, lambda t: 0.0005 <= t < 0.03, contact=material, width_m=0.052))
        t, f = np.array(p.log.t), np.array(p.log.force)
        longest = 0.0
        for t0 in p.impact_times:
            after = t[(t >= t0) & (f > 0.0)]
            gaps = np.flatnonzero(np.diff(after) > 2e-4)
            longest = max(longest, (after[gaps[0]] if gaps.size else after[-1]) - t0)
        runs[name] = (p.peak_force_n, min(p.log.w1), longest, len(p.impact_times))
    foam, padded = runs["foam"], runs["padded"]
    assert foam[0] <= FOAM.crush_n + 1e-9 < padded[0]
    assert foam[1] > padded[1]  # the crushing foam takes less of the rotor's speed
    # 52 mm at 0.1 m is 0.52 rad of blade travel: ~1.1 ms at 4450 rpm, plus the wing's own give.
    assert foam[2] < 0.004 and foam[2] < 0.25 * padded[2]
    assert foam[3] >= 2 and padded[3] >= 2


def test_a_wing_folded_back_past_a_crushing_obstacle_slips_off_it() -> None:
    """Held at the crush force, a Tombo wing folds back; once not even its tip reaches the obstacle the
    contact is over (the blade slipped past), while the same wing unfolded stays in it."""
    from emulators.physics.world import FOAM

    p = TomboPropeller()
    v = p.voltage_for_speed(450.0)
    p.spin_up(v)
    obs = PlanarObstacle(0.105, 0.0, contact=FOAM, width_m=0.052)
    p._impact(0, p.lever_for(obs), obs)
    c = p.contacts[0]
    assert c.active and math.isfinite(c.through_rad)
    p.th2 = 0.0
    assert not p._contact_over(0, c, obs)
    p.th2 = -math.radians(80.0)  # folded back: the tip is now well inside 0.105 m
    assert p._strike_point(0, p.links.link_length)[1] < 0.1
    assert p._contact_over(0, c, obs)
    assert p._contact_over(0, c, None)  # and a crushing obstacle that has left the disc holds nothing


@pytest.mark.parametrize("inertia_scale", [0.5, 1.0, 2.5])
def test_a_struck_rotor_of_any_inertia_recovers_with_its_angle_following_its_speed(inertia_scale: float) -> None:
    """A lighter rotor keeps the joint's spring on less wing inertia, and its fastest pole moves out (x0.5:
    ~7 400 1/s). At the nominal 0.5 ms recovery step RK4 then settled on a spurious fixed point: the hub's
    speed stood at its pre-strike value while its angle crept at 3 % of it, and the emulated vehicle flew
    on a rotor its encoder saw stopped. The step follows the poles now, and after the strike the encoder's
    angle advances at the hub's speed and the speed comes back."""
    motor, links = scaled_rotor(MOTOR, TOMBO_LINKS, inertia_scale, 1.0)
    p = TomboPropeller(motor, links)
    assert p.RECOVERY_DT * max(abs(np.linalg.eigvals(p.full_jacobian(300.0)))) <= 2.8  # RK4's real-axis limit
    w0 = 470.0  # rad/s, ~4 500 rpm: hover
    res = impact_experiment(w0, propeller=p, duration_s=1.0)
    assert res.impacts >= 1
    log = p.log
    assert log is not None
    t, angle, w = np.array(log.t), np.array(log.angle), np.array(log.w1)
    late = t > t[-1] - 0.2
    rate = np.diff(angle[late]) / np.diff(t[late])
    assert np.allclose(rate, 0.5 * (w[late][1:] + w[late][:-1]), rtol=0.02)
    assert w[-1] > 0.9 * w0
