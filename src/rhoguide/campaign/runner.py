"""Monte Carlo campaigns: chunk planning and the driver.

``run_campaign(config, out_dir)`` splits cases ``0..cases-1`` into fixed chunks of
``config.chunk_size`` (the split depends on the config only, never on workers or backend),
runs the chunks that are not on disk yet through an executor, writes each shard as it arrives,
then merges ``cases.nc`` and writes ``summary.json``. Case *i* is fully determined by
``(config, i)``: its dispersions come from :func:`rhoguide.campaign.dispersions.draw` and its
noise stream from the drawn ``noise_seed``. The configuration is ``campaign.config``, the
per-case result schema ``campaign.schema``, the truth site ``campaign.truth``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide.campaign import storage
from rhoguide.campaign.config import CampaignConfig, _to_plain, _version
from rhoguide.campaign.dispersions import (
    CaseParams,
    draw_many,
    gram_profile_count,
    truth_source_hash,
    truth_table,
)
from rhoguide.campaign.entry import entry_dataset
from rhoguide.campaign.executors import Backend, execute
from rhoguide.campaign.schema import result_to_dataset
from rhoguide.campaign.truth import truth_site
from rhoguide.errors import ConfigError

__all__ = [
    "CampaignRun",
    "ChunkTask",
    "chunk_tasks",
    "run_campaign",
    "run_chunk",
]


@dataclass(frozen=True)
class ChunkTask:
    """One fixed chunk of a campaign: cases ``start .. stop-1``. Picklable."""

    config: CampaignConfig
    chunk: int
    start: int
    stop: int
    #: the estimator's factory pickled by value when it was registered at run time (a user's
    #: class), so that a worker process builds it without importing the caller's script.
    estimator_factory: bytes | None = field(default=None, repr=False, compare=False)

    @property
    def n_cases(self) -> int:
        return self.stop - self.start

    @property
    def case_indices(self) -> range:
        return range(self.start, self.stop)

    def params(self) -> list[CaseParams]:
        return draw_many(self.config.spec, self.config.seed, self.case_indices,
                         self.config.entry_dispersions)


def chunk_tasks(config: CampaignConfig, skip: set[int] | frozenset[int] = frozenset()
                ) -> list[ChunkTask]:
    """The campaign's chunks, minus those in ``skip``."""
    out = []
    for c in range(config.n_chunks):
        if c in skip:
            continue
        start = c * config.chunk_size
        out.append(ChunkTask(config, c, start, min(start + config.chunk_size, config.cases)))
    return out


@dataclass(frozen=True)
class CampaignRun:
    """A finished :func:`run_campaign`: where its results are, the merged data and its summary
    (the public, user-facing result is ``rhoguide.CampaignResult``)."""

    out_dir: Path
    config_path: Path
    cases_path: Path
    summary_path: Path
    dataset: xr.Dataset
    summary: dict[str, Any]
    chunks_run: int
    chunks_skipped: int


def run_chunk(task: ChunkTask) -> xr.Dataset:
    """Fly one chunk: draw, realise the truth atmospheres, simulate, tabulate."""
    from rhoguide.estimators import make_estimator
    from rhoguide.estimators.registry import receive
    from rhoguide.sensors import NoiseModel
    from rhoguide.simulation import SimulationSettings, simulate

    cfg = task.config
    spec = cfg.spec
    params = task.params()
    lat, lon = truth_site(cfg.mission)
    tables = [truth_table(p, spec, lat, lon) for p in params]
    receive(cfg.estimator, task.estimator_factory)
    estimator = make_estimator(cfg.estimator, **dict(cfg.estimator_options))
    entry = cfg.entry_dispersions
    missions = vehicles = None
    if entry is not None:  # the truth each case flies; guidance keeps the nominal ones
        missions = [entry.case_mission(cfg.mission, p.entry_offsets) for p in params]
        vehicles = [entry.case_vehicle(cfg.vehicle, p.entry_offsets) for p in params]
    result = simulate(
        cfg.mission, cfg.vehicle, cfg.guidance,
        truth=tables,
        estimator=estimator,
        noise=NoiseModel() if cfg.noise else None,
        noise_seeds=[p.noise_seed for p in params],
        settings=SimulationSettings(),
        record=cfg.save_dataset,
        entry_states=None if missions is None else np.stack(
            [m.entry_cartesian() for m in missions]),
        vehicles=vehicles if entry is not None and entry.vehicle_active else None,
    )
    ds = result_to_dataset(params, result, tables, record=cfg.save_dataset,
                           measured=cfg.noise)
    if missions is not None and vehicles is not None:
        ds = ds.assign(entry_dataset(missions, vehicles).variables)
    return _with_attrs(ds, cfg)


def _warm_flight(tasks: Sequence[ChunkTask]) -> Callable[[], object] | None:
    """A one-case flight of the campaign's first chunk (its result dropped): what the
    local backend runs in the driver before it forks its workers, so that they start with
    the numba functions and the estimator's code loaded."""
    if not tasks:
        return None
    first = tasks[0]
    return lambda: run_chunk(dataclasses.replace(first, stop=first.start + 1))


