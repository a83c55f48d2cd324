"""ONNX export of a trained density LSTM: the network, with its recurrent state as explicit
inputs and outputs, for runtimes other than Python.

The graph (opset :data:`OPSET`, torch's TorchScript exporter, ``dynamo=False``: it needs the
``onnx`` package but not ``onnxscript``; the ``[onnx]`` extra) maps

    x   (N, T, n_inputs) float64   the network's raw inputs: the 10 measurements
                                   (``rhoguide.sensors.FEATURES``), then for
                                   ``inputs="deviation"`` the measured log-density deviation
    h0, c0 (layers, N, hidden) float32   the LSTM state (zeros at the start of a flight)
    [extra (N, T, 4) float64]      the spread head's extra inputs (``SPREAD_EXTRA``), only for
                                   a model with a spread head

to

    y   (N, T, n_outputs) float64  the profile eta (``baseline="none"``) or the correction to
                                   add to the measured-density baseline (``baseline="measured"``)
    hn, cn (layers, N, hidden) float32   the state after the last step
    [log_sigma (N, T, n_outputs) float64]   the spread head's ln sigma, clipped

N and T are dynamic: one step is T = 1 with the state carried between calls, a whole sequence
is one call from zero state. The z-score normaliser (NaN inputs -> 0) and the denormaliser are
inside the graph; what stays outside is what ``NumpyLSTMStepper`` computes in NumPy around the
network (the deviation input, the measured baseline, the spread extras), all from the reference
trend and config that the file's metadata (``metadata_props``, key ``rhoguide``: the same JSON
document as an npz export, plus ``reference``, ``spread_q68``/``spread_q95``) carries.
"""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from rhoguide._io import atomic_path, dumps_strict
from rhoguide.errors import ConfigError
from rhoguide.learning.export import ModelArrays, sha256_file
from rhoguide.learning.uncertainty import LOG_SIGMA_MAX, LOG_SIGMA_MIN

#: ONNX opset of the export (LSTM, IsNaN, Where and double arithmetic are all in opset 17).
OPSET = 17


def _graph_module(model: Any) -> Any:
    """A torch module of ``model``'s network with explicit state (see the module docstring)."""
    import torch
    from torch import nn

    class Graph(nn.Module):
        def __init__(self, m: Any) -> None:
            super().__init__()
            self.lstms = m.lstms
            self.head = m.head
            for name in ("feature_mean", "feature_std", "target_mean", "target_std"):
                self.register_buffer(name, getattr(m, name).detach().clone())
            self.spread = m.spread_head is not None
            if self.spread:
                self.register_buffer("w_sig", m.spread_head.weight.detach().double().clone())
                self.register_buffer("b_sig", m.spread_head.bias.detach().double().clone())

        def forward(self, x: torch.Tensor, h0: torch.Tensor, c0: torch.Tensor,
                    extra: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
            xn = (x - self.feature_mean) / self.feature_std
            inp = torch.where(torch.isnan(xn), torch.zeros_like(xn), xn).to(torch.float32)
            hs, cs = [], []
            for i, lstm in enumerate(self.lstms):
                inp, (h, c) = lstm(inp, (h0[i : i + 1], c0[i : i + 1]))
                hs.append(h)
                cs.append(c)
            y = self.head(inp).to(torch.float64) * self.target_std + self.target_mean
            out = (y, torch.cat(hs, 0), torch.cat(cs, 0))
            if self.spread and extra is not None:
                phi = torch.cat([inp.to(torch.float64), extra], dim=-1)
                ls = torch.clamp(phi @ self.w_sig.T + self.b_sig, LOG_SIGMA_MIN, LOG_SIGMA_MAX)
                out = (*out, ls)
            return out

    return Graph(model).eval()


def export_onnx(checkpoint: str | os.PathLike[str], out: str | os.PathLike[str],
                opset: int = OPSET) -> Path:
    """Export the model of a torch checkpoint (``.pt``) or npz export to an ONNX file ``out``,
    written atomically; raises ``ConfigError`` when the ``onnx`` package is missing."""
    try:
        import onnx
    except ImportError:
        raise ConfigError("--format onnx needs the onnx package: pip install "
                          "'rhoguide[onnx]'") from None
    import torch

    from rhoguide.learning.export import load_model_arrays

    src = Path(checkpoint)
    arrays = load_model_arrays(src)
    model = arrays.to_torch()
    graph = _graph_module(model)
    cfg = arrays.config
    n = 2  # any batch size; dynamic below
    x = torch.zeros((n, 3, cfg.n_inputs), dtype=torch.float64)
    h0 = torch.zeros((cfg.layers, n, cfg.hidden), dtype=torch.float32)
    args: tuple[Any, ...] = (x, h0, h0.clone())
    names_in, names_out = ["x", "h0", "c0"], ["y", "hn", "cn"]
    axes: dict[str, dict[int, str]] = {"x": {0: "n", 1: "t"}, "y": {0: "n", 1: "t"},
                                       "h0": {1: "n"}, "c0": {1: "n"}, "hn": {1: "n"},
                                       "cn": {1: "n"}}
    if cfg.spread:
        args = (*args, torch.zeros((n, 3, 4), dtype=torch.float64))
        names_in.append("extra")
        names_out.append("log_sigma")
        axes.update({"extra": {0: "n", 1: "t"}, "log_sigma": {0: "n", 1: "t"}})
    final = Path(out)
    import warnings

    with atomic_path(final) as tmp:
        with warnings.catch_warnings():  # the exporter's notices about its own deprecation
            warnings.simplefilter("ignore")
            torch.onnx.export(graph, args, str(tmp), dynamo=False, opset_version=opset,
                              input_names=names_in, output_names=names_out,
                              dynamic_axes=axes)
        proto = onnx.load(str(tmp))
        onnx.checker.check_model(proto)
        entry = proto.metadata_props.add()
        entry.key = "rhoguide"
        entry.value = dumps_strict(_metadata(arrays, src))
        onnx.save(proto, str(tmp))
    return final


def _metadata(arrays: ModelArrays, src: Path) -> dict[str, Any]:
    """The JSON document stored in the ONNX file: config, what the graph leaves outside."""
    from rhoguide.learning.export import NPZ_FORMAT, _json_meta

    st = arrays.state
    meta, _ = _json_meta(arrays.meta)
    doc: dict[str, Any] = {"format": NPZ_FORMAT.replace("-npz", "-onnx"), "format_version": 1,
                           "model_config": asdict(arrays.config), "meta": meta,
                           "source": {"file": src.name, "sha256": sha256_file(src)}}
    ref = arrays.reference
    doc["reference"] = None if ref is None else np.asarray(ref).tolist()
    if arrays.config.spread:
        doc["spread_q68"] = np.asarray(st["spread_q68"]).tolist()
        doc["spread_q95"] = np.asarray(st["spread_q95"]).tolist()
    return doc
