"""``rhoguide curriculum`` and ``rhoguide reproduce``: the paper's study end to end."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rhoguide.cli import app
from rhoguide.cli._common import (
    CONFIG_HELP,
    BackendChoice,
    DeviceChoice,
    PresetChoice,
    differs_from_defaults,
    emit_json,
    friendly_errors,
    load_mission_file,
    parse_lateral,
)
from rhoguide.errors import ConfigError

_STUDY_CONFIG_HELP = (CONFIG_HELP + "; the study flies the paper's mission, vehicle and "
                      "dispersions (its presets), so only [guidance] lateral may differ from "
                      "`rhoguide config`'s; written to OUT/config.toml")


def _study_lateral(command: str, config: Path | None, lateral: str | None, out: Path) -> str:
    """The lateral channel of a study (``--lateral``, else the mission file's, else
    deadband); a mission file that changes anything the study's presets fix is refused, and
    the accepted one is saved as ``OUT/config.toml``."""
    from dataclasses import replace

    file = load_mission_file(config)
    if file is None:
        return lateral or "deadband"
    changed = differs_from_defaults(file)
    if changed:
        raise ConfigError(
            f"--config {config}: {command} flies the paper's mission, vehicle and dispersions "
            f"(the study presets take no mission yet), but the file changes "
            f"{', '.join(changed[:6])}{' ...' if len(changed) > 6 else ''}; only [guidance] "
            "lateral may differ")
    lateral = lateral or file.guidance.lateral
    replace(file, guidance=replace(file.guidance, lateral=parse_lateral(lateral))).write(
        Path(out) / "config.toml")
    return lateral


@app.command()
@friendly_errors
def curriculum(
    preset: Annotated[PresetChoice, typer.Option(help="study preset")] = PresetChoice.quick,
    out: Annotated[Path, typer.Option(help="output directory")] = Path("runs/curriculum"),
    workers: Annotated[int | None, typer.Option(help="worker processes")] = None,
    backend: Annotated[BackendChoice, typer.Option(help="where campaign chunks run")] = BackendChoice.local,  # noqa: E501
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address")] = None,
    device: Annotated[DeviceChoice, typer.Option(help="where the LSTM trains")] = DeviceChoice.auto,  # noqa: E501
    resume: Annotated[bool, typer.Option(help="continue an interrupted curriculum")] = False,
    lateral: Annotated[str | None, typer.Option(help="guidance lateral channel of every campaign: deadband (the paper's) | predictive (default: the --config file's, else deadband)")] = None,  # noqa: E501
    json_out: Annotated[bool, typer.Option("--json", help="print the iterations as JSON")] = False,  # noqa: E501
    config: Annotated[Path | None, typer.Option(help=_STUDY_CONFIG_HELP)] = None,
) -> None:
    """Curriculum learning with the LSTM in the loop (paper Algorithm 1)."""
    from dataclasses import replace

    from rhoguide.learning.curriculum import run_curriculum
    from rhoguide.reproduce import get_study_preset

    lateral = _study_lateral("curriculum", config, lateral, out)
    p = get_study_preset(str(preset))
    cfg = replace(p.curriculum, lateral=parse_lateral(lateral),
                  train=replace(p.curriculum.train, device=str(device)))
    res = run_curriculum(cfg, out, workers=workers, backend=str(backend), scheduler=scheduler,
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
    preset: Annotated[PresetChoice, typer.Option(help="study preset")] = PresetChoice.quick,
    out: Annotated[Path, typer.Option(help="output directory")] = Path("runs/reproduce"),
    workers: Annotated[int | None, typer.Option(help="worker processes")] = None,
    backend: Annotated[BackendChoice, typer.Option(help="where campaign chunks run")] = BackendChoice.local,  # noqa: E501
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address")] = None,
    device: Annotated[DeviceChoice, typer.Option(help="where the LSTM trains")] = DeviceChoice.auto,  # noqa: E501
    resume: Annotated[bool, typer.Option(help="continue an interrupted reproduction")] = False,
    lateral: Annotated[str | None, typer.Option(help="guidance lateral channel of every campaign: deadband (the paper's) | predictive (default: the --config file's, else deadband)")] = None,  # noqa: E501
    sources: Annotated[list[str] | None, typer.Option("--sources", help="gram:PATH of a real MarsGRAM source for the generalisation stage (repeat for several; none: no such stage)")] = None,  # noqa: E501
    config: Annotated[Path | None, typer.Option(help=_STUDY_CONFIG_HELP)] = None,
    json_out: Annotated[bool, typer.Option("--json", help="print the comparison tables and the report path as JSON (the stage log goes to stderr)")] = False,  # noqa: E501
) -> None:
    """Data, training, curriculum, comparison and report: the paper's study in one command."""
    from dataclasses import replace

    from rhoguide.reproduce import get_study_preset
    from rhoguide.reproduce import reproduce as run

    lateral = _study_lateral("reproduce", config, lateral, out)
    study = replace(get_study_preset(str(preset)), lateral=parse_lateral(lateral))
    res = run(study, out, workers=workers, backend=str(backend),
              scheduler=scheduler, resume=resume, device=str(device),
              log=(lambda s: typer.echo(s, err=True)) if json_out else typer.echo,
              sources=sources or ())
    if json_out:
        emit_json({"out": str(out), "report": str(res.report), "tables": res.tables})
        return
    from rhoguide.campaign.summary import Summary
    from rhoguide.evaluation.tables import comparison_table

    for tag, rows in res.tables.items():
        typer.echo(f"\n{tag}:\n" + comparison_table({k: Summary.from_dict(v)
                                                     for k, v in rows.items()}))
    typer.echo(f"\nreport: {res.report}")
