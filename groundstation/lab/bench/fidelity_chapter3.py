"""Chapter 3 of the seed predicted (section 3.4, Table 3.5): the L1 augmentation's tracking, and the bar collision
experiment with the arena's air and the Tombo thrust wander fitted on one bar and predicted on the other; the
recovery curves (Kaplan-Meier) plotted."""

from __future__ import annotations

import functools
import itertools
import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from emulators.physics import params
from emulators.physics.fitted import Fit
from groundstation.lab.bench.chapter3 import (
    AFTER_ONSET_S,
    CENSOR_AT_S,
    CONFIGS,
    FIT_BAR,
    FIT_CONFIGS,
    RECOVERY_DWELL_S,
    SEED,
    run_trial,
)
from groundstation.lab.bench.fidelity_section import Section, pct_off, pool_map
from groundstation.lab.survival import Survival, kaplan_meier

log = logging.getLogger("tombo.bench.fidelity")


AIR_GRID_N = (0.05, 0.10, 0.15, 0.20, 0.25)


WANDER_GRID = (0.0, 0.025, 0.05, 0.075, 0.10)


#: Seeds of the fit's trials and of the evaluation's: disjoint, so the calibration bar's own rows are
#: not scored on the trials that were fitted.
FIT_SEEDS = range(1000, 1030)


def _tracking(job: tuple[str, bool, int]) -> tuple[str, bool, list[float]]:
    from groundstation.lab.bench.drone import TRAJECTORIES, table_3_5_vehicle, tracking_rmse

    name, l1, seed = job
    return name, l1, [float(x) for x in tracking_rmse(table_3_5_vehicle(l1, seed), TRAJECTORIES[name])]


def table_3_5(workers: int) -> Section:
    from groundstation.lab.bench.drone import SEED_TABLE_3_5, TRAJECTORIES

    jobs = [(name, l1, 0) for name in TRAJECTORIES for l1 in (False, True)]
    res = {(n, l1): r for n, l1, r in pool_map(_tracking, jobs, workers, "table 3.5")}
    s = Section("Table 3.5: tracking RMSE without collisions, Tombo propellers", "")
    s.body += [
        "Flown in the chapter-3 arena (its air and the Tombo set's wander, both fitted on chapter 3's "
        "recovery, not on this table) with the chosen Tombo-set uncertainties: every row is predicted.",
        "",
        "| trajectory | axis | seed off | seed on | ours off | ours on |",
        "|---|---|---|---|---|---|",
    ]
    z_better = largest_on_z = 0
    ratios = []
    for name in TRAJECTORIES:
        off, on = res[(name, False)], res[(name, True)]
        for i, axis in enumerate("xyz"):
            so, sn = SEED_TABLE_3_5[name][axis]
            s.body.append(f"| {name} | {axis} | {so:.2f} | {sn:.2f} | {off[i]:.3f} | {on[i]:.3f} |")
        z_better += on[2] < off[2]
        drops = [off[i] - on[i] for i in range(3)]
        largest_on_z += drops[2] == max(drops)
        ratios.append(off[2] / on[2])
    n = len(TRAJECTORIES)
    seed_ratios = [v["z"][0] / v["z"][1] for v in SEED_TABLE_3_5.values()]
    s.orderings.append((f"L1 lowers the z RMSE on every trajectory ({z_better}/{n})", z_better == n))
    s.orderings.append((f"the largest reduction is on z ({largest_on_z}/{n})", largest_on_z == n))
    s.summary = (
        f"table 3.5: L1 lowers z RMSE on {z_better}/{n} trajectories (seed {n}/{n}); z off/on ratio ours "
        f"{min(ratios):.1f}-{max(ratios):.1f}, seed {min(seed_ratios):.0f}-{max(seed_ratios):.0f} (predicted)"
    )
    return s


@dataclass(frozen=True)
class Chapter3Job:
    config: str
    material: str
    seed: int
    air_n: float
    wander: float


