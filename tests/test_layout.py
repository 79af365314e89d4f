"""The layout's import rules (pyproject.toml's import-linter contracts) hold, and would catch a cycle put back:
the physics' and the benches' layers, with an import inside a function, as the cycles were hidden before."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"], cwd=root, capture_output=True, text=True, timeout=300,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root)},
    )  # fmt: skip


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the packages and the contracts, to break without touching the checkout."""
    root = tmp_path_factory.mktemp("layout")
    for package in ("groundstation", "emulators"):
        shutil.copytree(ROOT / package, root / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


def test_the_checkout_keeps_every_contract(tree: Path) -> None:
    out = lint_imports(tree)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


@pytest.mark.parametrize(
    ("module", "back_to", "contract"),
    [
        ("emulators/physics/kernels.py", "emulators.physics.flight", "the physics is layered"),
        ("groundstation/lab/bench/chapter3.py", "groundstation.lab.bench.report", "the benches are layered"),
    ],
)
def test_a_cycle_put_back_inside_a_function_breaks_its_contract(
    tree: Path, module: str, back_to: str, contract: str
) -> None:
    path = tree / module
    kept = path.read_text()
    try:
        path.write_text(kept + f"\n\ndef _cycle() -> None:\n    import {back_to}  # noqa: F401\n")
        out = lint_imports(tree)
    finally:
        path.write_text(kept)
    assert out.returncode == 1
    broken = out.stdout.split("Broken contracts", 1)[-1]
    assert contract in " ".join(broken.split()), out.stdout
