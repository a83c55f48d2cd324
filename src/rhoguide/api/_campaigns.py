"""``rhoguide.campaign`` and ``rhoguide.load_campaign``: Monte Carlo campaigns and their
:class:`CampaignResult`."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rhoguide.api._common import estimator_name, model_option
from rhoguide.errors import ConfigError

if TYPE_CHECKING:
    import xarray as xr
    from matplotlib.figure import Figure

    from rhoguide.campaign.config import CampaignConfig
    from rhoguide.campaign.entry import EntryDispersions
    from rhoguide.campaign.summary import DeployBox, Summary
    from rhoguide.guidance.fnpeg import GuidanceConfig
    from rhoguide.mission import Mission
    from rhoguide.missionfile import MissionConfig
    from rhoguide.vehicle import Vehicle

#: Keys of :meth:`CampaignResult.summary` that describe where and how long, not what: they
#: differ between two runs of the same campaign.
RUN_KEYS: tuple[str, ...] = ("out", "cases_file", "wall_s", "chunks_run", "chunks_skipped")


@dataclass(frozen=True)
class CampaignResult:
    """A finished campaign: its config, per-case results and stored summary.

    Attributes:
        config: the resolved :class:`~rhoguide.campaign.config.CampaignConfig`.
        cases: per-case Dataset (dim and coordinate ``case``; the ``cases.nc`` schema of
            docs/architecture.md), in memory.
        stored: the ``summary.json`` dict.
        out_dir: the campaign directory, or None when it ran in a temporary one.
    """

    config: CampaignConfig
    cases: xr.Dataset
    stored: dict[str, Any]
    out_dir: Path | None = None

    def summary(self) -> dict[str, Any]:
        """The dict that ``rhoguide campaign --json`` prints: the miss statistics over all
        and over landed cases, the EDL statistics, the status counts, the run's description
        and ``warnings`` (``evaluation.implausible``)."""
        from rhoguide.evaluation import Summary, implausible

        out = dict(self.stored)
        out["out"] = None if self.out_dir is None else str(self.out_dir)
        out["cases_file"] = None if self.out_dir is None else str(self.out_dir / "cases.nc")
        out["warnings"] = implausible(Summary.from_dict(out))
        return out

    def statistics(self) -> Summary:
        """The stored summary as an ``evaluation.Summary``."""
        from rhoguide.evaluation import Summary

        return Summary.from_dict(self.stored)

    def table(self) -> str:
        """Markdown tables: the miss statistics (``evaluation.comparison_table``) and the EDL
        quantities (``evaluation.tables.edl_table``)."""
        from rhoguide.evaluation.tables import comparison_table, edl_table

        summaries = {self.config.estimator: self.statistics()}
        edl = edl_table(summaries)
        return comparison_table(summaries) + ("\n" + edl if edl else "")

    def plot(self, path: str | os.PathLike[str] | None = None) -> Figure:
        """The miss scatter of the landed cases (``evaluation.figures.miss_scatter_figure``);
        written as PNG to ``path`` when given."""
        from rhoguide.evaluation.figures import miss_scatter_figure

        fig = miss_scatter_figure({self.config.estimator: self.cases})
        if path is not None:
            from rhoguide._io import atomic_path

            with atomic_path(path) as tmp:
                fig.savefig(tmp, dpi=150, format="png")
        return fig


def load_campaign(path: str | os.PathLike[str]) -> CampaignResult:
    """The :class:`CampaignResult` of a finished campaign directory (or its ``cases.nc``)."""
    import xarray as xr

    from rhoguide.campaign.config import CampaignConfig

    p = Path(path)
    out_dir = p.parent if p.is_file() else p
    cases = out_dir / "cases.nc"
    if not cases.is_file():
        raise ConfigError(f"{path}: no cases.nc (is it a finished campaign directory?)")
    with xr.open_dataset(cases, engine="h5netcdf") as f:
        ds = f.load()
    try:
        config = CampaignConfig.load(out_dir)
        stored = json.loads((out_dir / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{out_dir}: unreadable config.json or summary.json ({exc})") from None
    return CampaignResult(config, ds, stored, out_dir)


def _with_file_keys(exc: ConfigError, file: Any) -> ConfigError:
    """A refused resume, with the mission-file keys of the differing fields when the campaign
    was configured from a file."""
    import re

    from rhoguide.missionfile import file_key

    msg = str(exc)
    if file is None or file.source is None or not msg.startswith("cannot resume"):
        return exc
    fields = re.match(r"cannot resume: the stored config differs in ([^(]+) \(", msg)
    keys = [k for f in (fields.group(1).split(", ") if fields else [])
            if (k := file_key(f.strip())) is not None]
    if not keys:
        return exc
    return ConfigError(f"{msg} In {file.source}: {', '.join(keys)}.")


def campaign(
    estimator: Any = "oracle",
    cases: int = 20,
    dispersions: str | None = None,
    seed: int = 0,
    out: str | os.PathLike[str] | None = None,
    workers: int | None = 1,
    backend: str = "local",
    noise: bool = False,
    model: str | os.PathLike[str] | Sequence[str | os.PathLike[str]] | None = None,
    *,
    gamma0_deg: float | str | None = None,
    lateral: str | None = None,
    chunk_size: int | None = None,
    save_dataset: bool = False,
    resume: bool = False,
    progress: bool = False,
    scheduler: str | None = None,
    deploy_box: str | DeployBox | None = None,
    mission: Mission | None = None,
    vehicle: Vehicle | None = None,
    guidance: GuidanceConfig | None = None,
    estimator_options: Mapping[str, Any] | None = None,
    log: Callable[[str], None] | None = None,
    config: MissionConfig | str | os.PathLike[str] | None = None,
    entry_dispersions: EntryDispersions | Mapping[str, Any] | None = None,
) -> CampaignResult:
    """Run (or ``resume``) a Monte Carlo campaign and return its :class:`CampaignResult`.

    Args:
        estimator: a registered name, an Estimator instance or subclass (registered under
            its ``name`` and shipped to the workers by value: no importable module and no
            ``if __name__ == "__main__":`` guard needed), or a ``FILE.py:ATTR`` spec.
        cases: number of cases (>= 1); case i draws its dispersions from ``(seed, i)``.
        dispersions: ``paper``, ``nominal``, ``gram:PATH``, ``uniform:...`` (see
            ``rhoguide.campaign.dispersions``); None: the config's, else ``paper``.
        out: campaign directory (shards, ``cases.nc``, ``summary.json``, ``config.json``,
            ``environment.json``); None: a temporary directory, removed afterwards (the
            result is kept in memory; ``CampaignResult.out_dir`` is None).
        workers, backend, scheduler: ``local`` processes (``workers`` of them; None: every
            core), ``dask`` (``scheduler`` address, else a local cluster) or ``serial``.
        noise: the paper's Table 4 measurement noise.
        model: LSTM checkpoint (estimator ``lstm`` only); a list of them, or one string of
            comma-separated paths, flies their ensemble.
        gamma0_deg: entry flight-path angle [deg], ``"auto"`` (trim on the preset's nominal
            atmosphere) or None (the mission's).
        lateral: guidance lateral channel (``deadband`` | ``predictive``); None: the
            guidance's (the config's, else ``deadband``).
        chunk_size: cases per chunk and shard; None: ``auto_chunk_size(cases)`` (50 up to
            400 cases, then ceil(cases / 8) up to 250). The results do not depend on it.
        save_dataset, resume, progress: see ``rhoguide campaign --help``.
        deploy_box: an end-condition box counted in the summary (``"mach=1.1..2.2,
            q_pa=250..850"`` or a ``DeployBox``); it does not change the results.
        mission, vehicle, guidance: defaults: the paper's.
        estimator_options: keyword options for the estimator (JSON-able; stored in config).
        log: receives progress messages (the trim); default: none.
        config: a mission file (path) or a ``missionfile.MissionConfig``: its mission,
            vehicle, guidance, dispersions, entry dispersions (and ``"auto"`` entry angle)
            are used where the arguments are not given; given arguments override it. Its
            resolved form is written as ``config.toml`` beside the results.
        entry_dispersions: entry-state and vehicle dispersions (``campaign.entry``),
            overriding the config's.

    Raises ConfigError on bad input; ``campaign.ChunkFailed`` / ``CampaignInterrupted`` as
    ``run_campaign``.
    """
    from dataclasses import replace

    from rhoguide.campaign import CampaignConfig, parse_dispersions, run_campaign
    from rhoguide.campaign.entry import EntryDispersions
    from rhoguide.campaign.executors import BACKENDS, validate_scheduler_address
    from rhoguide.campaign.summary import DeployBox
    from rhoguide.campaign.summary import summarize as _summarize
    from rhoguide.constants import DEG
    from rhoguide.errors import check_range
    from rhoguide.guidance.fnpeg import LATERAL_MODES
    from rhoguide.missionfile import MissionConfig, resolve_config

    file = resolve_config(config)
    mission = mission if mission is not None else file.mission
    vehicle = vehicle if vehicle is not None else file.vehicle
    guidance = guidance if guidance is not None else file.guidance
    dispersions = dispersions if dispersions is not None else file.dispersions
    entry = EntryDispersions.from_dict(entry_dispersions if entry_dispersions is not None
                                       else file.entry_dispersions)
    if gamma0_deg is None and file.gamma0_auto:
        gamma0_deg = "auto"
    lateral = lateral if lateral is not None else guidance.lateral
    name = estimator_name(estimator, model)
    for key, value, low in (("cases", cases, 1), ("chunk_size", chunk_size, 1),
                            ("seed", seed, 0)):
        if key == "chunk_size" and value is None:
            continue  # auto: rhoguide.campaign.config.auto_chunk_size
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ConfigError(f"{key} = {value!r}: must be an integer >= {low}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise ConfigError(f"workers = {workers!r}: must be an integer >= 1 (or None: all cores)")
    if backend not in BACKENDS:
        raise ConfigError(f"backend = {backend!r}: allowed {', '.join(BACKENDS)}")
    if backend == "serial" and workers not in (None, 1):
        raise ConfigError(f"workers = {workers} does not apply to backend 'serial' (one "
                          "process); use backend 'local' or leave workers out")
    if scheduler is not None:
        if backend != "dask":
            raise ConfigError("scheduler applies to backend 'dask' only")
        validate_scheduler_address(scheduler)
    if lateral not in LATERAL_MODES:
        raise ConfigError(f"lateral = {lateral!r}: allowed {', '.join(LATERAL_MODES)}")
    guidance = replace(guidance, lateral=lateral)
    options = dict(estimator_options or {})
    if model is not None:
        options["path"] = model_option(model)
    spec = parse_dispersions(dispersions)
    box = DeployBox.parse(deploy_box) if isinstance(deploy_box, str) else deploy_box

    gamma0: float | None = None
    source = "mission default"
    if isinstance(gamma0_deg, str):
        if gamma0_deg.strip().lower() != "auto":
            raise ConfigError(f"gamma0_deg = {gamma0_deg!r}: give degrees in [-60, 0] or 'auto'")
        from rhoguide.api._common import nominal_atmosphere
        from rhoguide.trim import trim_gamma0

        if log is not None:
            log(f"trimming gamma0 on the nominal atmosphere of {spec.name} ...")
        gamma0 = trim_gamma0(nominal_atmosphere(spec.name, mission), mission, vehicle,
                             guidance).gamma0
        source = "auto (trim)"
    elif gamma0_deg is not None:
        gamma0 = check_range("gamma0_deg", gamma0_deg, -60.0, 0.0, "deg") * DEG
        source = "--gamma0"
    config = CampaignConfig(
        estimator=name, cases=cases, estimator_options=options, dispersions=spec.name,
        seed=seed, chunk_size=chunk_size, noise=bool(noise), gamma0=gamma0,
        save_dataset=bool(save_dataset), mission=mission, vehicle=vehicle, guidance=guidance,
        entry_dispersions=entry,
    )
    resolved = MissionConfig(config.mission, vehicle, guidance, file.atmosphere, spec.name,
                             entry)
    described = {"gamma0_deg": config.entry_flight_path_angle / DEG, "gamma0_source": source,
                 "dispersions": spec.name, "seed": seed, "noise": bool(noise),
                 "lateral": guidance.lateral}
    if entry.active:  # which entry-state and vehicle fields vary (their laws: config.json)
        described["entry_dispersions"] = sorted(entry.to_dict())

    def summarize(ds: xr.Dataset) -> dict[str, Any]:
        return _summarize(ds, deploy_box=box).to_dict()

    tmp = None
    if out is None:
        if resume:
            raise ConfigError("resume needs out= (the campaign directory to continue)")
        tmp = tempfile.TemporaryDirectory(prefix="rhoguide-campaign-")
        out_dir = Path(tmp.name)
    else:
        out_dir = Path(out)
    try:
        try:
            res = run_campaign(config, out_dir, workers=workers,  # type: ignore[arg-type]
                               backend=backend, scheduler=scheduler, resume=resume,
                               progress=progress, summarize=summarize,
                               summary_extra=described)
        except ConfigError as exc:
            raise _with_file_keys(exc, file) from None
        resolved.write(out_dir / "config.toml")
        return CampaignResult(config, res.dataset, dict(res.summary),
                              None if tmp is not None else res.out_dir)
    finally:
        if tmp is not None:
            tmp.cleanup()
