"""The emulator's fitted parameters: read from ``fitted.json`` beside this module, which
``tombo-gs bench fidelity`` writes (the fits it makes; the few fitted by hand say so there).

Why a file and not constants: a fit is a result, and a result typed into code by hand goes stale (the
code said 0.168 N while the bench fitted 0.146). The bench writes what it fitted and to what; every figure
made from the physics depends on this file (``make docs-check`` hashes it with the modules that read it),
so a fit that changed names every figure it changes.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

#: The one file of fitted values (package data; ``groundstation.lab.docs`` counts it as a source).
FITTED_FILE = Path(__file__).with_name("fitted.json")
ABOUT = (
    "The emulator's fitted parameters, the one place for them (emulators/physics/fitted.py reads it). "
    "Those whose method names `tombo-gs bench fidelity` are rewritten by its full run (make docs-fidelity); "
    "those fitted by hand say so, with what was tried."
)


@dataclass(frozen=True)
class Fit:
    """A fitted parameter: its value, its unit, the measurement of the seed it was fitted to, and how."""

    value: float
    unit: str
    fitted_to: str
    method: str


def read_fitted(path: Path = FITTED_FILE) -> dict[str, Fit]:
    try:
        raw = json.loads(path.read_text())
        return {name: Fit(**entry) for name, entry in raw["fits"].items()}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise RuntimeError(
            f"{path}: not a fitted-parameter file ({e}); restore it from git or run `make docs-fidelity`"
        ) from e


def write_fitted(fits: dict[str, Fit], path: Path = FITTED_FILE) -> bool:
    """Writes ``fits`` over the file's entries of the same names; True when a value changed."""
    old = read_fitted(path) if path.exists() else {}
    new = {**old, **fits}
    doc = {
        "about": ABOUT,
        "fits": {name: asdict(new[name]) for name in sorted(new)},
    }
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return any(old.get(name) is None or old[name].value != fit.value for name, fit in fits.items())
