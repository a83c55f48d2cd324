"""Atomic file writes and strict JSON shared by the pipeline stages (plain helpers, no package
imports). Every result file of the package is written through :func:`atomic_path`: a
temporary file beside the final one, fsync'ed, then ``os.replace``'d over its name, so a
reader (or a resumed run) never sees a partial file.

Files written here follow the process umask (``0o666 & ~umask``), as ``open`` would create
them, not the 0600 of ``tempfile.mkstemp``. JSON is strict (RFC 8259): NaN becomes ``null``,
an infinity the string ``"inf"`` / ``"-inf"``, numpy scalars and arrays plain numbers and lists.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def umask() -> int:
    """The process umask, read without changing it where Linux tells it (``/proc``), else by
    setting and restoring it."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def file_mode() -> int:
    """Permission bits of a new regular file under the current umask (``0o666 & ~umask``)."""
    return 0o666 & ~umask()


def strict_json(obj: Any) -> Any:
    """``obj`` with every value JSON can hold strictly: NaN -> None, +-inf -> "inf"/"-inf",
    numpy scalars and arrays -> Python numbers and lists, tuples -> lists, paths -> str."""
    if isinstance(obj, Mapping):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if hasattr(obj, "tolist") and callable(obj.tolist):  # numpy scalar or array
        return strict_json(obj.tolist())
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        if math.isnan(obj):
            return None
        if math.isinf(obj):
            return "inf" if obj > 0 else "-inf"
        return obj
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return obj


def dumps_strict(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`strict_json` ``(obj)``; refuses anything non-strict."""
    return json.dumps(strict_json(obj), allow_nan=False, **kwargs)


@contextmanager
def atomic_path(final: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``final`` (its folder created) for the caller to write;
    on success fsync it and ``os.replace`` it over ``final``, on failure remove it. The file's
    mode follows the umask, not ``mkstemp``'s 0600."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
    os.fchmod(fd, file_mode())
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_json_atomic(path: str | os.PathLike[str], obj: Any, indent: int = 2) -> Path:
    """Write ``obj`` as strict JSON (:func:`strict_json`) to ``path`` atomically
    (:func:`atomic_path`)."""
    return write_text_atomic(path, dumps_strict(obj, indent=indent, default=float))
