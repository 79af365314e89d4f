"""``tombo-gs bench l1``: Table 3.5 of the seed (tracking RMSE, L1 augmentation off and on) beside the emulator's."""

from __future__ import annotations

import argparse

from groundstation.config import Config

# --- tombo-gs bench l1 --------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    del p  # no flags of its own


def main(args: argparse.Namespace, cfg: Config) -> int:
    from groundstation.lab.bench.drone import l1_table

    print(l1_table())
    return 0
