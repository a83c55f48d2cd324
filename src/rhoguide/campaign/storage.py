"""Sharded, resumable campaign storage.

Layout of a campaign directory::

    out/
      config.json             resolved campaign config (+ rhoguide version)
      shards/chunk-00000.npz  one xarray Dataset per finished chunk (see read_shard)
      shards/chunk-00001.npz
      cases.nc                all cases, sorted by case_index (written by merge)
      summary.json            campaign.summary.summarize(cases) + wall_s

Every file is written atomically: to a hidden temporary file in the same directory, flushed
and fsync'ed, then ``os.replace``'d over its final name. A writer that dies mid-write leaves
at most a ``.*.tmp`` file, which :func:`finished_chunks` ignores and :func:`clean_temporary`
removes; a shard that exists is complete.

One campaign at a time writes a directory: :func:`locked` holds an exclusive ``fcntl.flock``
on ``out/.lock`` (released by the kernel when the holder dies, so a killed run never leaves a
stale lock); a second writer is refused with :class:`CampaignLocked`.

Each shard records the SHA-256 of the campaign's stored config (attribute ``config_sha256``;
see :func:`config_hash`). On resume :func:`verify_shards` refuses a shard of another config
(or of the wrong cases) and sets an unreadable one aside as ``chunk-NNNNN.nc.corrupt`` so
that its chunk is recomputed.

Shards are uncompressed NumPy ``.npz`` archives (one array per variable and a JSON record of
dimensions and attributes, read without pickle): writing a chunk's 27 variables through
h5netcdf cost 0.6 s and reading one back 0.24 s, more than the chunk's flights
(docs/benchmarks.md); the archive takes a few milliseconds. ``cases.nc``, the campaign's
output, stays netCDF. Shards of earlier versions (``chunk-NNNNN.nc``, netCDF) are still read,
so their campaigns resume.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide._io import atomic_path, write_text_atomic
from rhoguide.errors import ConfigError

__all__ = [
    "CONFIG_FILE",
    "CASES_FILE",
    "LOCK_FILE",
    "SHARD_HASH_ATTR",
    "SUMMARY_FILE",
    "CampaignLocked",
    "atomic_path",
    "check_resume",
    "clean_temporary",
    "config_hash",
    "locked",
    "verify_shards",
    "finished_chunks",
    "merge",
    "read_config",
    "read_shard",
    "shard_path",
    "write_config",
    "write_json",
    "write_shard",
]

CONFIG_FILE = "config.json"
CASES_FILE = "cases.nc"
SUMMARY_FILE = "summary.json"
SHARD_DIR = "shards"
LOCK_FILE = ".lock"
#: Shard attribute holding :func:`config_hash` of the campaign's stored config.
SHARD_HASH_ATTR = "config_sha256"
_SHARD_RE = re.compile(r"^chunk-(\d{5,})\.(npz|nc)$")
#: The xarray engine of ``cases.nc`` (and of the netCDF shards of earlier versions).
ENGINE = "h5netcdf"
#: Key of the shard archive's JSON record (dimensions and attributes of each variable).
_META = "__meta__"


class CampaignLocked(ConfigError):
    """Another running campaign holds the directory's lock."""


@contextmanager
def locked(out_dir: Path) -> Iterator[Path]:
    """Hold an exclusive lock on campaign directory ``out_dir`` (created if absent).

    Raises :class:`CampaignLocked` at once, without waiting, when another process holds it.
    """
    import fcntl

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir} is an existing file, not a campaign directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fh = open(out_dir / LOCK_FILE, "a+")  # noqa: SIM115 - held for the whole block
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot create the campaign directory or its "
                          f"lock file ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = ""
            for _ in range(20):  # the holder writes its pid just after taking the lock
                fh.seek(0)
                holder = fh.read().strip()
                if holder:
                    break
                time.sleep(0.05)
            holder = holder or "another process"
            raise CampaignLocked(
                f"--out {out_dir} is in use by another running campaign ({holder} holds "
                f"{out_dir / LOCK_FILE}); wait for it to finish, or choose another --out"
            ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}\n")
        fh.flush()
        yield out_dir
    finally:
        fh.close()  # closing the descriptor releases the flock


