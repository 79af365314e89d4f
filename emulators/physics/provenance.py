"""Where every model parameter of the emulator comes from: taken from the seed (with its table or
section), fitted (to which of the seed's figures, by which command), or chosen (with the reason).

Why a table of its own: a figure the emulator produces is a prediction only if nothing was tuned to it.
``tombo-gs bench fidelity`` prints this table beside its comparisons, so a reader can see for every row
of the seed's results whether a parameter was fitted to it. The values are read from the modules that use
them (the fitted ones, with what they were fitted to, from fitted.json), so this table cannot drift from
the code; the other origins are stated here once.
"""

from __future__ import annotations

from dataclasses import dataclass

from emulators.physics import params, vehicle, world

SEED, FITTED, CHOSEN = "seed", "fitted", "chosen"


@dataclass(frozen=True)
class Provenance:
    name: str
    value: str
    origin: str  # SEED | FITTED | CHOSEN
    source: str  # the table or section; the figure and command it was fitted to; or the reason


def _v(x: object, unit: str = "") -> str:
    if isinstance(x, float):
        text = f"{x:.6g}"
    elif isinstance(x, tuple):
        text = "(" + ", ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in x) + ")"
    else:
        text = str(x)
    return f"{text} {unit}".strip()


def _fitted(name: str, key: str, note: str = "") -> Provenance:
    """A fitted row, as fitted.json says: its value, what it was fitted to and how."""
    fit = params.FITTED[key]
    return Provenance(name, _v(fit.value, fit.unit), FITTED, f"{fit.fitted_to} ({fit.method}){note}")


