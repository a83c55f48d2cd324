"""The reference mission (paper Table 4, docs/design.md s.1-2): entry state and target."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rhoguide.constants import DEG, G0_MARS, R_MARS
from rhoguide.errors import check_range
from rhoguide.frames import great_circle, spherical_to_cartesian

#: Entry flight-path angle found by ``rhoguide trim`` against the built-in model's nominal
#: atmosphere of the paper preset (dust 1.55, wave offset 2.0: the centre of Table 5; no
#: perturbation) at 46 deg N, with perfect
#: density knowledge, targeting a first bank sigma0 of 90 deg (docs/design.md s.2). Recorded from
#: ``rhoguide trim`` output; rerun it after changing the vehicle, the target or the atmosphere.
TRIMMED_GAMMA0_DEG = -15.65


@dataclass(frozen=True)
class Mission:
    """Entry interface and target (SI, radians). Paper Table 4; heading defaults to the
    great-circle azimuth to the target (70.0 deg; range 7.952 deg = 471.3 km, docs/design.md
    s.1)."""

    entry_altitude: float = 130e3
    entry_speed: float = 4000.0
    entry_longitude: float = 90.0 * DEG
    entry_latitude: float = 45.0 * DEG
    entry_flight_path_angle: float = TRIMMED_GAMMA0_DEG * DEG
    entry_heading: float | None = None
    target_altitude: float = 11e3
    target_speed: float = 1214.0
    target_longitude: float = 101.031 * DEG
    target_latitude: float = 47.203 * DEG

    def __post_init__(self) -> None:
        check_range("mission.entry_altitude", self.entry_altitude, 20e3, 400e3, "m")
        check_range("mission.entry_speed", self.entry_speed, 500.0, 12e3, "m/s")
        check_range("mission.entry_flight_path_angle", self.entry_flight_path_angle / DEG,
                    -60.0, 0.0, "deg")
        check_range("mission.target_altitude", self.target_altitude, 0.0, self.entry_altitude,
                    "m")
        check_range("mission.target_speed", self.target_speed, 50.0, self.entry_speed, "m/s")
        check_range("mission.entry_latitude", self.entry_latitude / DEG, -89.0, 89.0, "deg")
        check_range("mission.target_latitude", self.target_latitude / DEG, -89.0, 89.0, "deg")

    @property
    def heading(self) -> float:
        if self.entry_heading is not None:
            return float(self.entry_heading)
        return float(self.target_range_azimuth()[1])

    def target_range_azimuth(self) -> tuple[float, float]:
        """Great-circle angle [rad] and azimuth [rad] from the entry point to the target."""
        s, az = great_circle(self.entry_longitude, self.entry_latitude,
                             self.target_longitude, self.target_latitude)
        return float(s), float(az)

    def entry_spherical(self) -> np.ndarray:
        return np.array([R_MARS + self.entry_altitude, self.entry_longitude,
                         self.entry_latitude, self.entry_speed,
                         self.entry_flight_path_angle, self.heading])

    def entry_cartesian(self) -> np.ndarray:
        return spherical_to_cartesian(self.entry_spherical())

    @property
    def final_energy(self) -> float:
        """FNPEG energy e_f = 1/r~* - V~*^2/2 at the target conditions."""
        r = R_MARS + self.target_altitude
        return R_MARS / r - 0.5 * self.target_speed**2 / (G0_MARS * R_MARS)

    @property
    def entry_energy(self) -> float:
        r = R_MARS + self.entry_altitude
        return R_MARS / r - 0.5 * self.entry_speed**2 / (G0_MARS * R_MARS)

    def with_gamma0(self, gamma0: float) -> Mission:
        from dataclasses import replace

        return replace(self, entry_flight_path_angle=float(gamma0))
