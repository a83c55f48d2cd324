"""Smaller hardening items (issue 15 item 13): the fading-memory filter starts with the
guidance, at the same sensed load; ``fly --model`` needs ``--estimator lstm``; the density
evaluation never assumes a perturbation scale a data set does not record."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import xarray as xr

from rhoguide.campaign.truth import nominal_truth
from rhoguide.constants import ACTIVATION_LOAD
from rhoguide.estimators.classical import FadingMemoryEstimator
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.learning.evaluate import _rpscale
from rhoguide.mission import Mission
from rhoguide.sensors import NoiseModel
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle


class Recording(FadingMemoryEstimator):
    """The fading-memory filter, recording the first 1 Hz step at which it updated."""

    def reset(self, n, context):
        super().reset(n, context)
        self.step, self.first = 0, np.full(n, -1)

    def update(self, measurements, active):
        before = self.ratio_d.copy()
        super().update(measurements, active)
        moved = (self.ratio_d != before) & (self.first < 0)
        self.first[moved] = self.step
        self.step += 1


@pytest.mark.parametrize(("load", "noisy"), [(ACTIVATION_LOAD, True), (3.0, False)])
def test_filter_starts_at_the_guidance_start(load, noisy):
    """With the default and with a changed activation load, noisy or not, the filter's first
    update is the guidance's first call (a filter with its own threshold, or one tested on
    another load than the guidance's, starts at another step)."""
    est = Recording()
    res = simulate(Mission(), Vehicle(), replace(GuidanceConfig(), activation_load=load),
                   [nominal_truth("paper")], est,
                   noise=NoiseModel() if noisy else None, noise_seeds=[3] if noisy else None,
                   record=True)
    assert res.guidance_start[0] > 0
    assert est.first[0] == res.guidance_start[0]


def test_filter_keeps_an_explicit_activation_load():
    est = Recording(activation_load=5.0)
    res = simulate(Mission(), Vehicle(), GuidanceConfig(), [nominal_truth("paper")], est,
                   record=True)
    assert est.first[0] > res.guidance_start[0]  # 5 m/s^2 comes after 0.15 g = 1.47 m/s^2


def test_fly_model_without_lstm_estimator_is_refused():
    from typer.testing import CliRunner

    from rhoguide.cli import app
    from rhoguide.learning.estimator import DEFAULT_CHECKPOINT

    r = CliRunner().invoke(app, ["fly", "--model", str(DEFAULT_CHECKPOINT)])
    assert r.exit_code == 2 and "--estimator lstm" in r.output


def _ds(source_config: dict | None) -> xr.Dataset:
    ds = xr.Dataset()
    if source_config is not None:
        ds.attrs["source_config"] = json.dumps(source_config)
    return ds


def test_perturbation_scale_comes_from_the_data_set_or_nowhere():
    assert _rpscale(_ds(None)) is None  # synthetic: not 2 by assumption
    assert _rpscale(_ds({"synthetic": True})) is None
    base = {"estimator": "exponential", "cases": 4}
    assert _rpscale(_ds({**base, "dispersions": "paper"})) == 2.0
    assert _rpscale(_ds({**base, "dispersions": "uniform:dust=0.1..1,wave=1..2,rpscale=1"})) \
        == 1.0
    assert _rpscale(_ds({**base, "dispersions": "nominal"})) == 0.0


def test_evaluation_skips_the_bound_without_a_perturbation_scale():
    import torch

    from rhoguide.learning.dataset import build_dataset, synthetic_cases
    from rhoguide.learning.evaluate import evaluate_density
    from rhoguide.learning.model import DensityLSTM

    ds = build_dataset(synthetic_cases(n_case=6, n_step=20, seed=0))
    torch.manual_seed(0)
    m = DensityLSTM(hidden=4, layers=1)
    m.fit_normalisation(ds["features"].values, ds["length"].values, ds["eta"].values)
    ev = evaluate_density(m, ds, bayes=False, irreducible_samples=50)
    assert ev.irreducible_pct is None and "perturbation scale" in ev.extra["irreducible_skipped"]
    # with rpscale given the bound is computed: test_learning.test_evaluate_density
