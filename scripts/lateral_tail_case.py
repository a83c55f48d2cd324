"""Fly campaign cases alone and print the guidance history (issue 11, docs/results.md).

    .venv/bin/python scripts/lateral_tail_case.py SEED CASES [GUIDANCE_JSON]

CASES: comma-separated case indices of a paper-dispersion campaign with seed SEED (case i
draws from (SEED, i), so these are the campaign's cases). Flies them with the ``lstm``
estimator (its runaway guard on, the default), once per lateral channel, and prints per case
the miss, signed downrange (+ undershoot) and crossrange, reversals and the guard's
counters, then every 5th guidance call and the last 25: altitude, sigma0, bank command,
predicted range-to-go z, the predicted final crossrange for reversing now (xr) and holding
(xh), the reversals so far and "FB" where the guard flies the fallback. GUIDANCE_JSON:
GuidanceConfig overrides for both channels."""

from __future__ import annotations

import json
import sys
from dataclasses import replace

from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
from rhoguide.campaign.truth import truth_site
from rhoguide.constants import DEG, R_MARS
from rhoguide.estimators import make_estimator
from rhoguide.guidance import fnpeg
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle


def main(seed: int, cases: list[int], overrides: dict) -> None:
    spec = DispersionSpec.paper()
    lat, lon = truth_site(Mission())
    tabs = [truth_table(draw(spec, seed, i), spec, lat, lon) for i in cases]
    log: list[dict] = []
    state: dict = {}
    orig = fnpeg.FNPEG.command

    def command(self, nav, density, calls):  # noqa: ANN001, ANN202
        out = orig(self, nav, density, calls)
        log.append(dict(h=(nav[:, 0] - R_MARS) / 1e3, sig0=self.sigma0 / DEG, bank=out / DEG,
                        xr=self.cross_reverse * R_MARS / 1e3, xh=self.cross_hold * R_MARS / 1e3,
                        z=self.last_z * R_MARS / 1e3, rev=self.reversals.copy(),
                        calls=calls.copy(), fb=state.get("fb")))
        return out

    fnpeg.FNPEG.command = command
    try:
        for lateral in ("deadband", "predictive"):
            log.clear()
            est = make_estimator("lstm")
            guard = getattr(est, "guard", None)
            if guard is not None:
                update = est.update

                def watched(m, a, _update=update, _guard=guard):  # noqa: ANN001, ANN202
                    _update(m, a)
                    state["fb"] = _guard.fallback.copy()

                est.update = watched
            res = simulate(Mission(), Vehicle(), replace(GuidanceConfig(lateral=lateral),
                                                         **overrides), tabs, est)
            diag = est.diagnostics()
            for j, i in enumerate(cases):
                print(f"{lateral} case {i}: miss {res.miss[j] / 1e3:.3f} km, downrange "
                      f"{res.range_to_go[j] / 1e3:+.3f}, crossrange {res.crossrange[j] / 1e3:+.3f}"
                      f", reversals {res.reversals[j]}, "
                      + ", ".join(f"{k} {v[j]:.3g}" for k, v in diag.items()))
                rows = [r for r in log if r["calls"][j]]
                for k, r in enumerate(rows):
                    if k % 5 == 0 or k > len(rows) - 25:
                        fb = "FB" if r["fb"] is not None and r["fb"][j] else ""
                        print(f"  {k:3d} h {r['h'][j]:6.2f} sig0 {r['sig0'][j]:6.1f} bank "
                              f"{r['bank'][j]:7.1f} z {r['z'][j]:+7.3f} xr {r['xr'][j]:+7.3f} "
                              f"xh {r['xh'][j]:+7.3f} rev {r['rev'][j]} {fb}")
    finally:
        fnpeg.FNPEG.command = orig


if __name__ == "__main__":
    main(int(sys.argv[1]), [int(x) for x in sys.argv[2].split(",")],
         json.loads(sys.argv[3]) if len(sys.argv) > 3 else {})
