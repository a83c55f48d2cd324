"""An ensemble of LSTMs behind one estimator: every member steps on the same measurements and
the estimate is the members' mean ln rho on the onboard grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rhoguide.errors import ConfigError
from rhoguide.estimators import make_estimator
from rhoguide.learning.estimator import DEFAULT_EXPORT, LSTMEstimator, ensemble_paths

SHIPPED = DEFAULT_EXPORT


def test_ensemble_paths_parse_lists_and_comma_separated_strings(tmp_path):
    assert ensemble_paths(None) == [None]
    assert ensemble_paths("a.npz") == [Path("a.npz")]
    assert ensemble_paths("a.npz, b.pt") == [Path("a.npz"), Path("b.pt")]
    assert ensemble_paths(["a.npz", Path("b.pt")]) == [Path("a.npz"), Path("b.pt")]
    odd = tmp_path / "with,comma.npz"
    odd.write_bytes(b"")
    assert ensemble_paths(str(odd)) == [odd]  # an existing file is one path
    for bad in ("a.npz,", ",b.npz", []):
        with pytest.raises(ConfigError, match="model"):
            ensemble_paths(bad)


def test_an_ensemble_of_one_network_twice_flies_that_network_bit_for_bit():
    """(x + x) / 2 == x in floating point: two copies of the shipped model give exactly the
    shipped model's estimate, the guard's included."""
    from rhoguide.guidance.fnpeg import GuidanceConfig
    from rhoguide.simulation import simulate
    from rhoguide.vehicle import Vehicle
    from test_guard import _draws

    mission, tabs = _draws(3, 1.0)
    v, g = Vehicle(), GuidanceConfig()
    one = make_estimator("lstm")
    two = make_estimator("lstm", path=f"{SHIPPED},{SHIPPED}")
    assert len(two.members) == 1 and two.checkpoints == [SHIPPED, SHIPPED]
    a = simulate(mission, v, g, tabs, one)
    b = simulate(mission, v, g, tabs, two)
    np.testing.assert_array_equal(a.miss, b.miss)
    for k, val in one.diagnostics().items():
        np.testing.assert_array_equal(val, two.diagnostics()[k])


def test_an_ensemble_estimates_the_members_mean_log_density():
    """Two different networks (the shipped one and a copy with its output bias shifted):
    the ensemble's ln rho on the onboard grid is the mean of the members', its eta that of the
    mean ln rho at the target altitudes, and it reports no spread (its members' bands were
    calibrated one network at a time)."""
    from rhoguide.learning.export import load_npz

    arrays = load_npz(SHIPPED)
    shifted = arrays.to_torch()
    import torch

    with torch.no_grad():
        shifted.head.bias += 0.05  # another network, still a plausible one
    a = LSTMEstimator(model=arrays, guard=False)
    b = LSTMEstimator(model=shifted, guard=False)
    ens = LSTMEstimator([SHIPPED, SHIPPED], guard=False)
    ens.members[0] = b.stepper  # the second member is the shifted network
    rng = np.random.default_rng(0)
    from rhoguide.constants import R_MARS
    from rhoguide.sensors import FEATURES

    n = 4
    for est in (a, b, ens):
        est.reset(n)
    for k in range(20):
        x = rng.standard_normal((n, 10))
        x[:, FEATURES.index("r")] = R_MARS + 80e3 - 1.5e3 * k
        x[:, FEATURES.index("V")] = 4.5e3
        x[:, FEATURES.index("log10_p02")] = -2.0 - (80e3 - 1.5e3 * k) / 11e3 + 2 * np.log10(4.5e3)
        for est in (a, b, ens):
            est.update(x, np.ones(n, bool))
    la, lb, le = (e.density().log_density for e in (a, b, ens))
    assert np.abs(la - lb).max() > 1e-3  # the members differ
    np.testing.assert_allclose(le, 0.5 * (la + lb), rtol=1e-12, atol=1e-12)
    e2 = 0.5 * (np.maximum(a.eta, 0) ** 2 + np.maximum(b.eta, 0) ** 2)
    np.testing.assert_allclose(ens.eta, np.sqrt(e2), rtol=1e-12)
    assert ens.spread() is None and ens.band() is None


def test_an_ensemble_with_a_model_object_is_refused():
    from rhoguide.learning.export import load_npz

    with pytest.raises(ValueError, match="ensemble"):
        LSTMEstimator(f"{SHIPPED},{SHIPPED}", model=load_npz(SHIPPED))
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        LSTMEstimator(f"{SHIPPED},missing.npz")


def test_api_and_cli_fly_an_ensemble(tmp_path):
    """``rhoguide.campaign(model=[...])`` and ``rhoguide campaign --model A,B``: an ensemble of
    the shipped model with itself flies the shipped model's numbers."""
    import json

    from typer.testing import CliRunner

    import rhoguide
    from rhoguide.cli import app

    one = rhoguide.campaign(estimator="lstm", cases=2, seed=3).cases["miss_m"].values
    two = rhoguide.campaign(estimator="lstm", cases=2, seed=3,
                            model=[SHIPPED, SHIPPED]).cases["miss_m"].values
    np.testing.assert_array_equal(one, two)
    r = CliRunner().invoke(app, ["campaign", "--estimator", "lstm", "--cases", "2", "--seed",
                                 "3", "--model", f"{SHIPPED},{SHIPPED}", "--out",
                                 str(tmp_path / "c"), "--json", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["mean_km"] == pytest.approx(one.mean() / 1e3, rel=1e-12)
