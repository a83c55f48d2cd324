"""The paper's onboard exponential atmosphere, rho = rho0 exp(-h / H)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from rhoguide.atmosphere.base import Atmosphere, AtmosphereState, sound_speed
from rhoguide.constants import G0_MARS, R_GAS_MARS
from rhoguide.errors import check_range

#: The paper's onboard exponential model, eq. (exp_dens): rho = 2.63e-2 exp(-h / 10.15 km).
EXPONENTIAL_RHO0: float = 2.63e-2  # [kg/m^3]
EXPONENTIAL_SCALE_HEIGHT: float = 10.15e3  # [m]


class ExponentialAtmosphere(Atmosphere):
    """rho(h) = rho0 exp(-h / H), the paper's onboard model (eq. exp_dens: 2.63e-2, 10.15 km).

    It is isothermal with the temperature that makes it hydrostatic in a uniform gravity field
    g0 = constants.G0_MARS: T = g0 H / R (199.5 K for the defaults), p = rho R T, so that
    dp/dh = -rho g0 exactly.
    """

    def __init__(self, rho0: float = EXPONENTIAL_RHO0,
                 scale_height: float = EXPONENTIAL_SCALE_HEIGHT) -> None:
        self.rho0 = check_range("rho0", rho0, 1e-6, 10.0, "kg/m^3")
        self.scale_height = check_range("scale_height", scale_height, 1e3, 1e5, "m")
        self.temperature = G0_MARS * self.scale_height / R_GAS_MARS

    def __repr__(self) -> str:
        return f"ExponentialAtmosphere(rho0={self.rho0!r}, scale_height={self.scale_height!r})"

    def state(self, altitude: ArrayLike) -> AtmosphereState:
        h = np.asarray(altitude, dtype=float)
        rho = self.rho0 * np.exp(-h / self.scale_height)
        t = np.full_like(rho, self.temperature)
        return AtmosphereState(rho, rho * R_GAS_MARS * t, t, sound_speed(t))
