"""Collisions in flight: obstacles strike the emulated rotors, the encoder board sees it, the detector fires."""

from __future__ import annotations

import numpy as np
import pytest

from emulators.encoder_board import BoardSim, FlightAngles
from emulators.physics.flight import Flight, Setpoint
from emulators.physics.params import VehicleConfig
from emulators.physics.world import FOAM_BAR, HEAVY_BAR, Bar, Wall, World
from groundstation.core.detector import SeedDetector
from groundstation.core.frames import euler_from_rot
from groundstation.core.pipeline import EncoderPipeline
from groundstation.core.protocol import encode_frame


def fly_into_bar(propeller: str, material: str, seconds: float = 4.0):  # type: ignore[no-untyped-def]
    """Hover at 1 m, then fly 1.2 m north past a bar hanging where propeller 3 (front-left) sweeps."""
    world = World(bars=[Bar(pivot=np.array([0.6, -0.17, -2.2]), length_m=1.25, material=material, mass_kg=0.15)])
    f = Flight(VehicleConfig(propeller=propeller, rotor_model="bldc"), world=world)
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(5.0)
    f.setpoint = Setpoint(p=np.array([1.2, 0.0, -1.0]))
    rpm, z, tilt = [], [], []
    for _ in range(round(seconds / f.ts)):
        f.step()
        rpm.append(f.state.rotor_rpm.copy())
        z.append(-f.state.p[2])
        roll, pitch, _ = euler_from_rot(f.state.r)
        tilt.append(max(abs(roll), abs(pitch)))
    return f, np.array(rpm), np.array(z), np.array(tilt)


def test_bldc_rotors_hover_like_the_first_order_model() -> None:
    f = Flight(VehicleConfig(rotor_model="bldc"))
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(6.0)
    assert f.state.p[2] == pytest.approx(-1.0, abs=0.02)
    assert np.all(np.abs(f.state.rotor_rpm - f.state.rotor_rpm.mean()) < 30)


def test_tombo_propeller_hitting_a_foam_bar_slows_recovers_and_the_drone_stays_up() -> None:
    f, rpm, z, tilt = fly_into_bar("tombo", "foam")
    p3 = rpm[:, 2]
    before = p3[:40].mean()
    k_min = int(np.argmin(p3))
    assert f.vehicle.props[2].impacts >= 1
    assert 0.2 * before < p3[k_min] < 0.8 * before  # a real drop, not a stop
    recovered = np.argmax(p3[k_min:] > 0.9 * before) * f.ts
    assert 0.0 < recovered < 0.3  # back within ~0.2 s, as in section 4.3.2.2
    assert z.min() > 0.7 and tilt.max() < 0.6  # stays up and upright
    # The bar hangs on the left: the right-hand rotors (1 front-right, 4 rear-right) never touch it;
    # the rear-left rotor 2 may meet it after propeller 3 has passed.
    assert f.vehicle.props[0].impacts == 0 and f.vehicle.props[3].impacts == 0


def test_a_struck_rotor_draws_more_current_as_it_slows_while_a_commanded_slowdown_draws_less() -> None:
    """What the ESC telemetry tells the detector (#18): a rotor braked by the bar slows against its command and its
    ESC's current rises; a rotor the controller slows draws less. Currents as the emulated PX4 reports them."""
    world = World(bars=[Bar(pivot=np.array([0.6, -0.17, -2.2]), length_m=1.25, material="foam", mass_kg=0.15)])
    f = Flight(VehicleConfig(rotor_model="bldc"), world=world)
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(5.0)
    f.setpoint = Setpoint(p=np.array([1.2, 0.0, -1.0]))
    w, amps, cmd = [], [], []
    while not f.vehicle.props[2].impacts and f.t_s < 9.0:
        f.step()
    for _ in range(round(0.03 / f.ts)):  # the first 30 ms of the strike on propeller 3 (index 2)
        w.append(f.state.rotor_w.copy())
        amps.append(f.vehicle.esc_currents_a())
        cmd.append(f.throttle.copy())
        f.step()
    w_arr, amps_arr, cmd_arr = np.array(w), np.array(amps), np.array(cmd)
    k = int(np.argmin(w_arr[:, 2]))
    assert w_arr[k, 2] < 0.8 * w_arr[0, 2]  # braked
    assert amps_arr[: k + 1, 2].max() > 1.5 * amps_arr[0, 2]  # ... against a rising current
    # Another rotor whose command the controller lowered over the same steps draws less, not more.
    other = min((0, 1, 3), key=lambda i: cmd_arr[k, i] - cmd_arr[0, i])
    assert cmd_arr[k, other] < cmd_arr[0, other]
    assert amps_arr[k, other] < amps_arr[0, other]


def test_rigid_propeller_on_a_bare_rod_breaks_and_the_drone_is_lost() -> None:
    f, rpm, z, tilt = fly_into_bar("rigid", "rod")
    assert f.vehicle.props[2].broken
    assert rpm[:, 2].min() < 50.0
    assert z.min() < 0.05 or tilt.max() > 1.2  # on the ground or flipped


