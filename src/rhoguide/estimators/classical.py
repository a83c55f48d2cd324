"""The classical onboard estimators: exponential model, fading-memory filter, and the two
declared-exception bounds ``oracle`` (whole truth profile) and ``ideal`` (past truth and the
case's dispersion parameters; conditional expectation below the vehicle)."""

from __future__ import annotations

import numpy as np

from rhoguide.atmosphere import (
    ExponentialAtmosphere,
    conditional_density,
    relative_sigma,
)
from rhoguide.atmosphere.base import ONBOARD_GRID
from rhoguide.atmosphere.conditional import conditional_log_rows
from rhoguide.atmosphere.exponential import EXPONENTIAL_RHO0, EXPONENTIAL_SCALE_HEIGHT
from rhoguide.constants import ACTIVATION_LOAD, R_MARS
from rhoguide.errors import check_range
from rhoguide.estimators.base import Estimator, EstimatorContext, OnboardDensity
from rhoguide.estimators.guard import sensed_drag_lift
from rhoguide.estimators.registry import register


class ExponentialEstimator(Estimator):
    """The paper's onboard model rho = 2.63e-2 exp(-h / 10.15 km) (paper eq. 17); no update."""

    name = "exponential"

    def __init__(self, rho0: float = EXPONENTIAL_RHO0,
                 scale_height: float = EXPONENTIAL_SCALE_HEIGHT) -> None:
        self.model = ExponentialAtmosphere(rho0=rho0, scale_height=scale_height)
        self._row = np.log(self.model.density(ONBOARD_GRID.values))
        self.n = 0

    def reset(self, n: int, context: EstimatorContext) -> None:
        self.n = n
        self.context = context
        # a real (contiguous) array: the numba predictor is compiled for C-contiguous rows
        self._rows = np.tile(self._row, (n, 1))

    def update(self, measurements: np.ndarray, active: np.ndarray) -> None:
        return None

    def density(self) -> OnboardDensity:
        return OnboardDensity(self._rows, np.ones(self.n), np.ones(self.n))


class FadingMemoryEstimator(ExponentialEstimator):
    """First-order fading-memory filter on the lift and drag ratios (paper eqs. 19-20).

    rho_L = L / L*, rho_D = D / D* with L, D the sensed lift and drag magnitudes and L*, D* those
    of the exponential model at the measured altitude and speed; filtered as
    x_n = x_{n-1} + (1 - beta)(rho - x_{n-1}), initial ratios 1, at every 1 Hz measurement
    once the sensed load reaches ``activation_load`` (default: the guidance's,
    ``EstimatorContext.activation_load``, so that the filter starts with the guidance calls),
    and used to scale the predictor's lift and drag.
    """

    name = "fading-memory"

    def __init__(self, beta: float = 0.9, activation_load: float | None = None,
                 **kw: float) -> None:
        super().__init__(**kw)
        self.beta = check_range("fading-memory.beta", beta, 0.0, 0.999999)
        self._own_load = None if activation_load is None else check_range(
            "fading-memory.activation_load", activation_load, 0.0, 1e3, "m/s^2")
        self.activation_load = ACTIVATION_LOAD if activation_load is None else activation_load

    def reset(self, n: int, context: EstimatorContext) -> None:
        super().reset(n, context)
        self.activation_load = (context.activation_load if self._own_load is None
                                else self._own_load)
        self.ratio_l = np.ones(n)
        self.ratio_d = np.ones(n)

    def update(self, measurements: np.ndarray, active: np.ndarray) -> None:
        m = measurements
        a = m[:, 6:9]
        on = active & (np.linalg.norm(a, axis=1) >= self.activation_load)
        if not on.any():
            return
        drag, lift = sensed_drag_lift(m[on])
        veh = self.context.vehicle
        d_model = self.model.density(m[on, 0] - R_MARS) * m[on, 3] ** 2 / (
            2.0 * veh.ballistic_coefficient
        )
        l_model = veh.lift_to_drag * d_model
        g = 1.0 - self.beta
        self.ratio_d[on] += g * (drag / d_model - self.ratio_d[on])
        self.ratio_l[on] += g * (lift / l_model - self.ratio_l[on])

    def density(self) -> OnboardDensity:
        od = super().density()
        return OnboardDensity(od.log_density, self.ratio_l.copy(), self.ratio_d.copy())


