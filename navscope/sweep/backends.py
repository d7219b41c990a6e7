"""Where sweep points run: a local process pool (default) or a Dask distributed cluster.

Both run ``fn(point, location)`` for every point and hand each returned row to a callback; a
point whose worker died simply has no result yet (the driver in :mod:`navscope.sweep.runner`
runs it again). Neither keeps state beyond the sweep's storage.

* :class:`ProcessPoolBackend` — ``concurrent.futures.ProcessPoolExecutor`` with a forkserver
  (workers are forked from a server that has imported navscope once; a fresh pool per round,
  so a killed worker, which breaks a pool, costs only the round).
* :class:`DaskBackend` — ``distributed.Client(address).map(...)`` (``navscope[cluster]``); the
  workers need navscope installed and access to the sweep's inputs and outputs (a shared path or
  an fsspec URL). Dask reschedules the task of a worker that died; the sweep's attempt markers
  cap how often a point is tried.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from navscope.errors import UserError

# imported once by the forkserver, so that every worker starts with them loaded
PRELOAD = ["navscope.sweep.runner", "navscope.checks", "navscope.commands.replay",
           "navscope.scenarios", "navscope.stages"]


class ProcessPoolBackend:
    name = "process pool"

    def __init__(self, workers: int | None = None, max_tasks_per_child: int | None = None):
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        self.max_tasks_per_child = max_tasks_per_child
        self.errors: list[str] = []

    def describe(self) -> str:
        return f"process pool, {self.workers} workers"

    def map(self, fn: Callable, points: list, location: str, on_row: Callable) -> None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        with ProcessPoolExecutor(max_workers=min(self.workers, len(points)), mp_context=ctx,
                                 max_tasks_per_child=self.max_tasks_per_child) as pool:
            futures = [pool.submit(fn, p, location) for p in points]
            for fut in as_completed(futures):
                try:
                    on_row(fut.result())
                except BrokenProcessPool:
                    self.errors.append("a worker process died")
                except Exception as exc:  # noqa: BLE001 - run_point reports its own errors
                    self.errors.append(f"{type(exc).__name__}: {exc}")

    def close(self) -> None:
        pass


class DaskBackend:
    name = "dask"

    def __init__(self, scheduler):
        """``scheduler``: an address (``tcp://host:8786``), or a ``distributed`` cluster or
        client object (tests pass a ``LocalCluster``)."""
        try:
            import distributed
        except ImportError:
            raise UserError("--scheduler needs the cluster extra: pip install "
                            "'navscope[cluster]'") from None
        self._round = 0
        self.errors: list[str] = []
        if isinstance(scheduler, distributed.Client):
            self.client, self._own = scheduler, False
        else:
            try:
                self.client = distributed.Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise UserError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") \
                    from None
            self._own = True

    def describe(self) -> str:
        workers = self.client.scheduler_info().get("workers", {})
        return f"dask {self.client.scheduler.address}, {len(workers)} workers"

    def map(self, fn: Callable, points: list, location: str, on_row: Callable) -> None:
        import distributed

        self._round += 1
        keys = [f"navscope-sweep-{p.point_id}-r{self._round}" for p in points]
        futures = self.client.map(fn, points, [location] * len(points), key=keys, pure=False)
        for fut in distributed.as_completed(futures):
            try:
                on_row(fut.result())
            except Exception as exc:  # noqa: BLE001 - KilledWorker etc.: retried by the driver
                self.errors.append(f"{type(exc).__name__}: {exc}")
            finally:
                fut.release()

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_backend(scheduler: str | None, workers: int | None):
    if scheduler:
        return DaskBackend(scheduler)
    return ProcessPoolBackend(workers)
