"""The paper preset's training epoch on a GPU (issue 14): one short prepared run.

    .venv/bin/python benchmarks/gpu_epoch.py [--epochs 3] [--cases 5000] [--device cuda]
        [--batch-sizes 128 256 512] [--out DIR]

Two measurements, both with the paper preset's network (2 x 256, dropout 0.2):

1. ``bench_lstm.bench_epoch``: seconds per 4000-case epoch of synthetic batches of 140 steps
   at each ``--batch-sizes`` entry (the paper's 128 first), forward + backward + Adam step;
2. the real training loop (``rhoguide.learning.train.train``: length-bucketed batches,
   validation, checkpoints every epoch) for ``--epochs`` epochs of the paper preset on a
   synthetic data set of ``--cases`` cases in the campaign schema
   (``learning.dataset.synthetic_cases``; 4000 train / 1000 validation), the per-epoch times
   from its ``history.json``.

Prints a JSON line with both and writes it to ``DIR/gpu_epoch.json`` when ``--out`` is given
(on the lent machine: ``--out $OUT``). ``--device cpu`` runs the same on a CPU (a baseline for
the ratio; a CPU epoch of the paper preset takes ~40-60 s, so keep ``--epochs 1`` there).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import torch  # noqa: E402
from bench_lstm import bench_epoch  # noqa: E402

from rhoguide.learning.dataset import build_dataset, synthetic_cases  # noqa: E402
from rhoguide.learning.presets import TRAINING_PRESETS  # noqa: E402
from rhoguide.learning.train import train  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--cases", type=int, default=5000)
    ap.add_argument("--device", default="cuda", choices=("cuda", "cpu"))
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[128, 256, 512])
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    if a.device == "cuda" and not torch.cuda.is_available():
        sys.exit("gpu_epoch: torch sees no CUDA device (pass --device cpu for a CPU baseline)")
    name = torch.cuda.get_device_name(0) if a.device == "cuda" else "cpu"
    out: dict = {"device": name, "torch": torch.__version__, "synthetic_s_per_epoch": {}}
    for bs in a.batch_sizes:
        s = bench_epoch("paper", 140, 10, a.device, torch.get_num_threads(), bs)
        out["synthetic_s_per_epoch"][str(bs)] = s
        print(f"synthetic, batch {bs}: {s:.2f} s per 4000-case epoch", flush=True)
    t0 = time.perf_counter()
    ds = build_dataset(synthetic_cases(n_case=a.cases, n_step=140, seed=0))
    out["dataset_s"] = time.perf_counter() - t0
    cfg = replace(TRAINING_PRESETS["paper"], epochs=a.epochs, device=a.device,
                  n_train=min(4000, int(a.cases * 0.8)), n_val=min(1000, a.cases // 10))
    with tempfile.TemporaryDirectory() as d:
        r = train(ds, cfg, Path(d) / "model", progress=False)
    out["train_epoch_s"] = r.history["epoch_time_s"]
    out["val_loss"] = r.history["val_loss"]
    print(f"real loop, paper preset on {cfg.n_train} cases: epochs "
          + ", ".join(f"{s:.2f}" for s in r.history["epoch_time_s"]) + " s", flush=True)
    line = json.dumps(out)
    print(line)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "gpu_epoch.json").write_text(line + "\n")


if __name__ == "__main__":
    main()
