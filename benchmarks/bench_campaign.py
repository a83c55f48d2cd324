"""Campaign throughput: the numba lock-step simulator against a plain SciPy reference.

    .venv/bin/python benchmarks/bench_campaign.py [--cases 100 1000 5000] [--workers 1 2]
        [--estimators exponential fading-memory oracle ideal lstm] [--batch 200]
        [--campaign-estimators ...] [--chunk-sizes auto 50] [--reference-cases 3]
        [--before /tmp/wt_before] [--json PATH]

Prints, all in one run (so that the ratios are meaningful on a shared machine):

- the SciPy ``solve_ivp`` reference loop (``reference.py``), seconds per case;
- the per-case cost of an in-process batch of ``--batch`` cases per estimator, wall and CPU
  time (CPU time is what a loaded machine distorts least), for this checkout and, with
  ``--before DIR``, for the code in DIR (a ``git worktree add --detach DIR COMMIT``), run in a
  subprocess with ``PYTHONPATH=DIR/src`` in the same session;
- whole campaigns (draws, truth realisation, simulation, sharded storage) of every estimator,
  cases x workers (1 worker: ``serial``; more: ``local``), with the wall time, the time to
  the first finished chunk (start-up), cases per second and the throughput ratio to the
  reference; with ``--chunk-sizes auto 50`` each campaign at each chunk size (``auto``:
  ``campaign.config.auto_chunk_size``), side by side;
- the load average before and after (other work on the machine).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from reference import fly_reference  # noqa: E402

from rhoguide.campaign.config import CampaignConfig, auto_chunk_size  # noqa: E402
from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table  # noqa: E402
from rhoguide.campaign.runner import run_campaign  # noqa: E402
from rhoguide.campaign.storage import finished_chunks  # noqa: E402
from rhoguide.campaign.truth import truth_site  # noqa: E402
from rhoguide.estimators import make_estimator  # noqa: E402
from rhoguide.guidance.fnpeg import GuidanceConfig  # noqa: E402
from rhoguide.mission import Mission  # noqa: E402
from rhoguide.simulation import simulate  # noqa: E402
from rhoguide.vehicle import Vehicle  # noqa: E402

ESTIMATORS = ("exponential", "fading-memory", "oracle", "ideal", "lstm")


def tables(n: int, seed: int = 0):
    """The first ``n`` truth tables of the paper's dispersions (campaign seed ``seed``)."""
    spec = DispersionSpec.paper()
    site = truth_site(Mission())
    return [truth_table(draw(spec, seed, i), spec, *site) for i in range(n)]


def batch_costs(estimators: list[str], n: int) -> dict[str, dict[str, float]]:
    """Seconds per case (wall and CPU) of one in-process ``simulate`` of ``n`` cases."""
    tabs = tables(n)
    out = {}
    for est in estimators:
        simulate(Mission(), Vehicle(), GuidanceConfig(), tabs[:2], make_estimator(est))  # JIT
        w0, c0 = time.perf_counter(), time.process_time()
        simulate(Mission(), Vehicle(), GuidanceConfig(), tabs, make_estimator(est))
        out[est] = {"wall": (time.perf_counter() - w0) / n,
                    "cpu": (time.process_time() - c0) / n}
    return out


