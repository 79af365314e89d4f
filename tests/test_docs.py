"""`make docs-check`: a generated figure whose code changed since it was made is named, with its command."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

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
    assert "emulators/hil.py" in sim and "emulators/px4/core.py" in sim
    _copy_tree_for("docs-step", tmp_path)
    stamp("docs-step", tmp_path)
    (tmp_path / "groundstation" / "core" / "unused_new_module.py").write_text("X = 1\n")
    assert not [line for line in stale(tmp_path) if "step_response" in line]
    prop = tmp_path / "emulators" / "physics" / "propeller.py"
    prop.write_text(prop.read_text() + "\n# a change to the propeller model\n")
    assert [line for line in stale(tmp_path) if "step_response" in line]


def _copy_pages(dest: Path) -> None:
    from groundstation.lab.docs import blocks

    for path in {"Makefile", *(b.page for b in blocks()), *(f for b in blocks() for f in b.files)}:
        out = dest / path
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / path, out)


def test_every_block_in_the_pages_is_its_generated_files_and_a_hand_edit_is_named(tmp_path: Path) -> None:
    from groundstation.lab.docs import blocks, drifted_blocks

    found = {(b.page, b.name): b for b in blocks()}
    assert ("README.md", "sim") in found and ("docs/benchmarks.md", "faults") in found
    assert found[("docs/benchmarks.md", "latency")].files[-1] == "docs/latency/ours_1000hz_4vehicles.txt"  # a \\-line
    assert found[("README.md", "sim")].target == "docs-sim"
    _copy_pages(tmp_path)
    assert drifted_blocks(tmp_path) == []
    page = tmp_path / "docs" / "benchmarks.md"
    text = page.read_text()
    answered = re.search(r"faults: (\d+)/(\d+) answered", text)
    assert answered is not None, "the figure the test edits is gone"
    page.write_text(text.replace(answered[0], f"faults: {int(answered[1]) + 1}/{answered[2]} answered", 1))
    assert page.read_text() != (ROOT / "docs" / "benchmarks.md").read_text(), "the figure the test edits is gone"
    assert drifted_blocks(tmp_path) == [
        "docs/benchmarks.md: block faults is not what docs/faults/summary.txt say (edited by hand, or not "
        "refreshed); run make docs-faults"
    ]


def test_a_generated_file_newer_than_its_block_and_a_lost_block_are_named(tmp_path: Path) -> None:
    from groundstation.lab.docs import drifted_blocks

    _copy_pages(tmp_path)
    summary = tmp_path / "docs" / "sim" / "summary.txt"
    summary.write_text(summary.read_text() + "one more line\n")
    readme = tmp_path / "README.md"
    readme.write_text(readme.read_text().replace("<!-- sim-repeat:begin -->", "", 1))
    lines = drifted_blocks(tmp_path)
    assert any(line.startswith("README.md: block sim is not what docs/sim/summary.txt say") for line in lines)
    assert any(line.startswith("README.md: no <!-- sim-repeat:begin -->") for line in lines), lines


def test_a_fit_that_changed_stales_every_figure_made_with_it(tmp_path: Path) -> None:
    """The fitted parameters are data the physics reads (emulators/physics/fitted.json, which `bench fidelity`
    writes): a new value there names the figures made with the old one."""
    from emulators.physics.fitted import Fit, read_fitted, write_fitted

    _copy_tree_for("docs-step", tmp_path)
    fitted = tmp_path / "emulators" / "physics" / "fitted.json"
    assert fitted.is_file()  # copied as one of the target's sources
    stamp("docs-step", tmp_path)
    assert not [line for line in stale(tmp_path) if "step_response" in line]
    old = read_fitted(fitted)["arena_air_force_n"]
    assert not write_fitted({"arena_air_force_n": old}, fitted)  # the same fit: nothing changed
    assert not [line for line in stale(tmp_path) if "step_response" in line]
    assert write_fitted({"arena_air_force_n": Fit(old.value + 0.01, old.unit, old.fitted_to, old.method)}, fitted)
    assert [line for line in stale(tmp_path) if "step_response" in line and "run make docs-step" in line]
    assert read_fitted(fitted)["arena_air_force_n"].value == old.value + 0.01
    assert read_fitted(fitted).keys() == read_fitted().keys()  # the other fits kept


def test_a_broken_fitted_file_names_the_fix(tmp_path: Path) -> None:
    from emulators.physics.fitted import read_fitted

    bad = tmp_path / "fitted.json"
    bad.write_text('{"fits": {"x": {"value": 1}}}')
    with pytest.raises(RuntimeError, match="restore it from git or run `make docs-fidelity`"):
        read_fitted(bad)
