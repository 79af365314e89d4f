"""The fidelity report (``tombo-gs bench fidelity``): what the emulator predicts of the seed's
measurements, kept apart from what was fitted to them.

Every parameter is classified (``emulators.physics.provenance``). Where a parameter is fitted, this
command does the fit itself on a calibration split and predicts the rest: the bench contact stiffness
k_c on Table 4.3's cases 1-3 (cases 4-5 predicted); the arena's air and the Tombo set's thrust wander
on one chapter-3 bar (the other bar predicted), in both directions. Agreement on a fitted row is no
evidence; agreement on a predicted row is.

Sensors as the seed's: speeds through the bench's 250 Hz encoder and peak forces through its 2 kHz force
gauge (section 4.1.2.3), each averaged over the sampling phase it happened to have. Recovery times are
censored, not dropped: a trial still out of the band when its record ends counts as recovering later
than the record (Kaplan-Meier median with a 95 % interval; the restricted mean is what is compared with
the seed's mean, and is a lower bound when trials are censored).

``--quick`` (a reduced run for ``make test``) does the Table 4.3 fit, flies Table 3.5 and the held-out
carbon bar with the parameters as they are in the code, and checks the orderings only.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from emulators.physics import params, provenance
from emulators.physics.fitted import FITTED_FILE, Fit, write_fitted
from emulators.physics.impact_bench import impact_experiment, window_speeds
from emulators.physics.params import BENCH_ENCODER_WINDOW_S, ContactParams
from emulators.physics.propeller import TomboPropeller
from groundstation.config import Config
from groundstation.lab.bench.chapter3 import AFTER_ONSET_S, RECOVERY_DWELL_S
from groundstation.lab.bench.fidelity_chapter3 import chapter_3, recovery_png, table_3_5
from groundstation.lab.bench.fidelity_section import Section, pct_off, pool_map
from groundstation.lab.bench.reaction import SEED_STRUCK_RPM
from groundstation.lab.bench.reaction_outcome import SEED_STRIKE
from groundstation.lab.bench.validate_collision import SEQUENCES, TABLE_4_3

log = logging.getLogger("tombo.bench.fidelity")

#: The force gauge of section 4.1.2.3 (ZTS-500N): 2000 samples per second.
GAUGE_RATE_HZ = 2000.0
#: The candidates of each fit (the seed's own value among them where it has one).
K_C_GRID_N_PER_M = (3000.0, 4000.0, 5000.0, 6000.0, 6500.0, 7000.0, 8000.0, 10000.0, 12000.0, 15000.0, 18000.0)
#: Table 4.3's calibration split (row indices) and the rows it predicts.
CALIBRATION_CASES = (0, 1, 2)


# --- Table 4.3 and section 4.2.3: the propeller on the bench -------------------------------------------


def gauge_peak_n(t_s: list[float], force_n: list[float], rate_hz: float = GAUGE_RATE_HZ, phases: int = 20) -> float:
    """The largest force a gauge sampling at ``rate_hz`` records, averaged over its sampling phase: a pulse
    of ~2 ms is sampled four times, and its crest is seldom one of the samples."""
    t, f = np.asarray(t_s), np.asarray(force_n)
    hit = np.flatnonzero(f > 0.0)
    if not hit.size:
        return 0.0
    lo, hi = t[hit[0]] - 1.0 / rate_hz, t[hit[-1]] + 1.0 / rate_hz
    peaks = []
    for p in range(phases):
        samples = np.arange(lo + p / (phases * rate_hz), hi, 1.0 / rate_hz)
        peaks.append(float(np.interp(samples, t, f).max()))
    return float(np.mean(peaks))


@dataclass(frozen=True)
class BenchCase:
    w0: float
    impacts: int
    gauge_peak_n: float
    instant_peak_n: float
    encoder_min_rad_s: float
    encoder_low_rad_s: float
    encoder_high_rad_s: float
    hub_min_rad_s: float
    t_min_ms: float
    between_ms: float | None
    shape_recovery_ms: float


def bench_case(w0: float, k_c: float) -> BenchCase:
    c = params.CONTACT
    prop = TomboPropeller(contact=ContactParams(b_c=c.b_c, k_c=k_c, l_c=c.l_c))
    r = impact_experiment(w0, propeller=prop)
    lg = prop.log
    assert lg is not None
    e = r.encoder_min
    times = r.impact_times_s
    return BenchCase(
        w0=w0,
        impacts=r.impacts,
        gauge_peak_n=gauge_peak_n(lg.t, lg.force),
        instant_peak_n=r.peak_force_n,
        encoder_min_rad_s=e.mean_rad_s,
        encoder_low_rad_s=e.low_rad_s,
        encoder_high_rad_s=e.high_rad_s,
        hub_min_rad_s=r.min_w,
        t_min_ms=e.t_min_s * 1e3,
        between_ms=(times[1] - times[0]) * 1e3 if len(times) > 1 else None,
        shape_recovery_ms=r.shape_recovery_s * 1e3,
    )


def _force_loss(cases: list[BenchCase]) -> float:
    """Mean squared log error of the gauge's peak against Table 4.3's largest force, calibration cases."""
    errs = [math.log(cases[i].gauge_peak_n / max(TABLE_4_3[i][2])) for i in CALIBRATION_CASES]
    return float(np.mean(np.square(errs)))


def k_c_fit(k_c: float) -> Fit:
    """The bench contact's stiffness fitted to Table 4.3, as fitted.json keeps it."""
    return Fit(
        k_c,
        "N/m",
        f"Table 4.3 cases {', '.join(str(i + 1) for i in CALIBRATION_CASES)}, peak force",
        "tombo-gs bench fidelity: the least mean squared log error of the 2 kHz gauge's peak over "
        f"{K_C_GRID_N_PER_M[0]:.0f}-{K_C_GRID_N_PER_M[-1]:.0f} N/m",
    )


