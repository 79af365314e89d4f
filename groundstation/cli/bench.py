"""``tombo-gs bench``: the table from bench name to the lab module that owns its flags (``add_arguments``) and
its run (``main``). A bench's module is imported only when that bench is asked for (or when the whole parser is
built, for ``--help`` of everything), so a command beside a drone never loads the emulators."""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence
from types import ModuleType

from groundstation.cli.options import add_common, build_config

#: bench name -> (module, one line of help)
BENCHES: dict[str, tuple[str, str]] = {
    "link": (
        "groundstation.lab.bench.link",
        "1 kHz frames through a real pty into the service: loss, latency, CPU",
    ),
    "drone": (
        "groundstation.lab.bench.drone",
        "emulated seconds per wall second of a headless flight",
    ),
    "l1": (
        "groundstation.lab.bench.l1",
        "Table 3.5 (L1 off/on tracking RMSE) beside the emulator's",
    ),
    "chapter3": (
        "groundstation.lab.bench.chapter3_bench",
        "the chapter-3 bar collision experiment, four configurations, beside the seed",
    ),
    "collision": (
        "groundstation.lab.bench.collision",
        "chapter-5 campaign: configurations x randomised trials, stats, report",
    ),
    "report": (
        "groundstation.lab.bench.report",
        "rebuild a campaign's report, summary and plots from its trials.csv",
    ),
    "detector": (
        "groundstation.lab.bench.detector",
        "seed vs our detector on the same emulated flights, at 50 Hz and 1 kHz",
    ),
    "reaction": (
        "groundstation.lab.bench.reaction",
        "collisions, detector and planner in the loop: did the reaction get there?",
    ),
    "latency": (
        "groundstation.lab.bench.latency",
        "impact -> setpoint on the UDP socket through the real pty, service and emulated drone",
    ),
    "soak": (
        "groundstation.lab.bench.soak",
        "reliability at full counts: bad bytes, replugs, kill -9, REST fuzz, strangers",
    ),
    "fidelity": (
        "groundstation.lab.bench.fidelity",
        "the seed's figures predicted, not fitted: writes docs/fidelity.md",
    ),
    "bearing": (
        "groundstation.lab.bench.bearing",
        "obstacle bearing from the blade angle at impact, per frame rate",
    ),
    "step": (
        "groundstation.lab.bench.step",
        "step responses of the emulated drone, plotted",
    ),
    "faults": (
        "groundstation.lab.bench.faults",
        "the default HIL session flown with one fault per trial: what reached the MAVLink wire",
    ),
}

#: Benches whose sessions log at INFO on their own: their tables would drown in it unless --log-level asks.
QUIET_LOG_LEVEL = {"faults": "WARNING"}


def module_of(bench: str) -> ModuleType:
    return importlib.import_module(BENCHES[bench][0])


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser], argv: Sequence[str] | None) -> None:
    """``argv`` None builds every bench's flags; otherwise only the flags of the bench it names."""
    p = sub.add_parser("bench", help="benchmarks that print figures")
    benches = p.add_subparsers(dest="bench", metavar="BENCH", required=True)
    chosen = argv[1] if argv is not None and len(argv) > 1 and argv[0] == "bench" else None
    for name, (_, text) in BENCHES.items():
        b = benches.add_parser(name, help=text)
        add_common(b)
        if argv is None or name == chosen:
            module_of(name).add_arguments(b)
        b.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    quiet = QUIET_LOG_LEVEL.get(args.bench)
    cfg = build_config(args, log_level=args.log_level or quiet) if quiet else build_config(args)
    return int(module_of(args.bench).main(args, cfg))
