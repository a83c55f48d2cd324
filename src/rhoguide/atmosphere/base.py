"""Atmosphere interfaces: altitude grids, states, the abstract model and the realised table.

Everything is SI: altitude [m] above the sphere of radius ``constants.R_MARS``, density
[kg/m^3], pressure [Pa], temperature [K], sound speed [m/s].
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from rhoguide.constants import GAMMA_MARS, MU_MARS, R_GAS_MARS, R_MARS

#: Vertical correlation length of MarsGRAM-like perturbations [m]: docs/design.md s.3, fitted on the
#: LAT*.txt.gz files (8.1 km, constant with altitude).
CORRELATION_LENGTH: float = 8.1e3


@dataclass(frozen=True)
class AltitudeGrid:
    """A uniform altitude grid: ``start + step * arange(count)`` [m]."""

    start: float
    step: float
    count: int

    def __post_init__(self) -> None:
        if not (np.isfinite(self.start) and np.isfinite(self.step) and self.step > 0):
            raise ValueError(f"AltitudeGrid needs finite start and step > 0, got {self}")
        if int(self.count) != self.count or self.count < 2:
            raise ValueError(f"AltitudeGrid needs an integer count >= 2, got {self.count!r}")

    @property
    def values(self) -> np.ndarray:
        """The grid altitudes [m], shape ``(count,)``."""
        return self.start + self.step * np.arange(self.count, dtype=float)

    @property
    def stop(self) -> float:
        """The last grid altitude [m]."""
        return self.start + self.step * (self.count - 1)


#: Truth tables: -2 .. 160 km every 250 m (architecture.md).
TRUTH_GRID = AltitudeGrid(-2_000.0, 250.0, 649)
#: What estimators hand guidance: 0 .. 160 km every 500 m (architecture.md).
ONBOARD_GRID = AltitudeGrid(0.0, 500.0, 321)


@dataclass(frozen=True)
class AtmosphereState:
    """Thermodynamic state; all arrays have the shape of the queried altitudes."""

    density: np.ndarray
    pressure: np.ndarray
    temperature: np.ndarray
    sound_speed: np.ndarray


def gravity(altitude: ArrayLike) -> np.ndarray:
    """Point-mass gravity mu / (R + h)^2 [m/s^2] (same field as the dynamics)."""
    return MU_MARS / (R_MARS + np.asarray(altitude, dtype=float)) ** 2


def sound_speed(temperature: ArrayLike) -> np.ndarray:
    """sqrt(gamma R T) [m/s], ideal CO2 gas (constants.GAMMA_MARS, R_GAS_MARS)."""
    return np.sqrt(GAMMA_MARS * R_GAS_MARS * np.asarray(temperature, dtype=float))


#: Largest scale height [m] assumed above a table's top: the isothermal CO2 scale height R T / g
#: at 340 K and g(160 km) = 3.4 m/s^2 (R = 188.9 J/(kg K)), hotter than Mars' exosphere
#: (about 200-300 K; Bougher et al., "The Mars thermosphere", in The Atmosphere and Climate of
#: Mars, Cambridge University Press, 2017).
TOP_SCALE_HEIGHT_MAX = 19e3


def hydrostatic_pressure(altitude: np.ndarray, density: np.ndarray) -> np.ndarray:
    """Pressure [Pa] by integrating dp/dh = -rho g from the top down.

    ``altitude`` ascending, 1-D. Between nodes density is taken log-linear (exact for an
    exponential layer) with gravity at the segment midpoint; above the top the atmosphere is
    continued exponentially with the top segment's scale height, so p_top = rho_top g_top H_top.
    """
    h = np.asarray(altitude, dtype=float)
    rho = np.asarray(density, dtype=float)
    dh = np.diff(h)
    la, lb = np.log(rho[:-1]), np.log(rho[1:])
    dl = la - lb
    small = np.abs(dl) < 1e-9
    # integral of a log-linear rho over a segment: (rho_a - rho_b) dh / ln(rho_a / rho_b)
    log_mean = (rho[:-1] - rho[1:]) / np.where(small, 1.0, dl)
    mean_rho = np.where(small, 0.5 * (rho[:-1] + rho[1:]), log_mean)
    seg = mean_rho * dh * gravity(0.5 * (h[:-1] + h[1:]))
    # end scale height [m], bounded: a table whose top segment does not decay (a perturbed
    # profile can rise over its last kilometre) would otherwise put a near-infinite column of
    # gas above the top and a static pressure of tens of Pa at every altitude
    decaying = dl[-1] > dh[-1] / TOP_SCALE_HEIGHT_MAX
    h_top = dh[-1] / float(dl[-1]) if decaying else TOP_SCALE_HEIGHT_MAX
    p = np.empty_like(h)
    p[-1] = rho[-1] * gravity(h[-1]) * h_top
    p[:-1] = p[-1] + np.cumsum(seg[::-1])[::-1]
    return p


def _interp_weights(grid: AltitudeGrid, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = (h - grid.start) / grid.step
    i = np.clip(np.floor(u), 0, grid.count - 2).astype(np.intp)
    return i, u - i  # w outside [0, 1] extrapolates with the end segment's slope


def _readonly(a: ArrayLike | None, count: int, name: str) -> np.ndarray | None:
    if a is None:
        return None
    arr = np.array(a, dtype=float)
    if arr.shape != (count,):
        raise ValueError(f"AtmosphereTable.{name} must have shape ({count},), got {arr.shape}")
    arr.setflags(write=False)
    return arr


class Atmosphere(ABC):
    """An atmosphere model: a thermodynamic state as a function of altitude."""

    @abstractmethod
    def state(self, altitude: ArrayLike) -> AtmosphereState:
        """State at ``altitude`` [m], vectorised over any array shape."""

    def density(self, altitude: ArrayLike) -> np.ndarray:
        """Density [kg/m^3] at ``altitude`` [m]."""
        return self.state(altitude).density

    def table(self, grid: AltitudeGrid = TRUTH_GRID) -> AtmosphereTable:
        """The model sampled on ``grid`` (no mean/perturbation information by default)."""
        h = grid.values
        s = self.state(h)
        return AtmosphereTable(grid, s.density, s.pressure, s.temperature, s.sound_speed)


@dataclass(frozen=True, eq=False)
class AtmosphereTable(Atmosphere):
    """A realised profile on a uniform grid; arrays are ``(grid.count,)`` and read-only.

    ``state()`` interpolates ln(density) and ln(pressure) linearly, temperature linearly, and
    returns sound speed sqrt(gamma R T). Outside the grid ln(density) and ln(pressure) are
    extrapolated linearly with the end segment's slope; temperature is held at its end value.
    """

    grid: AltitudeGrid
    # field() without a default: else the inherited density() method would become the default.
    density: np.ndarray = field()  # type: ignore[assignment]  # array shadows Atmosphere.density
    pressure: np.ndarray
    temperature: np.ndarray
    sound_speed: np.ndarray
    mean_density: np.ndarray | None = None
    perturbation: np.ndarray | None = None
    relative_sigma: np.ndarray | None = None
    rpscale: float = 1.0
    correlation_length: float = CORRELATION_LENGTH
    _log_density: np.ndarray = field(init=False, repr=False)
    _log_pressure: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.grid.count
        for name in (
            "density",
            "pressure",
            "temperature",
            "sound_speed",
            "mean_density",
            "perturbation",
            "relative_sigma",
        ):
            object.__setattr__(self, name, _readonly(getattr(self, name), n, name))
        for name in ("density", "pressure", "temperature"):
            v = getattr(self, name)
            if not (np.isfinite(v).all() and (v > 0).all()):
                raise ValueError(f"AtmosphereTable.{name} must be finite and positive")
        object.__setattr__(self, "rpscale", float(self.rpscale))
        object.__setattr__(self, "correlation_length", float(self.correlation_length))
        object.__setattr__(self, "_log_density", np.log(self.density))
        object.__setattr__(self, "_log_pressure", np.log(self.pressure))

    @classmethod
    def from_profile(
        cls,
        grid: AltitudeGrid,
        density: ArrayLike,
        pressure: ArrayLike | None = None,
        temperature: ArrayLike | None = None,
        **extra: object,
    ) -> AtmosphereTable:
        """Build a table, filling pressure by hydrostatics and temperature by p / (rho R)."""
        rho = np.asarray(density, dtype=float)
        p = hydrostatic_pressure(grid.values, rho) if pressure is None else np.asarray(pressure)
        t = p / (rho * R_GAS_MARS) if temperature is None else np.asarray(temperature, float)
        return cls(grid, rho, p, t, sound_speed(t), **extra)  # type: ignore[arg-type]

    @property
    def altitude(self) -> np.ndarray:
        """Grid altitudes [m]."""
        return self.grid.values

    def _lerp(self, values: np.ndarray, h: np.ndarray, clamp: bool) -> np.ndarray:
        i, w = _interp_weights(self.grid, h)
        if clamp:
            w = np.clip(w, 0.0, 1.0)
        return values[i] + w * (values[i + 1] - values[i])

    def log_density(self, altitude: ArrayLike) -> np.ndarray:
        """ln(density [kg/m^3]) at ``altitude`` [m] (linear, end-slope extrapolation)."""
        return self._lerp(self._log_density, np.asarray(altitude, dtype=float), clamp=False)

    def state(self, altitude: ArrayLike) -> AtmosphereState:
        h = np.asarray(altitude, dtype=float)
        t = self._lerp(self.temperature, h, clamp=True)
        return AtmosphereState(
            density=np.exp(self._lerp(self._log_density, h, clamp=False)),
            pressure=np.exp(self._lerp(self._log_pressure, h, clamp=False)),
            temperature=t,
            sound_speed=sound_speed(t),
        )

    def density_at(self, altitude: ArrayLike) -> np.ndarray:
        """Density [kg/m^3] at ``altitude`` (the method; the ``density`` field is the array)."""
        return np.exp(self.log_density(altitude))

    def table(self, grid: AltitudeGrid = TRUTH_GRID) -> AtmosphereTable:
        """This table itself on its own grid, else resampled (auxiliary fields interpolated)."""
        if grid == self.grid:
            return self
        h = grid.values
        s = self.state(h)

        def aux(a: np.ndarray | None, log: bool = False) -> np.ndarray | None:
            if a is None:
                return None
            if log:
                return np.exp(self._lerp(np.log(a), h, clamp=False))
            return self._lerp(a, h, clamp=True)

        return AtmosphereTable(
            grid,
            s.density,
            s.pressure,
            s.temperature,
            s.sound_speed,
            mean_density=aux(self.mean_density, log=True),
            perturbation=aux(self.perturbation),
            relative_sigma=aux(self.relative_sigma),
            rpscale=self.rpscale,
            correlation_length=self.correlation_length,
        )


def stack_density(tables: Sequence[AtmosphereTable]) -> np.ndarray:
    """Stack ``table.density`` of tables on one common grid into an ``(N, M)`` array."""
    if not tables:
        return np.empty((0, TRUTH_GRID.count))
    grid = tables[0].grid
    for k, t in enumerate(tables):
        if t.grid != grid:
            raise ValueError(f"table {k} is on {t.grid}, expected {grid} like table 0")
    return np.stack([t.density for t in tables])