def _with_attrs(ds: xr.Dataset, cfg: CampaignConfig) -> xr.Dataset:
    ds.attrs.update(config=cfg.to_json(), estimator=cfg.estimator,
                    rhoguide_version=_version())
    return ds


def _backfill(config: CampaignConfig) -> dict[str, dict[str, Any]]:
    """Guidance fields added after campaigns were first stored, at the defaults that those
    campaigns flew with: resuming such a campaign reads them as present (``check_resume``)."""
    from rhoguide.guidance.fnpeg import ADDED_FIELDS, ADDED_FIELDS_FLOWN, GuidanceConfig
    from rhoguide.vehicle import Vehicle

    out: dict[str, dict[str, Any]] = {}
    if isinstance(config.guidance, GuidanceConfig):
        default = GuidanceConfig()
        out["guidance"] = {k: _to_plain(ADDED_FIELDS_FLOWN.get(k, getattr(default, k)))
                           for k in ADDED_FIELDS}
    if isinstance(config.vehicle, Vehicle):
        # nose_radius came with the heat rate; it does not enter the dynamics
        out["vehicle"] = {"nose_radius": Vehicle().nose_radius}
    return out


def _inactive(config: CampaignConfig) -> dict[str, tuple[str, ...]]:
    """Guidance fields that do not act on this campaign's flights: the predictive channel's
    settings under the deadband (``lateral`` itself is still compared, so a stored
    predictive campaign is not resumed as a deadband one). Resuming a deadband campaign
    thus survives a change of a predictive default."""
    from rhoguide.guidance.fnpeg import PREDICTIVE_ONLY_FIELDS, GuidanceConfig

    if isinstance(config.guidance, GuidanceConfig) and config.guidance.lateral == "deadband":
        return {"guidance": PREDICTIVE_ONLY_FIELDS}
    return {}


@contextmanager
def _workers_skip_main(chunk_fn: Callable[..., Any]):
    """Keep spawned workers from re-running the caller's ``__main__`` script.

    A spawned worker (``multiprocessing`` "spawn", what the local pool and Dask's local
    cluster use) re-imports the parent's main script before it runs anything; a script that
    starts a campaign at top level, without an ``if __name__ == "__main__":`` guard, would
    start it again in every worker and break the pool. While the workers start, the script
    is hidden from ``multiprocessing`` behind a bare stand-in module. Nothing a worker runs
    needs it: chunk tasks are rhoguide objects, and a user's estimator travels by value
    (``ChunkTask.estimator_factory``). A ``chunk_fn`` defined in ``__main__`` keeps the
    script visible (it must be importable there; such a script needs the guard)."""
    import sys
    import types

    main = sys.modules.get("__main__")
    hide = (main is not None and getattr(chunk_fn, "__module__", None) != "__main__"
            and (getattr(main, "__file__", None) is not None
                 or getattr(main, "__spec__", None) is not None))
    if not hide:
        yield
        return
    stand_in = types.ModuleType("__main__")
    stand_in.__dict__["__builtins__"] = main.__dict__.get("__builtins__")
    sys.modules["__main__"] = stand_in
    try:
        yield
    finally:
        if sys.modules.get("__main__") is stand_in:
            sys.modules["__main__"] = main


