"""Cost of the predictive lateral channel against the paper's deadband (issue 11).

    .venv/bin/python benchmarks/bench_lateral.py [--cases 5000] [--batch 200] [--repeat 5]

Prints (1) the guidance-call latency: one ``FNPEG.command`` over a batch of cases at the
states they reach 20 s after guidance start (oracle density), and over one case, for each
lateral mode (a call that predicts: the worst case of the predictive mode); (2) the time
spent in guidance per case and call over whole flights of the batch (what a campaign pays);
(3) the wall time of a serial campaign of ``--cases`` paper-dispersion cases
(oracle, noiseless, seed 1) in each mode. Modes alternate within each repeat so that a
machine shared with other work loads both alike; the ratios use the medians.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rhoguide.campaign.config import CampaignConfig
from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
from rhoguide.campaign.runner import run_campaign
from rhoguide.campaign.truth import truth_site
from rhoguide.estimators.classical import OracleEstimator
from rhoguide.guidance.fnpeg import FNPEG, GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle

MODES = ("deadband", "predictive")
#: GuidanceConfig fields overriding the defaults of each mode (``--predictive``).
OVERRIDES: dict[str, dict] = {m: {} for m in MODES}


def mode_config(mode: str) -> GuidanceConfig:
    """The guidance configuration benchmarked for ``mode``: the defaults of the mode, with
    any ``--predictive`` overrides for the predictive mode."""
    return replace(GuidanceConfig(), lateral=mode, **OVERRIDES[mode])


def guidance_states(n: int):
    """(nav (n, 6), OnboardDensity, truth tables) 20 s after guidance start, from recorded
    oracle flights of the first n paper-dispersion cases of seed 1."""
    spec = DispersionSpec.paper()
    site = truth_site(Mission())
    tabs = [truth_table(draw(spec, 1, i), spec, *site) for i in range(n)]
    res = simulate(Mission(), Vehicle(), GuidanceConfig(lateral="deadband"), tabs,
                   OracleEstimator(),
                   record=True)
    k = res.guidance_start + 20
    nav = res.nav[np.arange(n), k]
    est = OracleEstimator()
    from rhoguide.estimators.base import EstimatorContext

    est.reset(n, EstimatorContext(Vehicle(), tabs))
    return nav, est.density(), tabs


def call_latency(mode: str, nav, density, repeat: int) -> float:
    """Median seconds of one FNPEG.command over the batch (fresh state each time)."""
    g = FNPEG(Mission(), Vehicle(), mode_config(mode))
    calls = np.ones(len(nav), dtype=bool)
    times = []
    for _ in range(repeat + 1):  # the first call compiles / warms the caches
        g.reset(len(nav))
        t0 = time.perf_counter()
        g.command(nav, density, calls)
        times.append(time.perf_counter() - t0)
    return float(np.median(times[1:]))


def flight_call_cost(mode: str, tabs) -> tuple[float, int]:
    """Seconds spent in FNPEG.command per guidance call over whole flights of ``tabs``
    (one batch, oracle), and the calls made."""
    from rhoguide.guidance import fnpeg as module

    spent = [0.0, 0]
    orig = module.FNPEG.command

    def timed(self, nav, density, calls):
        t0 = time.perf_counter()
        out = orig(self, nav, density, calls)
        spent[0] += time.perf_counter() - t0
        spent[1] += int(calls.sum())
        return out

    module.FNPEG.command = timed
    try:
        simulate(Mission(), Vehicle(), mode_config(mode), tabs, OracleEstimator())
    finally:
        module.FNPEG.command = orig
    return spent[0] / max(spent[1], 1), spent[1]


def campaign_wall(mode: str, cases: int) -> float:
    cfg = CampaignConfig(estimator="oracle", cases=cases, seed=1,
                         guidance=mode_config(mode))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run_campaign(cfg, Path(d) / "c", backend="serial", progress=False)
        return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=5000, help="campaign cases per mode")
    ap.add_argument("--batch", type=int, default=200, help="cases per guidance call")
    ap.add_argument("--repeat", type=int, default=5, help="latency repeats")
    ap.add_argument("--campaign-repeat", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--predictive", type=json.loads, default={},
                    help='GuidanceConfig overrides of the predictive mode, JSON, e.g. '
                         '\'{"lateral_energy_step": 0.005}\'')
    ap.add_argument("--skip-campaign", action="store_true", help="latencies only")
    a = ap.parse_args()
    OVERRIDES["predictive"] = dict(a.predictive)
    out: dict = {"predictive_overrides": OVERRIDES["predictive"]}
    nav, density, tabs = guidance_states(a.batch)
    from rhoguide.estimators.base import OnboardDensity

    one = OnboardDensity(np.asarray(density.log_density)[:1].copy(),
                         np.asarray(density.lift_scale)[:1].copy(),
                         np.asarray(density.drag_scale)[:1].copy())
    for mode in MODES:
        out[f"call_batch_{mode}_s"] = call_latency(mode, nav, density, a.repeat)
        out[f"call_one_{mode}_s"] = call_latency(mode, nav[:1], one, a.repeat * 4)
    for what in ("batch", "one"):
        d, p = out[f"call_{what}_deadband_s"], out[f"call_{what}_predictive_s"]
        n = a.batch if what == "batch" else 1
        out[f"call_{what}_ratio"] = p / d
        print(f"guidance call, {n:4d} case(s): deadband {d * 1e3:8.3f} ms, predictive "
              f"{p * 1e3:8.3f} ms  ratio {p / d:5.2f}")
    for mode in MODES:
        per, ncalls = flight_call_cost(mode, tabs)
        out[f"call_in_flight_{mode}_s"] = per
    d, p = out["call_in_flight_deadband_s"], out["call_in_flight_predictive_s"]
    out["call_in_flight_ratio"] = p / d
    print(f"guidance time per case-call over {len(tabs)} whole flights: deadband "
          f"{d * 1e6:7.1f} us, predictive {p * 1e6:7.1f} us  ratio {p / d:5.2f}")
    if a.skip_campaign:
        if a.json:
            a.json.write_text(json.dumps(out, indent=1))
        return
    walls: dict[str, list[float]] = {m: [] for m in MODES}
    campaign_wall("predictive", 2)  # warm the numba caches of both kernels
    for _ in range(a.campaign_repeat):
        for mode in MODES:
            walls[mode].append(campaign_wall(mode, a.cases))
    for mode in MODES:
        out[f"campaign_{mode}_{a.cases}_s"] = float(np.median(walls[mode]))
    d = out[f"campaign_deadband_{a.cases}_s"]
    p = out[f"campaign_predictive_{a.cases}_s"]
    out["campaign_ratio"] = p / d
    print(f"campaign, {a.cases} oracle cases, serial: deadband {d:7.1f} s, predictive "
          f"{p:7.1f} s  ratio {p / d:5.2f}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
