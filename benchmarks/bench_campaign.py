"""Campaign throughput: the numba lock-step simulator against a plain SciPy reference.

    .venv/bin/python benchmarks/bench_campaign.py [--cases 100 1000 5000] [--workers 1 2]

Prints trajectories per second for: the SciPy ``solve_ivp`` reference loop (reference.py),
the in-process batched simulator, and full campaigns (draws, truth realisation, simulation,
sharded storage) with 1 and 2 worker processes, and the ratios between them.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from reference import fly_reference  # noqa: E402

from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table  # noqa: E402
from rhoguide.campaign.runner import CampaignConfig, run_campaign, truth_site  # noqa: E402
from rhoguide.estimators import make_estimator  # noqa: E402
from rhoguide.guidance.fnpeg import GuidanceConfig  # noqa: E402
from rhoguide.mission import Mission  # noqa: E402
from rhoguide.simulation import simulate  # noqa: E402
from rhoguide.vehicle import Vehicle  # noqa: E402


def tables(n: int, seed: int = 0):
    spec = DispersionSpec.paper()
    site = truth_site(Mission())
    return [truth_table(draw(spec, seed, i), spec, *site) for i in range(n)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, nargs="+", default=[100, 1000, 5000])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--estimators", nargs="+", default=["oracle", "exponential",
                                                         "fading-memory"])
    ap.add_argument("--reference-cases", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    out: dict = {}

    tabs = tables(max(a.reference_cases, 200))
    t0 = time.perf_counter()
    for t in tabs[: a.reference_cases]:
        fly_reference(t)
    ref = (time.perf_counter() - t0) / a.reference_cases
    out["reference_s_per_case"] = ref
    print(f"SciPy reference (oracle):           {ref * 1e3:9.1f} ms/case  "
          f"{1 / ref:8.2f} cases/s")

    for est in a.estimators:
        simulate(Mission(), Vehicle(), GuidanceConfig(), tabs[:2], make_estimator(est))  # JIT
        t0 = time.perf_counter()
        simulate(Mission(), Vehicle(), GuidanceConfig(), tabs[:200], make_estimator(est))
        per = (time.perf_counter() - t0) / 200
        out[f"inprocess_{est}_s_per_case"] = per
        print(f"in-process batch of 200 ({est:13s}) {per * 1e3:9.2f} ms/case  "
              f"{1 / per:8.1f} cases/s  x{ref / per:6.0f} vs reference")

    for est in a.estimators:
        for n in a.cases:
            for w in a.workers:
                with tempfile.TemporaryDirectory() as d:
                    cfg = CampaignConfig(estimator=est, cases=n, seed=1)
                    t0 = time.perf_counter()
                    run_campaign(cfg, d, workers=w, backend="local" if w > 1 else "serial",
                                 progress=False)
                    wall = time.perf_counter() - t0
                rate = n / wall
                out[f"campaign_{est}_{n}_w{w}_s"] = wall
                print(f"campaign {est:13s} {n:5d} cases, {w} worker(s): {wall:7.2f} s  "
                      f"{rate:8.1f} cases/s  x{rate * ref:6.0f} vs reference")
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
