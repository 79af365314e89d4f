"""The emulated drone's step responses, plotted: ``tombo-gs bench step``."""

from __future__ import annotations

import argparse
from pathlib import Path

from groundstation.config import Config

# --- tombo-gs bench step ------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--png", default="docs/step_response.png", help="where to save the plot")


def main(args: argparse.Namespace, cfg: Config) -> int:
    from groundstation.lab.bench.drone import step_responses

    Path(args.png).parent.mkdir(parents=True, exist_ok=True)
    print(step_responses(args.png))
    print(f"plot: {args.png}")
    return 0
