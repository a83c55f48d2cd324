"""The streaming onboard density-estimator interface.

Estimators see the measurement vector (``rhoguide.sensors.FEATURES``) once per second and hand
the FNPEG predictor an ``OnboardDensity``. They never see the truth atmosphere, except those that
declare ``needs_truth = True`` (``oracle`` and ``ideal``, the bounds), which get it through
``EstimatorContext.truth``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from rhoguide.atmosphere.base import ONBOARD_GRID, AltitudeGrid
from rhoguide.constants import ACTIVATION_LOAD
from rhoguide.vehicle import Vehicle

if TYPE_CHECKING:
    from rhoguide.atmosphere.base import AtmosphereTable


@dataclass
class OnboardDensity:
    """What the predictor receives for N cases.

    Attributes:
        log_density: (N, grid.count) natural log of density [kg/m^3] on ``grid``.
        lift_scale: (N,) factor on modelled lift (fading-memory filter), else 1.
        drag_scale: (N,) factor on modelled drag, else 1.
        grid: the altitude grid of ``log_density`` (always ``ONBOARD_GRID``).
    """

    log_density: np.ndarray
    lift_scale: np.ndarray
    drag_scale: np.ndarray
    grid: AltitudeGrid = ONBOARD_GRID


@dataclass(frozen=True)
class EstimatorContext:
    """What an estimator is told about the flight: the vehicle, the truth (only for those
    that declare ``needs_truth``) and the sensed aerodynamic load [m/s^2] at which guidance
    starts (``GuidanceConfig.activation_load``)."""

    vehicle: Vehicle
    truth: Sequence[AtmosphereTable] | None = None
    activation_load: float = ACTIVATION_LOAD


class Estimator(ABC):
    """Batched, streaming density estimator."""

    name: ClassVar[str]
    needs_truth: ClassVar[bool] = False

    @abstractmethod
    def reset(self, n: int, context: EstimatorContext) -> None:
        """Start a new chunk of ``n`` cases."""

    @abstractmethod
    def update(self, measurements: np.ndarray, active: np.ndarray) -> None:
        """Take one 1 Hz measurement row per case ``(N, 10)``; rows with ``active`` False
        must be left untouched."""

    @abstractmethod
    def density(self) -> OnboardDensity:
        """The current density model for every case."""

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Per-case counters an estimator reports at the end of a flight (for example the
        guard's trips); campaigns store them as ``estimator_<key>`` per case. Default: none."""
        return {}
