"""What a known-parameter estimator can know about the built-in atmosphere below the vehicle.

The theory behind the density references (docs/design.md s.3, docs/robustness.md s.4): the
conditional density given the profile at and above the vehicle, the Gauss-Markov bridge
variance between measured altitudes, and the mean absolute relative error of the best
estimate under the model, whose minimiser is the 1/rho-weighted conditional median
(:func:`optimal_ratio`). The truth model itself is ``rhoguide.atmosphere.mars``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from rhoguide.atmosphere.base import CORRELATION_LENGTH, AltitudeGrid, AtmosphereTable
from rhoguide.atmosphere.mars import (
    RPSCALE_MAX,
    relative_sigma,
    split_deviation,
    split_deviation_scalar,
)
from rhoguide.errors import check_range, check_seed


def conditional_density(
    table: AtmosphereTable, vehicle_altitude: ArrayLike, altitudes: ArrayLike
) -> np.ndarray:
    """The ideal causal density prediction [kg/m^3] given the profile at and above the vehicle.

    At and above ``vehicle_altitude``: the truth (``table``). Below it, with d = h_v - h:
    - with ``table.perturbation``: z(h) = z(h_v) exp(-d / L), mapped through the split transform
      with ``table.relative_sigma`` (s(h) of docs/design.md s.3 if absent) and ``table.rpscale``
      around
      ``table.mean_density``. z(h_v) exp(-d/L) is the conditional mean (= median) of the Gauss-
      Markov z, and the transform is monotone, so this is the conditional *median* of density,
      the predictor that minimises the expected absolute (percent) error;
    - without a perturbation but with ``mean_density``: ln(rho/mean) at h_v decayed by exp(-d/L);
    - with neither: ln(rho / rho_exp) at h_v held constant below, rho_exp being the default
      ExponentialAtmosphere (the onboard model scaled to the density sensed at h_v).
    ``vehicle_altitude`` and ``altitudes`` broadcast against each other.
    """
    hv, h = np.broadcast_arrays(
        np.asarray(vehicle_altitude, dtype=float), np.asarray(altitudes, dtype=float)
    )
    truth = table.log_density(h)
    below = h < hv
    if not np.any(below):
        return np.exp(truth)
    decay = np.exp(-np.abs(hv - h) / table.correlation_length)
    grid = table.grid
    if table.mean_density is not None:
        mean = AtmosphereTable(
            grid, table.mean_density, table.pressure, table.temperature, table.sound_speed
        )
        log_mean_h = mean.log_density(h)
        if table.perturbation is not None:
            zv = table._lerp(table.perturbation, hv, clamp=True)
            if table.relative_sigma is not None:
                sig = table._lerp(table.relative_sigma, h, clamp=True)
            else:
                sig = relative_sigma(h)
            pred = log_mean_h + np.log1p(split_deviation(zv * decay, sig, table.rpscale))
        else:
            dev_v = table.log_density(hv) - mean.log_density(hv)
            pred = log_mean_h + dev_v * decay
    else:
        from rhoguide.atmosphere.exponential import ExponentialAtmosphere

        ref = ExponentialAtmosphere()
        pred = np.log(ref.density(h)) + table.log_density(hv) - np.log(ref.density(hv))
    return np.exp(np.where(below, pred, truth))


@njit(cache=True, nogil=True)
def conditional_log_rows(rows, truth_rows, mean_rows, sigma_rows, z, rpscale, corr, lowest,
                         todo, grid, z_start, z_step):  # pragma: no cover - compiled
    """:func:`conditional_density` (its perturbation case), for many cases at once, in place:
    for each case ``c`` in ``todo``, row ``rows[c]`` (ln rho on ``grid``) becomes the truth
    ``truth_rows[c]`` at and above ``lowest[c]`` and below it ln(mean) + ln(1 + x), x the
    split deviation of z(h_v) exp(-|h_v - h| / L) (``mean_rows``, ``sigma_rows`` on ``grid``;
    ``z`` on the truth's grid, first altitude ``z_start``, step ``z_step``; ``rpscale``,
    ``corr``: per case). The ``ideal`` estimator's step (``estimators.classical``)."""
    n_z = z.shape[1]
    for k in range(todo.shape[0]):
        c = todo[k]
        hv = lowest[c]
        u = min(max((hv - z_start) / z_step, 0.0), n_z - 1.0)
        i = min(int(math.floor(u)), n_z - 2)
        zv = z[c, i] + (u - i) * (z[c, i + 1] - z[c, i])
        for j in range(grid.shape[0]):
            if grid[j] < hv:
                x = split_deviation_scalar(zv * math.exp(-abs(hv - grid[j]) / corr[c]),
                                           sigma_rows[c, j], rpscale[c])
                rows[c, j] = mean_rows[c, j] + math.log1p(x)
            else:
                rows[c, j] = truth_rows[c, j]


