"""``rhoguide curriculum`` and ``rhoguide reproduce``: the paper's study end to end."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rhoguide.cli import app
from rhoguide.cli._common import emit_json, friendly_errors, parse_lateral
from rhoguide.errors import ConfigError

_BACKENDS = ("local", "dask", "serial")


def _check_backend(backend: str, device: str = "auto") -> None:
    if backend not in _BACKENDS:
        raise ConfigError(f"--backend = {backend!r}: allowed {', '.join(_BACKENDS)}")
    if device not in ("auto", "cpu", "cuda"):
        raise ConfigError(f"--device = {device!r}: allowed auto, cpu, cuda")


@app.command()
@friendly_errors
def curriculum(
    preset: Annotated[str, typer.Option(help="quick | paper")] = "quick",
    out: Annotated[Path, typer.Option(help="output directory")] = Path("runs/curriculum"),
    workers: Annotated[int | None, typer.Option(help="worker processes")] = None,
    backend: Annotated[str, typer.Option(help="local | dask | serial")] = "local",
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address")] = None,
    device: Annotated[str, typer.Option(help="auto | cpu | cuda")] = "auto",
    resume: Annotated[bool, typer.Option(help="continue an interrupted curriculum")] = False,
    lateral: Annotated[str, typer.Option(help="guidance lateral channel of every campaign: deadband (the paper's) | predictive")] = "deadband",  # noqa: E501
    json_out: Annotated[bool, typer.Option("--json", help="print the iterations as JSON")] = False,  # noqa: E501
) -> None:
    """Curriculum learning with the LSTM in the loop (paper Algorithm 1)."""
    from dataclasses import replace

    from rhoguide.learning.curriculum import run_curriculum
    from rhoguide.reproduce import get_study_preset

    _check_backend(backend, device)
    p = get_study_preset(preset)
    cfg = replace(p.curriculum, lateral=parse_lateral(lateral),
                  train=replace(p.curriculum.train, device=device))
    res = run_curriculum(cfg, out, workers=workers, backend=backend, scheduler=scheduler,
                         resume=resume, progress=not json_out,
                         log=(lambda s: None) if json_out else typer.echo)
    if json_out:
        emit_json({"final_model": str(res.final_model), "converged": res.converged,
                   "iterations": res.iterations})
    else:
        typer.echo(f"final model: {res.final_model} (converged: {res.converged})")


@app.command()
@friendly_errors
def reproduce(
    preset: Annotated[str, typer.Option(help="quick | paper")] = "quick",
    out: Annotated[Path, typer.Option(help="output directory")] = Path("runs/reproduce"),
    workers: Annotated[int | None, typer.Option(help="worker processes")] = None,
    backend: Annotated[str, typer.Option(help="local | dask | serial")] = "local",
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address")] = None,
    device: Annotated[str, typer.Option(help="auto | cpu | cuda")] = "auto",
    resume: Annotated[bool, typer.Option(help="continue an interrupted reproduction")] = False,
    lateral: Annotated[str, typer.Option(help="guidance lateral channel of every campaign: deadband (the paper's) | predictive")] = "deadband",  # noqa: E501
    sources: Annotated[list[str] | None, typer.Option("--sources", help="gram:PATH of a real MarsGRAM source for the generalisation stage (repeat for several; none: no such stage)")] = None,  # noqa: E501
) -> None:
    """Data, training, curriculum, comparison and report: the paper's study in one command."""
    from dataclasses import replace

    from rhoguide.reproduce import get_study_preset
    from rhoguide.reproduce import reproduce as run

    _check_backend(backend, device)
    study = replace(get_study_preset(preset), lateral=parse_lateral(lateral))
    res = run(study, out, workers=workers, backend=backend,
              scheduler=scheduler, resume=resume, device=device, log=typer.echo,
              sources=sources or ())
    from rhoguide.evaluation.stats import Summary
    from rhoguide.evaluation.tables import comparison_table

    for tag, rows in res.tables.items():
        typer.echo(f"\n{tag}:\n" + comparison_table({k: Summary.from_dict(v)
                                                     for k, v in rows.items()}))
    typer.echo(f"\nreport: {res.report}")