def table_4_3() -> tuple[Section, Section]:
    grid = {k: [bench_case(float(row[0]), k) for row in TABLE_4_3] for k in K_C_GRID_N_PER_M}
    losses = {k: _force_loss(cases) for k, cases in grid.items()}
    k_fit = min(losses, key=losses.__getitem__)
    cases = grid[k_fit]
    in_code = params.CONTACT.k_c
    s = Section("Table 4.3: the propeller struck on the bench", "")
    s.fits["contact_k_c_n_per_m"] = k_c_fit(k_fit)
    s.body += [
        f"The bench target's contact stiffness k_c is fitted to the peak forces of cases "
        f"{', '.join(str(i + 1) for i in CALIBRATION_CASES)} as the 2 kHz gauge reads them (the least mean "
        "squared log error over the candidates below); cases 4-5 and every other column are predicted.",
        "",
        "| k_c [N/m] | " + " | ".join(f"{k:.0f}" for k in K_C_GRID_N_PER_M) + " |",
        "|---|" + "---|" * len(K_C_GRID_N_PER_M),
        "| loss | " + " | ".join(f"{losses[k]:.3f}" for k in K_C_GRID_N_PER_M) + " |",
        "",
        f"Fitted: **k_c = {k_fit:.0f} N/m** (the seed's section 4.1.1.4 value is 18000; "
        f"`emulators/physics/fitted.json` held {in_code:.0f} before this run).",
        "",
        "| case | w0 [rad/s] | split | peak force seed [N] | ours, 2 kHz gauge | error | instantaneous | "
        "min speed seed [rad/s] | ours, 250 Hz encoder (phase range) | error | impacts seed / ours | "
        "time to min seed / ours [ms] | between impacts seed / ours [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    worst_pred_force = worst_speed = 0.0
    for i, ((w0, n, forces, between, _shape, t_min, w_min), c) in enumerate(zip(TABLE_4_3, cases, strict=True)):
        split = "fitted (force)" if i in CALIBRATION_CASES else "predicted"
        f_seed = max(forces)
        if i not in CALIBRATION_CASES:
            worst_pred_force = max(worst_pred_force, abs(c.gauge_peak_n / f_seed - 1.0))
        worst_speed = max(worst_speed, abs(c.encoder_min_rad_s / w_min - 1.0))
        s.body.append(
            f"| {i + 1} | {w0} | {split} | {f_seed:.1f} | {c.gauge_peak_n:.1f} | {pct_off(c.gauge_peak_n, f_seed)} | "
            f"{c.instant_peak_n:.1f} | {w_min} | {c.encoder_min_rad_s:.1f} ({c.encoder_low_rad_s:.0f}-"
            f"{c.encoder_high_rad_s:.0f}) | {pct_off(c.encoder_min_rad_s, w_min)} | {n} / {c.impacts} | "
            f"{t_min} / {c.t_min_ms:.1f} | {between or '-'} / {f'{c.between_ms:.1f}' if c.between_ms else '-'} |"
        )
    gauge_drop = np.mean([1.0 - c.gauge_peak_n / c.instant_peak_n for c in cases]) * 100.0
    t_mins = [c.t_min_ms for c in cases]
    miss_count = [i + 1 for i, (row, c) in enumerate(zip(TABLE_4_3, cases, strict=True)) if row[1] != c.impacts]
    s.body += [
        "",
        f"- The gauge reads the crest {gauge_drop:.0f} % low on average (a pulse of a few ms sampled every "
        f"{1e3 / GAUGE_RATE_HZ:.1f} ms); the minimum speed is the 250 Hz encoder's "
        f"({BENCH_ENCODER_WINDOW_S * 1e3:.0f} ms windows), averaged over the window's phase to the impact, "
        "the statistic the seed's bench produces at a random phase; the hub's instantaneous minimum is "
        "shown beside it.",
        f"- Misses: the time to the minimum is {min(t_mins):.1f}-{max(t_mins):.1f} ms here against the seed's "
        f"12-20 ms (the model's hub slows within a few ms of the force pulse); the number of impacts differs in "
        f"case{'s' if len(miss_count) != 1 else ''} {', '.join(map(str, miss_count)) or 'none'}.",
    ]
    forces = tuple(c.gauge_peak_n for c in cases)
    s.orderings.append(
        ("peak force rises with speed over cases 1-4", all(a < b for a, b in itertools.pairwise(forces[:4])))
    )
    s.orderings.append(
        ("the predicted cases 4-5 strike harder than every calibration case", min(forces[3:]) > max(forces[:3]))
    )
    s.summary = (
        f"table 4.3: k_c fitted on cases 1-3 = {k_fit:.0f} N/m; predicted peak force (cases 4-5) worst error "
        f"{100 * worst_pred_force:.0f} %; min speed worst error {100 * worst_speed:.0f} % (predicted)"
    )

    seq = Section("Section 4.2.3: encoder speeds around an impact at 4500 rpm", "")
    seq.body += [
        "Nothing was fitted to these sequences (20 ms windows; the impact covers a fraction of its window).",
        "",
        "| impact covers | seed [rpm] | ours [rpm] | errors |",
        "|---|---|---|---|",
    ]
    w0_sequences = 4500.0 * 2.0 * math.pi / 60.0
    worst: float = 0.0
    in_window = {}
    for frac, seed_seq in SEQUENCES.items():
        ours = window_speeds(w0_sequences, frac, windows_after=len(seed_seq) - 1)
        errs = [(o - x) / x * 100.0 for o, x in zip(ours[1:], seed_seq[1:], strict=True)]
        worst = max(worst, *(abs(e) for e in errs))
        in_window[frac] = ours[1]
        seq.body.append(
            f"| {frac * 100:.0f} % | {' → '.join(f'{x:.0f}' for x in seed_seq)} | "
            f"{' → '.join(f'{x:.0f}' for x in ours)} | {', '.join(f'{e:+.1f} %' for e in errs)} |"
        )
    seq.orderings.append(
        (
            "the impact's window reads slower the more of it the impact covers",
            in_window[1.0] < in_window[0.5] < in_window[0.1],
        )
    )
    seq.summary = f"section 4.2.3: worst window error {worst:.1f} % (predicted; target 5 %)"
    return s, seq


# --- Table 3.5: tracking without collisions --------------------------------------------------------------


# --- chapter 3: the bars -----------------------------------------------------------------------------------


# --- 4.3.2.2: struck in flight -----------------------------------------------------------------------------


#: Where section 3.4.2's foam bar crosses the struck front-left rotor's disc in the 4.3.2.2 comparison: its
#: axis this far left of the path [m]. The hub passes 0.165 m left of it and the disc reaches 0.279 m, so
#: these are crossings 0.025, 0.065 and 0.105 m outboard of the hub (inner, middle, rim). The seed does not
#: say where its obstacle met the disc; these three are chosen to span it, and weigh equally.
STRIKE_OFFSETS_M = {"inner": 0.19, "middle": 0.23, "rim": 0.27}


def _strike(job: tuple[int, str, float | None]) -> Any:
    from groundstation.config import Config
    from groundstation.lab.bench.reaction import run_pass_trial

    seed, bar, offset = job
    return run_pass_trial(seed, "ours", 1000, offset_m=offset, map_rule=Config().map_rule, bar=bar)


def _strike_stats(rows: list[Any]) -> dict[str, tuple[float, float, float]]:
    """p50, p90 and max of yaw, tilt and height lost over the struck trials."""
    out = {}
    for key in SEED_STRIKE:
        v = [float(getattr(r, "yaw_dev_deg" if key == "yaw_deg" else key)) for r in rows if r.yaw_dev_deg is not None]
        p50, p90, mx = (float(x) for x in np.percentile(v, [50, 90, 100])) if v else (math.nan,) * 3
        out[key] = (p50, p90, mx)
    return out


def strike_in_flight(workers: int, trials: int) -> Section:
    from emulators.physics.world import FOAM_BAR, HEAVY_BAR

    jobs: list[tuple[int, str, float | None]] = [
        (seed, FOAM_BAR.name, off) for off in STRIKE_OFFSETS_M.values() for seed in range(trials)
    ]
    jobs += [(seed, HEAVY_BAR.name, None) for seed in range(trials)]
    rows = pool_map(_strike, jobs, workers, "4.3.2.2 strikes")
    foam = {name: rows[k * trials : (k + 1) * trials] for k, name in enumerate(STRIKE_OFFSETS_M)}
    foam_all = [r for band in foam.values() for r in band]
    heavy = rows[len(STRIKE_OFFSETS_M) * trials :]
    s = Section("Section 4.3.2.2: the Tombo drone struck in flight", "")
    s.body += [
        "Pass flights of `tombo-gs bench reaction` (S5 drone, our detector at 1 kHz, the configured map rule), "
        'the first strike followed for 2 s. The seed\'s obstacle is not described beyond "the obstacle"; its '
        "chapter 5 names free-hanging foam bars as the study's soft obstacles, so the comparison flies section "
        f"3.4.2's foam bar ({FOAM_BAR.length_m} m, {FOAM_BAR.radius_m * 2e3:.0f} mm, {FOAM_BAR.mass_kg} kg: the "
        "mass chosen), crossing the struck rotor's disc at three chosen depths, "
        f"{trials} flights each (random cruise speed 0.4-0.6 m/s). The heavy bar the reaction bench flies "
        f"({HEAVY_BAR.mass_kg} kg, chosen, random offset 0.22-0.28 m) is beside it. Nothing was fitted to the "
        "yaw. The airframe hull's stiffness was chosen by hand against the tilt and height lost of the heavy-bar "
        "flights (and the S5 attitude gains with a strike in view): on that bar those two are not predictions.",
        "",
        "| bar, crossing | struck | crashed | yaw p50 / p90 / max [deg] | tilt p50 / p90 / max [deg] "
        "| height lost p50 / p90 / max [m] |",
        "|---|---|---|---|---|---|",
        f"| seed (4.3.2.2) | 1 | 0 | {SEED_STRIKE['yaw_deg']} (max) | {SEED_STRIKE['tilt_deg']} (max) | "
        f"{SEED_STRIKE['height_loss_m']} |",
    ]

    def row(label: str, band: list[Any]) -> str:
        st = _strike_stats(band)
        struck = sum(r.yaw_dev_deg is not None for r in band)
        cells = [
            " / ".join(f"{x:.{d}f}" for x in st[k]) for k, d in (("yaw_deg", 1), ("tilt_deg", 1), ("height_loss_m", 3))
        ]
        return f"| {label} | {struck}/{len(band)} | {sum(r.crashed for r in band)} | " + " | ".join(cells) + " |"

    for name, band in foam.items():
        s.body.append(row(f"foam, {name} ({STRIKE_OFFSETS_M[name] - 0.165:.3f} m out of the hub)", band))
    s.body.append(row("foam, all three", foam_all))
    s.body.append(row("heavy, 0.22-0.28 m", heavy))
    fs, hs = _strike_stats(foam_all), _strike_stats(heavy)
    s.body += [
        "",
        "Why the yaw depends on where the bar meets the disc: each blade pass pushes the wing back along its "
        "motion, and the airframe takes that push at the rotor's hub; its lever about the centre of mass grows "
        "from the blade's own radius (a crossing in front of the hub) to the arm plus the radius (at the rim), "
        "and the heavier the bar, the more blade passes it stays for. The seed's one flight turned 5 deg.",
    ]
    seed_ratios = [x / SEED_STRUCK_RPM[0] for x in SEED_STRUCK_RPM[1:]]
    s.body += [
        "",
        "The struck rotor's speed in 20 ms windows from the first strike (the first centred on it), over its "
        "speed before, median of the foam flights; the seed's from its recorded sequence "
        f"({' - '.join(f'{x:.0f}' for x in SEED_STRUCK_RPM)} rpm). The foam's crush force (parameters below) "
        "was fitted by hand to the first two windows; the rest of the sequence, and the yaw, are predicted.",
        "",
        "| | " + " | ".join(f"{20 * k} ms" for k in range(len(seed_ratios))) + " |",
        "|---|" + "---|" * len(seed_ratios),
        "| seed (4.3.2.2) | " + " | ".join(f"{x:.2f}" for x in seed_ratios) + " |",
    ]
    for name, band in [*foam.items(), ("all three", foam_all)]:
        seqs = [r.struck_speed_ratios for r in band if r.struck_speed_ratios]
        n = min((len(q) for q in seqs), default=0)
        med: np.ndarray | list[float] = np.median(np.array([q[:n] for q in seqs]), axis=0) if n else []
        s.body.append(f"| foam, {name} | " + " | ".join(f"{x:.2f}" for x in med) + " |")
    crashed = sum(r.crashed for r in foam_all)
    s.summary = (
        f"4.3.2.2: section 3.4.2's foam bar at three crossings, p50 yaw {fs['yaw_deg'][0]:.2f} (seed "
        f"{SEED_STRIKE['yaw_deg']}), tilt {fs['tilt_deg'][0]:.2f} (seed {SEED_STRIKE['tilt_deg']}), height lost "
        f"{fs['height_loss_m'][0]:.2f} (seed {SEED_STRIKE['height_loss_m']}); crashed {crashed}/{len(foam_all)}; "
        f"heavy bar: p50 yaw {hs['yaw_deg'][0]:.2f}, tilt {hs['tilt_deg'][0]:.2f}, height lost "
        f"{hs['height_loss_m'][0]:.2f}; crashed {sum(r.crashed for r in heavy)}/{len(heavy)}"
    )
    return s


# --- the report ------------------------------------------------------------------------------------------


def parameters_section() -> Section:
    s = Section("Parameters: taken from the seed, fitted, or chosen", "")
    n = provenance.counts()
    s.body += [
        "| parameter | value | origin | source, fit or reason |",
        "|---|---|---|---|",
        *(f"| {p.name} | {p.value} | {p.origin} | {p.source} |" for p in provenance.parameters()),
        "",
        "Definitions chosen for the comparison (not in the seed's text): the recovery must hold the band for "
        f"{RECOVERY_DWELL_S:.0f} s (longer than half a period of the L1-off altitude ringing, so a zero crossing "
        f"is not taken for recovery); trials record {AFTER_ONSET_S:.0f} s after the first impact.",
        "",
        "Disturbances not in the seed: the arena's air acts on every configuration alike; the thrust wander only "
        "on Tombo propellers, because section 3.3.3 attributes a variable, speed-dependent thrust coefficient "
        "Δk_F,i to the hand-made Tombo set (eqs. 3.19-3.21), which rigid propellers do not have.",
    ]
    s.summary = f"parameters: {n['seed']} from the seed, {n['fitted']} fitted, {n['chosen']} chosen"
    return s


def run(
    out: Path,
    quick: bool = False,
    trials: int | None = None,
    workers: int | None = None,
    png: bool | None = None,
    fitted_file: Path = FITTED_FILE,
) -> list[Section]:
    t0 = time.perf_counter()
    workers = workers or (1 if quick else os.cpu_count() or 1)
    trials = trials or (4 if quick else 30)
    sections = [parameters_section()]
    bench, seq = table_4_3()
    sections += [table_3_5(workers), seq, bench]
    ch3, curves = chapter_3(workers, trials, quick)
    sections += ch3
    sections.append(strike_in_flight(workers, 2 if quick else 20))
    if not quick:  # the full run's fits are the emulator's: a changed one stales every figure made with it
        fits = {name: fit for s in sections for name, fit in s.fits.items()}
        changed = write_fitted(fits, fitted_file)
        log.info("fitted parameters %s %s", "changed, written to" if changed else "unchanged in", fitted_file)
    wall = time.perf_counter() - t0
    if png if png is not None else not quick:
        recovery_png(curves, out.with_name(out.stem + "_recovery.png"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(markdown(sections, quick, wall, trials, out))
    return sections


def orderings(sections: list[Section]) -> list[tuple[str, bool]]:
    return [o for s in sections for o in s.orderings]


def markdown(sections: list[Section], quick: bool, wall_s: float, trials: int, out: Path) -> str:
    cmd = "tombo-gs bench fidelity" + (" --quick" if quick else "")
    png = out.stem + "_recovery.png"
    lines = [
        "# Fidelity: what the emulator predicts of the seed's measurements",
        "",
        f'Generated by `{cmd}` in {wall_s:.0f} s (regenerate: `make docs-fidelity`). "The seed" is the '
        "dissertation this product implements: the Tombo deformable propeller, L1 adaptive control and "
        "encoder-based collision detection.",
        "",
        "How to read it: every comparison row says whether a parameter was **fitted** to it (agreement "
        "there is no evidence of fidelity), whether it belongs to the **calibration** split (fitted on "
        "neighbouring figures), or whether it is **predicted** (nothing was tuned to it). Speeds are read "
        "through the seed's 250 Hz bench encoder and forces through its 2 kHz gauge; recovery times are "
        "censored, not dropped.",
        "",
        "## Summary",
        "",
        *(f"- {s.summary}" for s in sections),
        "",
        "Orderings the seed reports, checked on the predicted rows:",
        "",
        *(f"- {'holds' if ok else 'FAILS'}: {what}" for what, ok in orderings(sections)),
        "",
    ]
    last_ch3 = [s for s in sections if s.title.startswith("Chapter 3")][-1]
    for s in sections:
        lines += [f"## {s.title}", "", *s.body, ""]
        if s is last_ch3 and not quick:
            lines += [f"![Kaplan-Meier recovery curves]({png})", ""]
    return "\n".join(lines)


# --- tombo-gs bench fidelity --------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="reduced run (make test): no chapter-3 fit, orderings only")
    p.add_argument("--out", default="docs/fidelity.md", help="the report (default docs/fidelity.md)")
    p.add_argument("--trials", type=int, default=None, help="chapter-3 trials per configuration (30; quick 4)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (all cores; quick 1)")
    p.add_argument(
        "--fitted",
        default=str(FITTED_FILE),
        help="where the full run writes the parameters it fitted (default: the emulator's own fitted.json)",
    )


def main(args: argparse.Namespace, cfg: Config) -> int:
    sections = run(
        Path(args.out), quick=args.quick, trials=args.trials, workers=args.workers, fitted_file=Path(args.fitted)
    )
    for s in sections:
        print(s.summary)
    for what, ok in orderings(sections):
        print(f"ordering {'holds' if ok else 'FAILS'}: {what}")
    print(f"report: {args.out}")
    return 0
