"""``rhoguide generalize``: a density estimator on real MarsGRAM atmospheres it never saw."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rhoguide.cli import app
from rhoguide.cli._common import Lateral, emit_json, friendly_errors


@app.command()
@friendly_errors
def generalize(
    sources: Annotated[list[str], typer.Option("--sources", help="gram:PATH[,rpscale=K][,scale=LO..HI] of a real MarsGRAM source the model did not train on, optionally at another perturbation scale or with its whole column scaled (another surface pressure), or a built-in stress set uniform:... (needs --cases); repeat the option for several")],  # noqa: E501
    model: Annotated[Path | None, typer.Option(help="LSTM checkpoint (default: the shipped model)")] = None,  # noqa: E501
    estimator: Annotated[str, typer.Option(help="estimator under test")] = "lstm",
    cases: Annotated[int | None, typer.Option(help="cases per source (default: every profile)")] = None,  # noqa: E501
    seed: Annotated[int, typer.Option(help="campaign seed (>= 0)")] = 2,
    guard: Annotated[bool, typer.Option(help="lstm: the runaway guard (fall back to the fading-memory filter)")] = True,  # noqa: E501
    lateral: Annotated[Lateral, typer.Option(help="guidance lateral channel of every flight: deadband (the paper's) | predictive")] = Lateral.deadband,  # noqa: E501
    workers: Annotated[int, typer.Option(help="worker processes")] = 1,
    out: Annotated[Path, typer.Option(help="output directory")] = Path("runs/generalize"),
    json_out: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
) -> None:
    """Fly the model, the fading-memory filter and the oracle on the same cases of each real
    source and report mean, p99, max, within 2 km and the cases lost against the filter."""
    from rhoguide.errors import ConfigError
    from rhoguide.generalize import generalize as run
    from rhoguide.generalize import markdown_table

    if cases is not None and cases < 1:
        raise ConfigError(f"--cases = {cases}: must be >= 1")
    options = {} if guard or estimator != "lstm" else {"guard": False}
    result = run(sources, out, model=model, estimator=estimator, cases=cases, seed=seed,
                 workers=workers, progress=not json_out, estimator_options=options,
                 lateral=lateral.value)
    if json_out:
        emit_json(result)
    else:
        typer.echo(markdown_table(result))
        typer.echo(f"wrote {out}/generalize.json and generalize.md")
