"""Built-in stochastic Mars atmosphere, MarsGRAM's published algorithm (docs/design.md s.3).

Mean: a B-spline fit of ln(DENSAV) of the real MarsGRAM 2010 files (``_mars_mean.py``, made by
``scripts/fit_mars_mean.py``), linear in latitude between the files' latitudes (80S .. 80N, held
beyond), times a dust multiplier; pressure by hydrostatic integration of that mean from the top
down, temperature p / (rho R) (ideal CO2 gas); then the mean wave-offset multiplier on density
and pressure (not temperature). Random part: a standard-normal first-order Gauss-Markov process
z(h) with an 8.1 km correlation length, mapped through GRAM's split transform, scaled by
``rpscale``, clipped to [0.1, 10] x mean and applied isobarically (pressure kept, T = p/(rho R)).

Each atmosphere is one vertical column at (latitude, longitude), realised once on TRUTH_GRID.
Latitude selects the mean profile. Longitude is validated and recorded but does not change the
column: the fitted files are one longitude each, and GRAM's horizontal correlation term
(L_h = min(600, 30 + 0.01875 h^2) km) is neglected, which docs/design.md s.3 finds small along the
mission's ground track.
"""

from __future__ import annotations

import math
from functools import lru_cache
from numbers import Integral

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import BSpline, PchipInterpolator

from rhoguide.atmosphere import _mars_mean
from rhoguide.atmosphere.base import (
    CORRELATION_LENGTH,
    TRUTH_GRID,
    AltitudeGrid,
    Atmosphere,
    AtmosphereState,
    AtmosphereTable,
    hydrostatic_pressure,
    sound_speed,
)
from rhoguide.constants import DEG, KM, R_GAS_MARS
from rhoguide.errors import ConfigError, check_range

#: GRAM clips the perturbed density to [0.1, 10] x mean (docs/design.md s.3).
CLIP_LOW, CLIP_HIGH = 0.1, 10.0
#: GRAM caps the perturbation scale at 2 (docs/design.md s.3).
RPSCALE_MAX = 2.0
#: Floor of the wave-offset multiplier (see wave_factor).
WAVE_FLOOR = 0.1
#: Dust optical depth range of GRAM and the paper (docs/design.md s.3).
DUST_MIN, DUST_MAX = 0.1, 3.0

# Dust: measured rho(tau=3) / rho(tau=0.1) against altitude (docs/design.md s.3; "~2.2 at 70-80
# km").
# Interpolated with PCHIP in ln(ratio) (smooth, no overshoot), held at the end values outside
# 0..80 km (no measurement there), and scaled in tau: ln D = (tau - 0.1) / 2.9 * ln D(3).
_DUST_H_KM = np.array([0.0, 10.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0])
_DUST_RATIO = np.array([1.06, 0.95, 1.16, 1.63, 2.39, 2.90, 2.2, 2.2])
_DUST_LOG = PchipInterpolator(_DUST_H_KM, np.log(_DUST_RATIO), extrapolate=False)

_MEAN_LAT = np.asarray(_mars_mean.LATITUDES_DEG) * DEG
_MEAN_KNOTS = np.asarray(_mars_mean.KNOTS_KM, dtype=float) * KM
_MEAN_SPLINES = [BSpline(_MEAN_KNOTS, np.asarray(c), 3) for c in _mars_mean.COEFFICIENTS]
_FIT_LOW, _FIT_HIGH = float(_MEAN_KNOTS[0]), float(_MEAN_KNOTS[-1])


def relative_sigma(altitude: ArrayLike) -> np.ndarray:
    """GRAM's relative 1-sigma density perturbation s(h) (docs/design.md s.3), ``altitude`` in m.

    max(0.02, 0.30 exp((h - 100 km) / 35 km)) below 100 km, min(0.45, 0.30 + 0.005 (h - 100))
    (h in km) above.
    """
    hk = np.asarray(altitude, dtype=float) / KM
    low = np.maximum(0.02, 0.30 * np.exp((np.minimum(hk, 100.0) - 100.0) / 35.0))
    high = np.minimum(0.45, 0.30 + 0.005 * (hk - 100.0))
    return np.where(hk < 100.0, low, high)


