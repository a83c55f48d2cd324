"""``rhoguide campaign``: a sharded, resumable Monte Carlo campaign of one estimator.

Degrees and km live here only; everything handed to ``rhoguide.campaign`` is SI / radians.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from rhoguide.cli import app
from rhoguide.cli._common import (
    CONFIG_HELP,
    BackendChoice,
    Lateral,
    emit_json,
    friendly_errors,
    load_mission_file,
    parse_gamma0,
)
from rhoguide.errors import ConfigError

#: Largest --cases accepted (days of computing on a workstation; the paper flies 5000).
MAX_CASES: int = 10_000_000


def _check_estimator(name: str) -> None:
    from rhoguide.estimators.registry import factory_for

    try:
        factory_for(name)
    except ConfigError as exc:
        raise ConfigError(f"--{exc}") from None


def _default_out(estimator: str, dispersions: str, seed: int, noise: bool) -> Path:
    tag = dispersions.split(":", 1)[0]
    name = estimator.rsplit(":", 1)[-1] if ":" in estimator else estimator
    return Path("campaigns") / f"{name}-{tag}-seed{seed}{'-noise' if noise else ''}"


#: Said on stderr when real MarsGRAM profiles fly at the mission's fixed entry angle.
GRAM_ENTRY_HINT = (
    "note: real MarsGRAM profiles flown at the mission's entry angle; their mean can be far "
    "from the design atmosphere (a column half as dense aloft overshoots whatever the "
    "estimator), and --gamma0 auto trims the angle on the source's own mean, as `rhoguide "
    "generalize` does (docs/robustness.md s.7)")


@app.command()
@friendly_errors
def campaign(
    estimator: Annotated[str, typer.Option(help="estimator: exponential | fading-memory | ideal | oracle | lstm | ekf, an installed plug-in, or FILE.py:CLASS / MODULE:CLASS")],  # noqa: E501
    cases: Annotated[int, typer.Option(help="number of cases (>= 1)")],
    dispersions: Annotated[str | None, typer.Option(help="truth atmosphere: paper | clear | gram:PATH[,rpscale=K][,scale=LO..HI] | uniform:dust=LO..HI,wave=LO..HI,rpscale=X | mix:A|B (default: the --config file's [atmosphere] dispersions, else paper)")] = None,  # noqa: E501
    gamma0: Annotated[str | None, typer.Option(help="entry flight-path angle (deg), or 'auto' (trim on the preset's nominal atmosphere); default: the mission's")] = None,  # noqa: E501
    seed: Annotated[int, typer.Option(help="campaign seed (>= 0): case i draws from (seed, i)")] = 0,  # noqa: E501
    lateral: Annotated[Lateral | None, typer.Option(help="guidance lateral channel (default: the --config file's, else deadband, the paper's); recorded in config.json")] = None,  # noqa: E501
    workers: Annotated[int | None, typer.Option(help="worker processes (default: all cores; not with --backend serial)")] = None,  # noqa: E501
    backend: Annotated[BackendChoice, typer.Option(help="where chunks run")] = BackendChoice.local,  # noqa: E501
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address tcp://HOST:PORT (--backend dask only); default: a local cluster")] = None,  # noqa: E501
    chunk_size: Annotated[int | None, typer.Option(help="cases per chunk/shard, stored in config.json (default: 50 up to 400 cases, then cases/8 up to 250; the results do not depend on it)")] = None,  # noqa: E501
    noise: Annotated[bool, typer.Option("--noise", help="paper Table 4 measurement noise")] = False,  # noqa: E501
    save_dataset: Annotated[bool, typer.Option("--save-dataset", help="also store features and truth density (LSTM training data)")] = False,  # noqa: E501
    model: Annotated[Path | None, typer.Option(help="LSTM checkpoint (--estimator lstm only)")] = None,  # noqa: E501
    deploy_box: Annotated[str | None, typer.Option(help="count the landed cases inside an end-condition box, e.g. mach=1.1..2.2,q_pa=250..850 (keys mach, q_pa (Pa), altitude_km (km), speed_mps (m/s))")] = None,  # noqa: E501
    out: Annotated[Path | None, typer.Option(help="campaign directory (default campaigns/ESTIMATOR-PRESET-seedS)")] = None,  # noqa: E501
    resume: Annotated[bool, typer.Option("--resume", help="continue the campaign in --out")] = False,  # noqa: E501
    progress: Annotated[bool, typer.Option(help="progress bar on stderr")] = True,
    json_out: Annotated[bool, typer.Option("--json", help="print the summary as one JSON object on stdout")] = False,  # noqa: E501
    config: Annotated[Path | None, typer.Option(help=CONFIG_HELP + "; its [dispersions] (entry state, vehicle) are drawn per case and the values flown stored in cases.nc; --resume refuses a file whose mission, vehicle, guidance or dispersions differ from the stored campaign")] = None,  # noqa: E501
) -> None:
    """Run (or --resume) a Monte Carlo campaign; write shards, cases.nc, summary.json,
    config.json, config.toml (the resolved mission file) and environment.json.

    Statistics count every case: within_2km is over all cases (a case that did not land is
    never within 2 km); the *_landed_* fields are over landed cases only. EDL quantities
    (peak_heat_rate_w_cm2, heat_load_j_cm2, peak_dynamic_pressure_pa, final_mach,
    peak_load_g) are given as mean, std, p01, p99, min, max over all cases.

    Exit codes: 0 done; 1 a chunk failed (finished shards are kept); 2 bad input or
    configuration, or --out is held by another running campaign; 3 the campaign finished
    but is implausible: no case landed, or the mean miss over all cases exceeds 50 km (a
    warning on stderr says which; results are written); 130 interrupted (SIGINT/SIGTERM).
    """
    from rhoguide.api import campaign as api_campaign
    from rhoguide.campaign import CampaignInterrupted, ChunkFailed, parse_dispersions

    if cases < 1:
        raise ConfigError(f"--cases = {cases}: must be an integer >= 1")
    if cases > MAX_CASES:
        raise ConfigError(f"--cases = {cases}: at most {MAX_CASES}; split a larger study "
                          "into campaigns by --seed")
    if chunk_size is not None and chunk_size < 1:
        raise ConfigError(f"--chunk-size = {chunk_size}: must be an integer >= 1")
    if seed < 0:
        raise ConfigError(f"--seed = {seed}: must be an integer >= 0")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers = {workers}: must be an integer >= 1")
    if workers is not None and workers > 1 and backend == BackendChoice.serial:
        raise ConfigError(f"--workers = {workers} does not apply to --backend serial (one "
                          "process); use --backend local")
    if scheduler is not None and backend != BackendChoice.dask:
        raise ConfigError("--scheduler needs --backend dask")
    if model is not None and estimator != "lstm":
        raise ConfigError("--model is for --estimator lstm only")
    _check_estimator(estimator)
    file = load_mission_file(config)
    dispersions = dispersions or (file.dispersions if file is not None else "paper")
    try:
        spec = parse_dispersions(dispersions)
    except ConfigError as exc:
        raise ConfigError(f"--dispersions: {exc}") from None
    g = parse_gamma0(gamma0)
    out_dir = out if out is not None else _default_out(estimator, spec.name, seed, noise)

    def log(msg: str) -> None:
        if not json_out:
            typer.echo(msg, err=True)


    try:
        res = api_campaign(
            estimator=estimator, cases=cases, dispersions=spec.name, seed=seed, out=out_dir,
            workers=workers, backend=backend.value, noise=noise, model=model,
            gamma0_deg=None if g is None else ("auto" if g == "auto" else float(str(gamma0))),
            lateral=None if lateral is None else lateral.value, chunk_size=chunk_size,
            save_dataset=save_dataset, resume=resume, progress=progress, scheduler=scheduler,
            deploy_box=deploy_box, log=log, config=file)
    except CampaignInterrupted as exc:
        typer.echo(str(exc), err=True)
        raise typer.Exit(130) from None
    except ChunkFailed as exc:
        typer.echo(f"error: {exc}. Finished shards are kept in {out_dir}; fix the cause and "
                   "rerun with --resume.", err=True)
        raise typer.Exit(1) from None

    summary = res.summary()
    warnings = summary["warnings"]
    if json_out:
        emit_json(summary)
    else:
        _print_table(summary, res.config.estimator, cases, spec.name)
        typer.echo(f"wrote {summary['cases_file']} and {out_dir / 'summary.json'}")
    if g is None and file is None and "gram:" in spec.name and not json_out:
        typer.echo(GRAM_ENTRY_HINT, err=True)  # after the run: errors come first, alone
    for w in warnings:
        typer.echo(f"warning: {w}; check --gamma0 and --dispersions", err=True)
    if warnings:
        raise typer.Exit(IMPLAUSIBLE_EXIT)


#: Exit code of a campaign that finished but is implausible (see ``campaign --help``).
IMPLAUSIBLE_EXIT = 3


def _print_table(summary: dict[str, Any], estimator: str, cases: int, name: str) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=escape(f"rhoguide campaign: {estimator}, {cases} cases, {name}"))
    table.add_column("quantity (unit)")
    table.add_column("value", justify="right")
    rows = [
        ("miss mean, all cases (km)", summary.get("mean_km")),
        ("miss std, all cases (km)", summary.get("std_km")),
        ("miss p01, all cases (km)", summary.get("p01_km")),
        ("miss p99, all cases (km)", summary.get("p99_km")),
        ("within 2 km, of all cases (fraction)", summary.get("within_2km")),
        ("landed / cases", f"{summary.get('landed')} / {summary.get('cases')}"),
        ("miss mean, landed (km)", summary.get("mean_landed_km")),
        ("miss p99, landed (km)", summary.get("p99_landed_km")),
    ]
    for key, label in (("peak_heat_rate_w_cm2", "peak heat rate (W/cm²)"),
                       ("heat_load_j_cm2", "heat load (J/cm²)"),
                       ("peak_dynamic_pressure_pa", "peak dynamic pressure (Pa)"),
                       ("peak_load_g", "peak load (g)"), ("final_mach", "final Mach (-)")):
        stats = summary.get(key)
        if isinstance(stats, dict):
            rows.append((f"{label}, mean / p99 / max",
                         " / ".join(_fmt(stats.get(k)) for k in ("mean", "p99", "max"))))
    box = summary.get("deploy_box")
    if isinstance(box, dict):
        limits = ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in box.get("box", {}).items())
        rows.append(("deploy box", limits))
        rows.append(("landed in the deploy box / cases",
                     f"{box.get('inside')} / {summary.get('cases')}"))
    if summary.get("entry_dispersions"):
        rows.append(("entry and vehicle dispersions", ", ".join(summary["entry_dispersions"])))
    rows += [
        ("status (cases)", summary.get("status_counts")),
        ("gamma0 (deg)", summary.get("gamma0_deg")),
        ("wall (s)", summary.get("wall_s")),
    ]
    for k, v in rows:
        table.add_row(escape(k), escape(_fmt(v)))
    Console().print(table)


def _fmt(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, float) else ("n/a" if v is None else str(v))
