"""Predicted final crossrange with a coarser lateral energy step against the longitudinal
solve's 0.005 (issue 11, docs/results.md "Cost").

    .venv/bin/python scripts/lateral_step_error.py [N]

Flies the first N (default 60) paper-dispersion cases of seed 3 with the predictive channel
and the oracle, then at six points of each guided flight (0, 25, 50, 75, 90, 97 % of the
guided time) makes one fresh guidance call per lateral step setting (``STEPS``: uniform, or
scaled by the drag) and prints the mean and largest difference of the reverse-now and hold
predictions from those at the uniform step 0.005, and the integration steps per prediction."""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
from rhoguide.campaign.truth import truth_site
from rhoguide.constants import R_MARS
from rhoguide.estimators.base import EstimatorContext
from rhoguide.estimators.classical import OracleEstimator
from rhoguide.guidance.fnpeg import FNPEG, GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle

#: (lateral_energy_step, lateral_step_drag [m/s^2]): the reference (uniform 0.005), uniform
#: coarse steps, and coarse steps scaled by the drag (fine below the drag given).
STEPS = ((0.005, 0.0), (0.01, 0.0), (0.02, 0.0), (0.02, 2.0), (0.02, 4.0), (0.02, 8.0),
         (0.04, 2.0), (0.08, 1.0),
         (0.05, 4.0))


def main(n: int) -> None:
    spec = DispersionSpec.paper()
    site = truth_site(Mission())
    tabs = [truth_table(draw(spec, 3, i), spec, *site) for i in range(n)]
    cfg = GuidanceConfig(lateral="predictive")
    res = simulate(Mission(), Vehicle(), cfg, tabs, OracleEstimator(), record=True)
    est = OracleEstimator()
    est.reset(n, EstimatorContext(Vehicle(), tabs))
    dens = est.density()
    for frac in (0.0, 0.25, 0.5, 0.75, 0.9, 0.97):
        k = (res.guidance_start + frac * (res.length - 1 - res.guidance_start)).astype(int)
        nav = res.nav[np.arange(n), k]
        out = {}
        for de in STEPS:
            # max_reversals 2: the hold prediction is made (it is skipped for the last one)
            g = FNPEG(Mission(), Vehicle(), replace(cfg, lateral_energy_step=de[0],
                                                    lateral_step_drag=de[1], max_reversals=2))
            g.reset(n)
            g.command(nav, dens, np.ones(n, bool))  # compiles; the second call is timed
            g.reset(n)
            t0 = time.perf_counter()
            g.command(nav, dens, np.ones(n, bool))
            out[de] = (g.cross_reverse * R_MARS, g.cross_hold * R_MARS,
                       time.perf_counter() - t0)
        ref = out[STEPS[0]]
        med = np.median(np.abs(ref[0]))
        line = f"{frac:4.2f} of the guided flight, median |reverse-now| {med:6.0f} m:"
        for de in STEPS[1:]:
            er = np.abs(out[de][0] - ref[0])
            eh = np.abs(out[de][1] - ref[1])
            line += (f" | {de[0]}/{de[1]:g}: reverse {np.nanmean(er):6.1f} / {np.nanmax(er):6.1f},"
                     f" hold {np.nanmean(eh):6.1f} / {np.nanmax(eh):6.1f},"
                     f" call {out[de][2] / ref[2]:4.2f}x")
        print(line + "  (m, mean / max; call time against the reference)", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 60)
