"""Residuals of a guarded estimator on the built-in model (the training distribution), from
which the guard's tolerances are set: ``python scripts/calibrate_guard.py [--cases N]``.

Flies the shipped LSTM (or ``--model``) on paper-dispersion draws that no comparison uses
(seed 11), noiseless and noisy, with the guard's tolerances at their upper bound so that it
never switches, and prints the quantiles over cases of each case's largest consistency and
forecast residual (``estimator_guard_max_*`` in ``cases.nc``).
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np
import xarray as xr

from rhoguide.campaign.config import CampaignConfig
from rhoguide.campaign.runner import run_campaign


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--model", default=None)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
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
