"""``tombo-gs bench chapter3``: chapter 3's bar collision experiment, four configurations, beside the seed."""

from __future__ import annotations

import argparse

from groundstation.config import Config
from groundstation.lab.bench.report import chapter3_table


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=int, default=30, help="randomised trials per configuration (default 30)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")


def main(args: argparse.Namespace, cfg: Config) -> int:
    print(chapter3_table(trials=args.trials, workers=args.workers))
    return 0