def test_the_bar_swings_away_after_the_impact() -> None:
    f, *_ = fly_into_bar("tombo", "foam", seconds=1.5)
    bar = f.world.bars[0]  # type: ignore[union-attr]
    assert np.abs(bar.swing).max() > 0.01 or np.abs(bar.swing_rate).max() > 0.05


def test_a_free_bar_swings_as_a_uniform_rod_about_its_end() -> None:
    """Period 2 pi sqrt(2 L / 3 g) for small swings: the same inertia the strikes' pushes act on."""
    bar = Bar(pivot=np.zeros(3), length_m=1.25, damping=0.0)
    bar.push(np.array([0.0, 0.01, 0.0]), at_distance_m=0.85)  # a small east knock
    dt, t, crossings = 0.0025, 0.0, []
    prev = bar.swing[0]
    while t < 4.0:
        bar.step(dt)
        t += dt
        if prev < 0.0 <= bar.swing[0] or prev > 0.0 >= bar.swing[0]:
            crossings.append(t)
        prev = bar.swing[0]
    period = 2.0 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    assert period == pytest.approx(2.0 * np.pi * np.sqrt(2.0 * 1.25 / (3.0 * 9.81)), rel=0.01)


def _swing_peaks(bar: Bar, knock_ns: float) -> list[float]:
    """The bar's successive swing amplitudes (rad) after an east knock 0.85 m down it, over 3 s."""
    bar.push(np.array([0.0, knock_ns, 0.0]), at_distance_m=0.85)
    peaks, prev, rising = [], 0.0, True
    for _ in range(1200):
        bar.step(0.0025)
        a = abs(float(bar.swing[0]))
        if rising and a < prev:
            peaks.append(prev)
        rising = a >= prev
        prev = a
    return peaks


def test_the_air_takes_a_light_bar_knocked_hard_back_slower_and_lower_and_leaves_a_heavy_one() -> None:
    """A foam bar flung at ~3 m/s by the blades (0.28 N s) loses much of its swing to quadratic air drag
    within a swing; the 2 kg bar, knocked to the same speed, loses little; a gentle knock hardly decays."""
    foam = _swing_peaks(FOAM_BAR.hanging(np.zeros(3)), 0.28)
    assert foam[1] < 0.7 * foam[0]
    heavy_bar = HEAVY_BAR.hanging(np.zeros(3))
    speed_per_ns = 0.85**2 / heavy_bar.inertia_kgm2 / (0.85**2 / FOAM_BAR.hanging(np.zeros(3)).inertia_kgm2)
    heavy = _swing_peaks(heavy_bar, 0.28 / speed_per_ns)
    assert heavy[1] > 0.75 * heavy[0]  # the suspension's own losses (Bar.damping) take ~14 % a swing
    gentle = _swing_peaks(FOAM_BAR.hanging(np.zeros(3)), 0.005)
    assert gentle[1] > 0.8 * gentle[0]


def test_wall_is_felt_by_the_rotors_facing_it() -> None:
    world = World(walls=[Wall(point=np.array([0.3, 0.0, 0.0]), normal=np.array([-1.0, 0.0, 0.0]))])
    f = Flight(VehicleConfig(rotor_model="bldc"), world=world)
    f.arm()
    f.setpoint = Setpoint(p=np.array([0.0, 0.0, -1.0]))
    f.run(4.0)
    f.setpoint = Setpoint(p=np.array([0.4, 0.0, -1.0]))
    f.run(2.0)
    front = f.vehicle.props[0].impacts + f.vehicle.props[2].impacts
    rear = f.vehicle.props[1].impacts + f.vehicle.props[3].impacts
    assert front >= 1 and front > rear


def test_encoder_board_on_the_flight_clock_shows_the_impact_and_seed_detector_names_propeller_3() -> None:
    world = World(bars=[Bar(pivot=np.array([0.6, -0.17, -2.2]), length_m=1.25, material="foam", mass_kg=0.15)])
    f = Flight(VehicleConfig(rotor_model="bldc"), world=world)
    f.arm()

    def mission(fl: Flight) -> None:
        fl.setpoint = Setpoint(p=np.array([0.0 if fl.t_s < 5.0 else 1.2, 0.0, -1.0]))

    board = BoardSim(FlightAngles(f, mission), rate_hz=50)
    pipe = EncoderPipeline(SeedDetector())
    events = []
    for _ in range(int(8.0 * 50)):
        for r in pipe.feed(encode_frame(board.step())):
            if r.event is not None:
                events.append(r.event)
    assert events, "no detection"
    assert events[0].propeller == 3
    assert 5.0 < events[0].t_s - board.boot_t_us / 1e6 < 7.0


