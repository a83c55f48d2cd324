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

import numpy as np
from numba import njit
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
from rhoguide.errors import check_range, check_seed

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


@njit(cache=True, nogil=True)
def split_deviation_scalar(z: float, sigma: float, rpscale: float) -> float:
    """:func:`split_deviation` of one value, for compiled loops (the same rule and clip;
    tested equal)."""
    x = rpscale * z * (sigma if z >= 0.0 else sigma / (1.0 + sigma))
    return min(max(x, CLIP_LOW - 1.0), CLIP_HIGH - 1.0)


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
    return _dust_from_log_ratio(_dust_log_ratio(altitude), dust)


def _dust_log_ratio(altitude: ArrayLike) -> np.ndarray:
    """ln(rho(tau=3) / rho(tau=0.1)) at ``altitude`` [m]: the altitude part of ``dust_factor``."""
    hk = np.clip(np.asarray(altitude, dtype=float) / KM, _DUST_H_KM[0], _DUST_H_KM[-1])
    return _DUST_LOG(hk)


def _dust_from_log_ratio(log_ratio: np.ndarray, dust: float) -> np.ndarray:
    return np.exp((dust - DUST_MIN) / (3.0 - DUST_MIN) * log_ratio)


def wave_factor(altitude: ArrayLike, wave_offset: float) -> np.ndarray:
    """GRAM mean wave offset W = 1 + f(h) (A0 - 1), f = exp((h - 100 km)/20 km), 1 above 100 km.

    W is floored at WAVE_FLOOR = 0.1 so that A0 < 0.1 (A0 = 0 would empty the atmosphere above
    100 km) keeps a positive density; 0.1 is the factor of GRAM's own density clip.
    """
    return _wave_from_shape(_wave_shape(altitude), wave_offset)


def _wave_shape(altitude: ArrayLike) -> np.ndarray:
    """f(h) = exp((min(h, 100 km) - 100 km) / 20 km): the altitude part of ``wave_factor``."""
    hk = np.asarray(altitude, dtype=float) / KM
    return np.exp((np.minimum(hk, 100.0) - 100.0) / 20.0)


def _wave_from_shape(shape: np.ndarray, wave_offset: float) -> np.ndarray:
    return np.maximum(1.0 + shape * (wave_offset - 1.0), WAVE_FLOOR)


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


@lru_cache(maxsize=1)
def _truth_grid_shapes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The altitude-only parts of every column on TRUTH_GRID, computed once: the dust
    log-ratio (``dust_factor``), the wave-offset shape (``wave_factor``) and GRAM's relative
    sigma (``relative_sigma``). Read-only."""
    h = TRUTH_GRID.values
    out = (_dust_log_ratio(h), _wave_shape(h), relative_sigma(h))
    for a in out:
        a.setflags(write=False)
    return out


@lru_cache(maxsize=16)
def _fitted_mean_density(latitude: float) -> np.ndarray:
    """exp(``fitted_mean_log_density``) on TRUTH_GRID, cached by latitude: the part of the mean
    that a campaign's cases share (their dust and wave offset differ case by case)."""
    out = np.exp(fitted_mean_log_density(TRUTH_GRID.values, latitude))
    out.setflags(write=False)
    return out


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
    dust_log, wave_shape, _ = _truth_grid_shapes()
    rho = _fitted_mean_density(latitude) * _dust_from_log_ratio(dust_log, dust)
    p = hydrostatic_pressure(h, rho)
    t = p / (rho * R_GAS_MARS)
    if thermal[0] != 0.0 or thermal[1] != 0.0:
        rho, p, t = _rethermalise(h, p, t, thermal_factor(h, *thermal))
    w = _wave_from_shape(wave_shape, wave_offset)
    out = (rho * w, p * w, t)
    for a in out:
        a.setflags(write=False)
    return out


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
        self.thermal_seed = check_seed(thermal_seed, "thermal_seed")
        self.wave_offset = check_range("wave_offset", wave_offset, 0.0, 3.0)
        self.seed = check_seed(seed)
        self.rpscale = check_range("rpscale", rpscale, 0.0, RPSCALE_MAX)
        self.latitude = check_range("latitude", latitude, -math.pi / 2, math.pi / 2, "rad")
        self.longitude = check_range("longitude", longitude, -2 * math.pi, 2 * math.pi, "rad")
        self.correlation_length = CORRELATION_LENGTH
        rho_m, p_m, t_m = _mean_arrays(
            self.dust, self.wave_offset, self.latitude,
            (float(self.thermal_offset), float(self.thermal_sd), self.thermal_seed))
        self._mean_profile = (rho_m, p_m, t_m)
        self._mean: AtmosphereTable | None = None  # built by mean_state when first asked
        z = gauss_markov(TRUTH_GRID, self.correlation_length, np.random.default_rng(self.seed))
        sig = _truth_grid_shapes()[2]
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
        if self._mean is None:
            rho_m, p_m, t_m = self._mean_profile
            self._mean = AtmosphereTable(TRUTH_GRID, rho_m, p_m, t_m, sound_speed(t_m))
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
    return _ar1_top_down(e, a, math.sqrt(1.0 - a * a))


@njit(cache=True, nogil=True)
def _ar1_top_down(e: np.ndarray, a: float, b: float) -> np.ndarray:
    """z[-1] = e[-1]; z[i] = a z[i+1] + b e[i] downward (the recursion of ``gauss_markov``)."""
    z = np.empty(e.shape[0])
    z[-1] = e[-1]
    for i in range(e.shape[0] - 2, -1, -1):
        z[i] = a * z[i + 1] + b * e[i]
    return z