def _before_costs(before: Path, estimators: list[str], n: int) -> dict[str, dict[str, float]]:
    """:func:`batch_costs` of the code in worktree ``before`` (a subprocess of this script)."""
    env = {**os.environ, "PYTHONPATH": str(before / "src")}
    r = subprocess.run([sys.executable, __file__, "--batch-only", "--batch", str(n),
                        "--estimators", *estimators], env=env, capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def timed_campaign(est: str, n: int, workers: int,
                   chunk_size: int | None = None) -> tuple[float, float]:
    """Wall time of a campaign and the time until its first shard was on disk [s]."""
    with tempfile.TemporaryDirectory() as d:
        cfg = CampaignConfig(estimator=est, cases=n, seed=1, chunk_size=chunk_size)
        first: list[float] = []
        stop = threading.Event()
        t0 = time.perf_counter()

        def watch() -> None:
            while not stop.is_set():
                if finished_chunks(Path(d)):
                    first.append(time.perf_counter() - t0)
                    return
                time.sleep(0.005)

        th = threading.Thread(target=watch, daemon=True)
        th.start()
        run_campaign(cfg, d, workers=workers, backend="local" if workers > 1 else "serial",
                     progress=False)
        wall = time.perf_counter() - t0
        stop.set()
        th.join()
    return wall, (first[0] if first else wall)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, nargs="+", default=[100, 1000, 5000])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--estimators", nargs="+", default=list(ESTIMATORS))
    ap.add_argument("--campaign-estimators", nargs="+", default=None,
                    help="estimators of the campaign table (default: --estimators)")
    ap.add_argument("--chunk-sizes", nargs="+", default=["auto"],
                    help="chunk sizes of the campaigns: integers or 'auto'")
    ap.add_argument("--batch", type=int, default=200, help="cases of the in-process batch")
    ap.add_argument("--reference-cases", type=int, default=3)
    ap.add_argument("--before", type=Path, default=None,
                    help="a worktree of the code to compare the in-process batch with")
    ap.add_argument("--skip-campaigns", action="store_true")
    ap.add_argument("--batch-only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    if a.batch_only:
        print(json.dumps(batch_costs(a.estimators, a.batch)))
        return
    out: dict = {"load_before": os.getloadavg(), "cpus": os.cpu_count()}
    print(f"load average {out['load_before'][0]:.2f} {out['load_before'][1]:.2f} "
          f"{out['load_before'][2]:.2f} on {out['cpus']} CPUs")

    tabs = tables(a.reference_cases)
    t0 = time.perf_counter()
    for t in tabs:
        fly_reference(t)
    ref = (time.perf_counter() - t0) / a.reference_cases
    out["reference_s_per_case"] = ref
    print(f"SciPy reference (oracle): {ref * 1e3:9.1f} ms/case")

    now = batch_costs(a.estimators, a.batch)
    before = _before_costs(a.before, a.estimators, a.batch) if a.before else None
    out["inprocess"] = now
    out["inprocess_before"] = before
    print(f"\nin-process batch of {a.batch}, ms per case (wall / CPU)")
    print("| estimator | before wall | before CPU | now wall | now CPU | CPU before/now |")
    print("|---|---|---|---|---|---|")
    for est in a.estimators:
        b = before[est] if before else None
        bw = f"{b['wall'] * 1e3:.2f}" if b else "-"
        bc = f"{b['cpu'] * 1e3:.2f}" if b else "-"
        ratio = f"{b['cpu'] / now[est]['cpu']:.2f}" if b else "-"
        print(f"| {est} | {bw} | {bc} | {now[est]['wall'] * 1e3:.2f} | "
              f"{now[est]['cpu'] * 1e3:.2f} | {ratio} |")

    if not a.skip_campaigns:
        print("\ncampaigns: wall s (first chunk s) and throughput over the reference")
        print("| estimator | cases | chunk | " + " | ".join(f"{w} worker(s)" for w in a.workers)
              + " | speed-up |")
        print("|---|---|---|" + "---|" * len(a.workers) + "---|")
        for est in a.campaign_estimators or a.estimators:
            for n in a.cases:
                for cs in a.chunk_sizes:
                    size = None if cs == "auto" else int(cs)
                    label = f"auto ({auto_chunk_size(n)})" if size is None else str(size)
                    walls = []
                    cells = []
                    for w in a.workers:
                        wall, first = timed_campaign(est, n, w, size)
                        walls.append(wall)
                        out[f"campaign_{est}_{n}_w{w}_c{cs}"] = {"wall": wall,
                                                                 "first_chunk": first}
                        cells.append(f"{wall:.1f} ({first:.2f}) x{n / wall * ref:.0f}")
                    print(f"| {est} | {n} | {label} | " + " | ".join(cells)
                          + f" | {walls[0] / walls[-1]:.2f} |", flush=True)
    out["load_after"] = os.getloadavg()
    print(f"\nload average {out['load_after'][0]:.2f} {out['load_after'][1]:.2f} "
          f"{out['load_after'][2]:.2f}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
