"""The shipped model is a trained model (issue 15 item 4).

On 24 fixed draws of the paper's dispersions (campaign seed 0, cases 0-23) the shipped quick
model was measured at 0.44 km mean miss (max 0.81 km; the model trained on the paper's
dispersions alone: 0.42 / 0.83) and the fading-memory filter at 1.40 km (max 5.0 km). The
bar, 0.7 km mean and 1.5 km max, leaves the model a 1.6x margin and is
itself checked to be out of the filter's reach, so a filter (or an untrained network) in the
model's place fails it. The draws are fixed, so the numbers change only with the code.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from rhoguide.campaign.dispersions import DispersionSpec, draw_many, truth_table
from rhoguide.campaign.truth import truth_site
from rhoguide.estimators import make_estimator
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.learning.estimator import DEFAULT_CHECKPOINT
from rhoguide.learning.model import load_checkpoint
from rhoguide.mission import Mission
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle

MEAN_BAR_KM, MAX_BAR_KM = 0.7, 1.5


@pytest.fixture(scope="module")
def draws():
    spec, mission = DispersionSpec.paper(), Mission()
    lat, lon = truth_site(mission)
    return [truth_table(p, spec, lat, lon) for p in draw_many(spec, 0, range(24))]


def _miss_km(draws, name: str) -> np.ndarray:
    res = simulate(Mission(), Vehicle(), GuidanceConfig(), draws, make_estimator(name))
    assert np.all(res.status == 0), res.status
    return res.miss / 1e3


def test_shipped_model_beats_a_bar_the_filter_cannot_meet(draws):
    lstm = _miss_km(draws, "lstm")
    assert lstm.mean() < MEAN_BAR_KM and lstm.max() < MAX_BAR_KM, (lstm.mean(), lstm.max())
    filt = _miss_km(draws, "fading-memory")
    # the bar discriminates: the filter misses it on both counts
    assert filt.mean() > MEAN_BAR_KM and filt.max() > MAX_BAR_KM, (filt.mean(), filt.max())


def test_shipped_checkpoint_metadata():
    from rhoguide.learning.presets import TRAINING_PRESETS

    _, meta = load_checkpoint(DEFAULT_CHECKPOINT)
    mc, tc, sp = meta["model_config"], meta["training_config"], meta["split"]
    quick = TRAINING_PRESETS["quick"]
    # the quick preset's network, schedule and formulation
    for k in ("hidden", "layers", "dropout", "inputs", "baseline"):
        assert mc[k] == getattr(quick, k), k
    for k in ("batch_size", "lr0", "decay", "clip_norm", "loss_weighting"):
        assert tc[k] == getattr(quick, k), k
    # trained: on an identified data set, with a held-out test split, for >= 1 epoch
    assert re.fullmatch(r"[0-9a-f]{16}", sp["dataset_id"])
    assert sp["n_train"] == tc["n_train"] and len(sp["test_case_index"]) > 100
    assert meta["epoch"] >= 1 and 1 <= meta["best_epoch"] <= meta["epoch"]
    assert meta["history"]["val_loss"][meta["best_epoch"] - 1] == pytest.approx(
        meta["best_val_loss"])
    assert meta["rhoguide_version"] and meta["torch_version"]
