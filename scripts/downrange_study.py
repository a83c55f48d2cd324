"""What sets the downrange error left (issue 11, docs/results.md): density knowledge below the
vehicle, control authority, the end condition.

    .venv/bin/python scripts/downrange_study.py N ESTIMATOR GUIDANCE_JSON

Flies the first N paper-dispersion cases of seed 7 with GuidanceConfig(**GUIDANCE_JSON), hooks
FNPEG.command to record the onboard log-density error over the altitudes still to be flown,
and prints its correlation with the final downrange, the sigma0 saturation in the last 20 s and
the final altitude."""
import json
import sys
from dataclasses import replace

import numpy as np

from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
from rhoguide.campaign.truth import truth_site
from rhoguide.constants import DEG, R_MARS
from rhoguide.estimators import make_estimator
from rhoguide.guidance import fnpeg as F
from rhoguide.mission import Mission
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle

n = int(sys.argv[1])
est = sys.argv[2]
kw = json.loads(sys.argv[3])
spec = DispersionSpec.paper()
site = truth_site(Mission())
tabs = [truth_table(draw(spec, 7, i), spec, *site) for i in range(n)]
truth_log = np.log(np.stack([t.density for t in tabs]))
tg = tabs[0].grid
hist = []  # per call: calls, altitude, mean log error below (h_f .. h), sigma0, e
orig = F.FNPEG.command
H_F = Mission().target_altitude
def cmd(self, nav, density, calls):
    b = orig(self, nav, density, calls)
    h = nav[:, 0] - R_MARS
    g = density.grid
    alts = np.linspace(0, 1, 25)
    err = np.full(len(h), np.nan)
    lo = np.full(len(h), np.nan)
    for i in np.flatnonzero(calls):
        hh = H_F - 3e3 + alts * max(h[i] - H_F + 3e3, 1.0)
        on = np.interp(hh, g.start + g.step * np.arange(np.asarray(density.log_density).shape[1]), np.asarray(density.log_density)[i])  # noqa: E501
        tr = np.interp(hh, tg.start + tg.step * np.arange(truth_log.shape[1]), truth_log[i])
        err[i] = np.mean(on - tr)
        lo[i] = np.mean((on - tr)[hh < H_F + 8e3])
    hist.append((calls.copy(), h.copy(), err, lo, self.sigma0.copy(), b.copy()))
    return b
F.FNPEG.command = cmd
g = replace(F.GuidanceConfig(), **kw)
res = simulate(Mission(), Vehicle(), g, tabs, make_estimator(est))
dr = res.range_to_go / 1e3
calls = np.array([h[0] for h in hist])
alt = np.array([h[1] for h in hist])
err = np.array([h[2] for h in hist])
low = np.array([h[3] for h in hist])
sig = np.array([h[4] for h in hist]) / DEG
out = {}
ncall = calls.sum(0)
for lag in (0, 10, 20, 30, 40):
    e = np.array([err[np.flatnonzero(calls[:, i])[max(0, ncall[i]-1-lag)], i] for i in range(n)])
    l = np.array([low[np.flatnonzero(calls[:, i])[max(0, ncall[i]-1-lag)], i] for i in range(n)])
    a = np.array([alt[np.flatnonzero(calls[:, i])[max(0, ncall[i]-1-lag)], i] for i in range(n)])
    c = np.corrcoef(e, dr)[0, 1]
    cl = np.corrcoef(l, dr)[0, 1]
    k = np.polyfit(l, dr, 1)
    resid = dr - np.polyval(k, l)
    print(f"{lag:3d} s before end (alt {np.median(a)/1e3:5.1f} km): mean log-density error below: |mean| {np.mean(np.abs(e))*100:5.2f} %, corr with downrange {c:+.2f}; "  # noqa: E501
          f"lowest 8 km above h_f: |err| {np.mean(np.abs(l))*100:5.2f} %, corr {cl:+.2f}, slope {k[0]:+.2f} km per unit log, downrange sd {dr.std():.3f} -> {resid.std():.3f} km after removing it")  # noqa: E501
# authority: sigma0 saturated (<=1 or >=179 deg) in the last 20 calls
sat = np.zeros(n, bool)
for i in range(n):
    ks = np.flatnonzero(calls[:, i])[-20:]
    s = sig[ks, i]
    sat[i] = np.any((s <= 1.0) | (s >= 179.0))
print(f"saturated sigma0 in the last 20 s: {sat.mean()*100:.0f} % of cases; |downrange| saturated {np.abs(dr[sat]).mean():.3f} km, unsaturated {np.abs(dr[~sat]).mean():.3f} km; "  # noqa: E501
      f"signed saturated {dr[sat].mean():+.3f}")
print(f"downrange mean {dr.mean():+.3f} abs {np.abs(dr).mean():.3f} sd {dr.std():.3f}; final altitude {np.mean(res.final_altitude)/1e3:.2f} km sd {np.std(res.final_altitude)/1e3:.2f}, speed {np.mean(res.final_speed):.0f} m/s")  # noqa: E501
print(f"corr(downrange, final altitude) {np.corrcoef(dr, res.final_altitude)[0,1]:+.2f}")
