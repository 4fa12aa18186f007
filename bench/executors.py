"""Executors: where the calibration tasks run.

Both run every task through :func:`omnibench.bench.isolate.call_isolated`
semantics (a forked child with a time limit), so a task that hangs or crashes
becomes a row, not a dead suite.

- ``local``: up to ``jobs`` forked children at once on this machine.
- ``dask``: the same calls submitted to a ``dask.distributed`` scheduler
  (``--scheduler tcp://HOST:PORT``); each worker forks the call in turn.
  Tasks carry their observations, so workers need no shared file system.
"""

from __future__ import annotations

import os
import select
import threading
import time
from typing import Any, Callable, Iterator

from omnibench.errors import ConfigError

from .isolate import Outcome, Running, call_isolated, raise_if_interrupted

EXECUTORS = ("local", "dask")


class LocalExecutor:
    def __init__(self, jobs: int | None = None):
        self.jobs = max(1, jobs or os.cpu_count() or 1)

    def map(self, fn: Callable, args: list[Any], cpu_s: float, wall_s: float | None = None
            ) -> Iterator[tuple[int, Outcome]]:
        """Yield ``(index, outcome)`` as the calls finish (any order); limits as in :class:`Running`."""
        pending = list(enumerate(args))[::-1]
        running: dict[int, Running] = {}
        try:
            while pending or running:
                raise_if_interrupted()
                while pending and len(running) < self.jobs:
                    i, arg = pending.pop()
                    running[i] = Running(fn, arg, cpu_s, wall_s)
                for i, run in list(running.items()):
                    out = run.poll()
                    if out is not None:
                        del running[i]
                        raise_if_interrupted()  # a child ended by the same Ctrl-C is no result
                        yield i, out
                if running:
                    wait = max(0.0, min(r.deadline for r in running.values()) - time.perf_counter())
                    select.select([r.fd for r in running.values()], [], [], min(wait, 0.5) + 0.005)
        finally:  # interrupted (Ctrl-C) or abandoned: no child outlives the run
            for run in running.values():
                run.kill()

    def close(self) -> None:
        pass


class DaskExecutor:
    """Tasks on a Dask cluster; a watcher logs at once when workers join, are lost, or none is left."""

    WATCH_S = 2.0
    CONNECT_TIMEOUT_S = 20.0

    def __init__(self, scheduler: str, log: Callable[[str], None] | None = None):
        try:
            from distributed import Client
        except ImportError:
            raise ConfigError("--executor dask needs dask.distributed (pip install 'dask[distributed]')") from None
        self.log = log or (lambda msg: None)
        self.scheduler = scheduler
        try:
            self.client = Client(scheduler, timeout=f"{self.CONNECT_TIMEOUT_S:g}s")
        except (OSError, TimeoutError) as e:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None
        self.workers = self._workers()
        self.log(f"dask: scheduler {scheduler}, {len(self.workers)} worker(s)"
                 + ("" if self.workers else ": none yet, tasks wait until a worker joins"))
        self._stop = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name="omnibench-dask-watch", daemon=True)
        self._watcher.start()

    def _workers(self) -> set[str]:
        try:
            return set(self.client.scheduler_info().get("workers", {}))
        except Exception:  # noqa: BLE001  (the scheduler went away: said by the watcher)
            return set()

    def _watch(self) -> None:
        lost_scheduler = False
        while not self._stop.wait(self.WATCH_S):
            if self.client.status not in ("running", "connecting"):
                if not lost_scheduler:
                    self.log(f"dask: lost the scheduler at {self.scheduler} ({self.client.status})")
                lost_scheduler = True
                continue
            now = self._workers()
            for w in sorted(self.workers - now):
                self.log(f"dask: worker {w} lost (its running tasks are retried elsewhere or become rows)")
            for w in sorted(now - self.workers):
                self.log(f"dask: worker {w} joined")
            if self.workers and not now:
                self.log("dask: no worker left: tasks wait until a worker joins")
            self.workers = now

    def map(self, fn: Callable, args: list[Any], cpu_s: float, wall_s: float | None = None
            ) -> Iterator[tuple[int, Outcome]]:
        from distributed import as_completed

        futures = {self.client.submit(call_isolated, fn, a, cpu_s, wall_s, pure=False): i for i, a in enumerate(args)}
        for fut in as_completed(futures):
            raise_if_interrupted()
            i = futures[fut]
            try:
                yield i, fut.result()
            except Exception as e:  # noqa: BLE001  (a worker lost: the task is a row)
                yield i, Outcome("crashed", reason=f"dask: {type(e).__name__}: {e}")

    def close(self) -> None:
        self._stop.set()
        self.client.close()


def make_executor(kind: str, jobs: int | None = None, scheduler: str | None = None, log=None):
    if kind == "local":
        return LocalExecutor(jobs)
    if kind == "dask":
        if not scheduler:
            raise ConfigError("--executor dask needs --scheduler tcp://HOST:PORT")
        return DaskExecutor(scheduler, log)
    raise ConfigError(f"unknown executor {kind!r}; valid: {', '.join(EXECUTORS)}")
