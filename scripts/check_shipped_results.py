"""Does the current code still produce ``results/paper-preset/``? (issue 15 item 5)

Flies the first ``--cases`` cases of the shipped network's data campaign again (exponential-model
FNPEG, paper dispersions, seed 11, noiseless, as results/paper-preset/README.md describes),
builds their data set with the current code, evaluates ``results/paper-preset/best.pt`` on those
of them that are in its test split, and compares the mean density error at guidance start
(altitudes flown and ahead) with ``density_error.json`` within the subset's sampling error: a
ratio estimator's standard error over cases (cases are the independent units; the altitudes of
one case are not). ``--pin`` also writes the per-case errors of the test cases among the first
4 cases to ``results/paper-preset/pinned_cases.json``, which tests/test_hardening_results.py
re-flies in seconds on every test run.

    .venv/bin/python scripts/check_shipped_results.py [--cases 240] [--sigmas 3] [--pin]

Exit 0 when both means agree within ``--sigmas`` standard errors. About 2-4 minutes for 240
cases (~40 test cases) on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "results" / "paper-preset"
PIN_FILE = SHIPPED / "pinned_cases.json"
#: The campaign that made the network's data set (results/paper-preset/README.md).
CAMPAIGN = {"estimator": "exponential", "dispersions": "paper", "seed": 11, "noise": False}


def fly_dataset(cases: int, out: Path, chunk_size: int = 40, backend: str = "local"):
    """The first ``cases`` cases of the data campaign, flown now, as a training data set."""
    import xarray as xr

    from rhoguide.campaign import CampaignConfig, run_campaign
    from rhoguide.learning.dataset import build_dataset

    cfg = CampaignConfig(cases=cases, chunk_size=min(chunk_size, cases), save_dataset=True,
                         **CAMPAIGN)
    run_campaign(cfg, out, backend=backend, progress=False)
    with xr.open_dataset(out / "cases.nc", engine="h5netcdf") as f:
        return build_dataset(f.load())


def per_case_errors(net, ds, positions) -> list[dict]:
    """Mean error at guidance start over the altitudes flown and ahead, case by case, with the
    number of (altitude) elements behind each mean."""
    from rhoguide.learning.dataset import TARGET_ALTITUDES_M
    from rhoguide.learning.evaluate import evaluate_density

    rows = []
    for i in positions:
        ev = evaluate_density(net, ds, cases=np.array([i]), irreducible=False, bayes=False)
        h = ev.extra["median_guidance_start_altitude_km"] * 1e3
        flown = int(np.sum(TARGET_ALTITUDES_M >= h))
        rows.append({"case_index": int(ds["case_index"].values[i]),
                     "reconstruction_pct": ev.extra["reconstruction_at_guidance_start_pct"],
                     "prediction_pct": ev.extra["prediction_at_guidance_start_pct"],
                     "n_flown": flown, "n_ahead": len(TARGET_ALTITUDES_M) - flown})
    return rows


def ratio_mean_se(values: np.ndarray, counts: np.ndarray) -> tuple[float, float]:
    """Pooled mean sum(v n) / sum(n) and its standard error with cases as the units."""
    ok = (counts > 0) & np.isfinite(values)
    v, n = values[ok], counts[ok].astype(float)
    s = v * n
    m = s.sum() / n.sum()
    k = v.size
    se = np.sqrt(np.sum((s - m * n) ** 2) * k / max(k - 1, 1)) / n.sum()
    return float(m), float(se)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=240)
    ap.add_argument("--sigmas", type=float, default=3.0)
    ap.add_argument("--pin", action="store_true", help=f"write {PIN_FILE.name}")
    args = ap.parse_args()

    from rhoguide.learning.model import load_checkpoint

    net, meta = load_checkpoint(SHIPPED / "best.pt")
    shipped = json.loads((SHIPPED / "density_error.json").read_text())
    test_ids = set(int(i) for i in meta["split"]["test_case_index"])
    with tempfile.TemporaryDirectory(prefix="rhoguide-shipped-") as tmp:
        ds = fly_dataset(args.cases, Path(tmp) / "campaign")
    pos = [i for i, c in enumerate(ds["case_index"].values) if int(c) in test_ids]
    rows = per_case_errors(net, ds, pos)
    out = {"cases_flown": args.cases, "test_cases": len(rows)}
    ok = True
    for name, count in (("reconstruction", "n_flown"), ("prediction", "n_ahead")):
        m, se = ratio_mean_se(np.array([r[f"{name}_pct"] for r in rows]),
                              np.array([r[count] for r in rows]))
        ref = float(shipped[f"{name}_at_guidance_start_pct"])
        z = (m - ref) / se if se > 0 else float("inf")
        ok &= abs(z) <= args.sigmas
        out[name] = {"subset_mean_pct": round(m, 4), "se_pct": round(se, 4),
                     "shipped_pct": round(ref, 4), "z": round(z, 2)}
    out["ok"] = bool(ok)
    print(json.dumps(out, indent=1))
    if args.pin:
        first = [r for r in rows if r["case_index"] < 4]
        PIN_FILE.write_text(json.dumps({
            "what": "per-case density error of results/paper-preset/best.pt at guidance start, "
                    "flown with the code of the commit that wrote this file "
                    "(scripts/check_shipped_results.py --pin)",
            "campaign": CAMPAIGN, "cases": first, "check": out}, indent=1) + "\n")
        print(f"wrote {PIN_FILE}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