def split_deviation(z: ArrayLike, sigma: ArrayLike, rpscale: float) -> np.ndarray:
    """Relative deviation x = rho/mean - 1 from z: rpscale z s (z >= 0), rpscale z s/(1+s) else.

    The result is clipped so that 1 + x lies in [0.1, 10] (GRAM's clip, docs/design.md s.3). The
    map is
    monotone in z, so it carries medians (not means) of z to medians of rho.
    """
    z = np.asarray(z, dtype=float)
    s = np.asarray(sigma, dtype=float)
    x = rpscale * z * np.where(z >= 0.0, s, s / (1.0 + s))
    return np.clip(x, CLIP_LOW - 1.0, CLIP_HIGH - 1.0)


def inverse_split_deviation(x: ArrayLike, sigma: ArrayLike, rpscale: float = 1.0) -> np.ndarray:
    """z from x = rho/mean - 1 (inverse of :func:`split_deviation` away from the clip)."""
    x = np.asarray(x, dtype=float)
    s = np.asarray(sigma, dtype=float)
    if rpscale == 0:
        return np.zeros(np.broadcast(x, s).shape)
    return np.where(x >= 0.0, x / s, x * (1.0 + s) / s) / rpscale


def dust_factor(altitude: ArrayLike, dust: float) -> np.ndarray:
    """Density multiplier of dust optical depth ``dust`` relative to tau = 0.1 (docs/design.md
    s.3)."""
    hk = np.clip(np.asarray(altitude, dtype=float) / KM, _DUST_H_KM[0], _DUST_H_KM[-1])
    return np.exp((dust - DUST_MIN) / (3.0 - DUST_MIN) * _DUST_LOG(hk))


def wave_factor(altitude: ArrayLike, wave_offset: float) -> np.ndarray:
    """GRAM mean wave offset W = 1 + f(h) (A0 - 1), f = exp((h - 100 km)/20 km), 1 above 100 km.

    W is floored at WAVE_FLOOR = 0.1 so that A0 < 0.1 (A0 = 0 would empty the atmosphere above
    100 km) keeps a positive density; 0.1 is the factor of GRAM's own density clip.
    """
    hk = np.asarray(altitude, dtype=float) / KM
    f = np.exp((np.minimum(hk, 100.0) - 100.0) / 20.0)
    return np.maximum(1.0 + f * (wave_offset - 1.0), WAVE_FLOOR)


def fitted_mean_log_density(altitude: ArrayLike, latitude: float) -> np.ndarray:
    """ln of the fitted MarsGRAM mean density (dust 0.1, no wave offset) [ln kg/m^3].

    Linear in latitude [rad] between the files (held beyond 80 deg); outside the fitted
    -5 .. 150 km, extrapolated linearly in ln(rho) with the spline's end slope.
    """
    h = np.asarray(altitude, dtype=float)
    hc = np.clip(h, _FIT_LOW, _FIT_HIGH)
    lat = float(np.clip(latitude, _MEAN_LAT[0], _MEAN_LAT[-1]))
    j = int(np.clip(np.searchsorted(_MEAN_LAT, lat) - 1, 0, len(_MEAN_LAT) - 2))
    w = (lat - _MEAN_LAT[j]) / (_MEAN_LAT[j + 1] - _MEAN_LAT[j])
    out = np.zeros_like(h)
    for k, wk in ((j, 1.0 - w), (j + 1, w)):
        if wk == 0.0:
            continue
        sp = _MEAN_SPLINES[k]
        slope = np.where(h < _FIT_LOW, sp(_FIT_LOW, 1), sp(_FIT_HIGH, 1))
        out += wk * (sp(hc) + slope * (h - hc))
    return out


#: Correlation length [m] of the thermal structure (``thermal_factor``): the vertical scale of
#: Mars' large-scale temperature structure (inversions, the polar warming), several times the
#: 8.1 km of GRAM's random perturbation.
THERMAL_CORRELATION_LENGTH = 20_000.0
#: Random cosines summed by ``thermal_factor`` (a random-Fourier-feature Gaussian process).
THERMAL_TERMS = 8
#: Bounds of the relative temperature change: a mean temperature below 0.4x or above 1.6x the
#: model's is outside Mars' climate (CO2 condensation near 145 K; the warmest dusty days).
THERMAL_LIMITS = (-0.6, 0.6)
#: Floor of the changed temperature [K]: below it CO2 condenses at martian pressures.
THERMAL_T_FLOOR = 100.0