def config_hash(config: Mapping[str, Any],
                ignore: tuple[str, ...] = ("rhoguide_version",)) -> str:
    """SHA-256 (hex) of a config dict, without the fields that do not change results."""
    plain = json.loads(json.dumps(dict(config)))
    body = {k: v for k, v in plain.items() if k not in ignore}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
                          ).hexdigest()


def write_json(path: Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def write_config(out_dir: Path, config: Mapping[str, Any]) -> Path:
    """Write the resolved config to ``out_dir/config.json``."""
    return write_json(Path(out_dir) / CONFIG_FILE, dict(config))


def read_config(out_dir: Path) -> dict[str, Any] | None:
    """The stored config, or None if the directory holds none."""
    p = Path(out_dir) / CONFIG_FILE
    if not p.exists():
        return None
    try:
        obj = json.loads(p.read_text())
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{p} is not valid JSON ({exc}): restore it from the campaign's "
                          "shards' config, or use a new --out directory") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"{p} holds a JSON {type(obj).__name__}, not a campaign config")
    return obj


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
                 ignore: tuple[str, ...] = ("rhoguide_version",),
                 backfill: Mapping[str, Mapping[str, Any]] | None = None,
                 inactive: Mapping[str, tuple[str, ...]] | None = None) -> None:
    """Raise ConfigError naming every differing field if ``new`` cannot resume ``stored``.

    ``backfill``: {section: {field: value}} for fields added to a config section after a
    campaign was stored: a stored section that lacks such a field is read as holding
    ``value`` (the default that the older version flew with). ``inactive``: {section:
    fields} that do not act on the flights of ``new`` (the caller decides, from fields that
    are still compared), left out of the comparison on both sides."""
    a = {k: v for k, v in stored.items() if k not in ignore}
    for section, fields in (backfill or {}).items():
        if isinstance(a.get(section), Mapping):
            a[section] = {**json.loads(json.dumps(dict(fields))), **a[section]}
    b = {k: v for k, v in json.loads(json.dumps(dict(new))).items() if k not in ignore}
    for section, fields in (inactive or {}).items():
        for d in (a, b):
            if isinstance(d.get(section), Mapping):
                d[section] = {k: v for k, v in d[section].items() if k not in fields}
    fields = _diff(a, b)
    if fields:
        details = "; ".join(
            f"{f}: stored {_get(a, f)!r}, new {_get(b, f)!r}" for f in fields[:8]
        )
        why = (" (truth_sha256 is the content hash of the gram:PATH source: it is not the "
               "file the campaign started with)" if "truth_sha256" in fields else "")
        raise ConfigError(
            f"cannot resume: the stored config differs in {', '.join(fields)} ({details}){why}."
            " Use a new --out directory or the stored settings."
        )


def _get(d: Mapping[str, Any], dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return "<absent>"
        cur = cur[part]
    return cur


def shard_path(out_dir: Path, chunk: int) -> Path:
    """The shard file of ``chunk``: ``chunk-NNNNN.npz``, or the netCDF shard of an earlier
    version (``chunk-NNNNN.nc``) where only that exists."""
    base = Path(out_dir) / SHARD_DIR / f"chunk-{chunk:05d}"
    new, legacy = base.with_suffix(".npz"), base.with_suffix(".nc")
    return legacy if legacy.exists() and not new.exists() else new


def _dump_shard(ds: xr.Dataset, f: Any) -> None:
    meta: dict[str, Any] = {"attrs": _jsonable(dict(ds.attrs)), "variables": {}}
    arrays: dict[str, np.ndarray] = {}
    for k, (name, var) in enumerate(ds.variables.items()):
        values = np.asarray(var.values)
        if values.dtype.hasobject:
            raise TypeError(f"shard variable {name!r} has dtype object: not storable")
        arrays[f"v{k}"] = values
        meta["variables"][str(name)] = {"key": f"v{k}", "dims": list(map(str, var.dims)),
                                        "attrs": _jsonable(dict(var.attrs)),
                                        "coord": name in ds.coords}
    arrays[_META] = np.array(json.dumps(meta))
    np.savez(f, **arrays)


def read_shard(path: Path) -> xr.Dataset:
    """Load one shard (``.npz``, or the ``.nc`` of an earlier version) into memory."""
    path = Path(path)
    if path.suffix == ".nc":
        with xr.open_dataset(path, engine=ENGINE) as ds:
            return ds.load()
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z[_META][()]))
        coords, data = {}, {}
        for name, v in meta["variables"].items():
            var = xr.Variable(tuple(v["dims"]), z[v["key"]], attrs=v["attrs"])
            (coords if v["coord"] else data)[name] = var
    return xr.Dataset(data, coords=coords, attrs=meta["attrs"])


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