def parameters() -> list[Provenance]:
    a, s5, g, s5g = params.AIRFRAME, params.S5_AIRFRAME, params.GAINS, params.S5_GAINS
    m, lk, c, ut = params.MOTOR, params.TOMBO_LINKS, params.CONTACT, params.uncertain_tombo(True)
    return [
        # chapter 3 airframe and propellers
        Provenance("airframe mass", _v(a.mass_kg, "kg"), SEED, "Table 3.4"),
        Provenance("airframe inertia", _v(a.inertia_kgm2, "kg m^2"), SEED, "Tables 3.1, 3.4"),
        Provenance("motor spacing l, d", _v((a.l_m, a.d_m), "m"), SEED, "section 3.1.1, eq. 3.8"),
        Provenance("thrust curves f(x)", "Table 3.3 coefficients", SEED, "Table 3.3 (eq. 3.2)"),
        Provenance("reaction torque c_mf", _v((params.TOMBO.c_mf, params.RIGID.c_mf), "m"), SEED, "section 3.2.1"),
        Provenance("Tombo k_F", _v(params.TOMBO.k_f, "N/(rad/s)^2"), SEED, "section 4.2.5.1 (2.56 N at 3800 rpm)"),
        Provenance(
            "rigid k_F", _v(params.RIGID.k_f, "N/(rad/s)^2"), CHOSEN, "same thrust at 10 % lower speed than Tombo"
        ),
        Provenance("propeller masses", _v((params.TOMBO.mass_kg, params.RIGID.mass_kg), "kg"), SEED, "section 3.1.1"),
        Provenance(
            "battery voltage, capacity", _v((a.v_nom, a.battery_capacity_ah)), SEED, "section 3.1.1 (4S, 1.5 Ah)"
        ),
        Provenance("battery resistance", _v(a.battery_r_ohm, "ohm"), CHOSEN, "typical of a 1.5 Ah 95C pack"),
        Provenance("motor time constant", _v(a.motor_tau_s, "s"), CHOSEN, "first-order rotor model only"),
        Provenance("body drag", _v(a.drag_coeff, "N/(m/s)^2"), CHOSEN, "estimate; small at 1-1.5 m/s"),
        Provenance("ESC current limit", _v(a.esc_current_limit_a, "A"), CHOSEN, "BLHeli-class ESCs do not limit"),
        Provenance("propulsive efficiency", _v(vehicle.PROP_EFFICIENCY), CHOSEN, "battery current estimate only"),
        # chapter 3 controller
        Provenance("K_p", _v(g.k_p), SEED, "Table 3.4"),
        Provenance("K_v z", _v(g.k_v[2]), SEED, "Table 3.4"),
        Provenance("K_v x, y", _v(g.k_v[:2]), CHOSEN, "damping 0.7: Table 3.4's ring without rate loops"),
        Provenance("K_R, K_Omega", _v((*g.k_r, *g.k_omega)), CHOSEN, "Table 3.4's cannot hold pitch in SI units"),
        Provenance("L1 T_s, A_s, beta", _v((g.ts_s, g.a_s, g.beta_t, *g.beta_m)), SEED, "Table 3.4"),
        # the chapter-3 uncertainties and the arena
        Provenance(
            "Tombo set mass, inertia, k_F bias and slope",
            _v((ut.mass_scale, ut.inertia_scale, *ut.k_f_bias, *ut.k_f_slope)),
            CHOSEN,
            "illustrating section 3.3.3's uneven, speed-dependent k_F,i; not fitted",
        ),
        _fitted("arena air force sigma", "arena_air_force_n"),
        Provenance("arena air correlation time", _v(params.ARENA_AIR_TAU_S, "s"), CHOSEN, "slow recirculation"),
        _fitted("Tombo k_F wander sigma", "tombo_k_f_wander", "; Tombo only, from section 3.3.3"),
        Provenance("Tombo k_F wander time", _v(params.TOMBO_K_F_WANDER_TAU_S, "s"), CHOSEN, "slow against L1"),
        # chapter 4 vehicle
        Provenance("S5 mass, arm", _v((s5.mass_kg, params.ARM_LENGTH_M), "kg, m"), SEED, "section 4.2.1"),
        Provenance("S5 inertia", _v(s5.inertia_kgm2, "kg m^2"), CHOSEN, "Table 3.1's scaled by mass"),
        Provenance(
            "S5 K_R, K_Omega roll, pitch",
            _v((*s5g.k_r[:2], *s5g.k_omega[:2])),
            CHOSEN,
            "a PX4 rate-loop tune; set with a hover kick and a bar strike in view (4.3.2.2)",
        ),
        Provenance(
            "S5 K_R, K_Omega yaw",
            _v((s5g.k_r[2], s5g.k_omega[2])),
            CHOSEN,
            "rate loop at half the 60 ms rotors' bandwidth, J_zz / (2 tau); K_R = PX4 1.15's MC_YAW_P 2.8 x it",
        ),
        # chapter 4.1 motor and propeller
        Provenance("motor K_t, K_b, R, L, b_m, J_r", "Table 4.1", SEED, "Table 4.1"),
        Provenance(
            "circuit resistance", _v(m.r_eff, "ohm"), SEED, "Table 4.1; also the fit to 157 and 313 rad/s free running"
        ),
        Provenance("Tombo links m, J, l, b, k", "Table 4.2", SEED, "Table 4.2"),
        _fitted("wing drag kappa", "wing_drag_kappa"),
        Provenance("wing drag lever l_d", _v(lk.l_d, "m"), CHOSEN, "mid-wing"),
        Provenance("bench contact b_c, l_c", _v((c.b_c, c.l_c)), SEED, "section 4.1.1.4"),
        _fitted("bench contact k_c", "contact_k_c_n_per_m", "; the seed has 18000"),
        Provenance("bench encoder window", _v(params.BENCH_ENCODER_WINDOW_S, "s"), SEED, "section 4.1.2.3 (250 Hz)"),
        # obstacles
        Provenance("foam bar 52 mm x 1250 mm, carbon 8 x 8 x 1000 mm", "sections 3.4.2-3.4.3", SEED, "3.4.2, 3.4.3"),
        Provenance("bar masses", "0.12, 0.05 kg", CHOSEN, "foam density; a 1 mm carbon wall"),
        Provenance(
            "bar swing: air density, cylinder drag coefficient, suspension damping",
            _v((world.AIR_DENSITY_KGM3, world.CYLINDER_DRAG_COEFF, world.Bar.damping)),
            CHOSEN,
            "sea-level air; a cylinder across the flow at Re ~1e4 (textbook); the suspension's losses by hand",
        ),
        Provenance(
            "foam contact b_c, k_c", _v((world.FOAM.b_c, world.FOAM.k_c)), CHOSEN, "a yielding, nearly plastic pad"
        ),
        _fitted("foam crush force", "foam_crush_n"),
        Provenance(
            "heavy bar's padding",
            _v((world.PADDED.b_c, world.PADDED.k_c)),
            CHOSEN,
            "the foam's pad over a rigid core: it does not crush through",
        ),
        Provenance(
            "carbon contact b_c, k_c", _v((world.CARBON.b_c, world.CARBON.k_c)), SEED, "section 4.1.1.4's values"
        ),
        Provenance("rod contact b_c, k_c", _v((world.ROD.b_c, world.ROD.k_c)), CHOSEN, "hard and elastic"),
        Provenance(
            "rigid blade break force",
            _v(params.RIGID_BREAK_FORCE_N, "N"),
            CHOSEN,
            "between two seed facts: survives 3.4.3's wrapped bar, breaks on 4.3.2.2's bare pole",
        ),
        _fitted("airframe hull stiffness", "hull_stiffness_n_per_m"),
        _fitted("airframe hull damping", "hull_damping_n_s_per_m"),
    ]


def counts() -> dict[str, int]:
    out = {SEED: 0, FITTED: 0, CHOSEN: 0}
    for p in parameters():
        out[p.origin] += 1
    return out