def ideal_relative_error(
    target_altitudes: ArrayLike,
    vehicle_altitude: ArrayLike,
    rpscale: float = 1.0,
    n_samples: int = 20_000,
    seed: int = 0,
    correlation_length: float = CORRELATION_LENGTH,
) -> np.ndarray:
    """Mean absolute percent error [%] of the best known-parameter estimate under the model:
    the 1/rho-weighted conditional median (:func:`optimal_ratio`, the minimiser of the metric),
    given the profile above the vehicle.

    Monte Carlo over z(h_v) ~ N(0, 1), z(h) = c z(h_v) + sqrt(1 - c^2) N(0, 1), c = exp(-d/L),
    with the model's s(h) and ``rpscale`` (the mean cancels). Zero at and above the vehicle.
    This is the irreducible error of any estimator that only sees the profile above it.
    ``target_altitudes`` and ``vehicle_altitude`` [m] broadcast; the result has their shape.
    Common random numbers are used for every altitude pair (same ``seed``, same draws).
    """
    rpscale = check_range("rpscale", rpscale, 0.0, RPSCALE_MAX)
    n = int(check_range("n_samples", n_samples, 1, 1e8))
    h, hv = np.broadcast_arrays(
        np.asarray(target_altitudes, dtype=float), np.asarray(vehicle_altitude, dtype=float)
    )
    rng = np.random.default_rng(check_seed(seed))
    zv = rng.standard_normal(n)
    e = rng.standard_normal(n)
    out = np.zeros(h.shape)
    for idx in zip(*np.nonzero(h < hv), strict=True):
        c = math.exp(-(hv[idx] - h[idx]) / correlation_length)
        out[idx] = _optimal_error_pct(math.sqrt(1.0 - c * c), relative_sigma(h[idx]), rpscale,
                                     zv, e)
    return out


def _median_error_pct(
    u: float, s: float, rpscale: float, z0: np.ndarray, e: np.ndarray
) -> float:
    """100 E|pred - true| / true for z = m + u e, m = sqrt(1 - u^2) z0 (z0, e ~ N(0, 1)), the
    prediction being the conditional median 1 + x(m) of the density ratio true = 1 + x(z)."""
    m = math.sqrt(max(1.0 - u * u, 0.0)) * z0
    true = 1.0 + split_deviation(m + u * e, s, rpscale)
    pred = 1.0 + split_deviation(m, s, rpscale)
    return 100.0 * float(np.mean(np.abs(pred - true) / true))


#: Quadrature of e ~ N(0, 1) for the weighted median: 481 nodes on [-6, 6].
_E_NODES = np.linspace(-6.0, 6.0, 481)
_E_MASS = np.exp(-0.5 * _E_NODES**2)
#: Conditional means m at which the optimal offset is tabulated (interpolated between).
_M_NODES = np.linspace(-6.0, 6.0, 241)


