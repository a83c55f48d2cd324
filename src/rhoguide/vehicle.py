"""Entry vehicle: the paper's HIAD (Table 3)."""

from __future__ import annotations

from dataclasses import dataclass

from rhoguide.errors import check_range


@dataclass(frozen=True)
class Vehicle:
    """Aerodynamic vehicle with constant coefficients (hypersonic regime).

    Attributes:
        mass: entry mass [kg] (paper Table 3: 4.9e4).
        ballistic_coefficient: beta = m / (C_D A_ref) [kg/m^2] (paper Table 3: 155).
        lift_to_drag: trim L/D [-] (paper Table 3: 0.15).
        nose_radius: effective nose radius [m] for the stagnation-point heat rate (Sutton-Graves).
            The paper gives none. Default 4.0 m: half the base radius of a 70-deg sphere-cone
            HIAD whose reference area m / (beta C_D) = 211 m^2 (16.4 m diameter) follows from
            Table 3 with a hypersonic C_D of 1.5 (about the Newtonian value of a blunted
            70-deg cone); r_n / r_b = 0.5 is a common blunt sphere-cone bluntness, our choice
            (not from the paper or its HIAD reference, Hughes et al. 2011). The heat rate scales
            as r_n^-1/2: 3 m or 6 m change it by +15 % or -18 %. Does not enter the dynamics.
    """

    mass: float = 4.9e4
    ballistic_coefficient: float = 155.0
    lift_to_drag: float = 0.15
    nose_radius: float = 4.0

    def __post_init__(self) -> None:
        check_range("vehicle.mass", self.mass, 1.0, 1e7, "kg")
        check_range("vehicle.ballistic_coefficient", self.ballistic_coefficient, 1.0, 1e5, "kg/m^2")
        check_range("vehicle.lift_to_drag", self.lift_to_drag, 0.0, 3.0, "")
        check_range("vehicle.nose_radius", self.nose_radius, 0.01, 100.0, "m")
