"""`make docs-check`: a generated figure whose code changed since it was made is named, with its command."""

from __future__ import annotations

import shutil
from pathlib import Path

from groundstation.lab.docs import GENERATED, ROOT, stale, stamp


def _copy_tree_for(target: str, dest: Path) -> None:
    """The sources a generated target depends on and its files, copied under ``dest`` as in the repo."""
    g = GENERATED[target]
    for pattern in (*g.sources, *g.files):
        for path in ROOT.glob(pattern):
            if path.is_file():
                out = dest / path.relative_to(ROOT)
                out.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, out)
    (dest / "docs").mkdir(exist_ok=True)


def test_a_figure_goes_stale_when_a_physics_file_changes_and_the_check_names_it(tmp_path: Path) -> None:
    _copy_tree_for("docs-step", tmp_path)
    stamp("docs-step", tmp_path)
    assert not [line for line in stale(tmp_path) if "step_response" in line]
    vehicle = tmp_path / "emulators" / "physics" / "vehicle.py"
    vehicle.write_text(vehicle.read_text() + "\n# a change to the physics\n")
    lines = [line for line in stale(tmp_path) if "step_response" in line]
    assert (
        lines == [lines[0]]
        and "docs/step_response.png: older than the code it depends on" in lines[0]
        and lines[0].endswith("run make docs-step")
    )


def test_a_missing_or_unstamped_figure_is_named_too(tmp_path: Path) -> None:
    _copy_tree_for("docs-step", tmp_path)
    assert any(line.startswith("docs/step_response.png: not stamped") for line in stale(tmp_path))
    (tmp_path / "docs" / "step_response.png").unlink()
    assert any(line.startswith("docs/step_response.png: missing") for line in stale(tmp_path))
