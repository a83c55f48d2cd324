"""LSTM cost: streaming step (NumPy vs torch) and training epoch time (quick vs paper preset).

Usage: .venv/bin/python benchmarks/bench_lstm.py [--n 1,100,1000,5000] [--hidden 64,256]
       [--steps 30] [--train-batches 3] [--seq-len 140] [--device cpu|cuda] [--skip-train]
       [--skip-step] [--threads T]     (OPENBLAS_NUM_THREADS=1 for single-threaded NumPy)

Streaming: microseconds per case per step, averaged over ``--steps`` calls after one warm-up
call, every row active. Training: seconds per epoch of ``n_train`` = 4000 cases, measured on
``--train-batches`` synthetic batches of sequence length ``--seq-len`` (forward, masked loss,
backward, clip, Adam step) after one warm-up batch and extrapolated linearly in batches.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rhoguide.learning.inference import NumpyLSTMStepper, TorchLSTMStepper
from rhoguide.learning.losses import sequence_loss
from rhoguide.learning.model import DensityLSTM
from rhoguide.learning.presets import TRAINING_PRESETS


def _model(
    hidden: int, layers: int = 2, inputs: str = "measured", baseline: str = "none"
) -> DensityLSTM:
    torch.manual_seed(0)
    return DensityLSTM(hidden=hidden, layers=layers, inputs=inputs, baseline=baseline).eval()


def _features(steps: int, n: int) -> np.ndarray:
    """Random rows with a physical altitude, speed and P02 (a 1.5 km/s descent from 80 km), so
    that the derived inputs and the baseline take their real code path."""
    from rhoguide.constants import R_MARS
    from rhoguide.sensors import FEATURES

    rng = np.random.default_rng(0)
    xs = rng.standard_normal((steps, n, 10))
    h = 80e3 - 1.5e3 * np.arange(steps)[:, None] + 100.0 * rng.standard_normal((steps, n))
    xs[..., FEATURES.index("r")] = R_MARS + h
    xs[..., FEATURES.index("V")] = 4.5e3
    xs[..., FEATURES.index("log10_p02")] = -2.0 - h / 11e3 + 2 * np.log10(4.5e3)
    return xs


def bench_step(
    n: int, hidden: int, steps: int, inputs: str = "measured", baseline: str = "none"
) -> dict[str, float]:
    model = _model(hidden, inputs=inputs, baseline=baseline)
    xs = _features(steps + 1, n)
    active = np.ones(n, bool)
    out = {}
    for name, stepper in (
        ("numpy64", NumpyLSTMStepper(model, np.float64)),
        ("numpy32", NumpyLSTMStepper(model, np.float32)),
        ("torch", TorchLSTMStepper(model)),
    ):
        stepper.reset(n)
        stepper.step(xs[0], active)
        t0 = time.perf_counter()
        for k in range(1, steps + 1):
            stepper.step(xs[k], active)
        out[name] = (time.perf_counter() - t0) / steps / n * 1e6
    return out


def bench_epoch(preset: str, seq_len: int, batches: int, device: str, threads: int,
                batch_size: int | None = None) -> float:
    """Seconds per epoch of 4000 training cases of ``preset`` (its batch size unless
    ``batch_size``), extrapolated from ``batches`` synthetic batches after one warm-up."""
    cfg = TRAINING_PRESETS[preset]
    dev = torch.device(device)
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = DensityLSTM(hidden=cfg.hidden, layers=cfg.layers, dropout=cfg.dropout).to(dev)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr0)
    b = batch_size or cfg.batch_size
    x = torch.randn(b, seq_len, 10, device=dev)
    y = torch.randn(b, 39, device=dev)
    ln = torch.full((b,), seq_len, device=dev)

    def one() -> None:
        opt.zero_grad(set_to_none=True)
        loss = sequence_loss(model.normalised_forward(x), y, ln)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    one()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(batches):
        one()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    per_batch = (time.perf_counter() - t0) / batches
    return per_batch * np.ceil(4000 / b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", default="1,100,1000,5000")
    ap.add_argument("--hidden", default="64,256")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--train-batches", type=int, default=3)
    ap.add_argument("--seq-len", type=int, default=140)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--skip-step", action="store_true")
    ap.add_argument("--train-threads", default="1,2", help=(
        "torch intra-op thread counts of the training grid"))
    ap.add_argument("--batch-sizes", default="", help=(
        "mini-batch sizes of the training grid (default: each preset's and the paper's 128)"))
    ap.add_argument("--threads", type=int, default=0, help=(
        "torch intra-op threads (0: torch default); for NumPy's BLAS set OPENBLAS_NUM_THREADS"))
    ap.add_argument("--inputs", default="measured", help=(
        "network inputs of the streaming-step models: measured | deviation (the derived input "
        "costs one log10 and one table lookup per case and step)"))
    ap.add_argument("--baseline", default="none", help=(
        "output of the streaming-step models: none | measured (a correction to the "
        "measured-density baseline, one O(39) update per case and step)"))
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {a.device}")
    if not a.skip_step:
        print(f"\nstreaming step, us per case per step (2 layers, inputs {a.inputs}, "
              f"baseline {a.baseline})")
        print(f"{'hidden':>6} {'N':>6} {'numpy f64':>10} {'numpy f32':>10} {'torch':>10}")
        for hidden in map(int, a.hidden.split(",")):
            for n in map(int, a.n.split(",")):
                steps = max(5, min(a.steps, 20000 // max(n, 1) + 5))
                r = bench_step(n, hidden, steps, a.inputs, a.baseline)
                print(f"{hidden:>6} {n:>6} {r['numpy64']:>10.2f} {r['numpy32']:>10.2f} "
                      f"{r['torch']:>10.2f}")
    if not a.skip_train:
        print(f"\ntraining, s per 4000-case epoch at sequence length {a.seq_len} "
              f"(extrapolated from {a.train_batches} batches)")
        import os

        print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
        print("| preset | network | batch | threads | s/epoch (4000 cases) | s/epoch at n_train |"
              " min for the preset's epochs |")
        print("|---|---|---|---|---|---|---|")
        for preset in ("quick", "paper"):
            c = TRAINING_PRESETS[preset]
            sizes = ([int(v) for v in a.batch_sizes.split(",")] if a.batch_sizes
                     else sorted({c.batch_size, 128}))
            for bs in sizes:
                for threads in map(int, a.train_threads.split(",")):
                    s = bench_epoch(preset, a.seq_len, a.train_batches, a.device, threads, bs)
                    own = s * c.n_train / 4000
                    print(f"| {preset} | {c.layers}x{c.hidden} | {bs} | {threads} | {s:.2f} | "
                          f"{own:.2f} | {own * c.epochs / 60:.1f} |", flush=True)


if __name__ == "__main__":
    main()