def run_campaign(
    config: CampaignConfig,
    out_dir: str | Path,
    workers: int | None = None,
    backend: Backend = "local",
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    *,
    chunk_fn: Callable[[ChunkTask], xr.Dataset] = run_chunk,
    summarize: Callable[[xr.Dataset], Mapping[str, Any]] | None = None,
    summary_extra: Mapping[str, Any] | None = None,
) -> CampaignRun:
    """Run (or resume) a campaign into ``out_dir``.

    Args:
        config: the campaign.
        out_dir: campaign directory (see ``rhoguide.campaign.storage``).
        workers: worker processes (default ``os.cpu_count()``).
        backend: ``local`` (process pool), ``dask`` or ``serial``.
        scheduler: Dask scheduler address (``backend="dask"``); default: a LocalCluster.
        resume: continue the campaign in ``out_dir``: the stored config must match (for
            ``gram:PATH`` also the source's SHA-256), finished chunks are skipped once checked
            (``storage.verify_shards``: a shard of another config is refused, an unreadable
            one set aside as ``*.corrupt`` and recomputed). A directory another running
            campaign holds is refused (``storage.CampaignLocked``).
        progress: rich progress bar on stderr.
        chunk_fn: the module-level function that flies a chunk (tests substitute a fake).
        summarize: ``ds -> dict`` (default ``rhoguide.campaign.summary.summarize(ds).to_dict()``).
        summary_extra: more fields for ``summary.json`` (the API's and CLI's description of
            the run: gamma0 source, lateral channel, ...).

    Writes ``environment.json`` (``rhoguide._environment``: versions, git commit, command
    line, platform) beside the results on every run. Works from a script without a
    ``__main__`` guard: see :func:`_workers_skip_main`.
    """
    from rhoguide._environment import ENVIRONMENT_FILE, write_environment
    from rhoguide.estimators.registry import shippable

    t0 = time.perf_counter()
    out = Path(out_dir)
    if resume and config.chunk_auto:
        # a campaign stored with another chunk size (given, or the fixed 50 of earlier
        # versions) resumes with its own: the shards are its chunks, the results the same
        stored_size = (storage.read_config(out) or {}).get("chunk_size")
        if isinstance(stored_size, int) and stored_size >= 1 and stored_size != config.chunk_size:
            config = dataclasses.replace(config, chunk_size=stored_size)
    resolved = config.to_dict()
    spec = config.spec
    if spec.kind == "gram":
        # the file's content, not its path, identifies the atmospheres: a swapped file (or a
        # relative path resumed from another folder) is refused by the resume check
        resolved["truth_sha256"] = truth_source_hash(spec)
        n = gram_profile_count(spec)
        if config.cases > n:
            raise ConfigError(
                f"--cases {config.cases} exceeds the {n} profiles in {spec.gram_path}; "
                "gram:PATH flies each profile once (profiles are not reused)"
            )
    elif spec.kind == "mix":
        k = len(spec.components)
        for j, comp in enumerate(spec.components):
            if comp.kind != "gram":
                continue
            resolved.setdefault("truth_sha256_components", {})[str(j)] = (
                truth_source_hash(comp))
            need, n = len(range(j, config.cases, k)), gram_profile_count(comp)
            if need > n:
                raise ConfigError(
                    f"--cases {config.cases} needs {need} profiles of mixture component {j} "
                    f"({comp.gram_path}), which holds {n} (profiles are not reused)")
    if chunk_fn is run_chunk:  # fail fast, in the driver, on a bad name or bad options
        from rhoguide.estimators import make_estimator

        make_estimator(config.estimator, **dict(config.estimator_options))
    with storage.locked(out):  # one writer per directory; a second run is refused
        fresh = not (out / storage.CONFIG_FILE).exists()
        done = storage.check_out_dir(out, resolved, resume, backfill=_backfill(config),
                                     inactive=_inactive(config))
        stored = storage.read_config(out) or resolved
        digest = storage.config_hash(stored)  # every shard of the campaign carries it
        if done:
            done = storage.verify_shards(out, done, stored, lambda c: range(
                c * config.chunk_size, max(c * config.chunk_size,
                                           min((c + 1) * config.chunk_size, config.cases))))
        write_environment(out / ENVIRONMENT_FILE)
        payload = shippable(config.estimator)
        tasks = [dataclasses.replace(t, estimator_factory=payload)
                 for t in chunk_tasks(config, skip=done)]

        def on_result(task: ChunkTask, ds: xr.Dataset) -> None:
            prefetch()  # the workers are started: merge's imports load beside them
            got = np.asarray(ds["case_index"].values)
            if not np.array_equal(got, np.arange(task.start, task.stop)):
                raise RuntimeError(f"chunk {task.chunk} returned cases {got.tolist()[:5]}..., "
                                   f"expected {task.start}..{task.stop - 1}")
            storage.write_shard(out, task.chunk, ds, config_sha256=digest)

        done_cases = sum(min(config.chunk_size, config.cases - c * config.chunk_size)
                         for c in done if c < config.n_chunks)
        try:
            with (storage.writer_prefetched() as prefetch,
                  _workers_skip_main(chunk_fn) if backend != "serial" else nullcontext()):
                execute(tasks, chunk_fn, on_result, backend=backend, workers=workers,
                        scheduler=scheduler, progress=progress, total_cases=config.cases,
                        done_cases=done_cases,
                        resume_hint=f"rerun the same command with --resume (--out {out})",
                        warm=_warm_flight(tasks) if chunk_fn is run_chunk else None)
        except ConfigError:  # refused before any work (e.g. no scheduler): leave no campaign
            if fresh and not storage.finished_chunks(out):
                for name in (storage.CONFIG_FILE, ENVIRONMENT_FILE):
                    (out / name).unlink(missing_ok=True)
            raise
        wall = time.perf_counter() - t0
        finished = out / storage.CASES_FILE
        if not tasks and finished.exists() and (out / storage.SUMMARY_FILE).exists():
            cases_path = finished  # resumed a finished campaign: its results stay as they are
        else:
            cases_path = storage.merge(out, summarize=summarize,
                                       extra={**dict(summary_extra or {}),
                                              "wall_s": round(wall, 3),
                                              "estimator": config.estimator,
                                              "chunks_run": len(tasks),
                                              "chunks_skipped": len(done)},
                                       expected_cases=config.cases)
    with xr.open_dataset(cases_path, engine=storage.ENGINE) as f:
        ds = f.load()
    summary = json.loads((out / storage.SUMMARY_FILE).read_text())
    return CampaignRun(out, out / storage.CONFIG_FILE, cases_path, out / storage.SUMMARY_FILE,
                          ds, summary, len(tasks), len(done))
