"""``rhoguide export``: hand a trained LSTM over as a NumPy archive (no torch) or ONNX."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from rhoguide.cli import app
from rhoguide.cli._common import emit_json, friendly_errors


class ExportFormat(StrEnum):
    """``--format``: what ``rhoguide export`` writes."""

    npz = "npz"
    onnx = "onnx"


@app.command("export")
@friendly_errors
def export_cmd(
    model: Annotated[Path, typer.Option("--model", help=(
        "trained LSTM checkpoint (.pt; for --format onnx also an .npz export)"))],
    fmt: Annotated[ExportFormat, typer.Option("--format", help=(
        "npz: NumPy archive that `fly --estimator lstm --model FILE` flies without torch; "
        "onnx: the network with its LSTM state as inputs and outputs (needs rhoguide[onnx])"))],
    out: Annotated[Path | None, typer.Option("--out", help=(
        "file to write (default: --model with the format's suffix)"))] = None,
    json_out: Annotated[bool, typer.Option("--json", help=(
        "print {out, format, bytes, sha256} as one JSON object"))] = False,
) -> None:
    """Export a trained density LSTM: weights, normaliser, input spec, baseline mode, spread
    head, calibrated bands and the model's metadata, written atomically."""
    from rhoguide.errors import ConfigError
    from rhoguide.learning.export import export_npz, sha256_file

    if not model.exists():
        raise FileNotFoundError(f"--model {model}: no such file")
    if model.is_dir():
        raise ConfigError(f"--model = {str(model)!r} is a folder, not a checkpoint (e.g. "
                          f"{model}/best.pt)")
    target = out if out is not None else model.with_suffix(f".{fmt.value}")
    if target.resolve() == model.resolve():
        raise ConfigError(f"--out = {str(target)!r} would overwrite --model; give another "
                          "--out")
    if fmt is ExportFormat.npz:
        if target.suffix.lower() != ".npz":
            raise ConfigError(f"--out = {str(target)!r}: an npz export needs the suffix .npz "
                              "(the lstm estimator tells the formats apart by it)")
        written = export_npz(model, target)
    else:
        from rhoguide.learning.onnx_export import export_onnx

        written = export_onnx(model, target)
    info = {"out": str(written), "format": fmt.value, "bytes": written.stat().st_size,
            "sha256": sha256_file(written)}
    if json_out:
        emit_json(info)
    else:
        typer.echo(f"wrote {written} ({info['bytes'] / 1024:.0f} KiB, {fmt.value})")
