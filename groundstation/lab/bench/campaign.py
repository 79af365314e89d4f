"""Chapter-5 collision campaigns: a grid of configurations x randomised trials, run headless in
lock-step on every core (or on a Dask cluster), with a resumable results file, statistics and a report.

A trial is chapter 3's experiment (``groundstation.lab.bench.chapter3.run_trial``): a 1 m circle at 1 m/s
through a free-hanging foam or carbon bar, with a random impact point and bar offset per seed. Each
finished trial is appended to ``trials.csv`` at once, so an interrupted campaign resumes where it
stopped (``--resume`` is the default: trials already in the file are not run again).

Executors: local processes (``concurrent.futures``) by default; ``dask`` sends the same pure function
to a Dask distributed cluster (``--dask-address tcp://scheduler:8786``, or a local cluster when no
address is given). Dask rather than Ray: it is a pure-Python install from the package index, starts a
local cluster in a few seconds on two cores, and its ``Client.map`` takes our picklable function and
specs as they are; Ray brings a large native runtime for features a parameter sweep does not use.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.lab.pool import map_jobs, worker_count

log = logging.getLogger("tombo.bench.campaign")

FIELDS = (
    "material",
    "config",
    "seed",
    "onset_s",
    "imu_onset_s",
    "recovery_s",
    "max_deviation_m",
    "crashed",
    "seed_detected",
    "seed_latency_ms",
    "ours_detected",
    "ours_latency_ms",
    "wall_s",
)


@dataclass(frozen=True)
class TrialSpec:
    config: str  # tombo-off | rigid-off | rigid-on | tombo-on
    material: str  # foam | carbon
    seed: int

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.material, self.config, self.seed)


def grid(configs: Iterable[str], materials: Iterable[str], trials: int, first_seed: int = 0) -> list[TrialSpec]:
    from groundstation.lab.bench.chapter3 import CONFIGS, SEED

    specs = []
    for material in materials:
        if material not in SEED:
            raise ValueError(f"unknown obstacle {material!r}; known: {sorted(SEED)}")
        for config in configs:
            if config not in CONFIGS:
                raise ValueError(f"unknown configuration {config!r}; known: {list(CONFIGS)}")
            specs += [TrialSpec(config, material, first_seed + k) for k in range(trials)]
    return specs


def run_spec(spec: TrialSpec) -> dict[str, Any]:
    """One trial, as a row. Pure apart from the CPU it burns: safe to run in any worker process."""
    from groundstation.lab.bench.chapter3 import run_trial

    t0 = time.perf_counter()
    r = run_trial(spec.config, spec.material, seed=spec.seed, detect=True)
    row = {k: v for k, v in dataclasses.asdict(r).items() if k in FIELDS}
    row.update(seed=spec.seed, wall_s=round(time.perf_counter() - t0, 3))
    return row


# --- executors ------------------------------------------------------------------------------------


class LocalExecutor:
    """Worker processes on this machine (one per core by default)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = worker_count(workers)

    def run(self, fn: Callable[[TrialSpec], dict[str, Any]], specs: list[TrialSpec]) -> Iterator[dict[str, Any]]:
        yield from map_jobs(fn, specs, self.workers, ordered=False)


class DaskExecutor:
    """The same trials on a Dask distributed cluster: an existing scheduler, or a local one."""

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        self.address = address
        self.workers = workers or os.cpu_count() or 1

    def run(self, fn: Callable[[TrialSpec], dict[str, Any]], specs: list[TrialSpec]) -> Iterator[dict[str, Any]]:
        try:
            from distributed import Client, LocalCluster
            from distributed import as_completed as dask_completed
        except ImportError:
            from groundstation.core.errors import ConfigError

            raise ConfigError("the dask executor needs Dask: pip install 'tombo-gs[cluster]'") from None
        cluster = None
        if self.address is None:
            cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(self.address or cluster)
        try:
            futures = client.map(fn, specs, pure=False)
            for fut in dask_completed(futures):
                yield fut.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


# --- the resumable results file -------------------------------------------------------------------


def read_trials(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    rows = []
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            rows.append(_typed(row))
    return rows


def _typed(row: dict[str, str]) -> dict[str, Any]:
    def num(v: str) -> float | None:
        return None if v in ("", "None") else float(v)

    return {
        "material": row["material"],
        "config": row["config"],
        "seed": int(row["seed"]),
        "onset_s": num(row["onset_s"]),
        "imu_onset_s": num(row["imu_onset_s"]),
        "recovery_s": num(row["recovery_s"]),
        "max_deviation_m": float(row["max_deviation_m"]),
        "crashed": row["crashed"] in ("True", "true", "1"),
        "seed_detected": _flag(row.get("seed_detected")),
        "seed_latency_ms": num(row.get("seed_latency_ms", "")),
        "ours_detected": _flag(row.get("ours_detected")),
        "ours_latency_ms": num(row.get("ours_latency_ms", "")),
        "wall_s": float(row["wall_s"]),
    }


def _flag(v: str | None) -> bool | None:
    return None if v in (None, "", "None") else v in ("True", "true", "1")


@dataclass
class CampaignRun:
    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    wall_s: float


def run_campaign(
    specs: list[TrialSpec],
    out_dir: Path,
    executor: LocalExecutor | DaskExecutor,
    progress: bool = True,
    fn: Callable[[TrialSpec], dict[str, Any]] = run_spec,
) -> CampaignRun:
    """Run what is not yet in ``out_dir/trials.csv``, appending each row as it finishes."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "trials.csv"
    done = {(r["material"], r["config"], r["seed"]) for r in read_trials(path)}
    todo = [s for s in specs if s.key not in done]
    t0 = time.perf_counter()
    new_file = not path.exists()
    with path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS)
        if new_file:
            writer.writeheader()
        for k, row in enumerate(executor.run(fn, todo), start=1):
            writer.writerow({f: row.get(f) for f in FIELDS})
            fh.flush()
            if progress:
                elapsed = time.perf_counter() - t0
                eta = elapsed / k * (len(todo) - k)
                print(
                    f"\r  trial {k}/{len(todo)}  {row['material']:<6} {row['config']:<9} seed {row['seed']:<3}"
                    f"  {elapsed:6.1f} s elapsed, ~{eta:5.1f} s left",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )
    if progress and todo:
        print(file=sys.stderr)
    keys = {s.key for s in specs}
    rows = [r for r in read_trials(path) if (r["material"], r["config"], r["seed"]) in keys]
    return CampaignRun(rows, len(todo), len(specs) - len(todo), time.perf_counter() - t0)
