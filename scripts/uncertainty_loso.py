"""Leave-one-source-out calibration of the LSTM's density bands (``rhoguide.learning.uncertainty``).

Inputs: data sets from ``rhoguide dataset`` of closed-loop flights on several sources, given as
NAME=PATH (the built-in model's flights are named ``builtin...``, e.g. ``builtin``,
``builtin-rp1``; they are never held out). For each real
source S: the spread head is fitted and its band multipliers calibrated on every other source,
and the coverage of the 68 % and 95 % bands is measured on S. A second protocol fits and
calibrates on the ``builtin...`` sets only (what a training-distribution calibration gives on real sources).
``--ship OUT`` also fits on all sources and writes the model with its head to OUT.

    python scripts/uncertainty_loso.py --model src/rhoguide/data/lstm_quick.pt \\
        builtin=runs/unc/paper11/dataset.nc LAT00N=runs/unc/LAT00N/dataset.nc ... \\
        --json runs/unc/loso.json
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

from rhoguide.learning.dataset import open_dataset
from rhoguide.learning.model import load_checkpoint, save_checkpoint
from rhoguide.learning.uncertainty import (
    BANDS_KM,
    calibrate_bands,
    coverage,
    fit_spread,
    spread_samples,
)


def _fit(model, samples):  # noqa: ANN001, ANN202
    m = copy.deepcopy(model)
    fit_spread(m, samples)
    calibrate_bands(m, samples)
    return m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("sources", nargs="+", help="NAME=PATH of a data set")
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--ship", type=Path)
    a = ap.parse_args()
    model, meta = load_checkpoint(a.model)
    samples = {}
    for item in a.sources:
        name, _, path = item.partition("=")
        samples[name] = spread_samples(model, open_dataset(path), stride=a.stride, source=name)
        print(f"{name}: {len(samples[name])} samples")
    real = [n for n in samples if not n.startswith("builtin")]
    builtin = [samples[n] for n in samples if n.startswith("builtin")]
    rows = []
    for held in real:
        rest = [samples[n] for n in samples if n != held]
        loso = coverage(_fit(model, rest), samples[held])
        rows.append({"held_out": held, "protocol": "loso", **loso})
    if builtin:
        m_b = _fit(model, builtin)
        for n in samples:
            rows.append({"held_out": n, "protocol": "builtin-only",
                         **coverage(m_b, samples[n])})
    print(f"{'source':8s} {'protocol':13s} " + " ".join(
        f"{int(lo):>2d}-{int(hi):<2d} km 68/95" for lo, hi in BANDS_KM))
    for r in rows:
        cells = " ".join(f"{100 * b['cover68_all']:5.1f}/{100 * b['cover95_all']:5.1f}"
                         for b in r["bands"])
        print(f"{r['held_out']:8s} {r['protocol']:13s} {cells}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    if a.ship:
        m = _fit(model, list(samples.values()))
        meta = {k: v for k, v in meta.items() if k not in ("model_config", "format",
                                                            "format_version")}
        meta["spread_calibration"] = {"sources": list(samples), "stride": a.stride}
        save_checkpoint(a.ship, m, config=meta.pop("training_config", {}),
                        history=meta.pop("history", {}), epoch=meta.pop("epoch", 0),
                        optimizer_state=None,
                        **{k: v for k, v in meta.items()
                           if k not in ("optimizer_state", "rhoguide_version",
                                        "torch_version")})
        print(f"wrote {a.ship}")


if __name__ == "__main__":
    main()
