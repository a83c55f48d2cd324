"""The ``local`` backend: the driver flies chunks itself while worker processes start.

``run_local(tasks, fn, handle, workers, stop, start_pool, failed)`` runs ``fn`` on the tasks
in ``workers`` spawned worker processes. While they start (a fresh worker spends ~3 s
importing xarray, SciPy and numba and loading the numba cache), a thread of the driver flies
chunks, so the first chunk of a campaign is done after one chunk's time. Each worker reports
to the driver once its initializer and imports have run and gets work only then; the
driver's thread takes no new chunk once all are ready, so in steady state ``workers``
processes use ``workers`` cores. A process is started only for every
``CHUNKS_PER_STARTED_WORKER`` chunks (a small campaign is flown by the driver alone), and a
campaign that ends before its workers are ready is flown by the driver alone too.

Chunks go out lazily (one per ready worker and one to the driver's thread while workers
start; two per worker once all are ready), so no chunk waits in the queue of a worker that is
still starting, and new work goes out before finished shards are written. Which computer
flies which chunk does not change results: a chunk is a pure function of its task
(``executors`` module docstring), and the driver's thread computes it exactly as the
``serial`` backend does.

:func:`keep_workers` keeps the worker processes alive across the campaigns run inside it (a
curriculum's iterations, the stages of a reproduction), so each process imports once.
"""

from __future__ import annotations

import os
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

__all__ = ["LocalPlan", "keep_workers", "kept_workers", "open_pool", "report_ready", "run_local",
           "spawn"]


class _Pool:
    """A process pool and the workers of it that are ready: each worker's initializer puts
    its pid on ``ready_queue`` once its imports are done."""

    def __init__(self, pool: ProcessPoolExecutor, size: int, ready_queue: Any) -> None:
        self.pool = pool
        self.size = size
        self.ready: set[int] = set()
        self._queue = ready_queue

    def poll(self) -> int:
        """How many workers are ready now."""
        while len(self.ready) < self.size:
            try:
                self.ready.add(self._queue.get_nowait())
            except queue.Empty:
                break
        return len(self.ready)

    def stop(self, clean: bool) -> None:
        """Shut the pool down; not ``clean`` (an error, Ctrl-C, or workers still starting):
        drop queued work and terminate the workers."""
        clean = clean and self.poll() == self.size
        procs = [] if clean else list(getattr(self.pool, "_processes", {}).values())
        self.pool.shutdown(wait=clean, cancel_futures=not clean)
        for p in procs:
            if p.is_alive():
                p.terminate()


class _Kept:
    """What :func:`keep_workers` holds (module state: one per driver process)."""

    depth = 0
    pool: _Pool | None = None


def spawn() -> None:
    """A no-op task: submitting one per worker makes the pool start them all now."""


def report_ready(ready_queue: Any) -> None:
    """Called by a worker's initializer once it is ready to fly: its pid to the driver."""
    ready_queue.put(os.getpid())


@contextmanager
def keep_workers() -> Iterator[None]:
    """Keep the local backend's worker processes alive until the outermost ``with`` ends.

    Every ``local`` campaign run inside reuses them (one with more ``workers`` starts a
    larger pool), so a curriculum or a reproduction pays the worker start-up (imports, numba
    cache) once instead of once per campaign. Results do not change (the work split is the
    config's). Re-entrant; outside it each campaign starts and stops its own workers."""
    _Kept.depth += 1
    try:
        yield
    finally:
        _Kept.depth -= 1
        if _Kept.depth == 0 and _Kept.pool is not None:
            pool, _Kept.pool = _Kept.pool, None
            pool.stop(clean=True)


def kept_workers() -> int:
    """How many worker processes :func:`keep_workers` holds now (0: none)."""
    return _Kept.pool.size if _Kept.pool is not None else 0


def _in_thread(fn: Callable[[Any], Any], task: Any) -> Future:
    """``fn(task)`` in a daemon thread of the driver (a Ctrl-C does not wait for it)."""
    fut: Future = Future()
    fut.set_running_or_notify_cancel()

    def target() -> None:
        try:
            fut.set_result(fn(task))
        except BaseException as exc:  # noqa: BLE001 - handed to the driver's loop
            fut.set_exception(exc)

    threading.Thread(target=target, name=f"rhoguide-chunk-{task.chunk}", daemon=True).start()
    return fut


#: A spawned worker process is started only for every this many chunks of a campaign: it
#: spends ~3 s of CPU importing before it flies, about 4-6 chunks of 50 cases at 5-15 ms per
#: case (docs/results.md, issue 14), time that the driver's thread and the other workers lose
#: on a 2-core machine; a smaller campaign is flown by fewer workers (the driver's thread
#: alone below this many chunks). A forked worker starts with the driver's imports and costs
#: next to nothing: one per chunk (``open_pool``'s ``chunks_per_worker``). A kept pool's
#: ready workers cost nothing and serve any size.
CHUNKS_PER_STARTED_WORKER = 4


