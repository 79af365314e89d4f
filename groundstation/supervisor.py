"""The one owner of a service's long-lived tasks: each started here, watched, and answered when it dies.

A task that guards the flight (the MAVLink watchdog, the encoder reader, the store writer) must not
die unnoticed: its death is logged with the traceback at once, and the failsafe of what it guarded runs
(the ``on_death`` handler given at start). A task that ends, or is cancelled, while the supervisor is
not stopping has died too. ``stop`` cancels what still runs and logs every failure it collects; it
throws none away.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import Any

log = logging.getLogger("tombo.supervisor")

#: Called on the event loop with the task's name and why it ended (its exception, or a RuntimeError for
#: a task that returned or was cancelled from outside).
DeathHandler = Callable[[str, BaseException], None]


@dataclass
class Death:
    name: str
    error: BaseException


class Supervisor:
    def __init__(self, on_death: DeathHandler | None = None) -> None:
        self.on_death = on_death
        self.tasks: dict[str, asyncio.Task[Any]] = {}
        self._handlers: dict[str, DeathHandler | None] = {}
        self.deaths: list[Death] = []
        self.stopping = False
        #: once set, a task that ends without an error is stopping with the service, not dying
        self.stop_event: asyncio.Event | None = None

    def start(
        self, name: str, coro: Coroutine[Any, Any, Any], on_death: DeathHandler | None = None
    ) -> asyncio.Task[Any]:
        """Run ``coro`` as the task ``name``; ``on_death`` (else the supervisor's) answers its death."""
        if name in self.tasks and not self.tasks[name].done():
            coro.close()
            raise RuntimeError(f"task {name!r} already runs")
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self.tasks[name] = task
        self._handlers[name] = on_death
        task.add_done_callback(self._done)
        return task

    def kill(self, name: str) -> bool:
        """Fault injection (``bench faults``): end the task ``name`` as a crash would."""
        task = self.tasks.get(name)
        if task is None or task.done():
            return False
        task.cancel(msg="killed")
        return True

    def _done(self, task: asyncio.Task[Any]) -> None:
        if self.stopping:
            return
        failed = not task.cancelled() and task.exception() is not None
        if not failed and self.stop_event is not None and self.stop_event.is_set():
            return
        name = task.get_name()
        if task.cancelled():
            error: BaseException = RuntimeError(f"task {name} was cancelled while the service ran")
        elif failed and (raised := task.exception()) is not None:
            error = raised
        else:
            error = RuntimeError(f"task {name} ended while the service ran")
        log.error("service task %s died: %r", name, error, exc_info=error if failed else None)
        self.deaths.append(Death(name, error))
        handler = self._handlers.get(name) or self.on_death
        if handler is not None:
            try:
                handler(name, error)
            except Exception:
                log.exception("answering the death of task %s failed", name)

    async def stop(self, timeout_s: float = 10.0, grace_s: float = 1.0) -> None:
        """Give every task still running ``grace_s`` to end by itself (each watches the stop event and
        cleans up: the encoder path drains and closes its port), cancel the rest and wait for them; every
        failure found is logged."""
        self.stopping = True
        running = [t for t in self.tasks.values() if not t.done()]
        if running and grace_s > 0.0:
            await asyncio.wait(running, timeout=grace_s)
        running = [t for t in running if not t.done()]
        for task in running:
            task.cancel()
        if running:
            await asyncio.wait(running, timeout=timeout_s)
        for task in self.tasks.values():
            if task.done() and not task.cancelled() and task.exception() is not None:
                if not any(d.error is task.exception() for d in self.deaths):
                    log.error("service task %s had failed: %r", task.get_name(), task.exception(),
                              exc_info=task.exception())  # fmt: skip
            elif not task.done():
                log.error("service task %s did not stop within %.0f s", task.get_name(), timeout_s)
