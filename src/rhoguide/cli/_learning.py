"""``rhoguide dataset``, ``rhoguide train`` and ``rhoguide evaluate-density``.

torch and xarray are imported inside the commands so that ``rhoguide --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rhoguide.cli import app
from rhoguide.cli._common import DeviceChoice, PresetChoice, emit_json, friendly_errors
from rhoguide.errors import ConfigError


def _open_data(path: Path, what: str = "--dataset"):
    """Open a training data set for a command, or raise ConfigError saying what it is not."""
    from rhoguide.learning.dataset import open_dataset

    if not path.exists():
        raise FileNotFoundError(f"{what} {path}: no such file")
    if path.is_dir():
        raise ConfigError(f"{what} {path} is a folder, not a data set file (e.g. "
                          f"{path}/dataset.nc from `rhoguide dataset`)")
    try:
        ds = open_dataset(path)
    except Exception as exc:  # netCDF/HDF5 errors of a file that is not a data set
        raise ConfigError(f"{what} {path} cannot be read as a netCDF data set "
                          f"({type(exc).__name__}: {str(exc)[:160]})") from None
    missing = [v for v in ("features", "eta", "length") if v not in ds]
    if missing and "miss_m" in ds:
        raise ConfigError(f"{what} {path} is a campaign's per-case results, not a training data "
                          "set: build one with `rhoguide dataset --from-campaign DIR` from a "
                          "campaign run with --save-dataset")
    if missing:
        raise ConfigError(f"{what} {path} is not a rhoguide training data set (no "
                          f"{', '.join(missing)})")
    return ds


@app.command("dataset")
@friendly_errors
def dataset_cmd(
    from_campaign: Annotated[Path, typer.Option("--from-campaign", help=(
        "campaign output folder holding cases.nc (run with --save-dataset)"))],
    noise: Annotated[bool, typer.Option("--noise", help=(
        "add the paper's Table 4 measurement noise to the features"))] = False,
    seed: Annotated[int, typer.Option("--seed", help="noise seed")] = 0,
    out: Annotated[Path | None, typer.Option("--out", help=(
        "output file (default DIR/dataset.nc, or DIR/dataset_noise.nc with --noise)"))] = None,
) -> None:
    """Build an LSTM training data set (eta targets on 4..80 km) from campaign results."""
    from rhoguide.learning.dataset import build_dataset, open_dataset, save_dataset

    cases_path = from_campaign / "cases.nc"
    if not cases_path.exists():
        raise FileNotFoundError(f"{cases_path} (the campaign's merged per-case file)")
    try:
        cases = open_dataset(cases_path)
    except Exception as exc:  # netCDF/HDF5 errors of a damaged file
        raise ConfigError(f"{cases_path} cannot be read as a netCDF file "
                          f"({type(exc).__name__}: {str(exc)[:160]})") from None
    try:
        ds = build_dataset(cases, noise=noise, seed=seed)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    out = out or from_campaign / ("dataset_noise.nc" if noise else "dataset.nc")
    save_dataset(ds, out)
    typer.echo(f"wrote {out}: {ds.sizes['case']} cases, {ds.sizes['step']} steps max, "
               f"noise={'on' if noise else 'off'}")


@app.command("train")
@friendly_errors
def train_cmd(
    dataset: Annotated[Path, typer.Option("--dataset", help="data set from `rhoguide dataset`")],
    preset: Annotated[PresetChoice, typer.Option("--preset", help="training preset")] = PresetChoice.quick,  # noqa: E501
    epochs: Annotated[int | None, typer.Option("--epochs", help="override the preset")] = None,
    patience: Annotated[int | None, typer.Option("--patience", help="stop once this many epochs in a row have not lowered the best validation loss (default: the preset's; the training presets run every epoch)")] = None,  # noqa: E501
    threads: Annotated[int | None, typer.Option("--threads", help="torch CPU threads (capped at the CPUs available; default: the preset's)")] = None,  # noqa: E501
    device: Annotated[DeviceChoice, typer.Option("--device", help="where the LSTM trains")] = DeviceChoice.auto,  # noqa: E501
    out: Annotated[Path, typer.Option("--out", help="output folder")] = Path("runs/lstm"),
    resume: Annotated[bool, typer.Option("--resume", help=(
        "continue from OUT/last.pt (refused when it was written with other options or data); "
        "without it a folder holding a run is refused, never overwritten"))] = False,
    seed: Annotated[int | None, typer.Option("--seed", help="override the preset seed")] = None,
    n_train: Annotated[int | None, typer.Option("--n-train", help="override")] = None,
    n_val: Annotated[int | None, typer.Option("--n-val", help="override")] = None,
    inputs: Annotated[str | None, typer.Option("--inputs", help=(
        "measured (the paper's 10) | deviation (plus the measured log density less its "
        "altitude trend); default: the preset's"))] = None,
    loss_weighting: Annotated[str | None, typer.Option("--loss-weighting", help=(
        "uniform (the paper's) | information (1/(v + 0.05), v the truth's conditional "
        "variance given the altitudes measured); default: the preset's"))] = None,
    baseline: Annotated[str | None, typer.Option("--baseline", help=(
        "none (the paper: the network outputs the profile) | measured (it corrects the "
        "interpolated measured density behind the vehicle and its decayed deviation ahead); "
        "default: the preset's"))] = None,
    init_model: Annotated[Path | None, typer.Option("--init-model", help=(
        "warm start from this checkpoint (weights, normaliser and architecture), e.g. to "
        "fine-tune the shipped model on wider dispersions"))] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
    as_json: Annotated[bool, typer.Option("--json", help="print the result as JSON (no progress bar)")] = False,  # noqa: E501
) -> None:
    """Train the density LSTM; writes OUT/last.pt, OUT/best.pt, OUT/history.json, OUT/loss.png."""
    from rhoguide.learning.losses import LOSS_WEIGHTINGS
    from rhoguide.learning.measured import BASELINES
    from rhoguide.learning.model import INPUTS
    from rhoguide.learning.presets import get_preset
    from rhoguide.learning.train import train

    if inputs is not None and inputs not in INPUTS:
        raise ConfigError(f"--inputs = {inputs!r}: allowed {', '.join(INPUTS)}")
    if baseline is not None and baseline not in BASELINES:
        raise ConfigError(f"--baseline = {baseline!r}: allowed {', '.join(BASELINES)}")
    if loss_weighting is not None and loss_weighting not in LOSS_WEIGHTINGS:
        raise ConfigError(
            f"--loss-weighting = {loss_weighting!r}: allowed {', '.join(LOSS_WEIGHTINGS)}")
    try:
        cfg = get_preset(str(preset), epochs=epochs, device=str(device), seed=seed, n_train=n_train,
                         n_val=n_val, inputs=inputs, loss_weighting=loss_weighting,
                         baseline=baseline, patience=patience, num_threads=threads)
        init = None
        if init_model is not None:
            from rhoguide.learning.model import load_checkpoint

            init, _ = load_checkpoint(init_model)
        # train() writes OUT/environment.json (with the torch threads it ran on)
        result = train(_open_data(dataset), cfg, out, resume=resume,
                       progress=progress and not as_json, init_model=init)
    except (ValueError, RuntimeError) as exc:
        raise ConfigError(str(exc)) from None
    h = result.history
    if as_json:
        emit_json({"out": str(result.out_dir), "epochs": len(h["epoch"]),
                   "final_train_loss": h["train_loss"][-1] if h["epoch"] else None,
                   "final_val_loss": h["val_loss"][-1] if h["epoch"] else None,
                   "best_val_loss": result.best_val_loss, "best_epoch": result.best_epoch,
                   "best_checkpoint": str(result.best_checkpoint),
                   "last_checkpoint": str(result.last_checkpoint)})
        return
    typer.echo(f"done: {len(h['epoch'])} epochs, final train {h['train_loss'][-1]:.4g} "
               f"val {h['val_loss'][-1]:.4g}; best val {result.best_val_loss:.4g} at epoch "
               f"{result.best_epoch} -> {result.best_checkpoint}" if h["epoch"] else "no epochs")


@app.command("evaluate-density")
@friendly_errors
def evaluate_density_cmd(
    model: Annotated[Path, typer.Option("--model", help="checkpoint (best.pt)")],
    dataset: Annotated[Path, typer.Option("--dataset", help="data set file")],
    out: Annotated[Path | None, typer.Option("--out", help="folder for the figure")] = None,
    subset: Annotated[str, typer.Option("--subset", help=(
        "auto (the checkpoint's test split when the data set is the one it was trained on, "
        "else all) | test | all"))] = "auto",
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Mean percent density error per altitude at guidance start and at the last step."""
    import numpy as np

    from rhoguide.learning.evaluate import evaluate_density
    from rhoguide.learning.model import load_checkpoint

    if subset not in ("auto", "test", "all"):
        raise ConfigError(f"--subset = {subset!r}: allowed auto, test, all")
    net, meta = load_checkpoint(model)
    ds = _open_data(dataset)
    sp = meta.get("split") or {}
    same = bool(sp.get("dataset_id")) and sp.get("dataset_id") == ds.attrs.get("dataset_id")
    cases = None
    if subset == "test" or (subset == "auto" and same):
        if not same:
            raise ConfigError("--subset test: the checkpoint was not trained on this data set")
        test_ids = np.asarray(sp.get("test_case_index", []), dtype=np.int64)
        if test_ids.size == 0:
            raise ConfigError("the checkpoint's training split left no test cases")
        cases = np.flatnonzero(np.isin(ds["case_index"].values, test_ids))
    ev = evaluate_density(net, ds, cases=cases, out_dir=out)
    d = ev.to_dict()
    d["subset"] = "test" if cases is not None else "all"
    d["model"] = str(model)
    d["dataset"] = str(dataset)
    if as_json:
        emit_json(d)
        return
    typer.echo(f"{d['n_cases']} cases ({d['subset']}); mean % error |rho_hat/rho - 1|; ideal: "
               "the ideal predictor fed the same 1 Hz samples, knowing dust and wave; bayes: "
               "the best estimate from those samples without knowing them")
    irr = d["irreducible_at_guidance_start_pct"]
    irr_end = d.get("irreducible_at_end_pct")
    bay = d.get("bayes_at_guidance_start_pct")
    typer.echo(f"{'alt km':>7} {'guid.start':>10} {'ideal':>8} {'ratio':>6} {'bayes':>8} "
               f"{'ratio':>6} {'end':>8} {'ideal':>8}")
    for j, h in enumerate(d["altitude_km"]):
        a = d["at_guidance_start_pct"][j]
        ideal = f"{irr[j]:8.3f} {a / irr[j]:6.2f}" if irr is not None else f"{'-':>8} {'-':>6}"
        bayes = f"{bay[j]:8.3f} {a / bay[j]:6.2f}" if bay is not None else f"{'-':>8} {'-':>6}"
        ideal_end = f"{irr_end[j]:8.3f}" if irr_end is not None else f"{'-':>8}"
        typer.echo(f"{h:7.0f} {a:10.3f} {ideal} {bayes} {d['at_end_pct'][j]:8.3f} {ideal_end}")
    if "reconstruction_at_guidance_start_pct" in d:
        def pair(name: str) -> str:
            v = d.get(f"irreducible_{name}_at_guidance_start_pct")
            b = d.get(f"bayes_{name}_at_guidance_start_pct")
            ideal = f" (ideal {v:.2f} %" if v is not None else " ("
            ideal += f", bayes {b:.2f} %)" if b is not None else ")"
            return f"{d[f'{name}_at_guidance_start_pct']:.2f} %{ideal}"

        typer.echo(f"at guidance start (median {d['median_guidance_start_altitude_km']:.1f} km): "
                   f"altitudes flown {pair('reconstruction')}, ahead {pair('prediction')}")
    for key, what in (("max_ratio_to_irreducible_at_guidance_start", "ideal"),
                      ("max_ratio_to_bayes_at_guidance_start", "bayes")):
        if d.get(key) is not None:
            typer.echo(f"largest ratio to the {what} at guidance start: {d[key]:.3f}")
    if ev.figure:
        typer.echo(f"figure: {ev.figure}")
