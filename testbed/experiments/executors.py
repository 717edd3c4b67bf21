"""One interface for running a grid of independent tasks: in this process, a local process pool, or Ray.

An executor maps a module-level function over a list of picklable tasks and yields ``(index, result)``
as each task finishes. Every task is seeded by its own content (never by the worker that runs it or
the order in which tasks finish), so the results are the same whatever the backend and the number of
workers; :func:`run_cached` puts them back in task order and keeps each finished result in its own
file, so a killed sweep resumes where it stopped.

Backends:

- ``local`` (default): ``workers`` spawned processes (1: this process, no pool). Spawned, not forked:
  a fork after torch has started its thread pool can hang the child.
- ``ray``: tasks as Ray remote functions, on a local Ray instance (``ray.init(num_cpus=workers)``) or
  on a running cluster (``address``, for example ``ray://head:10001`` or ``auto``). Needs
  ``pip install softleg[ray]``; every node needs softleg installed.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from testbed import cache

BACKENDS = ("local", "ray")

Task = Any
TaskFn = Callable[[Task], Any]


class Executor:
    """Runs ``fn`` over tasks; subclasses define :meth:`imap`. Use as a context manager."""

    name = "executor"
    workers = 1

    def imap(self, fn: TaskFn, tasks: Sequence[Task]) -> Iterator[tuple[int, Any]]:
        """Yield ``(index into tasks, fn(task))`` in the order tasks finish."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the workers."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> str:
        return f"{self.name}, {self.workers} worker{'s' if self.workers != 1 else ''}"


class SerialExecutor(Executor):
    """Every task in this process, in order."""

    name = "local"

    def imap(self, fn: TaskFn, tasks: Sequence[Task]) -> Iterator[tuple[int, Any]]:
        for i, task in enumerate(tasks):
            yield i, fn(task)


def _exit_with_parent(parent: int) -> None:
    """Pool-worker initializer: leave as soon as the parent is gone (killed), instead of lingering."""
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _pool_worker(parent: int) -> None:
    """Pool-worker initializer: Ctrl-C is the parent's to handle (it stops the grid; :func:`run_cached` has
    kept every finished result), so a worker neither dies mid-task with a traceback of its own nor
    outlives a killed parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent(parent)


class ProcessExecutor(Executor):
    """A pool of ``workers`` spawned processes, started on first use and kept until :meth:`close`.

    The workers ignore Ctrl-C. When the caller stops reading :meth:`imap` before the last result (Ctrl-C
    in this process, a task's error, or a ``break``), the tasks not started are cancelled and the running
    ones are stopped with their workers, instead of being waited for: their results would be thrown away.
    """

    name = "local"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be at least 1, got {workers}")
        self.workers = workers
        self._pool: cf.ProcessPoolExecutor | None = None

    def imap(self, fn: TaskFn, tasks: Sequence[Task]) -> Iterator[tuple[int, Any]]:
        if not tasks:
            return
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(
                self.workers,
                mp_context=mp.get_context("spawn"),
                initializer=_pool_worker,
                initargs=(os.getpid(),),
            )
        futures = {self._pool.submit(fn, task): i for i, task in enumerate(tasks)}
        finished = False
        try:
            for future in cf.as_completed(futures):
                yield futures[future], future.result()
            finished = True
        finally:
            for future in futures:
                future.cancel()
            if not finished:
                self._abandon()

    def _abandon(self) -> None:
        """Drop the pool without waiting for its running tasks: stop its workers (a later :meth:`imap`
        starts a new pool)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        workers = list((getattr(pool, "_processes", None) or {}).values())  # CPython's pool keeps them here
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in workers:
            proc.terminate()
        # The pool's manager thread reaps the workers too: a join that loses that race returns before the
        # exit code is recorded, so wait for the code itself (and kill a worker that outlives SIGTERM).
        deadline = time.monotonic() + 10
        for proc in workers:
            proc.join(timeout=max(0.0, deadline - time.monotonic()))
            while proc.exitcode is None and time.monotonic() < deadline:
                time.sleep(0.01)
            if proc.exitcode is None:
                proc.kill()
                proc.join(timeout=5)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class RayExecutor(Executor):
    """Ray remote tasks, one CPU each, on a local instance or the cluster at ``address``."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("the ray backend needs Ray: pip install 'softleg[ray]'") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address is None:
                kwargs["num_cpus"] = workers or os.cpu_count() or 1
            ray.init(address=address, **kwargs)
        self.address = address
        self.workers = int(ray.cluster_resources().get("CPU", workers or 1))

    def imap(self, fn: TaskFn, tasks: Sequence[Task]) -> Iterator[tuple[int, Any]]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=2)(fn)
        refs = [remote.remote(task) for task in tasks]
        index = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    yield index[ref], ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref)

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()

    def describe(self) -> str:
        where = self.address or "local instance"
        return f"ray ({where}), {self.workers} CPUs"


def make_executor(backend: str = "local", workers: int | None = None, address: str | None = None) -> Executor:
    """The executor for ``backend``: ``local`` (``workers`` processes, default the CPU count) or ``ray``.

    Raises:
        ValueError: For an unknown backend, a bad worker count, an address without Ray, or Ray missing.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if backend == "ray":
        return RayExecutor(workers, address)
    if address is not None:
        raise ValueError("--address is for the ray backend; the local backend runs on this machine")
    workers = workers or os.cpu_count() or 1
    return SerialExecutor() if workers == 1 else ProcessExecutor(workers)


def task_key(spec: Any) -> str:
    """A stable name for a task from a JSON-able description of everything its result depends on."""
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 of a file's content (results cached under a digest never outlive the file they came from)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


#: A task's result: JSON on one line, the key being the file's name (:func:`task_key`).
_RESULTS = cache.JsonStore(keyed=False, indent=None)


def run_cached(
    fn: TaskFn,
    tasks: Sequence[Task],
    executor: Executor,
    cache_paths: Sequence[str | os.PathLike | None] | None = None,
    *,
    desc: str = "tasks",
    progress: bool = True,
) -> tuple[list[Any], int]:
    """Run ``fn`` over ``tasks`` on ``executor``; results (JSON-able) in task order.

    With ``cache_paths`` (one file per task, or None to not cache that task), each finished result is
    written atomically to its file as soon as it arrives, and a task whose file is already there is not
    run again: an interrupted sweep resumes, and a finished one is only re-read.

    Returns:
        The results in task order, and how many tasks were actually run.
    """
    paths = [None if p is None else Path(p) for p in (cache_paths or [None] * len(tasks))]
    if len(paths) != len(tasks):
        raise ValueError(f"{len(paths)} cache paths for {len(tasks)} tasks")
    named = [p for p in paths if p is not None]
    if len(set(named)) != len(named):
        raise ValueError("two tasks share one cache file")
    results: list[Any] = [cache.load(p, None, _RESULTS) for p in paths]
    todo = [i for i, result in enumerate(results) if result is cache.MISSING]  # missing or unreadable: run it
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc=desc, unit="task", disable=not progress)
    try:
        for j, result in executor.imap(fn, [tasks[i] for i in todo]):
            i = todo[j]
            # A fresh result reads exactly as a cached one will.
            results[i] = (
                json.loads(json.dumps(result)) if paths[i] is None else cache.save(paths[i], None, result, _RESULTS)
            )
            bar.update()
    finally:
        bar.close()
    return results, len(todo)
