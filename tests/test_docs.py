"""`make docs-check`: a generated figure whose code changed since it was made is named, with its command."""

from __future__ import annotations

import shutil
from pathlib import Path

from groundstation.lab.docs import GENERATED, ROOT, _sources, stale, stamp


def _copy_tree_for(target: str, dest: Path) -> None:
    """The sources a generated target depends on and its files, copied under ``dest`` as in the repo."""
    g = GENERATED[target]
    paths = [*_sources(ROOT, g.sources), *(p for pattern in g.files for p in ROOT.glob(pattern))]
    for path in paths:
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


def test_the_sources_are_what_the_target_imports_not_every_file_beside_it(tmp_path: Path) -> None:
    """The step-response figure runs the drone bench, which imports the physics (also through lazy imports
    inside functions); a new core module that nothing imports does not make it stale, a change to the
    propeller model (imported by the vehicle) does."""
    sources = {p.relative_to(ROOT).as_posix() for p in _sources(ROOT, GENERATED["docs-step"].sources)}
    assert {
        "groundstation/lab/bench/drone.py",
        "emulators/physics/vehicle.py",
        "emulators/physics/propeller.py",
    } <= sources
    assert "groundstation/io/api.py" not in sources and "groundstation/lab/bench/fidelity.py" not in sources
    # a module started as a subprocess (`python -m emulators.hil`) counts as imported
    sim = {p.relative_to(ROOT).as_posix() for p in _sources(ROOT, GENERATED["docs-sim"].sources)}
    assert "emulators/hil.py" in sim and "emulators/px4.py" in sim
    _copy_tree_for("docs-step", tmp_path)
    stamp("docs-step", tmp_path)
    (tmp_path / "groundstation" / "core" / "unused_new_module.py").write_text("X = 1\n")
    assert not [line for line in stale(tmp_path) if "step_response" in line]
    prop = tmp_path / "emulators" / "physics" / "propeller.py"
    prop.write_text(prop.read_text() + "\n# a change to the propeller model\n")
    assert [line for line in stale(tmp_path) if "step_response" in line]