def _pool_for(n_proc: int,
              start_pool: Callable[[int], tuple[ProcessPoolExecutor, Any]]
              ) -> tuple[_Pool | None, bool]:
    """The pool a campaign uses and whether it is kept: the kept one if it is large enough,
    a new one (kept inside :func:`keep_workers`), or none when ``n_proc`` is 0."""
    kept = _Kept.depth > 0
    if kept and _Kept.pool is not None and _Kept.pool.size >= n_proc:
        return _Kept.pool, True
    if n_proc == 0:
        return None, False  # a small campaign: the driver's thread flies it all
    if kept and _Kept.pool is not None:
        old, _Kept.pool = _Kept.pool, None
        old.stop(clean=True)
    raw, ready_queue = start_pool(n_proc)
    pool = _Pool(raw, n_proc, ready_queue)
    if kept:
        _Kept.pool = pool
    return pool, kept


@dataclass
class LocalPlan:
    """The processes a local campaign uses, chosen and started by :func:`open_pool` before
    the driver starts any thread of its own (a ``fork`` start then copies a driver with one
    thread): ``pool`` (None: the driver's thread flies every chunk), whether it is the kept
    one, and how many of its processes this campaign uses."""

    pool: _Pool | None
    kept: bool
    n_proc: int


def open_pool(n_tasks: int, workers: int,
              start_pool: Callable[[int], tuple[ProcessPoolExecutor, Any]],
              chunks_per_worker: int = CHUNKS_PER_STARTED_WORKER) -> LocalPlan:
    """The :class:`LocalPlan` of a campaign of ``n_tasks`` chunks on ``workers`` processes,
    one process started for every ``chunks_per_worker`` chunks and none for a campaign of
    one chunk (the driver's thread flies the first chunk while the processes start).

    ``start_pool(n)`` starts a pool of ``n`` processes (a process starts on a submit: one
    :func:`spawn` each, inside whatever environment ``start_pool`` sets) whose initializer
    ends with :func:`report_ready`, and returns it with the queue it reports to."""
    n_proc = min(workers, n_tasks)
    have_kept = _Kept.depth > 0 and _Kept.pool is not None and _Kept.pool.size >= n_proc
    if not have_kept:
        n_proc = min(n_proc, n_tasks // max(1, chunks_per_worker), n_tasks - 1)
    pool, kept = _pool_for(n_proc, start_pool)
    return LocalPlan(pool, kept, n_proc)


def run_local(tasks: Sequence[Any], fn: Callable[[Any], Any],
              handle: Callable[[Any, Any], None], plan: LocalPlan, stop: Any,
              failed: Callable[[Any, BaseException], Exception]) -> None:
    """Run ``fn`` on every task in the processes of ``plan`` (:func:`open_pool`), the
    driver's thread flying chunks until every process is ready; ``handle(task, result)`` in
    the driver as each finishes, in chunk order among those that finish together.

    ``stop.check()`` raises KeyboardInterrupt when a signal asked to stop; ``failed(task,
    exc)`` builds the exception raised for a chunk that raised. The plan's own pool (not a
    kept one) is stopped at the end, and a kept one after an error."""
    todo = deque(sorted(tasks, key=lambda t: t.chunk))
    pool, kept, n_proc = plan.pool, plan.kept, plan.n_proc
    running: dict[Future, Any] = {}  # future -> task, the driver's thread's included
    driver: Future | None = None
    finished: list[tuple[Future, Any]] = []
    clean = False

    def hand_out() -> None:
        nonlocal driver
        n_ready = min(pool.poll(), n_proc) if pool is not None else 0
        if driver is None and todo and (pool is None or n_ready < n_proc):
            task = todo.popleft()
            driver = _in_thread(fn, task)
            running[driver] = task
        # once every worker is ready, one chunk waits in the queue behind each running one,
        # so no worker idles while the driver writes a shard
        cap = n_ready * (2 if n_ready == n_proc else 1)
        busy = len(running) - (driver is not None)
        while pool is not None and todo and busy < cap:
            task = todo.popleft()
            running[pool.pool.submit(fn, task)] = task
            busy += 1

    try:
        while todo or running:
            hand_out()
            # short waits while workers are starting, to hand them work as they come up
            starting = pool is not None and pool.poll() < n_proc
            done, _ = wait(running, timeout=0.05 if starting else 0.2,
                           return_when=FIRST_COMPLETED)
            stop.check()
            finished = sorted(((f, running.pop(f)) for f in done), key=lambda ft: ft[1].chunk)
            if any(f is driver for f, _ in finished):
                driver = None
            hand_out()  # new work out before the shards are written
            for fut, task in finished:
                try:
                    result = fut.result()
                except KeyboardInterrupt:
                    raise
                except Exception as exc:
                    raise failed(task, exc) from exc
                handle(task, result)
        clean = True
    finally:
        if pool is not None and not (kept and clean):
            # this campaign's own pool, or a kept one after an error or Ctrl-C
            if kept and _Kept.pool is pool:
                _Kept.pool = None
            pool.stop(clean)