def test_a_bar_released_after_hover_waits_for_the_vehicle_to_be_steady_in_the_air() -> None:
    """Through the PX4 link the takeoff starts whenever the station commands it: the bar must not swing
    into an empty sky (what made the HIL session flaky on a loaded machine)."""
    from emulators.scenario import BarSpec, release_bars

    spec = BarSpec(Bar(pivot=np.array([0.0, 0.0, -2.2])), release_s=3.0, release_after_hover=True)
    spec.bar.fixed = True
    still, climbing = np.zeros(3), np.array([0.0, 0.0, -1.0])
    for k in range(2000):  # 20 s on the ground, long past release_s
        release_bars([spec], k * 0.01, np.zeros(3), still)
    assert spec.bar.fixed
    for k in range(100):  # climbing through 1 m
        release_bars([spec], 20.0 + k * 0.01, np.array([0.0, 0.0, -0.6]), climbing)
    assert spec.bar.fixed
    t = 21.0
    while spec.bar.fixed and t < 30.0:
        release_bars([spec], t, np.array([0.0, 0.0, -1.0]), still)
        t += 0.01
    assert spec.released_at_s is not None and abs(spec.released_at_s - 24.0) < 0.02


def test_a_fixed_pole_cannot_pass_through_the_airframe_between_the_rotors() -> None:
    """Pushed straight at a pole that falls between two rotors (no blade touches it), the airframe is
    stopped: the hull contact pushes back, and nothing is felt once apart."""
    from emulators.physics.world import HULL_CENTRE_RADIUS_M

    pole = Bar(pivot=np.array([0.3, 0.0, -2.5]), length_m=2.4, material="foam", fixed=True)
    world = World(bars=[pole])
    rotors = np.array([[0.165, 0.165, 0.0], [-0.165, -0.165, 0.0], [0.165, -0.165, 0.0], [-0.165, 0.165, 0.0]])
    p, v, r = np.array([0.0, 0.0, -1.0]), np.array([0.5, 0.0, 0.0]), np.eye(3)
    assert world.hull_contact(p, r, v, rotors) is None  # 0.3 m away: not touching
    m, dt, x = 1.28, 0.0005, 0.0
    for _ in range(4000):  # 2 s of a 1.28 kg body at 0.5 m/s (the HIL flight speed), driven only by the contact
        c = world.hull_contact(np.array([x, 0.0, -1.0]), r, v, rotors)
        if c is not None:
            assert c.force_ned[0] < 0.0  # pushes back, away from the pole
            v = v + c.force_ned / m * dt
        x += v[0] * dt
    assert x < 0.3 - pole.radius_m - HULL_CENTRE_RADIUS_M + 0.03  # stopped within 3 cm of touching
    assert v[0] < 0.0  # and bounced back


def test_a_scenario_can_ask_for_the_arena_air_and_rejects_nonsense() -> None:
    from emulators.physics.params import ARENA_AIR_FORCE_N, TOMBO_K_F_WANDER
    from emulators.physics.vehicle import Vehicle
    from emulators.scenario import parse
    from groundstation.core.errors import ConfigError

    base = "[scenario]\nseed = 4\n[vehicle]\npropeller = '{prop}'\n{extra}\n[[mission]]\ndo = 'takeoff'\n"
    plain = parse(base.format(prop="tombo", extra="")).vehicle
    assert plain.air_force_n == 0.0 and plain.k_f_wander == 0.0  # off unless asked for
    arena = parse(base.format(prop="tombo", extra="arena_air = true")).vehicle
    assert (arena.air_force_n, arena.k_f_wander, arena.noise_seed) == (ARENA_AIR_FORCE_N, TOMBO_K_F_WANDER, 4)
    assert parse(base.format(prop="rigid", extra="arena_air = true")).vehicle.k_f_wander == 0.0
    own = parse(base.format(prop="tombo", extra="air_force_n = 0.4\nair_tau_s = 3")).vehicle
    assert (own.air_force_n, own.air_tau_s) == (0.4, 3.0)
    v = Vehicle(own)
    v.step(0.0025, [40.0] * 4)
    assert v._air is not None and any(x != 0.0 for x in v._air.value)
    with pytest.raises(ConfigError, match=r"vehicle\.air_tau_s must be"):
        parse(base.format(prop="tombo", extra="air_tau_s = 0"))
    with pytest.raises(ConfigError, match=r"vehicle\.k_f_wander must be"):
        parse(base.format(prop="tombo", extra="k_f_wander = 'lots'"))


def test_the_bar_kinds_are_the_seeds_bars() -> None:
    """Sections 3.4.2 and 3.4.3: the foam bar is 52 mm x 1250 mm, the carbon bar 1000 mm long."""
    from emulators.physics.world import CARBON_BAR, FOAM_BAR

    assert (FOAM_BAR.length_m, round(2 * FOAM_BAR.radius_m, 3), FOAM_BAR.material) == (1.25, 0.052, "foam")
    assert (CARBON_BAR.length_m, CARBON_BAR.material) == (1.0, "carbon")
    bar = FOAM_BAR.hanging([1.0, 2.0, -2.0])
    assert bar.mass_kg == FOAM_BAR.mass_kg and list(bar.pivot) == [1.0, 2.0, -2.0] and not bar.fixed