def _ch3(job: Chapter3Job) -> tuple[Chapter3Job, dict[str, Any]]:
    try:
        r = run_trial(job.config, job.material, job.seed, noise={"air_force_n": job.air_n, "k_f_wander": job.wander})
    except (ValueError, FloatingPointError, OverflowError) as e:
        # The physics diverged: reported as such (and counted as a crash), never silently dropped.
        log.error("chapter-3 trial diverged: %s: %s", job, e)
        return job, {"onset_s": 0.0, "recovery_s": None, "max_deviation_m": math.nan, "crashed": True, "diverged": True}
    return job, {
        "onset_s": r.onset_s,
        "recovery_s": r.recovery_s,
        "max_deviation_m": r.max_deviation_m,
        "crashed": r.crashed,
    }


class Chapter3Runs:
    """Every chapter-3 trial this report flies, run once each (the two fit directions share trials)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.done: dict[Chapter3Job, dict[str, Any]] = {}

    def run(self, jobs: list[Chapter3Job], what: str) -> None:
        todo = [j for j in dict.fromkeys(jobs) if j not in self.done]
        if todo:
            self.done.update(pool_map(_ch3, todo, self.workers, what))

    def survival(self, jobs: Iterable[Chapter3Job]) -> tuple[Survival, list[dict[str, Any]]]:
        rows = [self.done[j] for j in jobs]
        flying = [r for r in rows if r["onset_s"] is not None and not r["crashed"]]
        return kaplan_meier([r["recovery_s"] for r in flying], CENSOR_AT_S), rows


def _jobs(config: str, material: str, seeds: Iterable[int], air: float, wander: float) -> list[Chapter3Job]:
    return [Chapter3Job(config, material, s, air, wander) for s in seeds]


def _fit_1d(
    runs: Chapter3Runs,
    config: str,
    material: str,
    grid: tuple[float, ...],
    make: Callable[[float], tuple[float, float]],
) -> tuple[float, dict[float, float]]:
    """Where the restricted mean recovery over the candidates crosses the seed's mean: interpolated in log
    between the first two candidates that bracket it, else the candidate nearest to it."""
    jobs = {v: _jobs(config, material, FIT_SEEDS, *make(v)) for v in grid}
    runs.run([j for js in jobs.values() for j in js], f"fit {material} {config}")
    target = math.log(SEED[material][config][0])
    rmst = {v: runs.survival(js)[0].restricted_mean_s() for v, js in jobs.items()}
    for x0, x1 in itertools.pairwise(grid):
        y0, y1 = math.log(rmst[x0]), math.log(rmst[x1])
        if (y0 - target) * (y1 - target) <= 0.0 and y0 != y1:
            return round(x0 + (target - y0) * (x1 - x0) / (y1 - y0), 3), rmst
    return min(grid, key=lambda v: abs(math.log(rmst[v]) - target)), rmst


def chapter3_fits(calib: str, air: float, wander: float) -> dict[str, Fit]:
    """The arena air and the Tombo wander fitted on the ``calib`` bar, as fitted.json keeps them."""
    how = (
        f"tombo-gs bench fidelity: {len(FIT_SEEDS)} trials per candidate (seeds {FIT_SEEDS.start}-"
        f"{FIT_SEEDS.stop - 1}), restricted mean recovery interpolated in log over"
    )
    return {
        "arena_air_force_n": Fit(
            air,
            "N",
            f"the {calib} bar's rigid L1-off mean recovery, section 3.4.2 ({SEED[calib]['rigid-off'][0]:.2f} s)",
            f"{how} {', '.join(f'{v:g}' for v in AIR_GRID_N)} N",
        ),
        "tombo_k_f_wander": Fit(
            wander,
            "relative sigma",
            f"the {calib} bar's Tombo L1-off mean recovery, section 3.4.2 ({SEED[calib]['tombo-off'][0]:.2f} s), "
            "with the fitted air",
            f"{how} {', '.join(f'{v:g}' for v in WANDER_GRID)}",
        ),
    }


def _ch3_table(
    runs: Chapter3Runs, material: str, seeds: range, air: float, wander: float, split: str
) -> tuple[list[str], dict[str, float], float]:
    lines = [
        "| bar | configuration | split | struck / flying / crashed | recovered | recovery seed mean [s] | "
        "ours restricted mean | error | KM median [95 % CI] | max dev seed [m] | ours mean | error |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rmst: dict[str, float] = {}
    worst = 0.0
    for cfg in CONFIGS:
        surv, rows = runs.survival(_jobs(cfg, material, seeds, air, wander))
        struck = [r for r in rows if r["onset_s"] is not None]
        flying = [r for r in struck if not r["crashed"]]
        s_rec, s_dev = SEED[material][cfg]
        m = surv.restricted_mean_s()
        rmst[cfg] = m
        worst = max(worst, abs(m / s_rec - 1.0))
        med = surv.median_s()
        lo, hi = surv.median_ci95()
        ci = f"{_seconds_text(med)} [{_seconds_text(lo)}–{_seconds_text(hi, f'> {CENSOR_AT_S:.0f}')}]"
        dev = float(np.mean([r["max_deviation_m"] for r in flying])) if flying else float("nan")
        lines.append(
            f"| {material} | {cfg} | {split}{', fitted' if split == 'calibration' and cfg in FIT_CONFIGS else ''} | "
            f"{len(struck)} / {len(flying)} / {len(struck) - len(flying)}"
            f"{f' ({diverged} diverged)' if (diverged := sum(bool(r.get('diverged')) for r in rows)) else ''} | "
            f"{surv.events}/{surv.n} | {s_rec:.2f} | {m:.2f} | {pct_off(m, s_rec)} | {ci} | {s_dev:.3f} | {dev:.3f} | "
            f"{pct_off(dev, s_dev)} |"
        )
    return lines, rmst, worst


def _seconds_text(x: float | None, missing: str = "-") -> str:
    return missing if x is None else f"{x:.2f}"


def _order(values: dict[str, float]) -> list[str]:
    return sorted(values, key=values.__getitem__)


def _with_air(air: float, wander: float) -> tuple[float, float]:
    return air, wander


def chapter_3(workers: int, trials: int, quick: bool) -> tuple[list[Section], dict[Any, Any]]:
    runs = Chapter3Runs(workers)
    seeds = range(trials)
    directions = [("foam", "carbon")] if quick else [("foam", "carbon"), ("carbon", "foam")]
    sections, curves = [], {}
    for calib, held in directions:
        s = Section(f"Chapter 3: calibrated on the {calib} bar, predicting the {held} bar", "")
        if quick:
            air, wander = params.ARENA_AIR_FORCE_N, params.TOMBO_K_F_WANDER
            s.body += [f"Quick run: no fit; the code's air {air} N and wander {wander} (fitted by the full run)."]
            fit_text = f"air {air} N, wander {wander} (the code's)"
        else:
            air, air_rmst = _fit_1d(runs, FIT_CONFIGS[0], calib, AIR_GRID_N, lambda v: (v, 0.0))
            wander, w_rmst = _fit_1d(runs, FIT_CONFIGS[1], calib, WANDER_GRID, functools.partial(_with_air, air))
            s.body += [
                f"Fit on the {calib} bar, {len(FIT_SEEDS)} trials per candidate (seeds {FIT_SEEDS.start}-"
                f"{FIT_SEEDS.stop - 1}, disjoint from the evaluation's): the arena air on rigid L1-off (the only "
                "configuration it alone disturbs), then the Tombo wander on Tombo L1-off with that air. "
                "Restricted mean recovery per candidate, seed's mean "
                f"{SEED[calib]['rigid-off'][0]:.2f} and {SEED[calib]['tombo-off'][0]:.2f} s:",
                "",
                "| air [N] | " + " | ".join(f"{v}" for v in AIR_GRID_N) + " |",
                "|---|" + "---|" * len(AIR_GRID_N),
                "| rigid-off [s] | " + " | ".join(f"{air_rmst[v]:.2f}" for v in AIR_GRID_N) + " |",
                "",
                "| wander | " + " | ".join(f"{v}" for v in WANDER_GRID) + " |",
                "|---|" + "---|" * len(WANDER_GRID),
                "| tombo-off [s] | " + " | ".join(f"{w_rmst[v]:.2f}" for v in WANDER_GRID) + " |",
                "",
                f"Fitted: **air {air} N, wander {wander}** (`emulators/physics/fitted.json` held "
                f"{params.ARENA_AIR_FORCE_N} N and {params.TOMBO_K_F_WANDER} before this run"
                f"{'; the emulator takes this fit' if calib == FIT_BAR else ''}).",
            ]
            if calib == FIT_BAR:
                s.fits.update(chapter3_fits(calib, air, wander))
            fit_text = f"fitted air {air} N, wander {wander}"
            log.info("chapter 3 fit on the %s bar: air %s N, wander %s", calib, air, wander)
        materials = (held,) if quick else (calib, held)
        runs.run(
            [j for m in materials for c in CONFIGS for j in _jobs(c, m, seeds, air, wander)],
            f"chapter 3 {calib}->{held}",
        )
        s.body += ["", f"{trials} trials per configuration (seeds 0-{trials - 1}):", ""]
        worst_pred = 0.0
        calib_rmst: dict[str, float] = {}
        held_rmst: dict[str, float] = {}
        for m in materials:
            split = "predicted" if m == held else "calibration"
            lines, rmst, worst = _ch3_table(runs, m, seeds, air, wander, split)
            s.body += lines[2 if m != materials[0] else 0 :]
            if m == calib:
                calib_rmst = rmst
            if m == held:
                worst_pred = worst
                ours, seed_order = _order(rmst), _order({c: SEED[m][c][0] for c in CONFIGS})
                s.orderings.append(
                    (f"{held} recovery ordering {' < '.join(seed_order)} (ours {' < '.join(ours)})", ours == seed_order)
                )
                for prop in ("tombo", "rigid"):
                    s.orderings.append(
                        (
                            f"{held}: L1 on recovers faster than off with {prop} propellers",
                            rmst[f"{prop}-on"] < rmst[f"{prop}-off"],
                        )
                    )
                held_rmst = rmst
            curves[(m, air, wander)] = {c: runs.survival(_jobs(c, m, seeds, air, wander))[0] for c in CONFIGS}
        if not quick:
            s.body += [
                "",
                f"Where the prediction misses: from the {calib} bar to the {held} bar the seed's means change by",
                "",
                "| configuration | seed " + f"{calib} → {held}" + " | ours (restricted means) |",
                "|---|---|---|",
            ]
            for cfg in CONFIGS:
                sa, sb = SEED[calib][cfg][0], SEED[held][cfg][0]
                oa, ob = calib_rmst[cfg], held_rmst[cfg]
                s.body.append(
                    f"| {cfg} | {sa:.2f} → {sb:.2f} s ({pct_off(sb, sa)}) | {oa:.2f} → {ob:.2f} s ({pct_off(ob, oa)}) |"
                )
            s.body += [
                "",
                "With one air level and one wander level for both bars, a configuration is predicted well only "
                "where our bar-to-bar change matches the seed's; the rows where they differ most are the misses.",
            ]
        s.body += [
            "",
            f"- Restricted mean: the area under the Kaplan-Meier curve up to {CENSOR_AT_S:.0f} s (the record, "
            f"{AFTER_ONSET_S:.0f} s after the impact, less the {RECOVERY_DWELL_S:.0f} s the band must hold); "
            "crashed trials and trials that missed the bar are left out, as in the seed.",
            f"- On the held-out {held} bar the worst predicted mean is off by {100 * worst_pred:.0f} %"
            + ("" if worst_pred <= 0.3 else " (more than 30 %)")
            + "; per configuration above.",
        ]
        held_order = " < ".join(_order(held_rmst))
        same = "the seed's" if s.orderings[0][1] else "NOT the seed's"
        s.summary = (
            f"chapter 3 {calib}->{held}: {fit_text}; {held} predicted recovery worst error {100 * worst_pred:.0f} %, "
            f"ordering {held_order} ({same})"
        )
        sections.append(s)
    return sections, curves


def recovery_png(curves: dict[Any, dict[str, Survival]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(curves)
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 4), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        material, air, wander = key
        for cfg, surv in curves[key].items():
            t = [0.0, *surv.times_s, surv.horizon_s]
            s = [1.0, *surv.surviving, surv.surviving[-1] if surv.surviving else 1.0]
            ax.step(t, s, where="post", label=f"{cfg} (seed mean {SEED[material][cfg][0]:.2f} s)")
        ax.axhline(0.5, color="grey", lw=0.5)
        ax.set_title(f"{material} bar, air {air} N, wander {wander}")
        ax.set_xlabel("time after the impact [s]")
        ax.set_ylabel("not yet recovered (Kaplan-Meier)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
