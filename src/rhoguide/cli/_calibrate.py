"""``rhoguide calibrate``: fit the LSTM's density bands and report their coverage."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rhoguide.cli import app
from rhoguide.cli._common import emit_json, friendly_errors
from rhoguide.errors import ConfigError


def _named(items: list[str]) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep:
            name, path = Path(item).parent.name or Path(item).stem, item
        if not name or not path:
            raise ConfigError(f"--dataset {item!r}: expected NAME=PATH or PATH")
        if name in out:
            raise ConfigError(f"--dataset: the name {name!r} is given twice")
        if not Path(path).is_file():
            raise FileNotFoundError(f"--dataset {name}={path}: no such file")
        out[name] = Path(path)
    return out


@app.command("calibrate")
@friendly_errors
def calibrate_cmd(
    model: Annotated[Path, typer.Option("--model", help="checkpoint to calibrate (best.pt)")],
    dataset: Annotated[list[str], typer.Option("--dataset", help=(
        "NAME=PATH (or PATH) of a data set of closed-loop flights the model did not train on "
        "(`rhoguide dataset`); repeat it for each source. Names starting with 'builtin' are "
        "never held out by --loso"))],
    out: Annotated[Path | None, typer.Option("--out", help=(
        "write the calibrated checkpoint here"))] = None,
    loso: Annotated[bool, typer.Option("--loso", help=(
        "also report leave-one-source-out coverage of every source not named builtin*"))
    ] = False,
    stride: Annotated[int, typer.Option("--stride", min=1, max=100, help=(
        "use every STRIDE-th step from guidance start"))] = 5,
    in_sample_bands: Annotated[bool, typer.Option("--in-sample-bands", help=(
        "take the band multipliers from each source's errors under the head fitted on all "
        "of them, instead of under a head fitted on the other sources (the default, "
        "cross-source: bands meant for atmospheres no source came from)"))] = False,
    json_out: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Fit the LSTM's spread head and its 68 % / 95 % band multipliers on flights of several
    sources (each weighted equally; the multipliers cross-source, see --in-sample-bands) and
    report the band coverage per altitude band."""
    from rhoguide.learning.dataset import open_dataset
    from rhoguide.learning.model import load_checkpoint
    from rhoguide.learning.uncertainty import (
        coverage,
        coverage_table,
        fit_and_calibrate,
        leave_one_source_out,
        save_banded,
        spread_samples,
    )

    sources = _named(dataset)
    if loso and sum(not n.startswith("builtin") for n in sources) < 2:
        raise ConfigError("--loso needs at least two sources not named builtin*")
    net, meta = load_checkpoint(model)
    samples = {n: spread_samples(net, open_dataset(p), stride=stride, source=n)
               for n, p in sources.items()}
    cross = not in_sample_bands
    fitted = fit_and_calibrate(net, list(samples.values()), cross_source=cross)
    bands = "cross-source" if cross and len(samples) >= 2 else "in-sample"
    report: dict = {"model": str(model), "sources": {n: str(p) for n, p in sources.items()},
                    "stride": stride, "bands": bands,
                    "in_sample": [coverage(fitted, s) for s in samples.values()],
                    "q68": fitted.spread_q68.tolist(), "q95": fitted.spread_q95.tolist()}
    if loso:
        report["leave_one_source_out"] = leave_one_source_out(
            net, samples, never_held=lambda n: n.startswith("builtin"), cross_source=cross)
    if out is not None:
        save_banded(out, fitted, meta, {"sources": report["sources"], "stride": stride,
                                         "bands": bands})
        report["out"] = str(out)
    if json_out:
        emit_json(report)
        return
    typer.echo("in-sample coverage (fitted on all sources):")
    typer.echo(coverage_table(report["in_sample"]))
    if loso:
        typer.echo("\nleave-one-source-out coverage:")
        typer.echo(coverage_table(report["leave_one_source_out"]))
    if out is not None:
        typer.echo(f"\nwrote {out}")
