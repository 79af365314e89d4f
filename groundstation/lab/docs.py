"""Generated documentation: what writes each figure, what code it depends on, and whether it is stale.

Every generated file in ``docs/`` is listed in ``GENERATED`` with the make target that writes it and the
modules it runs; the sources whose code it ran are those modules and every project module they import,
found by reading their imports (so a new module that nothing imports does not make a figure stale, and
an edit to any module it ran does), with the data files beside them that they name (the emulator's
fitted parameters, ``emulators/physics/fitted.json``: a fit that changed names every figure it changes).
``stamp`` (called by each target after it wrote its files) records the commit and a hash of those
sources in ``docs/generated.json``; ``check`` (``make docs-check``, part of ``make test``) recomputes the
hashes and names every file whose sources changed since, with the command that regenerates it. It reads
files only: no bench runs.

The pages' generated blocks (``<!-- NAME:begin -->`` ... ``<!-- NAME:end -->``, filled by
``lab.bench.readme_block`` from a target's files) are checked too: each must be exactly what its files
give, so a hand edit inside a block, or a page not refreshed after its files were, is named. Which
block comes from which files is read from the Makefile's ``readme_block`` calls, the one list of them.

usage: python -m groundstation.lab.docs stamp TARGET | check
"""

from __future__ import annotations

import ast
import hashlib
import json
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STAMPS = ROOT / "docs" / "generated.json"

#: The scenarios every emulated flight may read (data, not imports).
SCENARIOS = ("emulators/scenarios/*.toml", "scenarios/*.toml")
#: The packages whose modules a generated figure can depend on.
PACKAGES = ("groundstation", "emulators")
_MODULE_NAME = re.compile(r"^(?:groundstation|emulators)(?:\.[A-Za-z_][A-Za-z0-9_]*)*$")
_DATA_NAME = re.compile(r"^[A-Za-z0-9_-]+\.(?:json|toml|csv)$")
#: Modules whose module-name strings are a table of commands, each imported only when it is the one asked
#: for (``tombo-gs bench NAME``): a figure made by running the CLI does not run every bench. A target that
#: runs a bench names that bench's module among its own sources.
LAZY_TABLES = frozenset({"groundstation/cli/bench.py"})


@dataclass(frozen=True)
class Generated:
    target: str  # the make target that writes the files
    files: tuple[str, ...]
    #: the modules the target runs (its entry points) and data files, as globs: a ``.py`` source brings
    #: every project module it imports, directly or not (also inside functions, and modules it starts
    #: with ``python -m NAME``), so a figure goes stale exactly when code it ran changed
    sources: tuple[str, ...]


GENERATED: dict[str, Generated] = {
    g.target: g
    for g in (
        Generated(
            "docs-sim",
            ("docs/sim/summary.txt", "docs/sim/repeat.txt"),
            ("groundstation/lab/sim.py", "groundstation/lab/hil_session.py", *SCENARIOS),
        ),
        Generated("docs-faults", ("docs/faults/summary.txt",), ("groundstation/lab/bench/faults.py", *SCENARIOS)),
        Generated(
            "docs-reaction",
            ("docs/reaction/summary.txt", "docs/reaction/trials.csv"),
            ("groundstation/lab/bench/reaction.py", *SCENARIOS),
        ),
        Generated(
            "docs-bearing",
            ("docs/bearing/summary.txt",),
            ("groundstation/lab/bench/bearing.py", "groundstation/lab/bench/reaction.py", *SCENARIOS),
        ),
        Generated(
            "docs-latency",
            tuple(
                f"docs/latency/{n}.{ext}"
                for n in ("ours_1000hz", "ours_1000hz_load", "seed_50hz", "ours_1000hz_4vehicles")
                for ext in ("txt", "png")
            ),
            ("groundstation/lab/bench/latency.py", *SCENARIOS),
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
                "groundstation/lab/bench/collision.py",
                "groundstation/lab/bench/campaign.py",
                "groundstation/lab/bench/report.py",
            ),
        ),
        Generated(
            "docs-detector",
            (
                "docs/detector/unseen.txt",
                "docs/detector/unseen_ideal.txt",
                "docs/detector/tuning.txt",
                "docs/detector/unseen_air.txt",
                "docs/detector/variants.txt",
            ),
            ("groundstation/lab/bench/detector.py", "groundstation/lab/bench/detection.py"),
        ),
        Generated(
            "docs-fidelity",
            ("docs/fidelity.md", "docs/fidelity_recovery.png", "docs/fidelity_summary.txt"),
            ("groundstation/lab/bench/fidelity.py",),
        ),
        Generated(
            "docs-step",
            (
                "docs/step_response.png",
                "docs/drone/speed.txt",
                "docs/drone/speed_collisions.txt",
                "docs/drone/step.txt",
            ),
            ("groundstation/lab/bench/drone.py", "groundstation/lab/bench/step.py"),
        ),
    )
}