class OracleEstimator(Estimator):
    """Perfect knowledge of the whole truth profile, future included: the bound for guidance.

    Declared exception: reads the truth atmosphere through ``EstimatorContext.truth``.
    """

    name = "oracle"
    needs_truth = True

    def reset(self, n: int, context: EstimatorContext) -> None:
        if context.truth is None or len(context.truth) != n:
            raise ValueError("the oracle estimator needs one truth table per case")
        self._rows = np.stack([t.log_density(ONBOARD_GRID.values) for t in context.truth])
        self.n = n

    def update(self, measurements: np.ndarray, active: np.ndarray) -> None:
        return None

    def density(self) -> OnboardDensity:
        return OnboardDensity(self._rows, np.ones(self.n), np.ones(self.n))


class IdealEstimator(Estimator):
    """The best causal estimator: the exact truth at and above the vehicle, and below it the
    conditional expectation of the random perturbation given the profile above (docs/design.md
    s.3-4).

    Declared exception: knows the case's truth table (its mean profile, i.e. the dispersion
    parameters, and its perturbation) but uses only the part already flown through, via
    ``rhoguide.atmosphere.conditional_density`` (vectorised here over all cases when every
    table carries its perturbation; the per-case function otherwise). The lowest altitude
    reached so far is tracked from the measurements.
    """

    name = "ideal"
    needs_truth = True

    def reset(self, n: int, context: EstimatorContext) -> None:
        if context.truth is None or len(context.truth) != n:
            raise ValueError("the ideal estimator needs one truth table per case")
        self.truth = list(context.truth)
        self.n = n
        self.lowest = np.full(n, np.inf)
        g = ONBOARD_GRID.values
        self._rows = np.stack([t.log_density(g) for t in self.truth])
        self._truth_rows = self._rows.copy()
        self._h_at = np.full(n, np.nan)
        self._batched = all(t.mean_density is not None and t.perturbation is not None
                            for t in self.truth)
        if self._batched:
            grid = self.truth[0].grid
            if any(t.grid != grid for t in self.truth):
                self._batched = False
        if self._batched:
            tg = grid.values
            self._tgrid = grid
            self._mean_rows = np.log(np.stack([np.interp(g, tg, t.mean_density)
                                               for t in self.truth]))
            self._sigma_rows = np.stack([
                np.interp(g, tg, t.relative_sigma) if t.relative_sigma is not None
                else relative_sigma(g) for t in self.truth])
            self._z = np.stack([t.perturbation for t in self.truth])
            self._rp = np.array([t.rpscale for t in self.truth], dtype=float)
            self._corr = np.array([t.correlation_length for t in self.truth], dtype=float)

    def update(self, measurements: np.ndarray, active: np.ndarray) -> None:
        h = measurements[:, 0] - R_MARS
        self.lowest = np.where(active, np.minimum(self.lowest, h), self.lowest)

    def density(self) -> OnboardDensity:
        g = ONBOARD_GRID.values
        todo = np.flatnonzero(np.isfinite(self.lowest) & (self.lowest != self._h_at))
        if todo.size and self._batched:
            tg = self._tgrid
            conditional_log_rows(self._rows, self._truth_rows, self._mean_rows,
                                 self._sigma_rows, self._z, self._rp, self._corr, self.lowest,
                                 todo, g, float(tg.start), float(tg.step))
        elif todo.size:
            for i in todo:
                self._rows[i] = np.log(conditional_density(self.truth[i], self.lowest[i], g))
        self._h_at[todo] = self.lowest[todo]
        return OnboardDensity(self._rows, np.ones(self.n), np.ones(self.n))


register("exponential", ExponentialEstimator)
register("fading-memory", FadingMemoryEstimator)
register("oracle", OracleEstimator)
register("ideal", IdealEstimator)
