"""``rhoguide fly`` and ``rhoguide trim``: one guided entry, and the entry-angle trim."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rhoguide.cli import app
from rhoguide.cli._common import (
    CONFIG_HELP,
    Lateral,
    emit_json,
    friendly_errors,
    load_mission_file,
    parse_gamma0,
    parse_lateral,
)
from rhoguide.constants import DEG
from rhoguide.errors import ConfigError

#: Exit code of a flight that did not reach its end condition (see ``fly --help``); the same
#: code as a campaign that finished but is implausible.
NOT_LANDED_EXIT = 3


def check_atmosphere(atmosphere: str) -> str:
    """``--atmosphere``: exponential | mars | gram:PATH, else ConfigError."""
    if atmosphere in ("exponential", "mars") or (atmosphere.startswith("gram:")
                                                 and len(atmosphere) > 5):
        return atmosphere
    raise ConfigError(f"--atmosphere = {atmosphere!r}: allowed exponential, mars, gram:PATH")


@app.command()
@friendly_errors
def fly(
    estimator: Annotated[str, typer.Option(help="estimator: exponential | fading-memory | ideal | oracle | lstm | ekf, an installed plug-in, or FILE.py:CLASS / MODULE:CLASS")] = "exponential",  # noqa: E501
    atmosphere: Annotated[str | None, typer.Option(help="truth atmosphere: exponential | mars | gram:PATH (default: the --config file's [atmosphere] flight, else mars)")] = None,  # noqa: E501
    seed: Annotated[int | None, typer.Option(help="mars: campaign seed of a dispersion draw (the paper's, or the --config file's, its entry and vehicle dispersions included; none: the nominal atmosphere); gram: profile index")] = None,  # noqa: E501
    case: Annotated[int, typer.Option(help="case index within the seed's campaign (needs --seed)")] = 0,  # noqa: E501
    gamma0: Annotated[str | None, typer.Option(help="entry flight-path angle (deg), or 'auto' (trim against the truth atmosphere); default: the mission's")] = None,  # noqa: E501
    noise: Annotated[bool, typer.Option("--noise", help="paper Table 4 measurement noise")] = False,  # noqa: E501
    rotation: Annotated[bool, typer.Option("--rotation", help="rotation-aware FNPEG predictor")] = False,  # noqa: E501
    lateral: Annotated[Lateral | None, typer.Option(help="guidance lateral channel (default: the --config file's, else deadband, the paper's)")] = None,  # noqa: E501
    model: Annotated[Path | None, typer.Option(help="LSTM checkpoint (--estimator lstm only)")] = None,  # noqa: E501
    deploy_box: Annotated[str | None, typer.Option(help="end-condition box, e.g. mach=1.1..2.2,q_pa=250..850 (keys mach, q_pa (Pa), altitude_km (km), speed_mps (m/s)); outside it: exit 3")] = None,  # noqa: E501
    out: Annotated[Path | None, typer.Option(help="write trajectory.nc, config.json, config.toml (the resolved mission file), summary.json, environment.json and figures here")] = None,  # noqa: E501
    json_out: Annotated[bool, typer.Option("--json", help="print the summary as one JSON object on stdout")] = False,  # noqa: E501
    config: Annotated[Path | None, typer.Option(help=CONFIG_HELP)] = None,
) -> None:
    """Fly one guided entry of the reference mission (or the --config file's) and print
    its summary.

    Signs: range_to_go_km > 0 is an undershoot (short of the target), crossrange_km > 0 is
    right of the entry-to-target great circle. Units are in the key names.

    Exit codes: 0 the flight reached its end condition (status landed: the target energy,
    and inside --deploy-box when given); 3 it did not (crashed, skip_out, timeout,
    guidance_failure, numerical_failure, or outside the box: the summary is printed, a
    warning goes to stderr); 2 bad input; 130 interrupted.
    """
    from dataclasses import replace

    from rhoguide.api import fly as api_fly
    from rhoguide.guidance.fnpeg import GuidanceConfig

    file = load_mission_file(config)
    atmosphere = atmosphere or (file.atmosphere if file is not None else "mars")
    check_atmosphere(atmosphere)
    if case < 0:
        raise ConfigError(f"--case = {case}: must be >= 0")
    if seed is not None and seed < 0:
        raise ConfigError(f"--seed = {seed}: must be >= 0")
    if model is not None and estimator != "lstm":
        raise ConfigError(f"--model applies to --estimator lstm only (got --estimator "
                          f"{estimator})")
    if atmosphere == "exponential" and (seed is not None or case != 0):
        raise ConfigError("--seed and --case do not apply to --atmosphere exponential")
    if atmosphere == "mars" and seed is None and case != 0:
        raise ConfigError(f"--case = {case} needs --seed (without it --atmosphere mars is the "
                          "nominal atmosphere)")
    g = parse_gamma0(gamma0)
    changes: dict[str, object] = {"rotation": True} if rotation else {}
    if lateral is not None:
        changes["lateral"] = parse_lateral(lateral)
    guidance = replace(file.guidance if file is not None else GuidanceConfig(), **changes)
    flight = api_fly(estimator=estimator, atmosphere=atmosphere, seed=seed, case=case,
                     gamma0_deg=None if g is None else ("auto" if g == "auto"
                                                         else float(str(gamma0))),
                     noise=noise, model=model, guidance=guidance, deploy_box=deploy_box,
                     config=file)
    summary = flight.summary()
    if out is not None:
        summary["figures"] = [str(p) for p in flight.save(out)]
    if json_out:
        emit_json(summary)
    else:
        from rich.console import Console
        from rich.markup import escape
        from rich.table import Table

        table = Table(title=escape(f"rhoguide fly: {flight.estimator} through "
                                   f"{summary['atmosphere']}"))
        table.add_column("quantity (unit in the name)")
        table.add_column("value", justify="right")
        for k, v in summary.items():
            if k == "figures":
                continue
            table.add_row(escape(k), escape(f"{v:.3f}" if isinstance(v, float) else str(v)))
        Console().print(table)
        if out is not None:
            typer.echo(f"wrote {out}/trajectory.nc, config.json, config.toml, summary.json, "
                       "environment.json and figures")
    if not flight.reached_end_condition:
        why = (f"status {flight.status}" if flight.status != "landed" else
               "landed outside --deploy-box")
        typer.echo(f"warning: the flight did not reach its end condition ({why})", err=True)
        raise typer.Exit(NOT_LANDED_EXIT)


@app.command()
@friendly_errors
def trim(
    dispersions: Annotated[str | None, typer.Option(help="nominal atmosphere of: paper | clear | gram:PATH | uniform:... (default: the --config file's [atmosphere] dispersions, else paper)")] = None,  # noqa: E501
    target_sigma0: Annotated[float, typer.Option(help="first sigma0 to aim for (deg)")] = 90.0,
    bracket: Annotated[str, typer.Option(help="entry flight-path angles to search, LO..HI (deg, both in [-60, 0]); widen it for a mission far from the paper's")] = "-18..-13",  # noqa: E501
    config: Annotated[Path | None, typer.Option(help=CONFIG_HELP + "; the trimmed angle is written into it as [mission] entry_flight_path_angle_deg unless --no-write")] = None,  # noqa: E501
    write: Annotated[bool, typer.Option(help="with --config: write the trimmed angle into the file (only that line changes)")] = True,  # noqa: E501
    json_out: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
) -> None:
    """Find the entry flight-path angle whose first guidance sigma0 is ``--target-sigma0``
    against the nominal atmosphere, with perfect density knowledge (docs/design.md s.2), for
    the reference mission or the --config file's mission, vehicle and guidance."""
    from rhoguide.api import nominal_atmosphere
    from rhoguide.errors import check_range
    from rhoguide.trim import trim_gamma0

    check_range("--target-sigma0", target_sigma0, 0.0, 180.0, "deg")
    lo_hi = _parse_bracket(bracket)
    file = load_mission_file(config)
    dispersions = dispersions or (file.dispersions if file is not None else "paper")
    mission = file.mission if file is not None else None
    truth = nominal_atmosphere(dispersions, mission)

    def report(g: float, s: float, m: float) -> None:
        if not json_out:
            typer.echo(f"  gamma0 {g / DEG:9.4f} deg -> first sigma0 {s / DEG:7.2f} deg, "
                       f"miss {m / 1e3:7.3f} km")

    res = trim_gamma0(truth, mission, file.vehicle if file is not None else None,
                      file.guidance if file is not None else None,
                      target_sigma0=target_sigma0 * DEG, report=report,
                      bracket=(lo_hi[0] * DEG, lo_hi[1] * DEG))
    out = {"gamma0_deg": res.gamma0 / DEG, "first_sigma0_deg": res.first_sigma0 / DEG,
           "miss_km": res.miss / 1e3, "dispersions": dispersions,
           "trials": [{"gamma0_deg": g / DEG, "sigma0_deg": s / DEG, "miss_km": m / 1e3}
                      for g, s, m in res.history]}
    if config is not None and write:
        from rhoguide.missionfile import write_gamma0

        write_gamma0(config, res.gamma0)
        out["written_to"] = str(config)
    if json_out:
        emit_json(out)
    else:
        typer.echo(f"trimmed gamma0 = {res.gamma0 / DEG:.4f} deg (first sigma0 "
                   f"{res.first_sigma0 / DEG:.2f} deg, nominal miss {res.miss / 1e3:.3f} km)")
        if "written_to" in out:
            typer.echo(f"wrote [mission] entry_flight_path_angle_deg = "
                       f"{res.gamma0 / DEG:.4f} to {config}")


def _parse_bracket(text: str) -> tuple[float, float]:
    """``--bracket LO..HI`` [deg] -> (LO, HI), both in [-60, 0] deg and LO < HI."""
    from rhoguide.errors import check_range

    lo, sep, hi = text.partition("..")
    try:
        if not sep:
            raise ValueError
        a, b = float(lo), float(hi)
    except ValueError:
        raise ConfigError(f"--bracket = {text!r}: give LO..HI in deg, e.g. -18..-13") from None
    check_range("--bracket low", a, -60.0, 0.0, "deg")
    check_range("--bracket high", b, -60.0, 0.0, "deg")
    if a >= b:
        raise ConfigError(f"--bracket = {text!r}: LO must be below HI")
    return a, b


@app.command("config")
@friendly_errors
def config_cmd() -> None:
    """Print the default mission file (the paper's mission, vehicle, guidance and
    dispersions) as commented TOML on stdout, to start a mission from:
    `rhoguide config > m.toml`, edit, then `--config m.toml` on fly, campaign, trim,
    curriculum and reproduce."""
    from rhoguide.missionfile import default_toml

    typer.echo(default_toml(), nl=False)
