"""The interface between the closed loop and a guidance law.

``simulation.simulate`` flies any object with this shape; FNPEG (``guidance.fnpeg``) is the
one the package ships and the default (a ``GuidanceConfig`` builds it). A guidance law sees
the navigation state and the estimator's onboard density only, never the truth.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from rhoguide.estimators.base import OnboardDensity


@runtime_checkable
class Guidance(Protocol):
    """A batched bank-angle guidance law over N cases.

    Attributes read by the loop after ``reset(n)``, each of shape (N,): ``bank`` (the current
    command [rad]), ``calls`` (guidance calls made), ``reversals`` (bank reversals),
    ``predictions`` (predictor integrations), ``first_sigma0`` (first solved bank magnitude
    [rad], NaN if none) and ``failed`` (True where the law could not produce a command).
    ``activation_load`` [m/s^2]: guidance starts once the sensed load reaches it.
    """

    bank: np.ndarray
    calls: np.ndarray
    reversals: np.ndarray
    predictions: np.ndarray
    first_sigma0: np.ndarray
    failed: np.ndarray

    @property
    def activation_load(self) -> float: ...

    def reset(self, n: int) -> None:
        """Start N new cases."""

    def command(self, nav: np.ndarray, density: OnboardDensity, calls: np.ndarray
                ) -> np.ndarray:
        """Update and return the bank command (N,) [rad] for the cases with ``calls`` True;
        ``nav`` (N, 6) is the spherical navigation state (r, lon, lat, V, gamma, psi)."""
