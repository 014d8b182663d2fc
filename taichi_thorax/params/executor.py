"""Where the cases run: Dask distributed (a LocalCluster by default, or `--scheduler ADDRESS`),
or this process (`--workers 0`, for debugging and for tests of the study logic).

Each Dask worker is one process with one task slot, so it runs one case at a time on its own
Taichi runtime (`threads_per_case` CPU threads); a LocalCluster gets cores // threads_per_case
workers. When a worker dies mid-case (killed, out of memory, its machine lost), the scheduler
hands the case to another worker (Dask's `distributed.scheduler.allowed-failures`, 3 by
default), and the case resumes from its last checkpoint there (cases.run_case). A case that
kills every worker it meets is recorded as failed.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator


@dataclass
class Task:
    """One case to run: `key` (the case name), the function and its arguments, and whatever the
    caller wants back with the result (`meta`)."""

    key: str
    fn: Callable[..., dict]
    args: tuple
    meta: Any = None


@dataclass
class Done:
    task: Task
    result: dict = field(default_factory=dict)


class Executor:
    """`with Executor(...) as ex: for done in ex.run(tasks, more)`: run tasks with at most
    `slots` in flight; `more(done)` may return new tasks after each finished one (calibration
    asks its next trial that way)."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None, threads_per_case: int = 1):
        self.scheduler, self.workers, self.threads = scheduler, workers, threads_per_case
        self.client = self.cluster = None
        self.dashboard: str | None = None

    @property
    def serial(self) -> bool:
        return self.workers == 0 and self.scheduler is None

    def __enter__(self) -> Executor:
        if self.serial:
            return self
        from distributed import Client, LocalCluster

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout="20s")
            except OSError as err:
                from ..errors import UsageError

                raise UsageError(f"--scheduler {self.scheduler}: no Dask scheduler answers there ({err})") from None
        else:
            n = self.workers or max(1, (os.cpu_count() or 1) // self.threads)
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                        silence_logs=logging.ERROR, dashboard_address=":8787",
                                        env={"THORAX_THREADS": str(self.threads)})
            self.client = Client(self.cluster)
        self.dashboard = self.client.dashboard_link
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    @property
    def slots(self) -> int:
        if self.serial:
            return 1
        n = len(self.client.scheduler_info(n_workers=-1).get("workers", {}))
        return max(1, n)

    def run(self, tasks: list[Task], more: Callable[[Done], list[Task]] | None = None,
            limit: int | None = None) -> Iterator[Done]:
        """Yield each task's result as it finishes. `limit`: most tasks in flight (default: the
        workers; a calibration keeps it there so each trial sees the results before it)."""
        pending = list(tasks)
        if self.serial:
            while pending:
                t = pending.pop(0)
                done = Done(t, t.fn(*t.args))
                pending += more(done) if more else []
                yield done
            return
        from distributed import as_completed
        from distributed.client import FutureCancelledError

        cap = limit or max(self.slots, 1)
        running: dict[Any, Task] = {}
        ac = as_completed()

        def submit() -> None:
            while pending and len(running) < cap:
                t = pending.pop(0)
                fut = self.client.submit(t.fn, *t.args, key=f"{t.key}-{os.getpid()}", pure=False)
                running[fut] = t
                ac.add(fut)

        submit()
        for fut in ac:
            t = running.pop(fut)
            try:
                result = fut.result()
            except (FutureCancelledError, Exception) as err:  # KilledWorker: the case killed its workers
                result = {"status": "failed", "error": f"{type(err).__name__}: {err}"[:500]}
            done = Done(t, result)
            pending += more(done) if more else []
            submit()
            yield done