def write_shard(out_dir: Path, chunk: int, ds: xr.Dataset,
                config_sha256: str | None = None) -> Path:
    """Write one finished chunk atomically; refuse to overwrite an existing shard.

    ``config_sha256`` (:func:`config_hash` of the campaign's stored config) is recorded in the
    shard's ``config_sha256`` attribute, for :func:`verify_shards`."""
    final = shard_path(out_dir, chunk)
    if final.exists():
        raise FileExistsError(f"shard {final} already exists (would duplicate cases)")
    if config_sha256 is not None:
        ds = ds.copy(deep=False)
        ds.attrs[SHARD_HASH_ATTR] = config_sha256
    with atomic_path(final) as tmp, open(tmp, "wb") as f:
        _dump_shard(ds, f)
    return final


def _set_aside(path: Path) -> Path:
    dest = path.with_name(path.name + ".corrupt")
    k = 1
    while dest.exists():
        dest = path.with_name(f"{path.name}.corrupt{k}")
        k += 1
    os.replace(path, dest)
    return dest


def _legacy_match(shard_config: str, stored: Mapping[str, Any]) -> bool:
    """A shard written before shards had hashes: compare its ``config`` attribute with the
    stored config on the fields both hold (versions aside)."""
    try:
        theirs = json.loads(shard_config)
    except (TypeError, ValueError):
        return False
    if not isinstance(theirs, Mapping):
        return False
    common = (set(theirs) & set(stored)) - {"rhoguide_version"}
    return bool(common) and config_hash({k: theirs[k] for k in common}) == \
        config_hash({k: stored[k] for k in common})


def verify_shards(out_dir: Path, chunks: set[int], stored: Mapping[str, Any],
                  case_range: Callable[[int], range], log: Callable[[str], None] | None = None
                  ) -> set[int]:
    """Check the finished shards of a resumed campaign; return the chunks that stay done.

    A shard that cannot be read (truncated, not netCDF, no ``case_index``) is renamed
    ``*.corrupt`` with a message on ``log`` (default stderr) and dropped from the result, so
    its chunk is recomputed. A readable shard written under another config (its
    ``config_sha256`` differs from :func:`config_hash` of ``stored``, the campaign's
    ``config.json``), or holding other cases than ``case_range(chunk)``, raises ConfigError
    naming the shard.
    """
    if log is None:
        def log(msg: str) -> None:
            print(msg, file=sys.stderr, flush=True)

    out_dir = Path(out_dir)
    want = config_hash(stored)
    ok: set[int] = set()
    for c in sorted(chunks):
        path = shard_path(out_dir, c)
        try:
            ds = read_shard(path)
            attrs = dict(ds.attrs)
            idx = np.asarray(ds["case_index"].values)
        except Exception as exc:  # noqa: BLE001 - any unreadable shard is set aside
            dest = _set_aside(path)
            log(f"warning: shard {path} is unreadable ({type(exc).__name__}: "
                f"{str(exc)[:200]}); set aside as {dest.name}; chunk {c} will be recomputed")
            continue
        got = attrs.get(SHARD_HASH_ATTR)
        if got is None:
            legacy = "config" in attrs and _legacy_match(attrs["config"], stored)
            got = want if legacy else "<none>"
        if got != want:
            raise ConfigError(
                f"cannot resume: shard {path} was not written under this campaign's config "
                f"(its config_sha256 is {str(got)[:12]}, config.json's is {want[:12]}: a shard "
                "of another campaign, or config.json was edited). Move it away, or use a new "
                "--out directory"
            )
        expected = case_range(c)
        if not np.array_equal(idx, np.arange(expected.start, expected.stop)):
            raise ConfigError(
                f"cannot resume: shard {path} holds cases {idx.tolist()[:3]}..., expected "
                f"{expected.start}..{expected.stop - 1}. Move it away, or use a new --out"
            )
        ok.add(c)
    return ok


