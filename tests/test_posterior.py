"""The Bayes bound with unknown dust and wave offset (``rhoguide.atmosphere.posterior``)."""

from __future__ import annotations

import numpy as np
import pytest

from rhoguide.atmosphere import MarsAtmosphere, sampled_ideal_relative_error
from rhoguide.atmosphere.posterior import DispersionPrior, posterior_predictive_error

KM = 1e3
LAT = 0.8
TARGETS = np.arange(4.0, 81.0, 4.0) * KM
SAMPLES = np.arange(125.0, 64.0, -1.5) * KM  # a paper entry's first minute, 1.5 km apart


def _cases(n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    dust = rng.uniform(0.1, 3.0, n)
    wave = rng.uniform(1.5, 2.5, n)
    logs, truth = [], []
    for i in range(n):
        tab = MarsAtmosphere(dust=dust[i], wave_offset=wave[i], seed=1000 + i, rpscale=2.0,
                             latitude=LAT).table()
        logs.append(np.log10(tab.density_at(SAMPLES)))
        truth.append(tab.density_at(TARGETS))
    alt = np.broadcast_to(SAMPLES, (n, SAMPLES.size))
    return dust, wave, alt, np.array(logs), np.array(truth)


def test_known_parameters_reduce_to_the_sampled_ideal_bound() -> None:
    """A prior that pins dust and wave is the known-parameter ideal predictor: its expected
    error equals ``sampled_ideal_relative_error`` on the same samples. 600 draws per case and
    30 cases: ~2 % noise on the mean; the 1/rho-weighted median and the median differ by
    O(s^2); 8 % covers both."""
    rng = np.random.default_rng(0)
    dust, wave, alt, logs, truth = _cases(30, rng)
    exp_known, real_known = [], []
    for i in range(30):
        prior = DispersionPrior((dust[i], dust[i]), (wave[i], wave[i]), 2.0, LAT)
        pb = posterior_predictive_error(alt[i:i + 1], logs[i:i + 1], TARGETS, prior,
                                        truth_density=truth[i:i + 1], seed=i)
        assert pb.dust_sd[0] == 0.0 and pb.dust_mean[0] == pytest.approx(dust[i])
        exp_known.append(pb.expected_pct[0])
        real_known.append(pb.realised_pct[0])
    from rhoguide.atmosphere import TRUTH_GRID

    bound = sampled_ideal_relative_error(TARGETS, SAMPLES, rpscale=2.0, grid=TRUTH_GRID)[-1]
    np.testing.assert_allclose(np.mean(exp_known, axis=0), bound, rtol=0.08)
    # the realised error on 30 atmospheres scatters ~1/sqrt(30) = 18 % about it: 3 sigma
    ahead = TARGETS < SAMPLES[-1]
    np.testing.assert_allclose(np.mean(real_known, axis=0)[ahead].mean(),
                               bound[ahead].mean(), rtol=0.3)


def test_unknown_parameters_cost_accuracy_ahead_and_the_posterior_is_calibrated() -> None:
    rng = np.random.default_rng(1)
    n = 40
    dust, wave, alt, logs, truth = _cases(n, rng)
    prior = DispersionPrior((0.1, 3.0), (1.5, 2.5), 2.0, LAT)
    pb = posterior_predictive_error(alt, logs, TARGETS, prior, truth_density=truth)
    assert pb.realised_pct is not None and pb.expected_pct.shape == (n, TARGETS.size)
    # calibration: the posterior mean's error over its sd is ~N(0, 1); with 40 cases the rms
    # of that ratio is within 0.6-1.5 unless the likelihood is wrong (measured 1.08)
    zd = (pb.dust_mean - dust) / pb.dust_sd
    assert 0.6 < np.sqrt(np.mean(zd**2)) < 1.5
    # dust is far from pinned down by 60 km of perturbed profile (measured sd ~0.37 of 2.9)
    assert 0.15 < pb.dust_sd.mean() < 0.8
    # unknown parameters only add error: at 44-52 km the known-parameter bound is out of reach
    # (measured 1.21x)
    known = sampled_ideal_relative_error(TARGETS, SAMPLES, rpscale=2.0)[-1]
    mid = (TARGETS >= 44 * KM) & (TARGETS <= 52 * KM)
    assert pb.expected_pct.mean(axis=0)[mid].mean() > 1.05 * known[mid].mean()
    # the expected error predicts the realised one (40 cases: ~16 % noise; measured 1.10)
    np.testing.assert_allclose(pb.realised_pct.mean(), pb.expected_pct.mean(), rtol=0.25)


def test_bad_shapes_are_refused() -> None:
    prior = DispersionPrior((0.1, 3.0), (1.5, 2.5), 2.0, LAT)
    with pytest.raises(ValueError, match="same shape"):
        posterior_predictive_error(np.zeros((2, 3)), np.zeros((2, 4)), TARGETS, prior)
    with pytest.raises(ValueError, match="truth_density"):
        posterior_predictive_error(np.zeros((2, 3)), np.zeros((2, 3)), TARGETS, prior,
                                   truth_density=np.ones((3, 2)))
    with pytest.raises(Exception, match="rpscale"):
        DispersionPrior((0.1, 3.0), (1.5, 2.5), 0.0, LAT)
