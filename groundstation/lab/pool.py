"""The lab's one worker pool: a bench's jobs on worker processes (one per core unless told), results in job order
or as they finish, with progress after each."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

J = TypeVar("J")
R = TypeVar("R")


def worker_count(workers: int | None) -> int:
    return workers or os.cpu_count() or 1


def map_jobs(
    fn: Callable[[J], R],
    jobs: Sequence[J],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    ordered: bool = True,
    chunksize: int = 1,
    start_method: str | None = None,
) -> Iterator[R]:
    """``fn`` over ``jobs``: in this process when one worker is asked for, else on worker processes (``fn`` and
    the jobs must pickle). ``ordered`` False yields each result as it finishes (a campaign writes each trial
    at once, so a crash loses none that ended); ``start_method`` "spawn" for jobs that must not inherit this
    process's threads. ``progress(done, total)`` after each result."""
    n = worker_count(workers)
    total = len(jobs)
    results: Iterable[R]
    if n <= 1:
        results = map(fn, jobs)
        yield from _counted(results, total, progress)
        return
    context: Any = multiprocessing.get_context(start_method) if start_method else None
    with ProcessPoolExecutor(n, mp_context=context) as pool:
        if ordered:
            results = pool.map(fn, jobs, chunksize=chunksize)
        else:
            results = (f.result() for f in as_completed([pool.submit(fn, j) for j in jobs]))
        yield from _counted(results, total, progress)


def _counted(results: Iterable[R], total: int, progress: Callable[[int, int], None] | None) -> Iterator[R]:
    for done, r in enumerate(results, 1):
        if progress is not None:
            progress(done, total)
        yield r
