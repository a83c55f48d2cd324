"""The training loss of the density LSTM (paper s. IV.C): masked sequence MSE in normalised
space, its optional information weighting, and the per-parameter gradient clipping rule."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import xarray as xr

#: Loss weightings of ``TrainConfig.loss_weighting``.
LOSS_WEIGHTINGS: tuple[str, ...] = ("uniform", "information")


#: Floor added to the conditional variance in the "information" weighting: caps an element's
#: weight at 1/0.05 = 20x that of a target with no information (v = 1). 0.05 is about the
#: bridge variance half-way between 1 Hz samples 0.8 km apart (L = 8.1 km), the closest the
#: data's samples come at 60-80 km, so no element weighs more than the data can resolve.
LOSS_WEIGHT_FLOOR: float = 0.05


#: Gradient clipping rules of ``TrainConfig.clip``: "parameter" limits the L2 norm of each
#: parameter tensor's gradient to ``clip_norm`` (the paper, s. IV.C); "global" limits the norm
#: of all gradients stacked together (``torch.nn.utils.clip_grad_norm_``).
CLIP_MODES: tuple[str, ...] = ("parameter", "global")


def sequence_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    lengths: torch.Tensor,
    weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Masked MSE: mean over the valid steps (t < length) and the outputs.

    Padding + mask rather than packed sequences: packing was measured 17x slower for
    ``nn.LSTM`` on this CPU (docs/design.md s.5), and batches grouped by length keep the padding
    small.

    Args:
        pred: (B, T, M) normalised predictions at every step.
        target: (B, M) normalised targets (the profile is the same at every step), or
            (B, T, M) per-step targets (the corrections of a baseline model).
        lengths: (B,) valid steps per sequence.
        weight: optional (B, T, M) element weights; the loss is then the weighted mean
            sum(w se) / sum(w) over the valid elements.
    """
    total, norm = loss_terms(pred, target, lengths, weight)
    return total / norm.clamp_min(1e-12)


def loss_terms(
    pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor, weight: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """(sum of the masked, weighted squared errors, its normaliser) of ``sequence_loss``:
    valid steps (mean over outputs) without weights, sum of valid element weights with them."""
    mask = torch.arange(pred.shape[1], device=pred.device)[None, :] < lengths[:, None]
    zero = torch.zeros((), dtype=pred.dtype, device=pred.device)
    tgt = target[:, None, :] if target.dim() == 2 else target[:, : pred.shape[1]]
    sq = (pred - tgt) ** 2
    if weight is None:
        return torch.where(mask, sq.mean(dim=-1), zero).sum(), mask.sum().to(pred.dtype)
    w = torch.where(mask[:, :, None], weight[:, : pred.shape[1]], zero)
    return (w * sq).sum(), w.sum()


def loss_weights(ds: xr.Dataset, weighting: str = "information") -> np.ndarray | None:
    """Element weights (case, step, target) of ``TrainConfig.loss_weighting`` (None: uniform).

    Computed from the measured altitudes only (feature ``r``), never from the targets.
    """
    if weighting == "uniform":
        return None
    if weighting != "information":
        raise ValueError(f"loss_weighting must be one of {LOSS_WEIGHTINGS}, got {weighting!r}")
    from rhoguide.atmosphere import sampled_conditional_variance
    from rhoguide.constants import R_MARS
    from rhoguide.learning.dataset import TARGET_ALTITUDES_M

    alt = np.asarray(ds["features"].values[..., 0], dtype=np.float64) - R_MARS
    lengths = np.asarray(ds["length"].values).astype(np.int64)
    alt = np.where(np.arange(alt.shape[1])[None, :] < lengths[:, None], alt, np.nan)
    v = sampled_conditional_variance(TARGET_ALTITUDES_M, alt)
    return (1.0 / (v + LOSS_WEIGHT_FLOOR)).astype(np.float32)


def clip_gradients(params: Any, max_norm: float, mode: str = "parameter") -> None:
    """Clip gradients in place (``TrainConfig.clip``): "parameter" scales each parameter's
    gradient whose L2 norm exceeds ``max_norm`` down to it; "global" scales all of them by
    one factor so that their joint norm is at most ``max_norm``."""
    if mode == "global":
        torch.nn.utils.clip_grad_norm_(params, max_norm)
        return
    if mode != "parameter":
        raise ValueError(f"clip must be one of {CLIP_MODES}, got {mode!r}")
    for p in params:
        if p.grad is not None:
            norm = torch.linalg.vector_norm(p.grad.detach())
            p.grad.detach().mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))
