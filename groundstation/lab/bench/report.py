"""Statistics, plots and the Markdown report of a collision campaign (``tombo-gs bench report DIR``).

Per obstacle and configuration: trials, crashes, mean +/- std, median and IQR, and a 95 % confidence
interval of the mean (Student t) for recovery time and maximum deviation; Mann-Whitney U tests between
configurations (no normality assumed: recovery times are skewed); the seed's means beside ours; and
whether our ordering of the configurations is the seed's.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.config import Config
from groundstation.core.detector import DETECTORS
from groundstation.core.errors import ConfigError
from groundstation.lab.bench.campaign import LocalExecutor, grid, read_trials, run_spec
from groundstation.lab.bench.chapter3 import AFTER_ONSET_S, CENSOR_AT_S, CONFIGS, FIT_BAR, SEED, is_fitted
from groundstation.lab.survival import kaplan_meier


@dataclass
class Summary:
    n: int
    mean: float
    std: float
    median: float
    q1: float
    q3: float
    ci95: tuple[float, float]

    @classmethod
    def of(cls, values: list[float]) -> Summary:
        from scipy import stats

        v = np.asarray(values, dtype=float)
        n = int(v.size)
        if n == 0:
            nan = float("nan")
            return cls(0, nan, nan, nan, nan, nan, (nan, nan))
        mean = float(v.mean())
        std = float(v.std(ddof=1)) if n > 1 else 0.0
        half = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else float("nan")
        q1, med, q3 = (float(x) for x in np.percentile(v, [25, 50, 75]))
        return cls(n, mean, std, med, q1, q3, (mean - half, mean + half))

    def as_dict(self) -> dict[str, Any]:
        return {
            "n": self.n,
            "mean": self.mean,
            "std": self.std,
            "median": self.median,
            "iqr": [self.q1, self.q3],
            "ci95": list(self.ci95),
        }


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """JSON-ready summary: per material and configuration, both metrics, crashes and tests."""
    from scipy import stats

    out: dict[str, Any] = {}
    for material in sorted({r["material"] for r in rows}):
        per: dict[str, Any] = {}
        samples: dict[str, dict[str, list[float]]] = {}
        for cfg in CONFIGS:
            mine = [r for r in rows if r["material"] == material and r["config"] == cfg]
            if not mine:
                continue
            ok = _struck_and_flying(mine)
            rec = [r["recovery_s"] for r in ok if r["recovery_s"] is not None]
            dev = [r["max_deviation_m"] for r in ok]
            samples[cfg] = {"recovery_s": rec, "max_deviation_m": dev}
            seed_rec, seed_dev = SEED[material][cfg]
            detection = {}
            for det in DETECTORS:
                flags = [
                    bool(r[f"{det}_detected"])
                    for r in mine
                    if r["onset_s"] is not None and r.get(f"{det}_detected") is not None
                ]
                lat = [r[f"{det}_latency_ms"] for r in mine if r.get(f"{det}_latency_ms") is not None]
                detection[det] = {
                    "rate": sum(flags) / len(flags) if flags else float("nan"),
                    "latency_ms_median": float(np.median(lat)) if lat else float("nan"),
                }
            per[cfg] = {
                "detection_50hz": detection,
                "trials": len(mine),
                "crashed": sum(r["crashed"] for r in mine),
                "no_contact": sum(r["onset_s"] is None for r in mine),
                # struck and still flying, but not back in the band before the record ended: their recovery
                # is longer than the record, and the mean of the others is a lower bound
                "not_recovered": len(ok) - len(rec),
                "recovery_s": Summary.of(rec).as_dict(),
                "recovery_censored": _censored(ok),
                "max_deviation_m": Summary.of(dev).as_dict(),
                "seed": {"recovery_s": seed_rec, "max_deviation_m": seed_dev},
            }
        tests = []
        names = [c for c in CONFIGS if c in samples]
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                for metric in ("recovery_s", "max_deviation_m"):
                    x, y = samples[a][metric], samples[b][metric]
                    if len(x) >= 2 and len(y) >= 2:
                        p = float(stats.mannwhitneyu(x, y, alternative="two-sided").pvalue)
                        tests.append({"a": a, "b": b, "metric": metric, "p": p})
        order = {}
        for metric in ("recovery_s", "max_deviation_m"):
            # recovery by the censored (restricted) mean: a configuration that often never recovers must not
            # look fast because its slow trials were dropped
            means = {
                c: per[c]["recovery_censored"]["restricted_mean"] if metric == "recovery_s" else per[c][metric]["mean"]
                for c in names
            }
            means = {c: v for c, v in means.items() if not math.isnan(v)}
            ours = sorted(means, key=means.__getitem__)
            column = 0 if metric == "recovery_s" else 1
            seed = sorted(means, key=lambda c: SEED[material][c][column])
            order[metric] = {"ours": ours, "seed": seed, "same": ours == seed}
        out[material] = {"configs": per, "tests": tests, "order": order}
    return out


def _censored(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Recovery with the trials that never recovered censored at the record (``groundstation.lab.survival``)."""
    if not rows:
        return {"n": 0, "censored": 0, "restricted_mean": float("nan"), "median": None, "ci95": [None, None]}
    s = kaplan_meier([r["recovery_s"] for r in rows], CENSOR_AT_S)
    return {
        "n": s.n,
        "censored": s.censored,
        "horizon_s": CENSOR_AT_S,
        "restricted_mean": s.restricted_mean_s(),
        "median": s.median_s(),
        "ci95": list(s.median_ci95()),
    }


