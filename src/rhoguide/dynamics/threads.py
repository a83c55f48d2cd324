"""One BLAS thread for the closed loop (``single_blas_thread``).

The loop's matrix products are small (a batched LSTM step is a (chunk x 74) by (74 x 256)
product for the shipped network, per guidance second), and a second OpenBLAS thread only
spin-waits on them: measured in one run on this 2-core machine (50 cases, shipped lstm
estimator, load ~6), 548 ms per case wall and 140 ms CPU with NumPy's default 2 threads
against 98 ms wall and 20 ms CPU with ``OPENBLAS_NUM_THREADS=1`` (docs/results.md, issue 14).
Worker processes get 1 thread from their environment (``campaign.executors``); this sets the
same for a loop flown in a process that has already loaded NumPy (the ``serial`` backend, the
local backend's driver thread, ``rhoguide.fly``).

OpenBLAS is found among the shared objects this process has mapped (``/proc/self/maps``,
Linux) and driven through its C API (``openblas_set_num_threads``, under the names of the
NumPy and SciPy wheels' builds too). Elsewhere, or without OpenBLAS, it does nothing.
"""

from __future__ import annotations

import ctypes
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["blas_threads", "set_blas_threads", "single_blas_thread"]

_PREFIXES = ("openblas", "scipy_openblas")
_SUFFIXES = ("", "64_", "_64")
_lock = threading.Lock()
_depth = 0
_saved: list[int] = []
_libs: list[tuple[ctypes._CFuncPtr, ctypes._CFuncPtr]] | None = None


def _find() -> list[tuple[ctypes._CFuncPtr, ctypes._CFuncPtr]]:
    """(get, set) of every OpenBLAS mapped into this process."""
    paths: list[str] = []
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                path = line.rsplit(None, 1)[-1] if "/" in line else ""
                if "openblas" in os.path.basename(path).lower() and path not in paths:
                    paths.append(path)
    except OSError:
        return []
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in _PREFIXES:
            for suffix in _SUFFIXES:
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype = ctypes.c_int
                    put.argtypes = [ctypes.c_int]
                    found.append((get, put))
                    break
            else:
                continue
            break
    return found


def blas_threads() -> list[int]:
    """The thread count of each OpenBLAS loaded in this process (empty: none found)."""
    global _libs
    if _libs is None:
        _libs = _find()
    return [int(get()) for get, _ in _libs]


def set_blas_threads(n: int) -> None:
    """Set every OpenBLAS loaded in this process to ``n`` threads (a worker process's
    setting, for good; :func:`single_blas_thread` for a block)."""
    global _libs
    if n < 1:
        raise ValueError(f"BLAS threads = {n} must be >= 1")
    with _lock:
        if _libs is None:
            _libs = _find()
        for _, put in _libs:
            put(n)


@contextmanager
def single_blas_thread() -> Iterator[None]:
    """Run the block with one OpenBLAS thread; the previous counts come back after the
    outermost block (re-entrant and shared by threads: the count is per process)."""
    global _depth, _libs
    with _lock:
        if _libs is None:
            _libs = _find()
        if _depth == 0:
            _saved[:] = [int(get()) for get, _ in _libs]
            for _, put in _libs:
                put(1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for (_, put), n in zip(_libs, _saved, strict=True):
                    put(n)
