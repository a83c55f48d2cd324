"""``rhoguide compare``: tables and figures from stored campaign results (never re-simulates)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rhoguide.cli import app
from rhoguide.cli._common import emit_json, friendly_errors
from rhoguide.errors import ConfigError


@app.command()
@friendly_errors
def compare(
    campaigns: Annotated[list[Path], typer.Argument(help="campaign directories (each with cases.nc)")],  # noqa: E501
    out: Annotated[Path, typer.Option(help="where the table and figures go")] = Path("runs/compare"),  # noqa: E501
    noisy: Annotated[bool, typer.Option("--noise", help="the campaigns flew with measurement noise: compare with the paper's noisy table (Table 9)")] = False,  # noqa: E501
    json_out: Annotated[bool, typer.Option("--json", help="print the summaries as JSON")] = False,
) -> None:
    """Comparison table (paper Tables 7/9 side by side), miss scatter (Fig. 8), signed
    range-to-go histograms (Fig. 9) and the flown truth density profiles (Fig. 4), with all
    given campaigns on the same figures.

    A campaign flown with the predictive lateral channel is the row "NAME, predictive"
    (placed after the estimator's deadband row; the paper's columns stay blank, the paper
    flew the deadband), and a second table splits every row's miss into downrange and
    crossrange with the mean bank reversals."""
    import json

    import numpy as np
    import xarray as xr

    from rhoguide.campaign.summary import summarize
    from rhoguide.evaluation import figures, paper
    from rhoguide.evaluation.tables import (
        comparison_table,
        edl_table,
        group_by_estimator,
        lateral_key,
        lateral_mode,
        lateral_table,
        write_table_csv,
    )

    results: dict[str, xr.Dataset] = {}
    for d in campaigns:
        f = d / "cases.nc"
        if not f.exists():
            raise ConfigError(f"{d}: no cases.nc (is it a finished campaign directory?)")
        try:
            with xr.open_dataset(f, engine="h5netcdf") as ds:
                ds = ds.load()
        except Exception as exc:  # netCDF/HDF5 errors of a damaged or foreign file
            raise ConfigError(f"{f} cannot be read as a campaign's cases.nc "
                              f"({type(exc).__name__}: {str(exc)[:160]})") from None
        if "miss_m" not in ds:
            raise ConfigError(f"{f} holds no miss_m: not a campaign's per-case results")
        name = lateral_key(str(ds.attrs.get("estimator") or json.loads(
            (d / "config.json").read_text()).get("estimator", d.name)), lateral_mode(ds))
        key, k = name, 2
        while key in results:
            key, k = f"{name} ({k})", k + 1
        results[key] = ds
    results = {k: results[k] for k in group_by_estimator(list(results))}
    out.mkdir(parents=True, exist_ok=True)
    summaries = {k: summarize(v) for k, v in results.items()}
    ptab = paper.TABLE9_NOISY if noisy else paper.TABLE7_NOISELESS
    table = (comparison_table(summaries, ptab) + "\n" + edl_table(summaries) + "\n"
             + lateral_table(results))
    (out / "table.md").write_text(table + "\n")
    write_table_csv(summaries, out / "table.csv", paper=ptab)
    paths = [figures.plot_miss_scatter(results, out / "miss_scatter.png"),
             figures.plot_range_histogram(results, out / "range_histogram.png")]
    with_truth = [v for v in results.values() if "truth_density" in v]
    if with_truth:
        ds = with_truth[0]
        alt = np.asarray(ds["target_altitude"].values, dtype=float) if "target_altitude" in \
            ds.coords else np.arange(4e3, 80.1e3, 2e3)
        paths.append(figures.plot_density_profiles(
            alt, np.asarray(ds["truth_density"].values), out / "density_profiles.png"))
    if json_out:
        emit_json({k: s.to_dict() for k, s in summaries.items()}
                  | {"figures": [str(p) for p in paths]})
    else:
        typer.echo(table)
        typer.echo(f"wrote {out}/table.md, table.csv and {len(paths)} figures")
