"""Mini-batches of variable-length sequences: padding + mask, batches grouped by length
(random tie-breaking and batch order per epoch), and the masked loss over a whole split."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
import xarray as xr

from rhoguide.learning.losses import loss_terms, loss_weights
from rhoguide.learning.model import DensityLSTM


@dataclass
class Split:
    """A training, validation or test split on the training device, normalised."""

    x: torch.Tensor  # (N, T, F) normalised float32, padding 0
    y: torch.Tensor  # (N, M) normalised float32; (N, T, M) for a baseline model
    lengths: torch.Tensor  # (N,) int64 (on device)
    lengths_np: np.ndarray
    w: torch.Tensor | None = None  # (N, T, M) loss weights, or None for uniform


def prepare_split(
    model: DensityLSTM, ds: xr.Dataset, device: torch.device, weighting: str = "uniform"
) -> Split:
    """The cases of ``ds`` normalised by ``model`` (inputs and training targets), with their
    lengths and the loss weights of ``weighting``, on ``device``."""
    feats = np.asarray(ds["features"].values, dtype=np.float64)
    x = model.normalise_features(feats)
    y = model.training_targets(feats, np.asarray(ds["eta"].values, dtype=np.float64))
    lengths_np = np.asarray(ds["length"].values).astype(np.int64)
    w = loss_weights(ds, weighting)
    return Split(x.to(device), y.to(device), torch.as_tensor(lengths_np, device=device),
                  lengths_np, None if w is None else torch.as_tensor(w, device=device))


def length_batches(
    lengths: np.ndarray, batch_size: int, gen: torch.Generator | None
) -> Iterator[np.ndarray]:
    """Mini-batches grouped by length; random tie-breaking and batch order when ``gen``."""
    n = lengths.size
    if gen is None:
        order = np.argsort(lengths, kind="stable")
    else:
        keys = torch.rand(n, generator=gen, dtype=torch.float64).numpy()
        order = np.lexsort((keys, lengths))
    chunks = [order[i : i + batch_size] for i in range(0, n, batch_size)]
    if gen is not None:
        perm = torch.randperm(len(chunks), generator=gen).tolist()
        chunks = [chunks[i] for i in perm]
    yield from chunks


def take_batch(
    data: Split, idx: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """(inputs, targets, lengths, weights) of the cases ``idx``, cut to their longest."""
    t_max = int(data.lengths_np[idx].max())
    it = torch.as_tensor(idx, device=data.x.device)
    w = None if data.w is None else data.w[it, :t_max]
    y = data.y[it] if data.y.dim() == 2 else data.y[it, :t_max]
    return data.x[it, :t_max], y, data.lengths[it], w


def evaluate_loss(model: DensityLSTM, data: Split, batch_size: int = 256) -> float:
    """Mean masked loss over a split, in eval mode, weighted by valid steps."""
    was_training = model.training
    model.eval()
    total, steps = 0.0, 0
    with torch.inference_mode():
        for idx in length_batches(data.lengths_np, batch_size, None):
            x, y, ln, w = take_batch(data, idx)
            part, norm = loss_terms(model.normalised_forward(x), y, ln, w)
            total += float(part)
            steps += float(norm)
    model.train(was_training)
    return total / max(steps, 1e-12)
