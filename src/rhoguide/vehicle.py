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
    """

    mass: float = 4.9e4
    ballistic_coefficient: float = 155.0
    lift_to_drag: float = 0.15

    def __post_init__(self) -> None:
        check_range("vehicle.mass", self.mass, 1.0, 1e7, "kg")
        check_range("vehicle.ballistic_coefficient", self.ballistic_coefficient, 1.0, 1e5, "kg/m^2")
        check_range("vehicle.lift_to_drag", self.lift_to_drag, 0.0, 3.0, "")