def optimal_ratio(m: ArrayLike, u: float, s: float, rpscale: float) -> np.ndarray:
    """The point estimate of the density ratio rho/mean that minimises E|pred/true - 1| when
    z ~ N(m, u^2): the median of true = 1 + x(z) weighted by 1/true (the minimiser of
    E[|pred - true| / true] is the median of the distribution with density p(true)/true).

    x is the split transform (monotone in z), so the weighted median is 1 + x(m + u e*) with
    e* the median of e under the weight phi(e) / (1 + x(m + u e)); e* is found by quadrature
    on 481 nodes of e and tabulated on 241 values of m, interpolated linearly in between.
    """
    m = np.asarray(m, dtype=float)
    if u <= 0.0:
        return 1.0 + split_deviation(m, s, rpscale)
    true = 1.0 + split_deviation(_M_NODES[:, None] + u * _E_NODES[None, :], s, rpscale)
    w = _E_MASS[None, :] / true
    cdf = np.cumsum(w, axis=1) - 0.5 * w  # each node's mass centred on it (trapezoid rule)
    cdf /= w.sum(axis=1, keepdims=True)
    # first node where the weighted CDF reaches 1/2, linear between it and the node before
    j = np.clip(np.argmax(cdf >= 0.5, axis=1), 1, _E_NODES.size - 1)
    rows = np.arange(_M_NODES.size)
    lo, hi = cdf[rows, j - 1], cdf[rows, j]
    frac = np.clip((0.5 - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)
    e_star = _E_NODES[j - 1] + frac * (_E_NODES[j] - _E_NODES[j - 1])
    return 1.0 + split_deviation(m + u * np.interp(m, _M_NODES, e_star), s, rpscale)


def _optimal_error_pct(
    u: float, s: float, rpscale: float, z0: np.ndarray, e: np.ndarray
) -> float:
    """100 E|pred - true| / true as :func:`_median_error_pct`, with the prediction the
    metric's minimiser :func:`optimal_ratio` instead of the conditional median."""
    m = math.sqrt(max(1.0 - u * u, 0.0)) * z0
    true = 1.0 + split_deviation(m + u * e, s, rpscale)
    pred = optimal_ratio(m, u, s, rpscale)
    return 100.0 * float(np.mean(np.abs(pred - true) / true))


def sampled_conditional_variance(
    target_altitudes: ArrayLike,
    sample_altitudes: ArrayLike,
    correlation_length: float = CORRELATION_LENGTH,
    grid: AltitudeGrid | None = None,
) -> np.ndarray:
    """Variance of z(h) given z exactly at every altitude sampled so far (1 Hz measurements).

    ``sample_altitudes`` (..., T) are the altitudes of a case's measurements in time order (NaN
    for steps not flown); the result (..., T, K) is, for every step i and target altitude
    ``target_altitudes`` (K,), the conditional variance of the standard-normal Gauss-Markov z at
    the target given z at the samples 0..i. z is Markov in altitude, so only the nearest sample
    above (h_a) and below (h_b) matter, whatever the order they were flown in. With
    a = (h_a - h)/L and b = (h - h_b)/L:

    - both: the Ornstein-Uhlenbeck bridge, 2 sinh(a) sinh(b) / sinh(a + b);
    - only above (the target is still ahead): 1 - exp(-2a); only below: 1 - exp(-2b);
    - none: 1.

    Zero at a sampled altitude. A continuous profile above the vehicle (``ideal_relative_error``)
    is the limit of dense samples; at 1 Hz a descending entry samples every 0.3-1.6 km, so the
    altitudes between samples keep a bridge variance the measurements cannot remove.

    ``grid``: the truth as it is realised (``TRUTH_GRID``, every 250 m): z drawn at the grid
    nodes and linear in between (log density is interpolated linearly between table nodes).
    That process is smoother than the continuous one below the node spacing: two samples in one
    cell pin everything between them. The variance is then that of z(h) given the same nearest
    samples above and below, from the nodes' exact covariance exp(-|dh|/L)
    (``_grid_conditional_variance``). It matters where samples are dense: at the end of flight
    (0.1-0.3 km apart) the continuous bridge overstates the error 1.2-1.3x at 8-60 km.
    """
    h = np.asarray(target_altitudes, dtype=float).ravel()
    s = np.asarray(sample_altitudes, dtype=float)
    L = float(check_range("correlation_length", correlation_length, 1.0, 1e7))
    flown = np.isfinite(s)[..., None]
    sk = s[..., None]
    big = np.inf
    above = np.minimum.accumulate(np.where(flown & (sk >= h), sk, big), axis=-2)
    below = np.maximum.accumulate(np.where(flown & (sk <= h), sk, -big), axis=-2)
    if grid is not None:
        return _grid_conditional_variance(h, above, below, L, grid)
    a = (above - h) / L
    b = (h - below) / L
    with np.errstate(invalid="ignore", over="ignore"):
        bridge = 2.0 * np.sinh(a) * np.sinh(b) / np.sinh(a + b)
        v = np.where(
            np.isfinite(a) & np.isfinite(b),
            np.where((a == 0) | (b == 0), 0.0, bridge),
            np.where(np.isfinite(a), -np.expm1(-2.0 * a),
                     np.where(np.isfinite(b), -np.expm1(-2.0 * b), 1.0)),
        )
    # sinh overflow for gaps of hundreds of L: the bridge tends to 1
    return np.clip(np.nan_to_num(v, nan=1.0), 0.0, 1.0)


def _grid_conditional_variance(
    h: np.ndarray, above: np.ndarray, below: np.ndarray, L: float, grid: AltitudeGrid
) -> np.ndarray:
    """Var z(h) | z(above), z(below) for z Gauss-Markov on ``grid`` nodes, linear between
    them; ``above``/``below`` +-inf where there is no such sample (shapes broadcast with h)."""

    def nodes(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = np.clip((np.nan_to_num(x, posinf=0.0, neginf=0.0) - grid.start) / grid.step,
                    0.0, grid.count - 1.0)
        k = np.minimum(np.floor(u), grid.count - 2.0)
        return k, 1.0 - (u - k), u - k  # node index, weights of nodes k and k + 1

    def cov(p: tuple[np.ndarray, ...], q: tuple[np.ndarray, ...]) -> np.ndarray:
        kp, wp0, wp1 = p
        kq, wq0, wq1 = q
        out = 0.0
        for dp, wp in ((0.0, wp0), (1.0, wp1)):
            for dq, wq in ((0.0, wq0), (1.0, wq1)):
                out = out + wp * wq * np.exp(-np.abs(kp + dp - kq - dq) * grid.step / L)
        return out

    t = nodes(np.broadcast_to(h, above.shape))
    pa, pb = nodes(above), nodes(below)
    has_a, has_b = np.isfinite(above), np.isfinite(below)
    chh = cov(t, t)
    caa, cbb, cab = cov(pa, pa), cov(pb, pb), cov(pa, pb)
    cha, chb = cov(t, pa), cov(t, pb)
    with np.errstate(invalid="ignore", divide="ignore"):
        det = caa * cbb - cab * cab
        both = chh - (cbb * cha * cha - 2.0 * cab * cha * chb + caa * chb * chb) / det
        # a degenerate pair (both samples at one point): either one alone says it all
        both = np.where(det > 1e-12 * caa * cbb, both, chh - cha * cha / caa)
        only_a = chh - cha * cha / caa
        only_b = chh - chb * chb / cbb
    v = np.where(has_a & has_b, both,
                 np.where(has_a, only_a, np.where(has_b, only_b, chh)))
    return np.clip(np.nan_to_num(v, nan=1.0), 0.0, 1.0)


def relative_error_given_variance(
    target_altitudes: ArrayLike,
    variance: ArrayLike,
    rpscale: float = 1.0,
    n_samples: int = 20_000,
    seed: int = 0,
    n_table: int = 101,
) -> np.ndarray:
    """Mean absolute percent error [%] of the optimal density estimate (:func:`optimal_ratio`,
    the minimiser of the metric) when z at the target has conditional variance ``variance``
    (its conditional mean is then N(0, 1 - v) over cases).

    Monte Carlo (common random numbers, ``seed``) of true = 1 + x(m + sqrt(v) e) against
    pred = optimal_ratio(m), m = sqrt(1 - v) z0, x the split transform with the model's s(h) and
    ``rpscale``; tabulated per target on a uniform grid of sqrt(v) (``n_table`` points) and
    interpolated linearly in sqrt(v), because the error is close to proportional to it.
    ``variance`` has shape (..., K) for the K ``target_altitudes``.
    """
    rpscale = check_range("rpscale", rpscale, 0.0, RPSCALE_MAX)
    n = int(check_range("n_samples", n_samples, 1, 1e8))
    h = np.asarray(target_altitudes, dtype=float).ravel()
    v = np.clip(np.asarray(variance, dtype=float), 0.0, 1.0)
    if v.shape[-1:] != h.shape:
        raise ValueError(f"variance must end in the {h.size} target altitudes, got {v.shape}")
    rng = np.random.default_rng(check_seed(seed))
    z0 = rng.standard_normal(n)
    e = rng.standard_normal(n)
    u = np.linspace(0.0, 1.0, int(check_range("n_table", n_table, 2, 10_000)))
    table = np.zeros((h.size, u.size))
    for k, hk in enumerate(h):
        s = float(relative_sigma(hk))
        for j, uj in enumerate(u[1:], start=1):
            table[k, j] = _optimal_error_pct(float(uj), s, rpscale, z0, e)
    x = np.sqrt(v) * (u.size - 1)
    j = np.clip(np.floor(x).astype(np.int64), 0, u.size - 2)
    w = x - j
    kk = np.broadcast_to(np.arange(h.size), v.shape)
    return table[kk, j] * (1.0 - w) + table[kk, j + 1] * w


def sampled_ideal_relative_error(
    target_altitudes: ArrayLike,
    sample_altitudes: ArrayLike,
    rpscale: float = 1.0,
    n_samples: int = 20_000,
    seed: int = 0,
    correlation_length: float = CORRELATION_LENGTH,
    grid: AltitudeGrid | None = None,
) -> np.ndarray:
    """Irreducible mean percent error [%] of any estimator fed noiseless 1 Hz measurements.

    The ideal predictor knows the case's mean profile (dust, wave offset) and z exactly at each
    sampled altitude; its error at a target altitude is that of the metric's minimiser (the
    1/rho-weighted conditional median, :func:`optimal_ratio`) given the
    nearest samples above and below (:func:`sampled_conditional_variance`). Result shape
    (..., T, K) for ``sample_altitudes`` (..., T) and K ``target_altitudes``: the bound after
    each step. Between samples it is the bridge error (~5 % at 60-80 km at perturbation scale 2,
    where 1 Hz samples are ~1.5 km apart); ahead of the vehicle it is
    :func:`ideal_relative_error`. ``grid``: the truth realised on grid nodes and linear in
    between (see :func:`sampled_conditional_variance`).
    """
    v = sampled_conditional_variance(target_altitudes, sample_altitudes, correlation_length,
                                     grid)
    return relative_error_given_variance(target_altitudes, v, rpscale, n_samples, seed)
