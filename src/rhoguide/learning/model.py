"""The density LSTM (paper s. II, Fig. 3) with its z-score normaliser, and checkpoints."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

import rhoguide
from rhoguide._io import atomic_path
from rhoguide.learning.dataset import TARGET_ALTITUDES_M
from rhoguide.learning.measured import (
    BASELINES,
    REFERENCE_COUNT,
    baseline_sequence,
    fit_reference,
)
from rhoguide.learning.spec import INPUTS, ModelConfig, model_inputs
from rhoguide.sensors import N_FEATURES

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "INPUTS", "DensityLSTM", "ModelConfig",
           "load_checkpoint", "model_inputs", "normalisation_stats", "save_checkpoint"]

CHECKPOINT_FORMAT = "rhoguide-density-lstm"
CHECKPOINT_VERSION = 1


def normalisation_stats(
    features: np.ndarray, lengths: np.ndarray, targets: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """z-score statistics of the paper's eqs. 23-26 (float64).

    Features: mean and std per component over the valid time steps, each trajectory weighted
    equally (the inner 1/N(k) average, then the 1/K average). Targets (K, M): mean and std over
    samples; per-step targets (K, T, M) (the corrections of a baseline model): mean and std over
    the valid steps. A zero std (a constant component) is replaced by 1.
    """
    x = np.asarray(features, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.int64)
    valid = np.arange(x.shape[1])[None, :] < lengths[:, None]
    w = valid / lengths[:, None]  # (K, T): 1/N(k) on valid steps
    xz = np.where(valid[:, :, None], x, 0.0)
    k = x.shape[0]
    mean = np.einsum("kt,ktj->j", w, xz) / k
    dev2 = np.where(valid[:, :, None], (xz - mean) ** 2, 0.0)
    std = np.sqrt(np.einsum("kt,ktj->j", w, dev2) / k)
    y = np.asarray(targets, dtype=np.float64)
    if y.ndim == 3:
        y = y[valid]
    t_mean = y.mean(axis=0)
    t_std = y.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    t_std = np.where(t_std > 0, t_std, 1.0)
    return mean, std, t_mean, t_std


class DensityLSTM(nn.Module):
    """Stacked single-layer LSTMs, each followed by dropout, then a linear head (paper Fig. 3).

    Sequence to sequence: ``forward`` returns a prediction at every step from the measurements
    up to that step (the network is causal). The z-score normaliser lives in float64 buffers
    (``feature_mean/std``, ``target_mean/std``) so a checkpoint is self-contained.

    ``baseline="measured"``: the head's denormalised output is a correction added to the
    measured-density baseline (``rhoguide.learning.measured.MeasuredBaseline``, eta at every
    step); ``target_mean/std`` then normalise the per-step corrections, and the fitted
    reference trend (buffer ``reference``) travels in the checkpoint too.
    """

    def __init__(
        self,
        n_features: int = N_FEATURES,
        hidden: int = 256,
        layers: int = 2,
        dropout: float = 0.2,
        n_outputs: int = 39,
        inputs: str = "measured",
        baseline: str = "none",
        spread: bool = False,
    ) -> None:
        super().__init__()
        if inputs not in INPUTS:
            raise ValueError(f"inputs must be one of {INPUTS}, got {inputs!r}")
        if baseline not in BASELINES:
            raise ValueError(f"baseline must be one of {BASELINES}, got {baseline!r}")
        if baseline == "measured" and n_outputs != TARGET_ALTITUDES_M.size:
            raise ValueError(
                f"baseline='measured' needs the {TARGET_ALTITUDES_M.size} target altitudes, "
                f"got n_outputs={n_outputs}")
        self.config = ModelConfig(n_features, hidden, layers, dropout, n_outputs, inputs,
                                  baseline, bool(spread))
        n_in = self.config.n_inputs
        sizes = [n_in] + [hidden] * layers
        self.lstms = nn.ModuleList(
            nn.LSTM(sizes[i], hidden, num_layers=1, batch_first=True) for i in range(layers)
        )
        self.drops = nn.ModuleList(nn.Dropout(dropout) for _ in range(layers))
        self.head = nn.Linear(hidden, n_outputs)
        f64 = torch.float64
        self.register_buffer("feature_mean", torch.zeros(n_in, dtype=f64))
        self.register_buffer("feature_std", torch.ones(n_in, dtype=f64))
        if self.config.needs_reference:
            self.register_buffer("reference", torch.zeros(REFERENCE_COUNT, dtype=f64))
        self.register_buffer("target_mean", torch.zeros(n_outputs, dtype=f64))
        self.register_buffer("target_std", torch.ones(n_outputs, dtype=f64))
        self.spread_head: nn.Linear | None = None
        if spread:
            self.add_spread_head()

    def add_spread_head(self) -> None:
        """Give the model a spread head (zero weights: sigma = 1 in ln rho until fitted) and
        its band multipliers ``spread_q68``/``spread_q95`` (the half-widths of the 68 % and
        95 % bands in units of sigma; Gaussian values until calibrated)."""
        from rhoguide.learning.uncertainty import SPREAD_EXTRA

        m = self.config.n_outputs
        dev = self.target_mean.device
        self.spread_head = nn.Linear(self.config.hidden + len(SPREAD_EXTRA), m).to(dev)
        with torch.no_grad():
            self.spread_head.weight.zero_()
            self.spread_head.bias.zero_()
        self.register_buffer("spread_q68", torch.full((m,), 1.0, dtype=torch.float64,
                                                      device=dev))
        self.register_buffer("spread_q95", torch.full((m,), 1.959964, dtype=torch.float64,
                                                      device=dev))
        if not self.config.spread:
            c = self.config
            self.config = ModelConfig(c.n_features, c.hidden, c.layers, c.dropout, c.n_outputs,
                                      c.inputs, c.baseline, True)

    # -- normaliser ---------------------------------------------------------------------------
    def set_normalisation(
        self,
        feature_mean: np.ndarray,
        feature_std: np.ndarray,
        target_mean: np.ndarray,
        target_std: np.ndarray,
    ) -> None:
        for name, v in (
            ("feature_mean", feature_mean),
            ("feature_std", feature_std),
            ("target_mean", target_mean),
            ("target_std", target_std),
        ):
            buf = getattr(self, name)
            buf.copy_(torch.as_tensor(np.asarray(v, dtype=np.float64)).to(buf.device))

    def fit_normalisation(
        self, features: np.ndarray, lengths: np.ndarray, targets: np.ndarray
    ) -> None:
        """Compute and store the normaliser (and the reference trend) from a training split:
        raw features (K, T, F), lengths (K,), target eta (K, M)."""
        if self.config.needs_reference:
            self.reference.copy_(torch.as_tensor(fit_reference(features, lengths)))
        inputs = self.inputs_numpy(features)
        self.set_normalisation(*normalisation_stats(
            inputs, lengths, self.raw_targets(features, targets)))

    def _reference_numpy(self) -> np.ndarray | None:
        return self.reference.cpu().numpy() if self.config.needs_reference else None

    def inputs_numpy(self, x_raw: np.ndarray) -> np.ndarray:
        """Raw features (..., n_features) -> the network's raw inputs (..., n_inputs)."""
        return model_inputs(x_raw, self.config.inputs, self._reference_numpy())

    def baseline_eta(self, x_raw: np.ndarray) -> np.ndarray | None:
        """The baseline eta (B, T, M) after every step of raw sequences (B, T, F), or None
        for ``baseline="none"``."""
        if self.config.baseline == "none":
            return None
        ref = self._reference_numpy()
        assert ref is not None
        return baseline_sequence(np.asarray(x_raw, dtype=np.float64), ref)

    def raw_targets(self, x_raw: np.ndarray, eta: np.ndarray) -> np.ndarray:
        """What the network's denormalised output approximates: the profile eta (K, M) itself,
        or for a baseline model the correction eta - baseline at every step (K, T, M)."""
        base = self.baseline_eta(x_raw)
        eta = np.asarray(eta, dtype=np.float64)
        return eta if base is None else eta[:, None, :] - base

    def training_targets(self, x_raw: np.ndarray, eta: np.ndarray) -> torch.Tensor:
        """Normalised float32 training targets: (K, M), or (K, T, M) for a baseline model."""
        return self.normalise_targets(self.raw_targets(x_raw, eta))

    def normalise_features(self, x_raw: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Raw features (..., n_features) -> normalised float32 inputs (computed in float64;
        NaN -> 0), derived inputs appended first (``ModelConfig.inputs``)."""
        if self.config.inputs != "measured":
            if isinstance(x_raw, torch.Tensor):
                x_raw = x_raw.detach().cpu().numpy()
            x_raw = self.inputs_numpy(x_raw)
        x = torch.as_tensor(x_raw, device=self.feature_mean.device).to(torch.float64)
        xn = (x - self.feature_mean) / self.feature_std
        return torch.nan_to_num(xn, nan=0.0).to(torch.float32)

    def normalise_targets(self, eta: torch.Tensor | np.ndarray) -> torch.Tensor:
        y = torch.as_tensor(eta, device=self.target_mean.device).to(torch.float64)
        return ((y - self.target_mean) / self.target_std).to(torch.float32)

    def denormalise_targets(self, y: torch.Tensor) -> torch.Tensor:
        """Normalised outputs -> eta (float64); for a baseline model, the correction."""
        return y.to(torch.float64) * self.target_std + self.target_mean

    # -- forward --------------------------------------------------------------------------------
    def hidden_states(self, xn: torch.Tensor) -> torch.Tensor:
        """Normalised features (B, T, n_features) -> the last layer's output (B, T, hidden)."""
        h = xn
        for lstm, drop in zip(self.lstms, self.drops, strict=True):
            h, _ = lstm(h)
            h = drop(h)
        return h

    def normalised_forward(self, xn: torch.Tensor) -> torch.Tensor:
        """Normalised features (B, T, n_features) float32 -> normalised eta (B, T, n_outputs)."""
        return self.head(self.hidden_states(xn))

    def forward(
        self, x_raw: torch.Tensor | np.ndarray, lengths: torch.Tensor | np.ndarray | None = None
    ) -> torch.Tensor:
        """Raw features (B, T, n_features) -> eta (B, T, n_outputs), float64, every step.

        NaN padding is harmless (replaced by 0 after normalisation; the network is causal, so
        outputs at valid steps never see it). With ``lengths``, outputs at padded steps are NaN.
        """
        y = self.denormalise_targets(self.normalised_forward(self.normalise_features(x_raw)))
        if self.config.baseline != "none":
            if isinstance(x_raw, torch.Tensor):
                x_raw = x_raw.detach().cpu().numpy()
            base = self.baseline_eta(np.asarray(x_raw))
            y = y + torch.as_tensor(base, dtype=torch.float64, device=y.device)
        if lengths is not None:
            lengths_t = torch.as_tensor(lengths, device=y.device)
            pad = torch.arange(y.shape[1], device=y.device)[None, :] >= lengths_t[:, None]
            y = y.masked_fill(pad[:, :, None], float("nan"))
        return y

    def predict(
        self, x_raw: torch.Tensor | np.ndarray, lengths: torch.Tensor | np.ndarray | None = None
    ) -> np.ndarray:
        """``forward`` without autograd, as a float64 NumPy array (B, T, n_outputs)."""
        with torch.inference_mode():
            return self.forward(x_raw, lengths).cpu().numpy()

    def spread_reference(self) -> np.ndarray | None:
        """The reference trend the spread head's deviation features use (None without one)."""
        return self._reference_numpy()

    def spread_features(self, x_raw: torch.Tensor | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(eta, phi) at every step of raw sequences (B, T, n_features), float64 NumPy: the
        profile and the spread head's inputs (B, T, hidden + 4), the last layer's output and
        the ``SPREAD_EXTRA`` features. Needs no spread head (it is what one is fitted on)."""
        from rhoguide.learning.uncertainty import spread_extra_sequence

        xr_ = np.asarray(x_raw.detach().cpu().numpy() if isinstance(x_raw, torch.Tensor)
                         else x_raw, dtype=np.float64)
        with torch.inference_mode():
            hid = self.hidden_states(self.normalise_features(xr_))
            y = self.denormalise_targets(self.head(hid))
            if self.config.baseline != "none":
                y = y + torch.as_tensor(self.baseline_eta(xr_), dtype=torch.float64,
                                        device=y.device)
            eta, hid_np = y.cpu().numpy(), hid.double().cpu().numpy()
        phi = np.concatenate([hid_np, spread_extra_sequence(xr_, self.spread_reference())],
                             axis=-1)
        return eta, phi

    def predict_with_spread(
        self, x_raw: torch.Tensor | np.ndarray, lengths: torch.Tensor | np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(eta, ln sigma, phi) at every step, float64 NumPy arrays (B, T, n_outputs) and
        (B, T, hidden + 4): sigma is the spread head's 1-sigma of the ln-density error, phi its
        inputs (raises for a model without a spread head); NaN at padded steps with
        ``lengths``."""
        from rhoguide.learning.uncertainty import log_sigma

        if self.spread_head is None:
            raise ValueError("this model has no spread head (fit one with "
                             "rhoguide.learning.uncertainty.fit_spread)")
        eta, phi = self.spread_features(x_raw)
        ls = log_sigma(self, phi)
        if lengths is not None:
            pad = np.arange(eta.shape[1])[None, :] >= np.asarray(lengths)[:, None]
            eta[pad], ls[pad], phi[pad] = np.nan, np.nan, np.nan
        return eta, ls, phi


# -- checkpoints --------------------------------------------------------------------------------
def _atomic_torch_save(obj: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def save_checkpoint(
    path: str | os.PathLike[str],
    model: DensityLSTM,
    config: dict[str, Any] | None = None,
    optimizer_state: dict[str, Any] | None = None,
    epoch: int = 0,
    history: dict[str, list[float]] | None = None,
    **extra: Any,
) -> Path:
    """Write a self-contained checkpoint atomically.

    Holds the weights and normaliser buffers (``state_dict``), the model config, the training
    config ``config``, the loss ``history``, ``epoch``, optionally the optimizer state and any
    ``extra`` entries (scheduler and RNG states for resuming, the data split), and the rhoguide
    and torch versions.
    """
    path = Path(path)
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    obj = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "model_config": asdict(model.config),
        "state_dict": state,
        "training_config": dict(config or {}),
        "history": dict(history or {}),
        "epoch": int(epoch),
        "optimizer_state": optimizer_state,
        "rhoguide_version": rhoguide.__version__,
        "torch_version": str(torch.__version__),
        **extra,
    }
    _atomic_torch_save(obj, path)
    return path


def load_checkpoint(
    path: str | os.PathLike[str], map_location: str | torch.device = "cpu"
) -> tuple[DensityLSTM, dict[str, Any]]:
    """Read a checkpoint -> (model in eval mode, meta). ``meta`` is everything but the weights.

    An ``.npz`` export (``rhoguide.learning.export``) is read too, as the same network (its
    meta lacks the optimizer state)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"LSTM checkpoint not found: {path}")
    from rhoguide.errors import ConfigError
    from rhoguide.learning.export import is_npz, load_npz

    if is_npz(path) and path.is_file():
        arrays = load_npz(path)
        model = arrays.to_torch().to(map_location)
        return model, {"model_config": asdict(arrays.config), **arrays.meta}

    if path.is_dir():
        raise ConfigError(f"{path} is a folder, not an LSTM checkpoint (e.g. {path}/best.pt)")
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # pickle, zip and EOF errors of a file that is not a checkpoint
        raise ConfigError(f"{path} cannot be read as a torch checkpoint ({type(exc).__name__}: "
                          f"{str(exc).splitlines()[0][:160] if str(exc) else ''}); truncated "
                          "or not a checkpoint") from None
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(f"{path} is not a rhoguide density-LSTM checkpoint (a torch file of "
                          "something else)")
    try:
        model = DensityLSTM(**obj["model_config"])
        model.load_state_dict(obj["state_dict"])
    except (KeyError, TypeError, RuntimeError) as exc:
        raise ConfigError(f"{path}: a damaged rhoguide checkpoint ({type(exc).__name__}: "
                          f"{str(exc)[:160]})") from None
    model.to(map_location)
    model.eval()
    meta = {k: v for k, v in obj.items() if k != "state_dict"}
    return model, meta