def thermal_factor(altitude: ArrayLike, offset: float, sd: float, seed: int) -> np.ndarray:
    """Relative temperature change eps(h) = offset + sd * u(h) of a thermal-structure draw.

    u(h) is a unit-variance smooth Gaussian process with a squared-exponential correlation of
    length ``THERMAL_CORRELATION_LENGTH`` (``THERMAL_TERMS`` random cosines, seeded by
    ``seed``); eps is clipped to ``THERMAL_LIMITS``. ``sd == 0`` gives the constant offset.
    """
    h = np.asarray(altitude, dtype=float)
    eps = np.full(h.shape, float(offset))
    if sd > 0.0:
        rng = np.random.default_rng([int(seed), 7919])
        omega = rng.normal(0.0, 1.0 / THERMAL_CORRELATION_LENGTH, THERMAL_TERMS)
        phase = rng.uniform(0.0, 2.0 * math.pi, THERMAL_TERMS)
        u = np.sqrt(2.0 / THERMAL_TERMS) * np.cos(np.multiply.outer(h, omega) + phase).sum(-1)
        eps = eps + sd * u
    return np.clip(eps, *THERMAL_LIMITS)


def _rethermalise(h: np.ndarray, p: np.ndarray, t: np.ndarray, eps: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hydrostatic column at temperature t (1 + eps) with the pressure at h = 0 kept:
    d ln p / dh = -g / (R T') integrated by the trapezoid rule from the surface."""
    from rhoguide.atmosphere.base import gravity

    t2 = np.maximum(t * (1.0 + eps), THERMAL_T_FLOOR)
    f = -gravity(h) / (R_GAS_MARS * t2)
    lnp = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(h))])
    i0 = int(np.argmin(np.abs(h)))
    p2 = np.exp(lnp - lnp[i0] + np.log(p[i0]))
    return p2 / (R_GAS_MARS * t2), p2, t2