def _s(x: float | None, missing: str = "–") -> str:
    return missing if x is None else f"{x:.2f}"


def _struck_and_flying(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The trials the metrics describe: the drone struck the bar and flew on (a trial that missed the bar
    has nothing to recover from, and its zero deviation is not a result)."""
    return [r for r in rows if not r["crashed"] and r["onset_s"] is not None]


def plot_samples(rows: list[dict[str, Any]], material: str, config: str, metric: str) -> list[float]:
    """What a box plot shows: one metric of the trials the statistics are of."""
    mine = [r for r in rows if r["material"] == material and r["config"] == config]
    return [r[metric] for r in _struck_and_flying(mine) if r[metric] is not None]


def box_plots(rows: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """One PNG per obstacle: recovery time and maximum deviation per configuration, seed means marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for material in sorted({r["material"] for r in rows}):
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for ax, metric, label in zip(
            axes, ("recovery_s", "max_deviation_m"), ("recovery time [s]", "max deviation [m]"), strict=True
        ):
            names = [c for c in CONFIGS if any(r["config"] == c and r["material"] == material for r in rows)]
            data = [plot_samples(rows, material, c, metric) for c in names]
            ax.boxplot(data, tick_labels=names)
            seed = [SEED[material][c][0 if metric == "recovery_s" else 1] for c in names]
            ax.plot(range(1, len(names) + 1), seed, "r*", markersize=12, label="seed mean")
            ax.set_ylabel(label)
            ax.set_title(f"{material} bar")
            ax.legend(loc="upper right")
        fig.tight_layout()
        path = out_dir / f"boxplot_{material}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


#: The mark of a cell the emulator was fitted to, and what it means.
FITTED_MARK = " (fitted)"
FITTED_NOTE = (
    "the emulator's arena air and Tombo thrust wander were fitted to these means of the seed "
    "(tombo-gs bench fidelity, on other random seeds; emulators/physics/fitted.json), so agreement there "
    "is no evidence; every other cell is predicted"
)


def markdown(summary: dict[str, Any], wall_s: float | None = None, command: str = "") -> str:
    lines = ["# Collision campaign", ""]
    if command:
        lines += [f"Generated by `{command}`.", ""]
    if wall_s is not None:
        lines += [f"Campaign wall time: {wall_s:.1f} s.", ""]
    for material, m in summary.items():
        lines += [
            f"## {material} bar",
            "",
            "| configuration | trials | missed the bar | crashed | not recovered | recovery seed mean [s] | "
            "ours restricted mean | KM median [95 % CI] | recovered only: mean ± std, median [IQR] | "
            "max dev seed [m] | max dev ours mean ± std | detected at 50 Hz: Alg. 4.1 / ours |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for cfg, c in m["configs"].items():
            r, d, k = c["recovery_s"], c["max_deviation_m"], c["recovery_censored"]
            lo, hi = k["ci95"]
            lines.append(
                f"| {cfg} | {c['trials']} | {c.get('no_contact', 0)} | {c['crashed']} | {c.get('not_recovered', 0)} | "
                f"{c['seed']['recovery_s']:.2f} | {k['restricted_mean']:.2f}{FITTED_MARK * is_fitted(material, cfg)} | "
                f"{_s(k['median'])} "
                f"[{_s(lo)}–{_s(hi, f'> {CENSOR_AT_S:.0f}')}] | "
                f"{r['mean']:.2f} ± {r['std']:.2f}, "
                f"{r['median']:.2f} [{r['iqr'][0]:.2f}–{r['iqr'][1]:.2f}] | {c['seed']['max_deviation_m']:.3f} | "
                f"{d['mean']:.3f} ± {d['std']:.3f} | {_det(c, 'seed')} / {_det(c, 'ours')} |"
            )
        lines.append("")
        for metric, o in m["order"].items():
            verdict = "same as the seed" if o["same"] else "NOT the seed's"
            lines.append(
                f"- {metric} ordering, fastest/smallest first: ours {' < '.join(o['ours'])}; "
                f"seed {' < '.join(o['seed'])} ({verdict})"
            )
        lines.append(
            "- not recovered: struck, still flying, and not back within the band when the record ended "
            f"({AFTER_ONSET_S:.0f} s after the impact): censored at {CENSOR_AT_S:.0f} s (the record less the "
            "dwell), not dropped. The restricted mean (the area under the Kaplan-Meier curve up to then) is "
            "what is compared with the seed's mean and ordered; it is a lower bound when trials are censored"
        )
        if material == FIT_BAR:
            lines.append(f"- {FITTED_MARK.strip()}: {FITTED_NOTE}")
        sig = [t for t in m["tests"] if t["p"] < 0.05]
        lines.append(f"- Mann-Whitney U, p < 0.05 in {len(sig)} of {len(m['tests'])} configuration pairs x metrics")
        lines += ["", f"![{material}](boxplot_{material}.png)", ""]
    return "\n".join(lines)


def _det(c: dict[str, Any], det: str) -> str:
    d = c.get("detection_50hz", {}).get(det)
    if not d or math.isnan(d["rate"]):
        return "–"
    lat = "" if math.isnan(d["latency_ms_median"]) else f" ({d['latency_ms_median']:.0f} ms)"
    return f"{d['rate'] * 100:.0f} %{lat}"


def write_report(out_dir: Path, rows: list[dict[str, Any]], wall_s: float | None = None, command: str = "") -> Path:
    summary = summarize(rows)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    box_plots(rows, out_dir)
    path = out_dir / "report.md"
    path.write_text(markdown(summary, wall_s, command))
    return path


def chapter3_table(trials: int = 30, workers: int | None = None) -> str:
    """Both bars x four configurations x ``trials`` seeds, run as a campaign on local worker processes and
    summarised as the campaign report is, means beside the seed's. The arena's air makes single trials
    vary by seconds without L1 (as the seed's spread), so the means need tens of trials to settle."""
    rows = list(LocalExecutor(workers).run(run_spec, grid(CONFIGS, ("foam", "carbon"), trials)))
    summary = summarize(rows)
    lines = [
        f"Chapter 3 collision experiment, circle r = 1 m at 1 m/s through a free-hanging bar, {trials} trials each",
        f"{'bar':<7} {'configuration':<10} {'recovery seed':>13} {'ours':>6} {'diff':>6} {'not rec.':>8} "
        f"{'max dev seed':>13} {'ours':>6} {'crashed':>8}",
    ]
    for material in ("foam", "carbon"):
        m = summary[material]
        for cfg, c in m["configs"].items():
            rec, dev = c["recovery_censored"]["restricted_mean"], c["max_deviation_m"]["mean"]
            s_rec, s_dev = SEED[material][cfg]
            lines.append(
                f"{material:<7} {cfg:<10} {s_rec:13.2f} {rec:6.2f} {100 * (rec / s_rec - 1):+5.0f}%"
                f"{FITTED_MARK.strip() if is_fitted(material, cfg) else ' '}"
                f"{c['not_recovered']:8d} {s_dev:13.3f} {dev:6.3f} {c['crashed']:8d}"
            )
        for metric, name in (("recovery_s", "recovery"), ("max_deviation_m", "max deviation")):
            o = m["order"][metric]
            verdict = "same as the seed" if o["same"] else f"NOT the seed's ({' < '.join(o['seed'])})"
            lines.append(f"  {material} {name} ordering: {' < '.join(o['ours'])}: {verdict}")
    lines.append(f"{FITTED_MARK.strip()}: {FITTED_NOTE}")
    lines.append(
        f"ours: the restricted mean recovery (Kaplan-Meier, up to {CENSOR_AT_S:.0f} s); not rec.: struck and "
        f"flying but not back in the band {AFTER_ONSET_S:.0f} s after the impact, censored there, not dropped"
    )
    return "\n".join(lines)


# --- tombo-gs bench report ----------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("results", help="campaign folder (with trials.csv)")


def main(args: argparse.Namespace, cfg: Config) -> int:
    out = Path(args.results)
    rows = read_trials(out / "trials.csv")
    if not rows:
        raise ConfigError(f"no trials in {out / 'trials.csv'}: run tombo-gs bench collision --out {out} first")
    print(f"report: {write_report(out, rows, command=f'tombo-gs bench report {out}')} ({len(rows)} trials)")
    return 0
