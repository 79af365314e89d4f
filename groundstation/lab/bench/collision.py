"""``tombo-gs bench collision``: the chapter-5 campaign, configurations x randomised trials, with its report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from groundstation.config import Config
from groundstation.lab.bench.campaign import DaskExecutor, LocalExecutor, grid, run_campaign
from groundstation.lab.bench.report import write_report


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=int, default=30, help="randomised trials per configuration and obstacle (30)")
    p.add_argument("--obstacles", default="foam,carbon", help="comma-separated: foam,carbon (default both)")
    p.add_argument(
        "--configs", default="tombo-off,rigid-off,rigid-on,tombo-on", help="comma-separated (default all four)"
    )
    p.add_argument("--out", default="bench/out/campaign", help="results folder (resumes what is there)")
    p.add_argument("--workers", type=int, help="worker processes (default: one per core)")
    p.add_argument("--executor", choices=["local", "dask"], default="local", help="local processes or Dask")
    p.add_argument("--dask-address", help="Dask scheduler, e.g. tcp://host:8786 (default: a local cluster)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def main(args: argparse.Namespace, cfg: Config) -> int:
    specs = grid(args.configs.split(","), args.obstacles.split(","), args.trials)
    executor = DaskExecutor(args.dask_address, args.workers) if args.executor == "dask" else LocalExecutor(args.workers)
    out = Path(args.out)
    print(f"campaign: {len(specs)} trials ({args.obstacles} x {args.configs} x {args.trials}) -> {out}/trials.csv")
    run = run_campaign(specs, out, executor, progress=not args.quiet)
    command = "tombo-gs bench " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "tombo-gs bench collision"
    report = write_report(out, run.rows, run.wall_s if run.ran else None, command)
    print(
        f"ran {run.ran} trials, {run.skipped} already in the results file; {run.wall_s:.1f} s wall "
        f"({args.executor} executor, {executor.workers} workers)"
    )
    print(f"report: {report}   summary: {out / 'summary.json'}   plots: {out}/boxplot_*.png")
    return 0