def _module_file(root: Path, name: str) -> Path | None:
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _package_of(root: Path, path: Path) -> str:
    return ".".join(path.relative_to(root).parts[:-1])  # a/b/c.py and a/b/__init__.py are both in a.b


def _imported(root: Path, path: Path) -> tuple[set[str], set[Path]]:
    """What ``path`` names, from one parse: the project modules (its imports anywhere in the file, relative
    ones resolved, and string constants that are module names: ``[sys.executable, "-m", "emulators.hil"]``)
    and the data files beside it that a string constant names (``Path(__file__).with_name("fitted.json")``:
    data it reads, so a figure made with it goes stale when the data changes)."""
    names: set[str] = set()
    data: set[Path] = set()
    lazy = path.relative_to(root).as_posix() in LAZY_TABLES
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:
                pkg = _package_of(root, path).split(".")
                pkg = pkg[: len(pkg) - (node.level - 1)] if node.level > 1 else pkg
                module = ".".join([*pkg, module] if module else pkg)
            names.add(module)
            names.update(f"{module}.{a.name}" for a in node.names)  # `from pkg import submodule`
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if _MODULE_NAME.match(node.value) and not lazy:
                names.add(node.value)
            elif _DATA_NAME.match(node.value) and (path.parent / node.value).is_file():
                data.add(path.parent / node.value)
    return {n for n in names if n.split(".")[0] in PACKAGES}, data


def _closure(root: Path, entries: list[Path]) -> set[Path]:
    seen: set[Path] = set()
    todo = list(entries)
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        modules, data = _imported(root, path)
        seen.update(data)
        for name in modules:
            parts = name.split(".")
            for k in range(1, len(parts) + 1):  # the module and the packages it sits in
                found = _module_file(root, ".".join(parts[:k]))
                if found is not None and found not in seen:
                    todo.append(found)
                    if found.name == "__init__.py" and (found.parent / "__main__.py").is_file():  # ``-m pkg``
                        todo.append(found.parent / "__main__.py")
    return seen


def _sources(root: Path, patterns: tuple[str, ...]) -> list[Path]:
    files = {p for pattern in patterns for p in root.glob(pattern) if p.is_file()}
    code = [p for p in files if p.suffix == ".py"]
    return sorted(files | _closure(root, code))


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


@dataclass(frozen=True)
class Block:
    page: str  # the page the block is in, e.g. README.md
    name: str  # <!-- NAME:begin -->
    files: tuple[str, ...]  # the generated files it shows, in order
    target: str  # the make target that fills it


_RECIPE_TARGET = re.compile(r"^([A-Za-z0-9_.-]+):")
_BLOCK_CALL = re.compile(r"groundstation\.lab\.bench\.readme_block\s+(?:--doc\s+(\S+)\s+)?(\S+)((?:[ \t]+[^\s;&|]+)+)")


def blocks(root: Path = ROOT) -> list[Block]:
    """Every generated block, from the Makefile's ``readme_block`` calls (continuation lines joined)."""
    makefile = root / "Makefile"
    if not makefile.exists():
        return []
    target = ""
    out = []
    for line in makefile.read_text().replace("\\\n", " ").splitlines():
        if m := _RECIPE_TARGET.match(line):
            target = m.group(1)
        elif m := _BLOCK_CALL.search(line):
            out.append(Block(m.group(1) or "README.md", m.group(2), tuple(m.group(3).split()), target))
    return out


def drifted_blocks(root: Path = ROOT) -> list[str]:
    """One line per block that is not what its generated files give (files that are missing are named
    by ``stale``)."""
    from groundstation.lab.bench.readme_block import replace_block

    out = []
    for b in blocks(root):
        page, files = root / b.page, [root / f for f in b.files]
        if not page.exists() or not all(f.exists() for f in files):
            continue
        text = page.read_text()
        try:
            wanted = replace_block(text, b.name, files)
        except SystemExit:
            out.append(f"{b.page}: no <!-- {b.name}:begin --> ... <!-- {b.name}:end --> block; run make {b.target}")
            continue
        if wanted != text:
            out.append(
                f"{b.page}: block {b.name} is not what {', '.join(b.files)} say (edited by hand, or not refreshed); "
                f"run make {b.target}"
            )
    return out


def main(argv: list[str]) -> int:
    if argv[:1] == ["stamp"] and len(argv) == 2 and argv[1] in GENERATED:
        stamp(argv[1])
        return 0
    if argv == ["check"]:
        lines = stale() + drifted_blocks()
        for line in lines:
            print(f"docs-check: {line}", file=sys.stderr)
        if not lines:
            print(
                f"docs-check: {len(GENERATED)} generated targets match today's code, "
                f"and {len(blocks())} blocks in the pages match their files"
            )
        return 1 if lines else 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
