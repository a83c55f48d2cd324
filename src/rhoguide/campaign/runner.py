"""Monte Carlo campaigns: config, chunk task, and the driver.

``run_campaign(config, out_dir)`` splits cases ``0..cases-1`` into fixed chunks of
``config.chunk_size`` (the split depends on the config only, never on workers or backend),
runs the chunks that are not on disk yet through an executor, writes each shard as it arrives,
then merges ``cases.nc`` and writes ``summary.json``. Case *i* is fully determined by
``(config, i)``: its dispersions come from :func:`rhoguide.campaign.dispersions.draw` and its
noise stream from the drawn ``noise_seed``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from rhoguide.campaign import storage
from rhoguide.campaign.dispersions import (
    CaseParams,
    DispersionSpec,
    draw_many,
    gram_profile_count,
    parse_dispersions,
    truth_source_hash,
    truth_table,
)
from rhoguide.campaign.entry import EntryDispersions, entry_dataset
from rhoguide.campaign.executors import Backend, execute
from rhoguide.errors import ConfigError

if TYPE_CHECKING:
    from rhoguide.atmosphere.base import AtmosphereTable

__all__ = [
    "TARGET_ALTITUDES",
    "CampaignConfig",
    "CampaignRun",
    "ChunkTask",
    "chunk_tasks",
    "result_to_dataset",
    "run_campaign",
    "run_chunk",
    "truth_site",
]

#: LSTM target grid, 4..80 km every 2 km [m] (docs/design.md s.5).
TARGET_ALTITUDES: np.ndarray = np.arange(4, 81, 2) * 1e3
_PARAM_FIELDS = ("dust", "wave_offset", "atmosphere_seed", "rpscale", "profile_index",
                 "noise_seed")


def _version() -> str:
    from rhoguide import __version__

    return __version__


def _to_plain(obj: Any) -> Any:
    """JSON-ready form of a config object (dataclass, mapping or None)."""
    if obj is None:
        return None
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_to_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def _build(kind: str, value: Any) -> Any:
    """Mission / Vehicle / guidance config object from an object, a dict or None (default)."""
    cls = _config_class(kind)
    if value is None:
        return cls() if cls is not None else None
    if isinstance(value, Mapping):
        if cls is None:
            raise ConfigError(f"{kind}: no config class available to build it from a dict")
        try:
            return cls(**dict(value))
        except TypeError as exc:
            names = ", ".join(f.name for f in dataclasses.fields(cls))
            raise ConfigError(f"{kind}: {exc}; allowed fields: {names}") from None
    return value


def _config_class(kind: str) -> Any:
    if kind == "mission":
        from rhoguide.mission import Mission

        return Mission
    if kind == "vehicle":
        from rhoguide.vehicle import Vehicle

        return Vehicle
    from rhoguide.guidance.fnpeg import GuidanceConfig

    return GuidanceConfig


@dataclass(frozen=True)
class CampaignConfig:
    """Everything that determines a campaign's results (and nothing that does not).

    Attributes:
        estimator: estimator name for ``rhoguide.estimators.make_estimator``.
        cases: number of cases (>= 1).
        estimator_options: keyword options for the estimator (JSON-able).
        dispersions: dispersion spec string (see ``rhoguide.campaign.dispersions``).
        seed: campaign seed (>= 0); case i draws from ``default_rng([seed, i])``.
        chunk_size: cases per chunk (fixed by the config so results do not depend on workers).
        noise: fly with the paper's measurement noise (``sensors.NoiseModel()``).
        gamma0: entry flight-path angle [rad]; None keeps the mission's default.
        save_dataset: also record features, truth density on the LSTM grid, etc.
        mission, vehicle, guidance: config objects, dicts of their fields, or None (defaults).
        entry_dispersions: entry-state and vehicle dispersions (``campaign.entry``: an
            ``EntryDispersions``, its ``to_dict`` form, or None: none). Recorded in
            ``config.json`` only when some field is dispersed, so campaigns without them keep
            their stored config (and its hash) unchanged.
    """

    estimator: str
    cases: int
    estimator_options: Mapping[str, Any] = field(default_factory=dict)
    dispersions: str = "paper"
    seed: int = 0
    chunk_size: int = 50
    noise: bool = False
    gamma0: float | None = None
    save_dataset: bool = False
    mission: Any = None
    vehicle: Any = None
    guidance: Any = None
    entry_dispersions: Any = None

    def __post_init__(self) -> None:
        if not isinstance(self.estimator, str) or not self.estimator:
            raise ConfigError(f"estimator must be a non-empty name, got {self.estimator!r}")
        for name, low in (("cases", 1), ("chunk_size", 1), ("seed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ConfigError(f"{name} must be an integer >= {low}, got {v!r}")
        if self.gamma0 is not None:
            g = float(self.gamma0)
            if not math.isfinite(g) or not -math.pi / 3 <= g <= 0.0:
                raise ConfigError(f"gamma0 = {self.gamma0!r} rad is outside [-pi/3, 0] rad")
        spec = parse_dispersions(self.dispersions)
        object.__setattr__(self, "dispersions", spec.name)
        object.__setattr__(self, "estimator_options", dict(self.estimator_options))
        for kind in ("mission", "vehicle", "guidance"):
            object.__setattr__(self, kind, _build(kind, getattr(self, kind)))
        if self.gamma0 is not None and self.mission is not None:
            object.__setattr__(self, "mission", self.mission.with_gamma0(float(self.gamma0)))
        entry = EntryDispersions.from_dict(self.entry_dispersions)
        if entry.active:
            entry.check(self.mission, self.vehicle)
        object.__setattr__(self, "entry_dispersions", entry if entry.active else None)

    @property
    def spec(self) -> DispersionSpec:
        return parse_dispersions(self.dispersions)

    @property
    def n_chunks(self) -> int:
        return -(-self.cases // self.chunk_size)

    @property
    def entry_flight_path_angle(self) -> float | None:
        m = self.mission
        return None if m is None else float(m.entry_flight_path_angle)

    def to_dict(self) -> dict[str, Any]:
        """The resolved config (what ``config.json`` holds), JSON-ready."""
        return {
            "estimator": self.estimator,
            "estimator_options": _to_plain(self.estimator_options),
            "cases": int(self.cases),
            "dispersions": self.dispersions,
            "seed": int(self.seed),
            "chunk_size": int(self.chunk_size),
            "noise": bool(self.noise),
            "gamma0": self.entry_flight_path_angle,
            "save_dataset": bool(self.save_dataset),
            "mission": _to_plain(self.mission),
            "vehicle": _to_plain(self.vehicle),
            "guidance": _to_plain(self.guidance),
            "rhoguide_version": _version(),
        } | ({} if self.entry_dispersions is None
             else {"entry_dispersions": self.entry_dispersions.to_dict()})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CampaignConfig:
        """Rebuild a config from :meth:`to_dict` output (e.g. a stored ``config.json``)."""
        d = {k: v for k, v in d.items()
             if k not in ("rhoguide_version", "truth_sha256", "truth_sha256_components")}
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"campaign config: unknown fields {unknown}; allowed {sorted(names)}")
        return cls(**d)

    @classmethod
    def load(cls, out_dir: str | Path) -> CampaignConfig:
        """The config stored in a campaign directory."""
        stored = storage.read_config(Path(out_dir))
        if stored is None:
            raise FileNotFoundError(f"{out_dir} holds no {storage.CONFIG_FILE}")
        return cls.from_dict(stored)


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


def params_dataset(params: Sequence[CaseParams]) -> xr.Dataset:
    """The drawn dispersion parameters of some cases, dim ``case`` (coordinate: the case
    indices)."""
    data = {
        "case_index": ("case", np.array([p.case_index for p in params], dtype=np.int64)),
        "dust": ("case", np.array([p.dust for p in params], dtype=float)),
        "wave_offset": ("case", np.array([p.wave_offset for p in params], dtype=float)),
        "atmosphere_seed": ("case", np.array([p.atmosphere_seed for p in params], np.int64)),
        "rpscale": ("case", np.array([p.rpscale for p in params], dtype=float)),
        "profile_index": ("case", np.array([p.profile_index for p in params], np.int64)),
        "noise_seed": ("case", np.array([p.noise_seed for p in params], dtype=np.int64)),
        "density_scale": ("case", np.array([p.density_scale for p in params], dtype=float)),
        "thermal_offset": ("case", np.array([p.thermal_offset for p in params], dtype=float)),
        "thermal_sd": ("case", np.array([p.thermal_sd for p in params], dtype=float)),
        "thermal_seed": ("case", np.array([p.thermal_seed for p in params], dtype=np.int64)),
        "component": ("case", np.array([p.component for p in params], dtype=np.int64)),
    }
    ds = xr.Dataset(data, coords={"case": ("case", data["case_index"][1])})
    ds["case"].attrs.update(long_name="case index within the campaign", units="1")
    for name, (units, desc) in _PARAM_ATTRS.items():
        ds[name].attrs.update(units=units, long_name=desc)
    return ds


_PARAM_ATTRS = {
    "case_index": ("1", "case index within the campaign"),
    "dust": ("1", "dust optical depth drawn"),
    "wave_offset": ("1", "wave offset drawn"),
    "atmosphere_seed": ("1", "seed of the truth perturbation"),
    "rpscale": ("1", "perturbation scale drawn"),
    "profile_index": ("1", "MarsGRAM profile flown (-1: none)"),
    "noise_seed": ("1", "seed of the measurement-noise stream"),
    "density_scale": ("1", "factor on the built-in model's density and pressure"),
    "thermal_offset": ("1", "relative mean-temperature offset drawn"),
    "thermal_sd": ("1", "standard deviation of the thermal structure"),
    "thermal_seed": ("1", "seed of the thermal structure"),
    "component": ("1", "mixture component flown (-1: not a mixture)"),
}


def _status_attrs() -> dict[str, Any]:
    from rhoguide.simulation import Status

    members = sorted(Status, key=int)
    names = Status.names()
    return {
        "flag_values": np.array([int(m) for m in members], dtype=np.int8),
        "flag_meanings": " ".join(names[int(m)] for m in members),
    }


def result_to_dataset(params: Sequence[CaseParams], result: Any,
                      tables: Sequence[Any] | None = None, record: bool = False,
                      status_attrs: Mapping[str, Any] | None = None, measured: bool = False
                      ) -> xr.Dataset:
    """Per-case Dataset (campaign results schema of docs/architecture.md) from a
    ``SimulationResult`` of the cases ``params`` (same order).

    With ``record``: ``features`` (noiseless), ``length``, ``guidance_start``,
    ``truth_density`` (from ``tables``) and ``min_altitude_m``; with ``measured`` also
    ``features_measured`` (what the estimator saw, noise included)."""
    ds = params_dataset(params)
    ds["status"] = ("case", np.asarray(result.status).astype(np.int8))
    ds["status"].attrs.update(status_attrs if status_attrs is not None else _status_attrs())
    scalars = {
        "range_to_go_m": ("range_to_go", float, "m",
                          "signed terminal range to go, + undershoot (short of the target)"),
        "crossrange_m": ("crossrange", float, "m",
                         "terminal crossrange, + right of the entry-to-target great circle"),
        "miss_m": ("miss", float, "m", "terminal miss distance"),
        "final_altitude_m": ("final_altitude", float, "m", "altitude at termination"),
        "final_speed_mps": ("final_speed", float, "m s-1", "Mars-relative speed at termination"),
        "peak_load_g": ("peak_load_g", float, "9.80665 m s-2",
                        "peak sensed aerodynamic load, in standard gravities"),
        "guidance_calls": ("guidance_calls", np.int32, "1", "FNPEG calls"),
        "reversals": ("reversals", np.int32, "1", "bank reversals"),
        "time_of_flight_s": ("time_of_flight", float, "s", "time of flight"),
        "peak_heat_rate_w_m2": ("peak_heat_rate", float, "W m-2",
                                "peak convective stagnation-point heat rate (Sutton-Graves)"),
        "heat_load_j_m2": ("heat_load", float, "J m-2",
                           "convective stagnation-point heat load (Sutton-Graves)"),
        "peak_dynamic_pressure_pa": ("peak_dynamic_pressure", float, "Pa",
                                     "peak dynamic pressure"),
        "final_mach": ("final_mach", float, "1", "Mach number at termination"),
        "final_dynamic_pressure_pa": ("final_dynamic_pressure", float, "Pa",
                                      "dynamic pressure at termination"),
    }
    for name, (attr, dtype, units, desc) in scalars.items():
        values = getattr(result, attr, None)
        if values is None:  # a result without this quantity (a test double)
            continue
        ds[name] = ("case", np.asarray(values).astype(dtype))
        ds[name].attrs.update(units=units, long_name=desc)
    for key, values in getattr(result, "extra", {}).get("estimator", {}).items():
        ds[f"estimator_{key}"] = ("case", np.asarray(values))
        ds[f"estimator_{key}"].attrs.update(units="1", long_name=f"estimator diagnostic {key}")
    if record:
        from rhoguide.constants import R_MARS
        from rhoguide.sensors import FEATURES

        length = np.asarray(result.length).astype(np.int32)
        steps = np.arange(np.asarray(result.features).shape[1])
        valid = steps[None, :] < length[:, None]
        for name in ("features", "features_measured") if measured else ("features",):
            x = getattr(result, name, None)
            if x is None:
                continue
            x = np.array(x, dtype=float)
            x[~valid] = np.nan
            ds[name] = (("case", "step", "feature"), x)
        ds = ds.assign_coords(step=steps, feature=list(FEATURES))
        ds["length"] = ("case", length)
        ds["guidance_start"] = ("case", np.asarray(result.guidance_start).astype(np.int32))
        if tables is not None:
            ds["truth_density"] = (("case", "target_altitude"),
                                   np.stack([np.asarray(t.state(TARGET_ALTITUDES).density)
                                             for t in tables]))
            ds = ds.assign_coords(target_altitude=TARGET_ALTITUDES)
            ds["truth_density"].attrs.update(units="kg m-3", long_name="truth density")
            ds["target_altitude"].attrs.update(units="m")
        r = np.where(valid, np.asarray(result.features)[..., 0], np.nan)
        with np.errstate(invalid="ignore"):
            lowest = np.nanmin(np.where(valid, r, np.inf), axis=1) - R_MARS
        ds["min_altitude_m"] = ("case", np.fmin(lowest, ds["final_altitude_m"].values))
        ds["min_altitude_m"].attrs.update(units="m", long_name="lowest altitude flown")
    return ds


def truth_site(mission: Any) -> tuple[float, float]:
    """Latitude, longitude [rad] at which each case's truth atmosphere is realised: the
    middle of the entry-to-target track (mean of the two end points; 46.1 N, 95.5 E for the
    reference mission). Along the track the horizontal term of GRAM's correlation is small
    (docs/design.md s.3), so one column per case suffices."""
    lat = 0.5 * (float(mission.entry_latitude) + float(mission.target_latitude))
    lon = 0.5 * (float(mission.entry_longitude) + float(mission.target_longitude))
    return lat, lon


def nominal_truth(dispersions: str = "paper", mission: Any = None) -> AtmosphereTable:
    """The nominal truth atmosphere of a dispersion spec, realised where the campaigns realise
    theirs (:func:`truth_site`): the centre of each uniform range with no random perturbation;
    for ``gram:PATH`` the mean profile (DENSAV/Denkgm3) of profile 0. What ``--gamma0 auto``
    trims against."""
    from rhoguide.atmosphere import MarsAtmosphere, load_marsgram
    from rhoguide.atmosphere.base import AtmosphereTable as Table
    from rhoguide.mission import Mission

    spec = parse_dispersions(dispersions)
    if spec.kind == "mix":  # a mixture trims against its first component's nominal
        spec = spec.components[0]
    if spec.kind == "gram":
        t = load_marsgram(spec.gram_path)[0]
        mean = t.mean_density if t.mean_density is not None else t.density
        return Table(t.grid, np.asarray(mean), t.pressure, t.temperature, t.sound_speed)
    lat, lon = truth_site(mission if mission is not None else Mission())
    return MarsAtmosphere(
        dust=float(np.mean(spec.dust)), wave_offset=float(np.mean(spec.wave_offset)),
        seed=1, rpscale=0.0, latitude=lat, longitude=lon,
    ).table()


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


def _with_attrs(ds: xr.Dataset, cfg: CampaignConfig) -> xr.Dataset:
    ds.attrs.update(config=cfg.to_json(), estimator=cfg.estimator,
                    rhoguide_version=_version())
    return ds


def _backfill(config: CampaignConfig) -> dict[str, dict[str, Any]]:
    """Guidance fields added after campaigns were first stored, at the defaults that those
    campaigns flew with: resuming such a campaign reads them as present (``check_resume``)."""
    from rhoguide.guidance.fnpeg import ADDED_FIELDS, GuidanceConfig
    from rhoguide.vehicle import Vehicle

    out: dict[str, dict[str, Any]] = {}
    if isinstance(config.guidance, GuidanceConfig):
        default = GuidanceConfig()
        out["guidance"] = {k: _to_plain(getattr(default, k)) for k in ADDED_FIELDS}
    if isinstance(config.vehicle, Vehicle):
        # nose_radius came with the heat rate; it does not enter the dynamics
        out["vehicle"] = {"nose_radius": Vehicle().nose_radius}
    return out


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
        done = storage.check_out_dir(out, resolved, resume, backfill=_backfill(config))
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
            got = np.asarray(ds["case_index"].values)
            if not np.array_equal(got, np.arange(task.start, task.stop)):
                raise RuntimeError(f"chunk {task.chunk} returned cases {got.tolist()[:5]}..., "
                                   f"expected {task.start}..{task.stop - 1}")
            storage.write_shard(out, task.chunk, ds, config_sha256=digest)

        done_cases = sum(min(config.chunk_size, config.cases - c * config.chunk_size)
                         for c in done if c < config.n_chunks)
        try:
            with _workers_skip_main(chunk_fn) if backend != "serial" else nullcontext():
                execute(tasks, chunk_fn, on_result, backend=backend, workers=workers,
                        scheduler=scheduler, progress=progress, total_cases=config.cases,
                        done_cases=done_cases,
                        resume_hint=f"rerun the same command with --resume (--out {out})")
        except ConfigError:  # refused before any work (e.g. no scheduler): leave no campaign
            if fresh and not any((out / storage.SHARD_DIR).glob("*.nc")):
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
