"""The LSTM's calibrated density bands (rhoguide.learning.uncertainty)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rhoguide.learning.dataset import TARGET_ALTITUDES_M
from rhoguide.learning.model import DensityLSTM, load_checkpoint, save_checkpoint
from rhoguide.learning.uncertainty import (
    BANDS_KM,
    SPREAD_EXTRA,
    SpreadSamples,
    band_index,
    calibrate_bands,
    coverage,
    fit_spread,
)

M = TARGET_ALTITUDES_M.size


def _samples(n: int, hidden: int, seed: int, hetero: bool) -> tuple[SpreadSamples, np.ndarray]:
    """Errors with a known sigma: 0.1, or 0.05 / 0.2 by the sign of input coordinate 0 (the
    head's inputs are the hidden state and the 4 ``SPREAD_EXTRA`` features)."""
    rng = np.random.default_rng(seed)
    h = rng.uniform(-1.0, 1.0, (n, hidden + len(SPREAD_EXTRA)))
    sigma = np.full((n, M), 0.1)
    if hetero:
        sigma = np.where(h[:, :1] > 0, 0.2, 0.05) * np.ones((1, M))
    e = rng.normal(0.0, 1.0, (n, M)) * sigma
    s = SpreadSamples(e, h, np.full((n, M), np.nan), np.ones((n, M), bool),
                      np.full(n, 1.0 / n), "synthetic")
    return s, sigma


def test_band_index_covers_every_target_altitude_once() -> None:
    idx = band_index()
    assert idx.min() == 0 and idx.max() == len(BANDS_KM) - 1
    assert (idx >= 0).all()  # 4..80 km all inside the bands (80 km in the top one)


def test_gaussian_errors_give_gaussian_multipliers_and_nominal_coverage() -> None:
    model = DensityLSTM(hidden=4, layers=1)
    s, _ = _samples(4000, 4, 0, hetero=False)
    fit = fit_spread(model, [s])
    # sigma of 4000 x 39 Gaussian draws: relative sampling error ~ 1/sqrt(2 * 156000) = 0.2 %;
    # 2 % allows for the L2-penalised head's small spread around the constant
    assert fit["mean_sigma"] == pytest.approx(0.1, rel=0.02)
    q = calibrate_bands(model, [s])
    # quantiles of |N(0, 1)|: 0.994 (68 %) and 1.960 (95 %); with ~40000 draws per band their
    # sampling error is below 1 %, 3 % leaves room for the fitted sigma's own error
    for q68, q95 in zip(q["q68"], q["q95"], strict=True):
        assert q68 == pytest.approx(0.994, rel=0.03)
        assert q95 == pytest.approx(1.960, rel=0.03)
    cov = coverage(model, s)
    for band in cov["bands"]:  # on the calibration data itself the quantile is exact to 1/n
        assert band["cover68_all"] == pytest.approx(0.68, abs=0.005)
        assert band["cover95_all"] == pytest.approx(0.95, abs=0.005)


def test_head_learns_heteroscedastic_spread_and_holds_out_of_sample() -> None:
    model = DensityLSTM(hidden=4, layers=1)
    train, _ = _samples(4000, 4, 1, hetero=True)
    fit_spread(model, [train])
    calibrate_bands(model, [train])
    test, sigma = _samples(3000, 4, 2, hetero=True)
    cov = coverage(model, test)
    for band in cov["bands"]:
        # fresh draws: binomial sampling error of a share over ~30000 correlated cells ~0.5 pt;
        # the nominal +-5 points of the acceptance criterion
        assert band["cover68_all"] == pytest.approx(0.68, abs=0.05)
        assert band["cover95_all"] == pytest.approx(0.95, abs=0.05)
    from rhoguide.learning.uncertainty import log_sigma

    fitted = np.exp(log_sigma(model, test.hidden))[:, 0]
    big = test.hidden[:, 0] > 0.3  # away from the step at 0, which a linear head smooths
    small = test.hidden[:, 0] < -0.3
    assert np.median(fitted[big]) > 2.0 * np.median(fitted[small])  # true ratio 4


def _scaled_source(n: int, scale: float, seed: int) -> SpreadSamples:
    """Gaussian errors of sd ``scale`` whose head inputs say nothing about the scale."""
    rng = np.random.default_rng(seed)
    h = rng.uniform(-1.0, 1.0, (n, 4 + len(SPREAD_EXTRA)))
    e = rng.normal(0.0, scale, (n, M))
    return SpreadSamples(e, h, np.full((n, M), np.nan), np.ones((n, M), bool),
                         np.full(n, 1.0 / n), f"sd{scale:g}")


def test_cross_source_multipliers_match_the_jackknife_over_sources() -> None:
    """Three sources of error sd 0.05, 0.1 and 0.2 that the head cannot tell apart. Fitted on
    two of them, the NLL-optimal constant head has sigma^2 = the mean of their variances, so
    the held-out source's |e| / sigma is |N(0, 1)| times c = sd / sqrt(mean of the others'
    variances), and the cross-source multiplier q_p solves mean_k (2 Phi(q_p / c_k) - 1) = p."""
    from scipy.optimize import brentq
    from scipy.stats import norm

    sds = (0.05, 0.1, 0.2)
    src = [_scaled_source(3000, sd, 10 + k) for k, sd in enumerate(sds)]
    c = [sd / np.sqrt(np.mean([o**2 for o in sds if o != sd])) for sd in sds]
    model = DensityLSTM(hidden=4, layers=1)
    fit_spread(model, src)
    head = model.spread_head.weight.detach().clone(), model.spread_head.bias.detach().clone()
    inside = calibrate_bands(model, src)
    cross = calibrate_bands(model, src, cross_source=True)
    for level, key in ((0.68, "q68"), (0.95, "q95")):
        exact = brentq(lambda q, p=level: np.mean([2 * norm.cdf(q / ck) - 1 for ck in c]) - p,
                       1e-3, 100.0)
        # ~40000 cells a band per source: the quantile's sampling error is ~1 %, and the
        # L2-penalised head scatters ~1 % about the optimal constant; 4 % covers both
        for q in cross[key]:
            assert q == pytest.approx(exact, rel=0.04)
        # the in-sample head knows every scale's mixture, so its multipliers are narrower
        assert min(cross[key]) > max(inside[key])
    # the model's own head (fitted on all three) is left as it was
    assert torch.equal(model.spread_head.weight, head[0])
    assert torch.equal(model.spread_head.bias, head[1])


def test_no_head_is_refused_with_a_clear_message() -> None:
    model = DensityLSTM(hidden=4, layers=1)
    s, _ = _samples(10, 4, 3, hetero=False)
    with pytest.raises(ValueError, match="spread head"):
        coverage(model, s)
    with pytest.raises(ValueError, match="spread head"):
        model.predict_with_spread(np.zeros((1, 3, 10)))


def test_streaming_spread_equals_full_sequence_and_survives_a_checkpoint(tmp_path) -> None:
    from rhoguide.learning.inference import NumpyLSTMStepper

    torch.manual_seed(0)
    # a "deviation" model: the spread head's deviation features are live (non-zero)
    model = DensityLSTM(hidden=8, layers=2, inputs="deviation")
    model.add_spread_head()
    with torch.no_grad():
        model.spread_head.weight.normal_(0.0, 0.3)
        model.spread_head.bias.fill_(-2.0)
        model.spread_q68.fill_(1.3)
    path = save_checkpoint(tmp_path / "m.pt", model)
    loaded, _ = load_checkpoint(path)
    assert loaded.config.spread and loaded.spread_head is not None
    assert float(loaded.spread_q68[0]) == 1.3
    rng = np.random.default_rng(4)
    x = rng.normal(0.0, 1.0, (3, 12, 10))
    x[..., 0] = 3.4e6 + rng.uniform(0.0, 1e5, (3, 12))  # radius [m]
    x[..., 3] = rng.uniform(3e3, 5e3, (3, 12))  # speed [m/s]
    x[..., 9] = rng.uniform(1.0, 3.0, (3, 12))  # log10 P02 [Pa]
    eta, ls, phi = loaded.predict_with_spread(x)
    assert np.abs(phi[..., -4:-1]).max() > 0.01  # the deviation features are not all zero
    st = NumpyLSTMStepper(loaded, dtype=np.float64)
    st.reset(3)
    for t in range(12):
        st.step(x[:, t])
        # float64 stepper against torch's float32 forward: float32 rounding, ~1e-6
        np.testing.assert_allclose(st.log_sigma, ls[:, t], atol=2e-5)
        np.testing.assert_allclose(st.eta, eta[:, t], atol=2e-5)


def test_estimator_band_brackets_the_estimate() -> None:
    from rhoguide.learning.estimator import LSTMEstimator

    torch.manual_seed(1)
    model = DensityLSTM(hidden=8, layers=1)
    assert LSTMEstimator(model=model, guard=False).band() is None
    model.add_spread_head()
    est = LSTMEstimator(model=model, guard=False)
    est.reset(2)
    est.update(np.random.default_rng(5).normal(0.0, 1.0, (2, 10)), np.ones(2, bool))
    lo68, hi68 = est.band(0.68)
    lo95, hi95 = est.band(0.95)
    e = np.maximum(est.eta, 0.0)
    ln_rho = -(e * e) * np.log(10.0)
    assert (lo95 < lo68).all() and (lo68 < ln_rho).all() and (ln_rho < hi68).all()
    assert (hi68 < hi95).all()
    with pytest.raises(ValueError, match="0.68 or 0.95"):
        est.band(0.5)


def test_calibrate_cli_end_to_end_writes_a_banded_checkpoint(tmp_path) -> None:
    import json

    from typer.testing import CliRunner

    from rhoguide.cli import app
    from rhoguide.learning.dataset import build_dataset, save_dataset, synthetic_cases

    torch.manual_seed(2)
    model = DensityLSTM(hidden=6, layers=1)
    ckpt = save_checkpoint(tmp_path / "m.pt", model)
    args = ["calibrate", "--model", str(ckpt), "--loso", "--json", "--stride", "3",
            "--in-sample-bands", "--out", str(tmp_path / "banded.pt")]
    for k, name in enumerate(("builtin", "A", "B")):
        path = save_dataset(build_dataset(synthetic_cases(n_case=12, n_step=30, seed=k)),
                            tmp_path / f"{name}.nc")
        args += ["--dataset", f"{name}={path}"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)
    assert [row["held_out"] for row in rep["leave_one_source_out"]] == ["A", "B"]
    assert len(rep["in_sample"]) == 3 and len(rep["q68"]) == M
    assert rep["bands"] == "in-sample"
    banded, meta = load_checkpoint(tmp_path / "banded.pt")
    assert banded.spread_head is not None and meta["spread_calibration"]["bands"] == "in-sample"
    # in sample, each source weighs 1/3 in the pooled quantile, so the mean over the sources
    # of their 68 % shares is 68 % per band, up to the quantile's discreteness (~1/500 cells)
    for b in range(len(BANDS_KM)):
        mean68 = np.mean([row["bands"][b]["cover68_all"] for row in rep["in_sample"]])
        assert mean68 == pytest.approx(0.68, abs=0.02)
    bad = CliRunner().invoke(app, ["calibrate", "--model", str(ckpt), "--dataset",
                                   f"A={tmp_path / 'nope.nc'}"])
    assert bad.exit_code == 2 and "no such file" in bad.output and "Traceback" not in bad.output