_prefetching: list[threading.Thread] = []


@contextmanager
def writer_prefetched() -> Iterator[Callable[[], None]]:
    """A ``start()`` that imports, in a daemon thread of the driver, what xarray's netCDF
    writer imports on its first call, so that :func:`merge` does not wait for it: xarray
    asks Dask for the active scheduler, which imports ``dask.distributed`` (0.7 s of a
    5000-case campaign's 10 s on a 2-core machine, docs/benchmarks.md). The thread is
    joined when the block ends, so no campaign forks its workers beside it."""

    def start() -> None:
        if _prefetching or "distributed" in sys.modules:
            return
        import importlib
        import importlib.util

        if importlib.util.find_spec("distributed") is None:
            return

        def load() -> None:
            try:
                importlib.import_module("distributed")
            except Exception:  # noqa: BLE001 - merge imports it again and reports
                pass

        t = threading.Thread(target=load, name="rhoguide-prefetch-writer", daemon=True)
        _prefetching.append(t)
        t.start()

    try:
        yield start
    finally:
        while _prefetching:
            _prefetching.pop().join()


def merge(out_dir: Path, summarize: Callable[[xr.Dataset], Mapping[str, Any]] | None = None,
          extra: Mapping[str, Any] | None = None, expected_cases: int | None = None) -> Path:
    """Concatenate every shard into ``cases.nc`` sorted by ``case_index``; write ``summary.json``.

    ``summarize(ds)`` gives the summary dict (default: ``rhoguide.campaign.summary.summarize``);
    ``extra`` is merged into it (e.g. ``wall_s``). Raises if a case appears twice, or if
    ``expected_cases`` is given and the shards do not hold exactly cases ``0..expected-1``.
    """
    out_dir = Path(out_dir)
    chunks = sorted(finished_chunks(out_dir))
    if not chunks:
        raise FileNotFoundError(f"no shards under {out_dir / SHARD_DIR}")
    # the case coordinate is rebuilt below: shards written before it existed mix with new ones
    parts = [read_shard(shard_path(out_dir, c)).drop_vars("case", errors="ignore") for c in chunks]
    # join="outer" pads the step dimension of recorded features with NaN across chunks.
    ds = xr.concat(parts, dim="case", join="outer", combine_attrs="override",
                   data_vars="minimal", coords="minimal", compat="override")
    ds = ds.sortby("case_index")
    ds = ds.assign_coords(case=("case", ds["case_index"].values,
                                {"long_name": "case index within the campaign", "units": "1"}))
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
        from rhoguide.campaign.summary import summarize as _summarize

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


def check_out_dir(out_dir: Path, config: Mapping[str, Any], resume: bool,
                  backfill: Mapping[str, Mapping[str, Any]] | None = None,
                  inactive: Mapping[str, tuple[str, ...]] | None = None) -> set[int]:
    """Prepare ``out_dir`` for a run; return the chunks already finished.

    A fresh run needs an empty (or absent) directory; ``resume`` needs the same config
    (``backfill``, ``inactive``: see ``check_resume``).
    """
    out_dir = Path(out_dir)
    stored = read_config(out_dir)
    if resume:
        if stored is None:
            raise ConfigError(f"--resume: {out_dir} holds no {CONFIG_FILE} to resume")
        check_resume(stored, config, backfill=backfill, inactive=inactive)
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
