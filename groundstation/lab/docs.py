"""Generated documentation: what writes each figure, what code it depends on, and whether it is stale.

Every generated file in ``docs/`` is listed in ``GENERATED`` with the make target that writes it and the
sources whose code it ran. ``stamp`` (called by each target after it wrote its files) records the commit
and a hash of those sources in ``docs/generated.json``; ``check`` (``make docs-check``, part of
``make test``) recomputes the hashes and names every file whose sources changed since, with the command
that regenerates it. It reads files only: no bench runs.

usage: python -m groundstation.lab.docs stamp TARGET | check
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STAMPS = ROOT / "docs" / "generated.json"

#: What every emulated flight runs: the physics, the scenarios, the pure core.
PHYSICS = (
    "emulators/physics/*.py", "emulators/scenario.py", "emulators/scenarios/*.toml", "emulators/encoder_board/*.py",
)  # fmt: skip
CORE = ("groundstation/core/*.py",)
#: The service between the board and the autopilot, and the emulated hardware it talks to.
SERVICE = (
    "groundstation/service.py", "groundstation/flight.py", "groundstation/app.py", "groundstation/io/*.py",
    "emulators/px4.py", "emulators/hil.py", "emulators/encoder_board/*.py",
)  # fmt: skip


@dataclass(frozen=True)
class Generated:
    target: str  # the make target that writes the files
    files: tuple[str, ...]
    sources: tuple[str, ...]


GENERATED: dict[str, Generated] = {
    g.target: g
    for g in (
        Generated(
            "docs-sim",
            ("docs/sim/summary.txt",),
            (*PHYSICS, *CORE, *SERVICE, "groundstation/lab/sim.py"),
        ),
        Generated(
            "docs-reaction",
            ("docs/reaction/summary.txt", "docs/reaction/trials.csv"),
            (
                *PHYSICS,
                *CORE,
                "groundstation/lab/bench/reaction.py",
                "groundstation/lab/bench/detection.py",
                "groundstation/lab/scoring.py",
                "groundstation/lab/sim.py",
            ),
        ),
        Generated(
            "docs-latency",
            tuple(
                f"docs/latency/{n}.{ext}"
                for n in ("ours_1000hz", "ours_1000hz_load", "seed_50hz", "ours_1000hz_4vehicles")
                for ext in ("txt", "png")
            ),
            (*PHYSICS, *CORE, *SERVICE, "groundstation/lab/bench/latency.py"),
        ),
        Generated(
            "docs-campaign",
            (
                "docs/campaign/report.md",
                "docs/campaign/summary.json",
                "docs/campaign/trials.csv",
                "docs/campaign/boxplot_foam.png",
                "docs/campaign/boxplot_carbon.png",
            ),
            (
                *PHYSICS,
                *CORE,
                "groundstation/lab/bench/campaign.py",
                "groundstation/lab/bench/chapter3.py",
                "groundstation/lab/bench/report.py",
                "groundstation/lab/survival.py",
            ),
        ),
        Generated(
            "docs-detector",
            ("docs/detector/unseen.txt", "docs/detector/tuning.txt", "docs/detector/unseen_air.txt"),
            (*PHYSICS, *CORE, "groundstation/lab/bench/detection.py", "groundstation/lab/scoring.py"),
        ),
        Generated(
            "docs-fidelity",
            ("docs/fidelity.md", "docs/fidelity_recovery.png", "docs/fidelity_summary.txt"),
            (
                *PHYSICS,
                *CORE,
                "groundstation/lab/bench/fidelity.py",
                "groundstation/lab/bench/chapter3.py",
                "groundstation/lab/bench/drone.py",
                "groundstation/lab/bench/reaction.py",
                "groundstation/lab/bench/detection.py",
                "groundstation/lab/bench/validate_collision.py",
                "groundstation/lab/survival.py",
                "groundstation/lab/scoring.py",
                "groundstation/lab/sim.py",
            ),
        ),
        Generated(
            "docs-step",
            (
                "docs/step_response.png",
                "docs/drone/speed.txt",
                "docs/drone/speed_collisions.txt",
                "docs/drone/step.txt",
            ),
            (*PHYSICS, "groundstation/lab/bench/drone.py"),
        ),
    )
}


def _sources(root: Path, patterns: tuple[str, ...]) -> list[Path]:
    return sorted({p for pattern in patterns for p in root.glob(pattern) if p.is_file()})


def source_hash(g: Generated, root: Path = ROOT) -> str:
    h = hashlib.sha256()
    for path in _sources(root, g.sources):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _commit(root: Path) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _read(root: Path) -> dict[str, dict[str, str]]:
    path = root / STAMPS.relative_to(ROOT)
    return json.loads(path.read_text()) if path.exists() else {}


def stamp(target: str, root: Path = ROOT) -> None:
    g = GENERATED[target]
    stamps = _read(root)
    stamps[target] = {"commit": _commit(root), "sources_sha256": source_hash(g, root), "files": ", ".join(g.files)}
    (root / STAMPS.relative_to(ROOT)).write_text(json.dumps(stamps, indent=1, sort_keys=True) + "\n")


def stale(root: Path = ROOT) -> list[str]:
    """One line per generated target that is missing, was never stamped, or whose sources changed."""
    stamps = _read(root)
    out = []
    for target, g in GENERATED.items():
        missing = [f for f in g.files if not (root / f).exists()]
        recorded = stamps.get(target)
        if missing:
            out.append(f"{', '.join(missing)}: missing; run make {target}")
        elif recorded is None:
            out.append(f"{g.files[0]}: not stamped (no record of the code it came from); run make {target}")
        elif recorded["sources_sha256"] != source_hash(g, root):
            out.append(
                f"{g.files[0]}: older than the code it depends on (made at {recorded['commit']}, "
                f"its sources changed since); run make {target}"
            )
    return out


def main(argv: list[str]) -> int:
    if argv[:1] == ["stamp"] and len(argv) == 2 and argv[1] in GENERATED:
        stamp(argv[1])
        return 0
    if argv == ["check"]:
        lines = stale()
        for line in lines:
            print(f"docs-check: {line}", file=sys.stderr)
        if not lines:
            print(f"docs-check: {len(GENERATED)} generated targets match today's code")
        return 1 if lines else 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
