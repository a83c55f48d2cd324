"""Predicted range-to-go of the planar predictor with the drag-scaled step against the uniform
0.005 (issue 14, docs/results.md "Second round").

    .venv/bin/python scripts/predictor_step_error.py [N]

Flies the first N (default 60) paper-dispersion cases of seed 3 with the oracle, then at six
points of each guided flight (0, 25, 50, 75, 90, 97 % of the guided time) solves sigma0 with the
uniform step, predicts the range-to-go at that sigma0 with each step setting (``STEPS``) and
prints the mean and largest difference from the uniform step's prediction [m], and the RK4
steps per prediction."""

from __future__ import annotations

import sys

import numpy as np

from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
from rhoguide.campaign.truth import truth_site
from rhoguide.constants import G0_MARS, R_MARS, VELOCITY_SCALE
from rhoguide.estimators.base import EstimatorContext
from rhoguide.estimators.classical import OracleEstimator
from rhoguide.frames import great_circle
from rhoguide.guidance._predictor import predict_planar_drag
from rhoguide.guidance.fnpeg import FNPEG, GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle

#: (predictor_energy_step, predictor_step_drag [m/s^2]); the first is the reference.
STEPS = ((0.005, 0.0), (0.02, 2.0), (0.02, 4.0), (0.02, 8.0), (0.05, 4.0), (0.02, 0.0))


def main(n: int) -> None:
    m, v = Mission(), Vehicle()
    spec = DispersionSpec.paper()
    tabs = [truth_table(draw(spec, 3, i), spec, *truth_site(m)) for i in range(n)]
    res = simulate(m, v, GuidanceConfig(), tabs, OracleEstimator(), record=True)
    est = OracleEstimator()
    est.reset(n, EstimatorContext(v, tabs))
    od = est.density()
    ref_cfg = GuidanceConfig(predictor_step_drag=0.0)
    fine = ref_cfg.energy_step
    for frac in (0.0, 0.25, 0.5, 0.75, 0.9, 0.97):
        k = (res.guidance_start + frac * (res.length - 1 - res.guidance_start)).astype(int)
        nav = res.nav[np.arange(n), k]
        g = FNPEG(m, v, ref_cfg)
        g.reset(n)
        g.command(nav, od, np.ones(n, bool))
        r, lon, lat, vel, gam = (nav[:, j] for j in range(5))
        e = R_MARS / r - 0.5 * (vel / VELOCITY_SCALE) ** 2
        s_togo, _ = great_circle(lon, lat, m.target_longitude, m.target_latitude)
        z = {}
        for coarse, drag in STEPS:
            de_f = coarse if drag == 0.0 else fine
            z[(coarse, drag)] = np.array([
                predict_planar_drag(g.sigma0[i], r[i] / R_MARS, gam[i], s_togo[i], e[i],
                                    m.final_energy, ref_cfg.sigma_final, od.log_density[i],
                                    od.grid.start, od.grid.step, od.lift_scale[i],
                                    od.drag_scale[i], v.lift_to_drag,
                                    R_MARS / (2.0 * v.ballistic_coefficient), R_MARS,
                                    de_f, coarse, drag / G0_MARS, ref_cfg.ceiling) * R_MARS
                for i in range(n)])
        ref = z[STEPS[0]]
        line = f"{frac:4.2f} of the guided flight:"
        for key in STEPS[1:]:
            d = np.abs(z[key] - ref)
            line += f" | {key[0]}/{key[1]:g}: {np.mean(d):6.1f} / {np.max(d):6.1f}"
        print(line + "  (m, mean / max against the uniform 0.005)", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 60)
