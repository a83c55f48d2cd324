"""Post-shock stagnation pressure from the normal-shock relations (paper eq. for P_{0,2})."""

from __future__ import annotations

import numpy as np

from rhoguide.constants import GAMMA_MARS


def stagnation_pressure(pressure, mach, gamma: float = GAMMA_MARS) -> np.ndarray:
    """P_{0,2} [Pa] behind a normal shock from freestream static pressure [Pa] and Mach number.

    Paper: P02 = P01 [(g+1)M^2/((g-1)M^2+2)]^(g/(g-1)) [(g+1)/(2gM^2-(g-1))]^(1/(g-1)), with the
    freestream stagnation pressure P01 = P (1 + (g-1)/2 M^2)^(g/(g-1)) (isentropic). Valid for
    M >= 1; below M = 1 there is no shock and P02 = P01.
    """
    p = np.asarray(pressure, dtype=float)
    m = np.asarray(mach, dtype=float)
    g = gamma
    m2 = m * m
    p01 = p * (1.0 + 0.5 * (g - 1.0) * m2) ** (g / (g - 1.0))
    ms2 = np.maximum(m2, 1.0)
    ratio = ((g + 1.0) * ms2 / ((g - 1.0) * ms2 + 2.0)) ** (g / (g - 1.0)) * (
        (g + 1.0) / (2.0 * g * ms2 - (g - 1.0))
    ) ** (1.0 / (g - 1.0))
    return np.where(m2 >= 1.0, p01 * ratio, p01)


def hypersonic_pitot_factor(gamma: float = GAMMA_MARS) -> float:
    """lim_{M -> inf} P02 / (rho V^2) of :func:`stagnation_pressure` (Rayleigh pitot formula):
    ((g + 1)^2 / (4 g))^(g / (g - 1)) * 2 / (g + 1); 0.9403 for g = 1.28."""
    g = float(gamma)
    return ((g + 1.0) ** 2 / (4.0 * g)) ** (g / (g - 1.0)) * 2.0 / (g + 1.0)
