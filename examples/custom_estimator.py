"""Bring your own density estimator: a subclass of ``rhoguide.Estimator`` flying a
20-case campaign on 2 worker processes.

    python examples/custom_estimator.py [CASES] [WORKERS]

The estimator scales the paper's exponential model by the ratio of the density sensed
through drag to the model's, at the vehicle, held from the last measurement. The class lives
in this script; rhoguide ships it to its workers by value, so neither an importable module
nor an ``if __name__ == "__main__":`` guard is needed for the campaign. The guard below is
there for the command line, which flies the same class with
``rhoguide campaign --estimator examples/custom_estimator.py:ScaledExponential --cases 20
--workers 2`` and imports this file in every process (so the campaign must not run then).
"""

import sys

import numpy as np

import rhoguide
from rhoguide.atmosphere.base import ONBOARD_GRID


class ScaledExponential(rhoguide.Estimator):
    """Exponential model (rho0 2.63e-2 kg/m^3, scale height 10.15 km) times the sensed /
    modelled density ratio at the vehicle, updated once the sensed load exceeds 0.5 m/s^2."""

    name = "scaled-exponential"

    def __init__(self, rho0: float = 2.63e-2, scale_height: float = 10.15e3) -> None:
        self.rho0, self.scale_height = rho0, scale_height
        self.log_model = np.log(rho0) - ONBOARD_GRID.values / scale_height

    def reset(self, n, context):
        self.n, self.vehicle = n, context.vehicle
        self.log_scale = np.zeros(n)

    def update(self, measurements, active):
        from rhoguide.constants import R_MARS

        r, speed, acc = measurements[:, 0], measurements[:, 3], measurements[:, 6:9]
        load = np.linalg.norm(acc, axis=1)
        on = active & (load > 0.5)
        if not on.any():
            return
        v = self.vehicle
        # |L + D| = rho V^2 / (2 beta) sqrt(1 + (L/D)^2)  ->  the sensed density
        sensed = 2.0 * v.ballistic_coefficient * load[on] / (
            speed[on] ** 2 * np.sqrt(1.0 + v.lift_to_drag**2))
        modelled = np.log(self.rho0) - (r[on] - R_MARS) / self.scale_height
        self.log_scale[on] = np.log(sensed) - modelled

    def density(self):
        rows = self.log_model[None, :] + self.log_scale[:, None]
        return rhoguide.OnboardDensity(np.ascontiguousarray(rows), np.ones(self.n),
                                       np.ones(self.n))


if __name__ == "__main__":  # only for the command line's import: see the docstring
    args = sys.argv[1:]
    cases = int(args[0]) if args else 20
    workers = int(args[1]) if len(args) > 1 else 2
    result = rhoguide.campaign(estimator=ScaledExponential(), cases=cases, workers=workers,
                               chunk_size=max(1, cases // workers))
    s = result.summary()
    print(f"{s['estimator']}: {s['landed']} / {s['cases']} landed, miss mean "
          f"{s['mean_km']:.3f} km, p99 {s['p99_km']:.3f} km")
