"""The Bayes bound: the best density estimate from 1 Hz samples when dust and wave are unknown.

``sampled_ideal_relative_error`` is the error of an ideal predictor that knows the case's mean
profile (its dust optical depth and mean wave offset) and z at every sampled altitude. An
onboard estimator knows neither parameter: it must infer them from the same samples, through a
perturbation of 25-60 % (perturbation scale 2) at 65-125 km that decorrelates over 8.1 km.
Dust then stays poorly known (posterior sd ~0.37 of its 0.1-3 range after a paper entry's
first 60 s) and its effect grows below the vehicle (x2.4 at 50 km against x2.2 above 70 km,
docs/design.md s.3), so at 40-56 km no estimator can reach the known-parameter bound (the Bayes
estimate is 1.11-1.20x it on 1000 paper-dispersion cases at guidance start).

``posterior_predictive_error`` computes what can be reached: the exact posterior over a
(dust, wave offset) grid under the uniform prior of the campaign's dispersions (the z samples
are a Gauss-Markov chain in altitude; each sample's density gives z through the split transform
with its Jacobian), the posterior predictive of the density at each target altitude (a mixture
over the grid of the Gauss-Markov conditionals given the nearest samples above and below, with
the grid-realised conditional variance of ``sampled_conditional_variance``), and the point
estimate that minimises the expected |rho_hat / rho - 1| (the median of rho weighted by 1/rho),
by Monte Carlo. It returns that estimate's expected error under the posterior and, given the
truth, its realised error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from rhoguide.atmosphere.base import CORRELATION_LENGTH, TRUTH_GRID, AltitudeGrid
from rhoguide.atmosphere.conditional import sampled_conditional_variance
from rhoguide.atmosphere.mars import (
    _mean_arrays,
    inverse_split_deviation,
    relative_sigma,
    split_deviation,
)
from rhoguide.errors import check_range


@dataclass(frozen=True)
class DispersionPrior:
    """Uniform prior over the built-in model's dust and mean wave offset (a campaign's
    ``uniform`` dispersions), with its perturbation scale and the site latitude [rad]."""

    dust: tuple[float, float]
    wave_offset: tuple[float, float]
    rpscale: float
    latitude: float
    n_dust: int = 30
    n_wave: int = 21

    def __post_init__(self) -> None:
        check_range("rpscale", self.rpscale, 1e-6, 10.0)
        for name in ("n_dust", "n_wave"):
            check_range(name, getattr(self, name), 1, 1000)

    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        """The (dust, wave offset) grid points, flattened (K,) each."""
        d = np.linspace(*self.dust, self.n_dust if self.dust[1] > self.dust[0] else 1)
        w = np.linspace(*self.wave_offset,
                        self.n_wave if self.wave_offset[1] > self.wave_offset[0] else 1)
        dd, ww = np.meshgrid(d, w, indexing="ij")
        return dd.ravel(), ww.ravel()


@dataclass
class PosteriorBound:
    """Per case and target: the Bayes estimate's expected error under the posterior and, when
    the truth was given, its realised error [%]; the posterior mean and sd of the parameters."""

    expected_pct: np.ndarray  # (n, K)
    realised_pct: np.ndarray | None  # (n, K)
    estimate: np.ndarray  # (n, K) the point estimate [kg/m^3]
    dust_mean: np.ndarray  # (n,)
    dust_sd: np.ndarray
    wave_mean: np.ndarray
    wave_sd: np.ndarray


def _conditional_mean(
    z: np.ndarray, h: np.ndarray, targets: np.ndarray, L: float
) -> np.ndarray:
    """E[z(H) | z at samples h] (K_grid, n_targets) for a Gauss-Markov chain: the OU bridge
    mean between the nearest samples above and below, the decayed nearest one otherwise."""
    if h.size == 0:
        return np.zeros((z.shape[0], targets.size))
    above = h[None, :] >= targets[:, None]  # (targets, T)
    below = h[None, :] <= targets[:, None]
    has_a, has_b = above.any(axis=1), below.any(axis=1)
    ia = np.where(has_a, np.argmin(np.where(above, h[None, :], np.inf), axis=1), 0)
    ib = np.where(has_b, np.argmax(np.where(below, h[None, :], -np.inf), axis=1), 0)
    a = np.where(has_a, (h[ia] - targets) / L, np.inf)
    b = np.where(has_b, (targets - h[ib]) / L, np.inf)
    za, zb = z[:, ia], z[:, ib]
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        bridge = (za * np.sinh(b) + zb * np.sinh(a)) / np.sinh(a + b)
        mean = np.where(has_a & has_b, bridge,
                        np.where(has_a, za * np.exp(-a), np.where(has_b, zb * np.exp(-b), 0.0)))
    mean = np.where(has_a & (a == 0.0), za, mean)
    mean = np.where(has_b & (b == 0.0), zb, mean)
    return np.nan_to_num(mean)


def posterior_predictive_error(
    sample_altitudes: ArrayLike,
    sample_log10_density: ArrayLike,
    target_altitudes: ArrayLike,
    prior: DispersionPrior,
    truth_density: ArrayLike | None = None,
    n_draws: int = 600,
    seed: int = 0,
    correlation_length: float = CORRELATION_LENGTH,
    grid: AltitudeGrid | None = TRUTH_GRID,
) -> PosteriorBound:
    """The Bayes bound for n cases (see the module doc).

    Args:
        sample_altitudes: (n, T) altitudes [m] of each case's samples so far, NaN where none.
        sample_log10_density: (n, T) log10 of the density measured there [kg/m^3].
        target_altitudes: (K,) altitudes [m] to estimate the density at.
        prior: the dispersions' uniform prior over dust and wave offset.
        truth_density: (n, K) the truth at the targets, for the realised error.
        n_draws: Monte Carlo draws of the posterior predictive per case (the point estimate
            and its expected error carry ~1/sqrt(n_draws) relative noise per case).
        grid: the truth's realisation grid for the conditional variance (None: continuous).
    """
    hs = np.atleast_2d(np.asarray(sample_altitudes, dtype=float))
    ls = np.atleast_2d(np.asarray(sample_log10_density, dtype=float))
    if hs.shape != ls.shape:
        raise ValueError(f"sample_altitudes {hs.shape} and sample_log10_density {ls.shape} "
                         "must have the same shape")
    targets = np.asarray(target_altitudes, dtype=float).ravel()
    n = hs.shape[0]
    truth = None if truth_density is None else np.asarray(truth_density, dtype=float)
    if truth is not None and truth.shape != (n, targets.size):
        raise ValueError(f"truth_density must be {(n, targets.size)}, got {truth.shape}")
    L = float(check_range("correlation_length", correlation_length, 1.0, 1e7))
    rps = float(prior.rpscale)
    dd, ww = prior.grid()
    tg = TRUTH_GRID.values
    mean_log = np.log10(np.array([_mean_arrays(float(d), float(w), prior.latitude)[0]
                                  for d, w in zip(dd, ww, strict=True)]))  # (K_grid, nodes)
    mean_t = np.array([np.interp(targets, tg, m) for m in mean_log])  # (K_grid, K)
    sig_t = relative_sigma(targets)
    rng = np.random.default_rng(seed)
    out_exp = np.zeros((n, targets.size))
    out_real = None if truth is None else np.zeros((n, targets.size))
    est = np.zeros((n, targets.size))
    stats = np.zeros((4, n))
    cols = np.arange(targets.size)
    for i in range(n):
        ok = np.isfinite(hs[i]) & np.isfinite(ls[i])
        h, lrho = hs[i, ok], ls[i, ok]
        order = np.argsort(-h, kind="stable")
        h, lrho = h[order], lrho[order]
        if h.size:  # one sample per altitude (a loft re-crossing within 1 m adds nothing)
            keep = np.concatenate([[True], np.diff(h) < -1.0])
            h, lrho = h[keep], lrho[keep]
        s = relative_sigma(h)
        j = np.clip(np.searchsorted(tg, h) - 1, 0, tg.size - 2)
        w = (h - tg[j]) / (tg[j + 1] - tg[j])
        m_s = mean_log[:, j] * (1.0 - w) + mean_log[:, j + 1] * w  # (K_grid, T)
        x = 10.0 ** (lrho - m_s) - 1.0
        z = inverse_split_deviation(x, s, rps)
        # log p(samples | dust, wave): Gauss-Markov chain in z plus log |dz / d ln rho|
        dz_dx = np.where(x >= 0.0, 1.0 / (rps * s), (1.0 + s) / (rps * s))
        log_p = np.sum(np.log(dz_dx * (1.0 + x)), axis=1)
        if h.size:
            c = np.exp(-np.abs(np.diff(h)) / L)
            q = 1.0 - c * c
            log_p += -0.5 * z[:, 0] ** 2 - 0.5 * np.sum(
                (z[:, 1:] - c * z[:, :-1]) ** 2 / q + np.log(q), axis=1)
        wk = np.exp(log_p - log_p.max())
        wk /= wk.sum()
        mu = _conditional_mean(z, h, targets, L)  # (K_grid, K)
        v = sampled_conditional_variance(targets, h[None, :] if h.size else
                                         np.full((1, 1), np.nan), L, grid)[0, -1]
        ks = rng.choice(wk.size, size=n_draws, p=wk)
        zs = mu[ks] + np.sqrt(v) * rng.standard_normal((n_draws, targets.size))
        rs = 10.0 ** mean_t[ks] * (1.0 + split_deviation(zs, sig_t, rps))  # (draws, K)
        srt = np.sort(rs, axis=0)
        cw = np.cumsum(1.0 / srt, axis=0)
        rhat = srt[np.argmax(cw >= 0.5 * cw[-1], axis=0), cols]
        est[i] = rhat
        out_exp[i] = np.mean(np.abs(rhat / rs - 1.0), axis=0) * 100.0
        if out_real is not None and truth is not None:
            out_real[i] = np.abs(rhat / truth[i] - 1.0) * 100.0
        md, mw = float(wk @ dd), float(wk @ ww)
        stats[:, i] = (md, np.sqrt(max(float(wk @ dd**2) - md * md, 0.0)),
                       mw, np.sqrt(max(float(wk @ ww**2) - mw * mw, 0.0)))
    return PosteriorBound(out_exp, out_real, est, *stats)
