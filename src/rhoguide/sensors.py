"""The onboard measurement vector and the paper's measurement-noise model (Table 4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rhoguide.constants import DEG, G_EARTH

#: Columns of the measurement vector (paper eq. for x_i; theta = longitude, phi = latitude).
FEATURES: tuple[str, ...] = (
    "r",  # radius [m]
    "lon",  # longitude [rad]
    "lat",  # latitude [rad]
    "V",  # Mars-relative speed [m/s]
    "gamma",  # flight-path angle [rad]
    "psi",  # heading, clockwise from north [rad]
    "a_x",  # sensed aerodynamic acceleration, Mars-fixed axes [m/s^2]
    "a_y",
    "a_z",
    "log10_p02",  # log10 of post-shock stagnation pressure [log10 Pa]
)
N_FEATURES = len(FEATURES)


@dataclass(frozen=True)
class NoiseModel:
    """Zero-mean Gaussian i.i.d. noise, given as 3-sigma values (paper Table 4).

    ``p02_fraction`` is relative (1 % of P02), applied as a multiplicative factor.
    """

    r: float = 5.0  # [m]
    lon: float = 8.4e-5 * DEG  # [rad]
    lat: float = 8.4e-5 * DEG  # [rad]
    V: float = 1.0  # [m/s]
    gamma: float = 0.01 * DEG  # [rad]
    psi: float = 0.01 * DEG  # [rad]
    accel: float = 1e-7 * G_EARTH  # [m/s^2]
    p02_fraction: float = 0.01  # [-]

    def sigmas(self) -> np.ndarray:
        """One-sigma values per feature (P02 entry is the log10 sigma)."""
        three = np.array(
            [self.r, self.lon, self.lat, self.V, self.gamma, self.psi,
             self.accel, self.accel, self.accel, np.log10(1.0 + self.p02_fraction)]
        )
        return three / 3.0

    def apply(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Return a noisy copy of measurement rows ``x`` (..., 10)."""
        return x + rng.standard_normal(x.shape) * self.sigmas()
