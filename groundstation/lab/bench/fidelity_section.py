"""One section of the fidelity report, and the pool its figures are computed on."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from emulators.physics.fitted import Fit
from groundstation.lab.pool import map_jobs

log = logging.getLogger("tombo.bench.fidelity")


@dataclass
class Section:
    title: str
    summary: str  # one line, printed
    body: list[str] = field(default_factory=list)  # Markdown
    orderings: list[tuple[str, bool]] = field(default_factory=list)  # (what the seed shows, holds here)
    #: the parameters this section fitted, for emulators/physics/fitted.json (a full run writes them)
    fits: dict[str, Fit] = field(default_factory=dict)


def pct_off(ours: float, seed: float) -> str:
    return f"{100.0 * (ours / seed - 1.0):+.0f} %" if seed else "-"


def pool_map(fn: Callable[[Any], Any], jobs: list[Any], workers: int, what: str) -> list[Any]:
    """Jobs on worker processes in order, with a progress line every ~10 %."""
    t0 = time.perf_counter()
    step = max(1, len(jobs) // 10)

    def progress(k: int, total: int) -> None:
        if k % step == 0 or k == total:
            log.info("%s: %d/%d (%.0f s)", what, k, total, time.perf_counter() - t0)

    return list(map_jobs(fn, jobs, workers, progress))
