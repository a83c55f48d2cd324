"""Sharded, resumable campaign storage.

Layout of a campaign directory::

    out/
      config.json             resolved campaign config (+ rhoguide version)
      shards/chunk-00000.nc   one xarray Dataset per finished chunk (netCDF, h5netcdf)
      shards/chunk-00001.nc
      cases.nc                all cases, sorted by case_index (written by merge)
      summary.json            evaluation.summarize(cases) + wall_s

Every file is written atomically: to a hidden temporary file in the same directory, flushed
and fsync'ed, then ``os.replace``'d over its final name. A writer that dies mid-write leaves
at most a ``.*.tmp`` file, which :func:`finished_chunks` ignores and :func:`clean_temporary`
removes; a shard that exists is complete.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide.errors import ConfigError

__all__ = [
    "CONFIG_FILE",
    "CASES_FILE",
    "SUMMARY_FILE",
    "atomic_path",
    "check_resume",
    "clean_temporary",
    "finished_chunks",
    "merge",
    "read_config",
    "shard_path",
    "write_config",
    "write_json",
    "write_shard",
]

CONFIG_FILE = "config.json"
CASES_FILE = "cases.nc"
SUMMARY_FILE = "summary.json"
SHARD_DIR = "shards"
_SHARD_RE = re.compile(r"^chunk-(\d{5,})\.nc$")
ENGINE = "h5netcdf"


@contextmanager
def atomic_path(final: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``final``; on success fsync it and ``os.replace`` it."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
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


def write_json(path: Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n")
    return Path(path)


def write_config(out_dir: Path, config: Mapping[str, Any]) -> Path:
    """Write the resolved config to ``out_dir/config.json``."""
    return write_json(Path(out_dir) / CONFIG_FILE, dict(config))


def read_config(out_dir: Path) -> dict[str, Any] | None:
    """The stored config, or None if the directory holds none."""
    p = Path(out_dir) / CONFIG_FILE
    if not p.exists():
        return None
    return json.loads(p.read_text())


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            key = f"{prefix}{k}"
            if k not in a or k not in b:
                out.append(key)
            else:
                out.extend(_diff(a[k], b[k], key + "."))
        return out
    return [] if a == b else [prefix.rstrip(".") or "<root>"]


def check_resume(stored: Mapping[str, Any], new: Mapping[str, Any],
                 ignore: tuple[str, ...] = ("rhoguide_version",)) -> None:
    """Raise ConfigError naming every differing field if ``new`` cannot resume ``stored``."""
    a = {k: v for k, v in stored.items() if k not in ignore}
    b = {k: v for k, v in json.loads(json.dumps(dict(new))).items() if k not in ignore}
    fields = _diff(a, b)
    if fields:
        details = "; ".join(
            f"{f}: stored {_get(a, f)!r}, new {_get(b, f)!r}" for f in fields[:8]
        )
        raise ConfigError(
            f"cannot resume: the stored config differs in {', '.join(fields)} ({details}). "
            "Use a new --out directory or the stored settings."
        )


def _get(d: Mapping[str, Any], dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return "<absent>"
        cur = cur[part]
    return cur


def shard_path(out_dir: Path, chunk: int) -> Path:
    return Path(out_dir) / SHARD_DIR / f"chunk-{chunk:05d}.nc"


def finished_chunks(out_dir: Path) -> set[int]:
    """Indices of the chunks whose shard is on disk (temporary files are ignored)."""
    d = Path(out_dir) / SHARD_DIR
    if not d.is_dir():
        return set()
    found = set()
    for p in d.iterdir():
        m = _SHARD_RE.match(p.name)
        if m:
            found.add(int(m.group(1)))
    return found


def clean_temporary(out_dir: Path) -> int:
    """Remove leftovers of interrupted writes; return how many were removed."""
    n = 0
    for d in (Path(out_dir), Path(out_dir) / SHARD_DIR):
        if d.is_dir():
            for p in d.glob(".*.tmp"):
                p.unlink(missing_ok=True)
                n += 1
    return n


def write_shard(out_dir: Path, chunk: int, ds: xr.Dataset) -> Path:
    """Write one finished chunk atomically; refuse to overwrite an existing shard."""
    final = shard_path(out_dir, chunk)
    if final.exists():
        raise FileExistsError(f"shard {final} already exists (would duplicate cases)")
    with atomic_path(final) as tmp:
        ds.to_netcdf(tmp, engine=ENGINE)
    return final


def _load(path: Path) -> xr.Dataset:
    with xr.open_dataset(path, engine=ENGINE) as ds:
        return ds.load()


def merge(out_dir: Path, summarize: Callable[[xr.Dataset], Mapping[str, Any]] | None = None,
          extra: Mapping[str, Any] | None = None, expected_cases: int | None = None) -> Path:
    """Concatenate every shard into ``cases.nc`` sorted by ``case_index``; write ``summary.json``.

    ``summarize(ds)`` gives the summary dict (default: ``rhoguide.evaluation.summarize``);
    ``extra`` is merged into it (e.g. ``wall_s``). Raises if a case appears twice, or if
    ``expected_cases`` is given and the shards do not hold exactly cases ``0..expected-1``.
    """
    out_dir = Path(out_dir)
    chunks = sorted(finished_chunks(out_dir))
    if not chunks:
        raise FileNotFoundError(f"no shards under {out_dir / SHARD_DIR}")
    parts = [_load(shard_path(out_dir, c)) for c in chunks]
    # join="outer" pads the step dimension of recorded features with NaN across chunks.
    ds = xr.concat(parts, dim="case", join="outer", combine_attrs="override",
                   data_vars="minimal", coords="minimal", compat="override")
    ds = ds.sortby("case_index")
    idx = ds["case_index"].values
    if len(np.unique(idx)) != len(idx):
        raise RuntimeError(f"duplicate case indices in {out_dir / SHARD_DIR}")
    if expected_cases is not None and not np.array_equal(idx, np.arange(expected_cases)):
        raise RuntimeError(
            f"shards hold {len(idx)} cases, expected cases 0..{expected_cases - 1}"
        )
    if "length" in ds and "features" in ds:
        ds["length"] = ds["length"].astype(np.int32)
    cases = out_dir / CASES_FILE
    with atomic_path(cases) as tmp:
        ds.to_netcdf(tmp, engine=ENGINE)
    if summarize is None:
        from rhoguide.evaluation import summarize as _summarize

        def summarize(d: xr.Dataset) -> Mapping[str, Any]:
            return _summarize(d).to_dict()

    summary = dict(summarize(ds))
    summary.update(extra or {})
    write_json(out_dir / SUMMARY_FILE, _jsonable(summary))
    return cases


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def check_out_dir(out_dir: Path, config: Mapping[str, Any], resume: bool) -> set[int]:
    """Prepare ``out_dir`` for a run; return the chunks already finished.

    A fresh run needs an empty (or absent) directory; ``resume`` needs the same config.
    """
    out_dir = Path(out_dir)
    stored = read_config(out_dir)
    if resume:
        if stored is None:
            raise ConfigError(f"--resume: {out_dir} holds no {CONFIG_FILE} to resume")
        check_resume(stored, config)
        clean_temporary(out_dir)
        return finished_chunks(out_dir)
    if stored is not None or finished_chunks(out_dir):
        raise ConfigError(
            f"--out {out_dir} already holds a campaign; pass --resume to continue it or choose "
            "another directory"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    write_config(out_dir, config)
    return set()