@lru_cache(maxsize=256)
def _mean_arrays(
    dust: float, wave_offset: float, latitude: float,
    thermal: tuple[float, float, int] = (0.0, 0.0, 0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean density, pressure, temperature on TRUTH_GRID (cached: many cases share a mean).

    ``thermal = (offset, sd, seed)``: the mean temperature times 1 + ``thermal_factor``, the
    column re-integrated hydrostatically with its surface pressure kept (before the wave
    offset); (0, 0, seed) leaves the mean unchanged."""
    h = TRUTH_GRID.values
    rho = np.exp(fitted_mean_log_density(h, latitude)) * dust_factor(h, dust)
    p = hydrostatic_pressure(h, rho)
    t = p / (rho * R_GAS_MARS)
    if thermal[0] != 0.0 or thermal[1] != 0.0:
        rho, p, t = _rethermalise(h, p, t, thermal_factor(h, *thermal))
    w = wave_factor(h, wave_offset)
    out = (rho * w, p * w, t)
    for a in out:
        a.setflags(write=False)
    return out


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, Integral) or int(seed) < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    return int(seed)


class MarsAtmosphere(Atmosphere):
    """MarsGRAM-like stochastic truth atmosphere (see the module docstring).

    Parameters: ``dust`` optical depth [0.1, 3]; ``wave_offset`` GRAM WaveA0 [0, 3];
    ``seed`` integer >= 0 (numpy Generator; same seed, same profile bit for bit);
    ``rpscale`` perturbation scale [0, 2]; ``latitude`` [rad], ``longitude`` [rad];
    ``thermal_offset`` and ``thermal_sd``: the mean profile's temperature changed by the
    relative amount :func:`thermal_factor` (offset plus a smooth random structure of standard
    deviation ``thermal_sd``, seeded by ``thermal_seed``) with the surface pressure kept, so
    that the whole column is re-derived hydrostatically: a colder atmosphere (a polar winter)
    is denser near the ground and much thinner aloft, a warmer one the reverse. GRAM has no
    such knob; real MarsGRAM columns at other sites and seasons differ from this model's mean
    in exactly this way (``docs/robustness.md``).
    """

    def __init__(
        self,
        dust: float = 0.1,
        wave_offset: float = 1.0,
        seed: int = 1,
        rpscale: float = 1.0,
        latitude: float = 46.0 * DEG,
        longitude: float = 95.0 * DEG,
        thermal_offset: float = 0.0,
        thermal_sd: float = 0.0,
        thermal_seed: int = 0,
    ) -> None:
        self.dust = check_range("dust", dust, DUST_MIN, DUST_MAX)
        self.thermal_offset = check_range("thermal_offset", thermal_offset, *THERMAL_LIMITS)
        self.thermal_sd = check_range("thermal_sd", thermal_sd, 0.0, THERMAL_LIMITS[1])
        self.thermal_seed = _check_seed(thermal_seed)
        self.wave_offset = check_range("wave_offset", wave_offset, 0.0, 3.0)
        self.seed = _check_seed(seed)
        self.rpscale = check_range("rpscale", rpscale, 0.0, RPSCALE_MAX)
        self.latitude = check_range("latitude", latitude, -math.pi / 2, math.pi / 2, "rad")
        self.longitude = check_range("longitude", longitude, -2 * math.pi, 2 * math.pi, "rad")
        self.correlation_length = CORRELATION_LENGTH
        rho_m, p_m, t_m = _mean_arrays(
            self.dust, self.wave_offset, self.latitude,
            (float(self.thermal_offset), float(self.thermal_sd), self.thermal_seed))
        self._mean = AtmosphereTable(TRUTH_GRID, rho_m, p_m, t_m, sound_speed(t_m))
        h = TRUTH_GRID.values
        z = gauss_markov(TRUTH_GRID, self.correlation_length, np.random.default_rng(self.seed))
        sig = relative_sigma(h)
        rho = rho_m * (1.0 + split_deviation(z, sig, self.rpscale))
        t = p_m / (rho * R_GAS_MARS)  # isobaric perturbation
        self._table = AtmosphereTable(
            TRUTH_GRID,
            rho,
            p_m,
            t,
            sound_speed(t),
            mean_density=rho_m,
            perturbation=z,
            relative_sigma=sig,
            rpscale=self.rpscale,
            correlation_length=self.correlation_length,
        )

    def __repr__(self) -> str:
        return (
            f"MarsAtmosphere(dust={self.dust!r}, wave_offset={self.wave_offset!r}, "
            f"seed={self.seed!r}, rpscale={self.rpscale!r}, latitude={self.latitude!r}, "
            f"longitude={self.longitude!r}"
            + (f", thermal_offset={self.thermal_offset!r}, thermal_sd={self.thermal_sd!r}, "
               f"thermal_seed={self.thermal_seed!r}"
               if self.thermal_offset or self.thermal_sd else "")
            + ")"
        )

    def state(self, altitude: ArrayLike) -> AtmosphereState:
        return self._table.state(altitude)

    def mean_state(self, altitude: ArrayLike) -> AtmosphereState:
        """The unperturbed state (dust and wave offset included, no random perturbation)."""
        return self._mean.state(altitude)

    def table(self, grid: AltitudeGrid = TRUTH_GRID) -> AtmosphereTable:
        """The realised profile; on TRUTH_GRID (default) the stored table itself."""
        return self._table.table(grid)


def gauss_markov(
    grid: AltitudeGrid, correlation_length: float, rng: np.random.Generator
) -> np.ndarray:
    """Stationary standard-normal first-order Gauss-Markov process on ``grid``, top down.

    z_top ~ N(0, 1); z <- a z + sqrt(1 - a^2) N(0, 1), a = exp(-step / L) (docs/design.md s.3).
    """
    e = rng.standard_normal(grid.count)
    a = math.exp(-grid.step / correlation_length)
    b = math.sqrt(1.0 - a * a)
    z = np.empty(grid.count)
    z[-1] = e[-1]
    for i in range(grid.count - 2, -1, -1):
        z[i] = a * z[i + 1] + b * e[i]
    return z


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
    rng = np.random.default_rng(_check_seed(seed))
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
    rng = np.random.default_rng(_check_seed(seed))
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
