"""Consistency of the ``ekf`` estimator in the closed loop (issue 16): NEES of its density state
and the coverage of its density bands per altitude band, plus the density error at guidance
start beside the LSTM and the ideal estimator.

    python scripts/ekf_consistency.py --cases 500 --seed 7 [--noise] [--dispersions gram:PATH]
        [--gamma0-deg X] --out results.json

Cases are the campaign's own draws (``campaign.dispersions.draw``: case i from (seed, i)), with
their noise seeds, the truth realised at ``campaign.truth.truth_site``. Each case flies the
``ekf`` in the loop; every ``--every`` 1 Hz updates after the filter starts, a snapshot keeps
the state, its covariance, the predicted ln rho on ONBOARD_GRID and its 1-sigma bands.

* NEES (built-in model only: its tables carry the case's mean profile, so the truth of both
  states is known): g_true = ln rho - ln mean_case, c_true = ln mean_case - ln nominal at the
  state altitude; NEES = e' P^-1 e averaged over cases per snapshot, against the 95 % band of a
  consistent filter, chi2(2N) / N (and chi2(N) / N for the scalar total g + c).
* Coverage: the share of (case, snapshot, grid altitude below the vehicle) with
  |ln rho_true - ln rho_pred| <= 1 sigma and 1.96 sigma, per 10 km band of target altitude.
* Density error at guidance start (the first update at or above the activation load, where
  every estimator has seen the same open-loop measurements): mean |rho_pred / rho_true - 1| [%]
  at 10 km steps below the vehicle for ekf, lstm and ideal (``--compare``).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from scipy import stats

from rhoguide.atmosphere import ONBOARD_GRID
from rhoguide.campaign.dispersions import draw, parse_dispersions, truth_table
from rhoguide.campaign.truth import truth_site
from rhoguide.constants import DEG, R_MARS
from rhoguide.estimators import make_estimator
from rhoguide.estimators.kalman import KalmanEstimator
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.sensors import NoiseModel
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle

G = ONBOARD_GRID.values
BANDS_KM = [(0, 10), (10, 20), (20, 30), (30, 40), (40, 50), (50, 60), (60, 80)]


class Recording(KalmanEstimator):
    """The ekf, keeping a snapshot every ``every`` updates once started."""

    def __init__(self, every: int = 10, **kw) -> None:
        super().__init__(**kw)
        self.every = every
        self.snaps: list[dict] = []

    def update(self, measurements, active):
        super().update(measurements, active)
        take = self.started & ((self.updates - 1) % self.every == 0) & active
        take &= self.updates > 0
        if take.any():
            i = np.flatnonzero(take)
            self.snaps.append(dict(case=i, h=self.h[i].copy(), g=self.g[i].copy(),
                                   c=self.c[i].copy(), p=self.state_covariance()[i],
                                   k=self.updates[i].copy(),
                                   ln=self.density().log_density[i].copy(),
                                   sig=self.density_bands()[i]))


class FirstCall:
    """Wrap an estimator; keep its density row at the first update with load >= activation."""

    def __init__(self, est, activation: float) -> None:
        self.est, self.activation = est, activation
        self.name, self.needs_truth = est.name, est.needs_truth

    def reset(self, n, context):
        self.est.reset(n, context)
        self.row = np.full((n, G.size), np.nan)
        self.h = np.full(n, np.nan)

    def update(self, m, active):
        self.est.update(m, active)
        load = np.linalg.norm(m[:, 6:9], axis=1)
        new = active & np.isnan(self.h) & (load >= self.activation)
        if new.any():
            self.row[new] = self.est.density().log_density[new]
            self.h[new] = m[new, 0] - R_MARS

    def density(self):
        return self.est.density()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=500)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--dispersions", default="paper")
    ap.add_argument("--noise", action="store_true")
    ap.add_argument("--gamma0-deg", type=float, default=None)
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("--chunk", type=int, default=50)
    ap.add_argument("--compare", action="store_true")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    spec = parse_dispersions(a.dispersions)
    mission = Mission() if a.gamma0_deg is None else Mission().with_gamma0(a.gamma0_deg * DEG)
    lat, lon = truth_site(mission)
    veh, gc = Vehicle(), GuidanceConfig()
    noise = NoiseModel() if a.noise else None
    nom = KalmanEstimator()._nominal
    rows_nees, rows_nees1, cover, miss = [], [], {b: [] for b in BANDS_KM}, []
    first = {"ekf": [], "lstm": [], "ideal": []}
    truth_rows, h_first = [], []
    for c0 in range(0, a.cases, a.chunk):
        idx = range(c0, min(a.cases, c0 + a.chunk))
        params = [draw(spec, a.seed, i) for i in idx]
        tabs = [truth_table(p, spec, lat, lon) for p in params]
        seeds = [p.noise_seed for p in params]
        est = Recording(every=a.every)
        res = simulate(mission, veh, gc, tabs, est, noise=noise, noise_seeds=seeds)
        miss.append(res.miss)
        tl = np.stack([t.log_density(G) for t in tabs])
        has_mean = all(t.mean_density is not None for t in tabs)
        if has_mean:
            ml = np.stack([np.log(np.interp(G, t.altitude, t.mean_density)) for t in tabs])
        for s in est.snaps:
            i = s["case"]
            below = G[None, :] < s["h"][:, None]
            z = (tl[i] - s["ln"]) / s["sig"]
            for lo, hi in BANDS_KM:
                sel = below & (G[None, :] >= lo * 1e3) & (G[None, :] < hi * 1e3)
                cover[(lo, hi)].append(np.abs(z[sel]))
            if has_mean:
                t_true = np.array([tabs[j].log_density(s["h"][q]) for q, j in enumerate(i)])
                m_true = np.array([np.interp(s["h"][q], G, ml[j]) for q, j in enumerate(i)])
                e = np.stack([t_true - m_true - s["g"],
                              m_true - np.interp(s["h"], G, nom) - s["c"]], -1)
                ne = np.einsum("ni,nij,nj->n", e, np.linalg.inv(s["p"]), e)
                tot = e.sum(-1)
                var_t = s["p"][:, 0, 0] + 2 * s["p"][:, 0, 1] + s["p"][:, 1, 1]
                rows_nees.append((s["k"], ne))
                rows_nees1.append((s["k"], tot * tot / var_t))
        if a.compare:
            truth_rows.append(tl)
            for name in first:
                w = FirstCall(make_estimator(name), gc.activation_load)
                simulate(mission, veh, gc, tabs, w, noise=noise, noise_seeds=seeds)
                first[name].append(w.row)
                if name == "ekf":
                    h_first.append(w.h)
        print(f"cases {idx.stop}/{a.cases}", flush=True)

    out: dict = {"cases": a.cases, "seed": a.seed, "dispersions": spec.name, "noise": a.noise,
                 "every": a.every, "mean_miss_km": float(np.concatenate(miss).mean() / 1e3)}
    cov = {}
    for b, zs in cover.items():
        z = np.concatenate(zs) if zs else np.array([])
        cov[f"{b[0]}-{b[1]} km"] = {"n": int(z.size),
                                    "within_1sigma": float(np.mean(z <= 1.0)) if z.size else None,
                                    "within_1.96sigma": float(np.mean(z <= 1.96))
                                    if z.size else None}
    out["coverage"] = cov
    if rows_nees:
        ks = np.concatenate([k for k, _ in rows_nees])
        ne = np.concatenate([v for _, v in rows_nees])
        ne1 = np.concatenate([v for _, v in rows_nees1])
        table = []
        for k in sorted(set(ks.tolist())):
            sel = ks == k
            n = int(sel.sum())
            if n < 20:
                continue
            lo2, hi2 = stats.chi2.ppf([0.025, 0.975], 2 * n) / n
            lo1, hi1 = stats.chi2.ppf([0.025, 0.975], n) / n
            table.append({"update": int(k), "n": n, "nees2": float(ne[sel].mean()),
                          "band2": [float(lo2), float(hi2)],
                          "nees2_median": float(np.median(ne[sel])),
                          "nees_total": float(ne1[sel].mean()), "band1": [float(lo1),
                                                                          float(hi1)]})
        out["nees"] = table
    if a.compare:
        tl = np.concatenate(truth_rows)
        hf = np.concatenate(h_first)
        err = {}
        for name, rows in first.items():
            r = np.concatenate(rows)
            pct = 100.0 * np.abs(np.exp(r - tl) - 1.0)
            by = {}
            for d_km in (0, 5, 10, 20, 30, 40, 50):
                j = np.clip(np.rint((hf - d_km * 1e3) / ONBOARD_GRID.step).astype(int), 0,
                            G.size - 1)
                v = pct[np.arange(len(j)), j]
                ok = (hf - d_km * 1e3) >= 5e3
                by[f"{d_km} km below"] = float(np.nanmean(v[ok])) if ok.any() else math.nan
            err[name] = by
        out["density_error_at_guidance_start_pct"] = err
        out["median_guidance_start_altitude_km"] = float(np.nanmedian(hf) / 1e3)
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
