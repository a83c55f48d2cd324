"""Residuals of a guarded estimator on the built-in model (the training distribution), from
which the guard's tolerances are set: ``python scripts/calibrate_guard.py [--cases N]``.

Flies the shipped LSTM (or ``--model``) on paper-dispersion draws that no comparison uses
(seed 11), noiseless and noisy, with the guard's tolerances at their upper bound so that it
never switches, and prints the quantiles over cases of each case's largest consistency and
forecast residual (``estimator_guard_max_*`` in ``cases.nc``).

``--bias-profile`` instead flies the default guard in process and prints, per 5 km altitude
band, the standard deviation and the 95th and 99th percentiles of |b| of the bias state over
every checked step: what ``estimators.guard.BIAS_SD`` holds (``--cases 400``).
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np
import xarray as xr

from rhoguide.campaign.config import CampaignConfig
from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
from rhoguide.campaign.runner import run_campaign
from rhoguide.campaign.truth import truth_site
from rhoguide.estimators import make_estimator
from rhoguide.estimators.base import Estimator, EstimatorContext, OnboardDensity
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.sensors import NoiseModel
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle


class _BiasRecorder(Estimator):
    """Forwards to a guarded lstm and keeps (altitude, b) of every checked case each step."""

    name = "bias-recorder"
    needs_truth = False

    def __init__(self, inner: Estimator) -> None:
        self.inner = inner
        self.rows: list[np.ndarray] = []

    def reset(self, n: int, context: EstimatorContext) -> None:
        self.inner.reset(n, context)

    def update(self, measurements: np.ndarray, active: np.ndarray) -> None:
        self.inner.update(measurements, active)
        g = self.inner.guard  # type: ignore[attr-defined]
        ok = g.checked_steps > 0
        self.rows.append(np.stack([g.altitude[ok], g.bias[ok]], axis=1))

    def density(self) -> OnboardDensity:
        return self.inner.density()


def bias_profile(cases: int, seed: int, model: str | None) -> None:
    """Print sd, p95 and p99 of |b| per 5 km band, noiseless and with Table 4 noise."""
    spec = DispersionSpec.paper()
    site = truth_site(Mission())
    edges = np.arange(0.0, 65e3, 5e3)
    for noise in (False, True):
        rows = []
        for c0 in range(0, cases, 100):
            idx = range(c0, min(cases, c0 + 100))
            tabs = [truth_table(draw(spec, seed, i), spec, *site) for i in idx]
            rec = _BiasRecorder(make_estimator("lstm", **({"checkpoint": model} if model
                                                          else {})))
            simulate(Mission(), Vehicle(), GuidanceConfig(), tabs, rec,
                     noise=NoiseModel() if noise else None, noise_seeds=list(idx))
            rows.append(np.concatenate(rec.rows))
        r = np.concatenate(rows)
        print(f"noise={noise}: band, steps, sd of b, p95 |b|, p99 |b|")
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            b = r[(r[:, 0] >= lo) & (r[:, 0] < hi), 1]
            if b.size:
                print(f"  {lo / 1e3:4.0f}-{hi / 1e3:2.0f} km {b.size:7d} {b.std():.4f} "
                      f"{np.quantile(np.abs(b), 0.95):.4f} {np.quantile(np.abs(b), 0.99):.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--model", default=None)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--bias-profile", action="store_true",
                    help="the bias state's spread per altitude band (estimators.guard.BIAS_SD)")
    args = ap.parse_args()
    if args.bias_profile:
        bias_profile(args.cases, args.seed, args.model)
        return
    options: dict = {"guard": {"consistency": 5.0, "forecast": 5.0}}
    if args.model:
        options["checkpoint"] = args.model
    q = [0.5, 0.9, 0.99, 0.999, 1.0]
    print(f"quantiles over cases {q}")
    for noise in (False, True):
        cfg = CampaignConfig(estimator="lstm", cases=args.cases, seed=args.seed, noise=noise,
                             estimator_options=options)
        with tempfile.TemporaryDirectory() as tmp:
            run_campaign(cfg, tmp, workers=args.workers, progress=False)
            ds = xr.load_dataset(f"{tmp}/cases.nc", engine="h5netcdf")
            for key in ("consistency", "forecast"):
                v = ds[f"estimator_guard_max_{key}"].values
                print(f"noise={noise!s:5} {key:12s} " + " ".join(f"{x:.3f}" for x in
                                                                np.quantile(v, q)))


if __name__ == "__main__":
    main()
