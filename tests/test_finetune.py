"""Fine-tuning (``train(init_model=...)``) from a checkpoint that carries calibrated bands."""

from __future__ import annotations

import copy
from dataclasses import replace

import pytest
import torch

from rhoguide.learning.dataset import build_dataset, synthetic_cases
from rhoguide.learning.train import TrainConfig, train

TINY = TrainConfig(epochs=2, batch_size=16, hidden=16, layers=2, dropout=0.2, n_train=64,
                   n_val=16, seed=7, device="cpu", num_threads=1)


@pytest.fixture(scope="module")
def ds():
    return build_dataset(synthetic_cases(n_case=96, n_step=60, seed=0))


def test_banded_checkpoint_fine_tunes_like_its_bare_network(ds, tmp_path) -> None:
    base = train(ds, TINY, tmp_path / "base", progress=False).model
    banded = copy.deepcopy(base)
    banded.add_spread_head()
    with torch.no_grad():  # a fitted head: nonzero weights, as a calibrated checkpoint has
        for p in banded.spread_head.parameters():
            p.fill_(0.5)
    a = train(ds, replace(TINY, seed=8), tmp_path / "a", progress=False, init_model=base)
    b = train(ds, replace(TINY, seed=8), tmp_path / "b", progress=False, init_model=banded)
    # the spread head and bands describe the old weights and are dropped; the network's own
    # weights are the same, so the fine-tune is bit-identical (CPU, fixed seed, deterministic)
    assert a.history["train_loss"] == b.history["train_loss"]
    assert a.history["val_loss"] == b.history["val_loss"]
