"""Run picklable chunk tasks serially, in local processes, or on Dask.

``execute(tasks, fn, on_result, ...)`` calls the module-level function ``fn(task) -> Dataset``
for every task and hands each result to ``on_result(task, ds)`` *in the driver* as soon as it
arrives (as completed), so the driver writes each shard as it finishes. Results never depend on
the backend or the number of workers: the work split is fixed by the tasks.

The local backend (``_local``) starts its worker processes and, while they import, flies
chunks in a thread of the driver, so the first chunk is done after one chunk's time;
``keep_workers()`` keeps the processes for every campaign run inside it (a curriculum, a
reproduction).

Worker processes run single-threaded numerical libraries (``NUMBA_NUM_THREADS``,
``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` = 1, torch and numba set to one
thread), so K workers use K cores. Local processes are forked on Linux (started with the
driver's imports, before the driver starts a thread of its own) and spawned elsewhere;
``$RHOGUIDE_START_METHOD`` overrides it (:func:`start_method`).

On KeyboardInterrupt (SIGINT, and SIGTERM, which the driver handles the same way) pending
work is cancelled, shards already written are kept, and :class:`CampaignInterrupted` is
raised with a message that says how to resume.

Local workers die with their driver: each asks the kernel for SIGKILL when its parent exits
(``prctl(PR_SET_PDEATHSIG)`` on Linux) and also runs a watchdog thread that exits the worker
when its parent process changes (any POSIX system), so a SIGKILLed driver leaves no orphans.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any, Literal, Protocol

import xarray as xr

from rhoguide.campaign import _local
from rhoguide.campaign._progress import Progress as _Progress
from rhoguide.errors import ConfigError

__all__ = [
    "BACKENDS",
    "CampaignInterrupted",
    "ChunkFailed",
    "ChunkTaskLike",
    "execute",
    "keep_workers",
    "validate_scheduler_address",
]

Backend = Literal["serial", "local", "dask"]
BACKENDS: tuple[str, ...] = ("local", "dask", "serial")
keep_workers = _local.keep_workers
_THREAD_ENV = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
               "OPENBLAS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


class ChunkTaskLike(Protocol):
    chunk: int

    @property
    def n_cases(self) -> int: ...


class CampaignInterrupted(KeyboardInterrupt):
    """The run was interrupted; finished shards are on disk."""

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


class ChunkFailed(RuntimeError):
    """A chunk task raised (a bug, not a failed trajectory: those are status codes)."""


#: How often a worker's watchdog checks that its parent is alive [s].
_WATCHDOG_PERIOD_S = 1.0


def _die_with_parent(parent: int) -> None:
    """Make this (worker) process exit when its parent, process ``parent``, dies."""
    import threading

    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            pr_set_pdeathsig = 1
            libc.prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no libc prctl: the watchdog alone
            pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:
        import time

        while True:
            time.sleep(_WATCHDOG_PERIOD_S)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="rhoguide-parent-watchdog", daemon=True).start()


def _init_local_worker(driver_pid: int, warm: str | None = None, ready: Any = None) -> None:
    """Initializer of a local pool worker: exit with the driver, single-threaded numerics,
    import module ``warm`` (the chunk function's) and the simulator, then report the pid on
    queue ``ready`` (``_local``: the driver hands it work from then on).

    (Not for Dask workers: a nanny may start them from a short-lived thread, whose exit
    would fire PR_SET_PDEATHSIG; Dask's nanny supervises its workers itself.)"""
    _die_with_parent(driver_pid)
    _default_signals()
    _init_worker()
    _import_warm(warm)
    if ready is not None:
        _local.report_ready(ready)


def _default_signals() -> None:
    """SIGINT and SIGTERM as in a fresh process: a forked worker inherits the driver's
    handlers (``_Interrupt``), under which ``terminate()`` would not stop it."""
    import signal

    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _init_worker() -> None:
    """Single-threaded numerics inside a worker process (a forked one has its libraries
    loaded already: OpenBLAS is set through its C API, ``dynamics.threads``)."""
    from rhoguide.dynamics.threads import set_blas_threads

    for k in _THREAD_ENV:
        os.environ[k] = "1"
    set_blas_threads(1)
    if "numba" in sys.modules:
        _single_thread_numba(sys.modules["numba"])
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        torch.set_num_threads(1)


def _single_thread_numba(numba: Any) -> None:
    """numba's config and ``$NUMBA_NUM_THREADS`` in agreement at one thread, in a process
    that has numba loaded already (a forked worker, a running Dask worker).

    numba re-reads its environment whenever it compiles and refuses a thread count that
    differs from the one its thread pool was launched with; a forked worker inherits the
    driver's config (read with the driver's environment) while its own says 1. With no pool
    launched yet (rhoguide's kernels use none), the config is re-read now; with one launched,
    the environment keeps the pool's size and one of its threads is used."""
    try:
        from numba.core import config
        from numba.np.ufunc import parallel

        if getattr(parallel, "_is_initialized", False):
            os.environ["NUMBA_NUM_THREADS"] = str(config.NUMBA_NUM_THREADS)
            numba.set_num_threads(1)
        else:
            config.reload_config()
    except Exception:  # noqa: BLE001 - another numba layout: leave it as it is
        pass


def _set_thread_env() -> dict[str, str | None]:
    saved = {k: os.environ.get(k) for k in _THREAD_ENV}
    os.environ.update({k: "1" for k in _THREAD_ENV})
    return saved


def _restore_env(saved: dict[str, str | None]) -> None:
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@contextmanager
def _single_threaded_env() -> Iterator[None]:
    """Set thread-count variables while worker processes are started (they inherit them)."""
    saved = _set_thread_env()
    try:
        yield
    finally:
        _restore_env(saved)


def validate_scheduler_address(address: str) -> str:
    """Return ``address`` if it parses as a Dask scheduler address, else raise ConfigError."""
    from distributed.comm.addressing import parse_address, parse_host_port

    msg = (f"--scheduler {address!r} is not a Dask scheduler address; expected "
           "tcp://HOST:PORT (or tls://, ucx://, inproc://)")
    try:
        scheme, loc = parse_address(address, strict=False)
        if scheme in ("tcp", "tls"):
            host, port = parse_host_port(loc)
            if not host or port is None or not 0 < int(port) < 65536:
                raise ValueError
    except (ValueError, TypeError):
        raise ConfigError(msg) from None
    return address


class _Interrupt:
    """SIGINT or SIGTERM -> a flag the driver loops check at safe points (a KeyboardInterrupt
    raised by the default handler can land inside a weakref callback or __del__, where Python
    swallows it). A second signal raises KeyboardInterrupt at once."""

    _SIGNALS = ("SIGINT", "SIGTERM")

    def __init__(self) -> None:
        self.requested = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Interrupt:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for name in self._SIGNALS:
                sig = getattr(signal, name, None)
                if sig is not None:
                    self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: object) -> None:
        import signal

        if self.requested:
            for sig in self._old:
                signal.signal(sig, signal.default_int_handler)
            raise KeyboardInterrupt
        self.requested = True

    def check(self) -> None:
        if self.requested:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old = {}


def execute(
    tasks: Sequence[Any],
    fn: Callable[[Any], xr.Dataset],
    on_result: Callable[[Any, xr.Dataset], None],
    backend: Backend = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    total_cases: int | None = None,
    done_cases: int = 0,
    resume_hint: str = "rerun with --resume",
    warm: Callable[[], object] | None = None,
) -> None:
    """Run ``fn`` on every task; call ``on_result(task, ds)`` in the driver as each finishes.

    Args:
        tasks: picklable task objects with ``chunk`` and ``n_cases``.
        fn: a module-level (picklable) function.
        backend: ``serial`` (in this process), ``local`` (process pool) or ``dask``.
        workers: worker processes (default ``os.cpu_count()``); ignored by ``serial`` and by
            ``dask`` with a ``scheduler``.
        scheduler: address of a running Dask scheduler (``dask`` only).
        progress: show a rich progress bar on stderr.
        total_cases / done_cases: for the progress bar (cases in the whole campaign / done).
        warm: called once in the driver before a forked local pool starts, so that every
            worker inherits what it loads (numba's compiled functions: about 1 s of CPU
            each process would otherwise spend on its own); its result is dropped.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"--backend {backend!r} is not one of {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers = {workers} must be >= 1")
    if scheduler is not None and backend != "dask":
        raise ConfigError("--scheduler needs --backend dask")
    total = total_cases if total_cases is not None else done_cases + sum(t.n_cases for t in tasks)
    n_workers = workers or os.cpu_count() or 1
    finished: list[int] = []

    def handle(task: Any, ds: xr.Dataset) -> None:
        on_result(task, ds)
        finished.append(task.chunk)
        bar.advance(task.n_cases)
        stop.check()

    # the local processes start before the progress bar's thread (and the driver's own), so
    # that a fork copies a driver with one thread
    try:
        plan = _open_local(tasks, fn, n_workers, warm) if backend == "local" and tasks else None
    except KeyboardInterrupt:  # during the warm flight (a cold numba cache compiles there)
        raise CampaignInterrupted(
            f"interrupted before any chunk of this run finished; {resume_hint} to finish "
            "the campaign") from None
    with _Progress(total, done_cases, progress) as bar, _Interrupt() as stop:
        try:
            if not tasks:
                return
            if backend == "serial":
                for t in tasks:
                    handle(t, _call(fn, t))
            elif plan is not None:
                mine, plan = plan, None  # run_local stops (or keeps) its pool
                _local.run_local(tasks, fn, handle, mine, stop, _failed)
            else:
                _run_dask(tasks, fn, handle, n_workers, scheduler)
        except KeyboardInterrupt:
            left = len(tasks) - len(finished)
            raise CampaignInterrupted(
                f"interrupted: {len(finished)} of {len(tasks)} chunks of this run finished and "
                f"are saved, {left} cancelled; {resume_hint} to finish the campaign"
            ) from None
        finally:
            if plan is not None and plan.pool is not None and not plan.kept:
                plan.pool.stop(clean=False)  # run_local never ran (an error before it)


def _call(fn: Callable[[Any], xr.Dataset], task: Any) -> xr.Dataset:
    try:
        return fn(task)
    except KeyboardInterrupt:
        raise
    except Exception as exc:
        raise ChunkFailed(f"chunk {task.chunk} failed: {type(exc).__name__}: {exc}") from exc


#: Environment variable that names the local backend's start method (``fork``, ``spawn`` or
#: ``forkserver``), overriding the default (:func:`start_method`).
START_METHOD_ENV = "RHOGUIDE_START_METHOD"
_START_METHODS = ("fork", "spawn", "forkserver")


def start_method() -> str:
    """The local backend's process start method: ``$RHOGUIDE_START_METHOD`` if set, else
    ``fork`` on Linux and ``spawn`` elsewhere.

    A forked worker starts with the driver's imports and loaded numba functions, in about
    10 ms, against about 3 s of CPU for a spawned one (imports and numba's cache), time that
    the other worker and the driver lose on a 2-core machine (docs/benchmarks.md). The pool
    is forked before the driver starts any thread of its own (``execute``); each worker then
    restores the default signal handlers and sets one thread in its numerical libraries
    (:func:`_init_local_worker`). ``spawn`` stays the default where ``fork`` is not safe
    (macOS system libraries, Windows)."""
    name = os.environ.get(START_METHOD_ENV, "").strip()
    if not name:
        return "fork" if sys.platform.startswith("linux") else "spawn"
    if name not in _START_METHODS or name not in mp.get_all_start_methods():
        allowed = [m for m in _START_METHODS if m in mp.get_all_start_methods()]
        raise ConfigError(f"{START_METHOD_ENV}={name!r} is not one of {', '.join(allowed)}")
    return name


def _mp_context() -> mp.context.BaseContext:
    # a spawned (or forkserver) child reads the single-thread environment that _start_pool
    # sets before its libraries load; a forked one has them loaded and is set by its
    # initializer (_init_local_worker)
    return mp.get_context(start_method())


def _start_pool(workers: int, warm: str | None = None) -> tuple[ProcessPoolExecutor, Any]:
    """A spawn pool of ``workers`` processes, started now (one :func:`_local.spawn` each)
    with the single-threaded environment, and the queue on which each reports its pid once
    it has imported module ``warm`` and the simulator."""
    saved = _set_thread_env()
    try:
        ctx = _mp_context()
        ready = ctx.Queue()
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                   initializer=_init_local_worker,
                                   initargs=(os.getpid(), warm, ready))
        for _ in range(workers):
            pool.submit(_local.spawn)
        return pool, ready
    finally:
        _restore_env(saved)


def _failed(task: Any, exc: BaseException) -> ChunkFailed:
    return ChunkFailed(f"chunk {task.chunk} failed: {type(exc).__name__}: {exc}")


def _open_local(tasks: Sequence[Any], fn: Callable[[Any], xr.Dataset], workers: int,
                warm: Callable[[], object] | None = None) -> _local.LocalPlan:
    module = getattr(fn, "__module__", None)
    module = module if module != "__main__" else None

    def start(n: int) -> tuple[ProcessPoolExecutor, Any]:
        if start_method() == "fork":  # once, here: every forked worker inherits them
            _import_warm(module)
            if warm is not None:
                try:
                    warm()
                except Exception:  # noqa: BLE001 - the chunk that fails reports it, in order
                    pass
        return _start_pool(n, module)

    forked = start_method() == "fork"
    return _local.open_pool(len(tasks), workers, start,
                            1 if forked else _local.CHUNKS_PER_STARTED_WORKER)


def _import_warm(warm: str | None) -> None:
    """Import module ``warm`` (the chunk function's) and the simulator, as a worker does
    before it reports ready; an ImportError is left to the task's own unpickling."""
    import importlib

    for name in (warm, "rhoguide.simulation"):
        if name:
            try:
                importlib.import_module(name)
            except ImportError:
                pass


def _run_dask(tasks: Sequence[Any], fn: Callable[[Any], xr.Dataset],
              handle: Callable[[Any, xr.Dataset], None], workers: int,
              scheduler: str | None) -> None:
    import logging
    import uuid

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        with _single_threaded_env():
            cluster = LocalCluster(n_workers=min(workers, len(tasks)), threads_per_worker=1,
                                   processes=True, dashboard_address=None,
                                   silence_logs=logging.WARNING)
        client = Client(cluster)
    else:
        validate_scheduler_address(scheduler)
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                f"--scheduler {scheduler!r}: cannot connect to a Dask scheduler ({exc})"
            ) from None
    futures = []
    try:
        client.run(_init_worker)
        run_id = uuid.uuid4().hex[:8]
        futures = [client.submit(fn, t, key=f"rhoguide-chunk-{t.chunk:05d}-{run_id}", pure=False)
                   for t in tasks]
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        for fut in as_completed(futures):
            task = by_key[fut.key]
            try:
                ds = fut.result()
            except Exception as exc:
                raise ChunkFailed(
                    f"chunk {task.chunk} failed: {type(exc).__name__}: {exc}"
                ) from exc
            fut.release()
            handle(task, ds)
    finally:
        if futures:
            try:
                client.cancel(futures)
            except Exception:  # noqa: BLE001 - best effort while shutting down
                pass
        client.close()
        if cluster is not None:
            cluster.close()
