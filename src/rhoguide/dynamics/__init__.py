"""Truth dynamics: Mars-fixed Cartesian equations of motion, RK4, sensed acceleration, P02."""

from rhoguide.dynamics.eom import (
    energy,
    propagate,
    rk4_step,
    sensed_acceleration,
    state_derivative,
)
from rhoguide.dynamics.shock import stagnation_pressure

__all__ = [
    "energy",
    "propagate",
    "rk4_step",
    "sensed_acceleration",
    "stagnation_pressure",
    "state_derivative",
]
