"""Training of the density LSTM (paper s. IV.C): Adam, lr_k = lr0 / (1 + decay k) per mini-batch,
the L2 norm of each parameter's gradient clipped at 1 (``TrainConfig.clip``), masked
sequence-to-sequence MSE in normalised space.

Variable-length sequences are batched by **padding + mask with batches grouped by length**:
each epoch the training cases are sorted by length (ties broken at random), cut into
mini-batches, each batch is truncated to its longest sequence, and the batch order is shuffled.
Packed sequences (``pack_padded_sequence``) give the same loss but were measured 17x slower on
CPU with torch 2.13 (docs/design.md s.5), so they are not used. Because the LSTM is causal, the
padded steps (which come after every valid step) never influence a valid output; the mask
removes them from the loss. The loss is ``learning.losses``, the batching
``learning.batching``; this module is the loop: configuration, epochs, checkpoints, resume.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
import xarray as xr

from rhoguide._environment import ENVIRONMENT_FILE, write_environment
from rhoguide._io import write_json_atomic
from rhoguide.learning.batching import (
    evaluate_loss,
    length_batches,
    prepare_split,
    take_batch,
)
from rhoguide.learning.dataset import open_dataset, split
from rhoguide.learning.losses import (
    CLIP_MODES,
    LOSS_WEIGHTINGS,
    clip_gradients,
    sequence_loss,
)
from rhoguide.learning.measured import BASELINES
from rhoguide.learning.model import (
    INPUTS,
    DensityLSTM,
    ModelConfig,
    load_checkpoint,
    save_checkpoint,
)

#: ``TrainConfig`` fields that must match for ``train(resume=True)`` to continue a run: all that
#: change the result. ``epochs`` may grow and ``patience`` change (they set where a run stops,
#: not what its epochs compute); ``device`` and ``num_threads`` change the speed
#: (and the weights at the last bit: a run resumed with another count is deterministic but not
#: bit-identical to an uninterrupted one).
RESUME_MUST_MATCH: tuple[str, ...] = (
    "batch_size", "lr0", "decay", "clip_norm", "clip", "seed", "hidden", "layers", "dropout",
    "n_train", "n_val", "loss_weighting", "inputs", "baseline",
)


@dataclass(frozen=True)
class TrainConfig:
    """Training options; defaults are the paper's (s. IV.C) except ``epochs``."""

    epochs: int = 500
    #: early stopping: end the run once this many epochs in a row have not lowered the best
    #: validation loss (None: always ``epochs``). The epochs run are the same either way (the
    #: learning-rate schedule counts mini-batches, not the planned epochs), so ``best.pt`` is the
    #: one of the full run whenever its best epoch comes within ``patience`` of the one before.
    patience: int | None = None
    batch_size: int = 128
    lr0: float = 1e-3
    decay: float = 1e-3  # lr_k = lr0 / (1 + decay * k), k = mini-batch iteration
    clip_norm: float = 1.0
    #: "parameter" (the paper: each parameter's gradient norm <= clip_norm) or "global"
    clip: str = "parameter"
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    hidden: int = 256
    layers: int = 2
    dropout: float = 0.2
    n_train: int = 4000
    n_val: int = 1000
    #: torch intra-op CPU threads during training (None: leave torch's setting), capped at the
    #: CPUs available (``effective_threads``). The trained weights depend on it at the last bit
    #: (the reductions are split differently; each count is deterministic). Measured for the
    #: quick network (2 x 64, batch 32, 1500 cases of ~145 steps) on this 2-core machine, the
    #: bare training step: 1.1-1.5x faster with 2 threads than with 1 when nothing else runs
    #: (run to run), but 9.7 s per epoch with 2 against 3.7 s with 1 while another process
    #: keeps one core busy (the threads spin-wait).
    num_threads: int | None = None
    #: "uniform": the paper's masked MSE, every valid (step, altitude) alike. "information":
    #: each element weighted by 1 / (v + LOSS_WEIGHT_FLOOR), v the conditional variance of the
    #: truth's perturbation there given the altitudes measured so far
    #: (``rhoguide.atmosphere.sampled_conditional_variance``): a function of the inputs only,
    #: it is the Gaussian likelihood's weighting when the residual variance is known, and keeps
    #: the irreducible error ahead of the vehicle from drowning the reconstruction behind it.
    loss_weighting: str = "uniform"
    #: network inputs (``rhoguide.learning.model.INPUTS``): "measured" (the paper's 10) or
    #: "deviation" (plus the measured log density less its training-mean altitude trend)
    inputs: str = "measured"
    #: what the network outputs (``rhoguide.learning.measured.BASELINES``): "none", the profile
    #: (the paper), or "measured", a correction to the measured-density baseline
    baseline: str = "none"

    def __post_init__(self) -> None:
        if self.inputs not in INPUTS:
            raise ValueError(f"inputs must be one of {INPUTS}, got {self.inputs!r}")
        if self.baseline not in BASELINES:
            raise ValueError(f"baseline must be one of {BASELINES}, got {self.baseline!r}")
        if self.loss_weighting not in LOSS_WEIGHTINGS:
            raise ValueError(
                f"loss_weighting must be one of {LOSS_WEIGHTINGS}, got {self.loss_weighting!r}"
            )
        if self.clip not in CLIP_MODES:
            raise ValueError(f"clip must be one of {CLIP_MODES}, got {self.clip!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be auto, cpu or cuda, got {self.device!r}")
        for name in ("epochs", "batch_size", "hidden", "layers", "n_train"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr0", "clip_norm"):
            if not math.isfinite(getattr(self, name)) or getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not math.isfinite(self.decay) or self.decay < 0:
            raise ValueError(f"decay must be >= 0, got {self.decay}")
        if self.n_val < 1:
            raise ValueError(f"n_val must be >= 1, got {self.n_val}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {self.patience}")
        if self.num_threads is not None and self.num_threads < 1:
            raise ValueError(f"num_threads must be >= 1 or None, got {self.num_threads}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


@dataclass
class TrainResult:
    out_dir: Path
    last_checkpoint: Path
    best_checkpoint: Path
    history_path: Path
    plot_path: Path | None
    history: dict[str, list[float]]
    best_epoch: int
    best_val_loss: float
    model: DensityLSTM | None = field(default=None, repr=False)


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but torch sees no CUDA device")
    return torch.device(device)


def effective_threads(num_threads: int) -> int:
    """The torch threads a training run asking for ``num_threads`` gets: at most the CPUs this
    process may run on (``os.sched_getaffinity`` where the platform has it)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on every platform (macOS, Windows)
        cpus = os.cpu_count() or 1
    return max(1, min(int(num_threads), cpus))


@contextlib.contextmanager
def _deterministic(num_threads: int | None = None) -> Iterator[None]:
    prev_threads = torch.get_num_threads()
    if num_threads:
        torch.set_num_threads(effective_threads(num_threads))
    prev = torch.are_deterministic_algorithms_enabled()
    prev_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(prev, warn_only=prev_warn)
        torch.set_num_threads(prev_threads)


def _rng_state(gen: torch.Generator) -> dict[str, Any]:
    state: dict[str, Any] = {"torch": torch.get_rng_state(), "shuffle": gen.get_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(gen: torch.Generator, state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    gen.set_state(state["shuffle"])
    if "cuda" in state and torch.cuda.is_available():
        with contextlib.suppress(RuntimeError, IndexError):
            torch.cuda.set_rng_state_all(state["cuda"])


def plot_losses(train_loss: list[float], val_loss: list[float], path: Path) -> Path | None:
    """Fig. 5: the loss curves (``rhoguide.learning.figures.plot_loss_curves``)."""
    from rhoguide.learning.figures import plot_loss_curves

    return plot_loss_curves(train_loss, val_loss, path)


def train(
    dataset: xr.Dataset | str | os.PathLike[str],
    config: TrainConfig,
    out_dir: str | os.PathLike[str],
    resume: bool = False,
    progress: bool = True,
    init_model: DensityLSTM | None = None,
) -> TrainResult:
    """Train a ``DensityLSTM``; checkpoints, ``history.json``, ``loss.png`` and
    ``environment.json`` (``rhoguide._environment``, rewritten on every run) go to ``out_dir``.

    The data set is split with ``split(ds, n_train, n_val, rest, seed)``; the normaliser is fit
    on the training split. ``last.pt`` (weights, optimizer, scheduler, RNG states, epoch,
    history) is written atomically after every epoch and ``best.pt`` whenever the validation
    loss improves; ``history.json`` after every epoch and ``loss.png`` at least every
    ``PLOT_EVERY_S`` seconds and at the end (also when interrupted). ``resume=True`` continues
    from ``last.pt`` exactly (same losses as an uninterrupted run on the same device); it
    refuses a ``last.pt`` written with different options (``RESUME_MUST_MATCH``) or data, and
    starts from the beginning only when ``out_dir`` holds no checkpoint. Without ``resume``
    a folder that already holds a checkpoint is refused, never overwritten. Checkpoint temp
    files left by a killed run are removed. ``init_model`` warm-starts from a trained model
    (weights and normaliser; its architecture overrides hidden/layers/dropout).
    Reproducible on CPU for a fixed seed.
    """
    out = Path(out_dir)
    last_path, best_path = out / "last.pt", out / "best.pt"
    history_path, plot_path = out / "history.json", out / "loss.png"
    _claim_folder(out, resume)
    ds = dataset if isinstance(dataset, xr.Dataset) else open_dataset(dataset)
    if init_model is not None:
        mc = init_model.config
        config = replace(config, hidden=mc.hidden, layers=mc.layers, dropout=mc.dropout,
                         inputs=mc.inputs, baseline=mc.baseline)
    n_case = ds.sizes["case"]
    if config.n_train + config.n_val > n_case:
        raise ValueError(
            f"data set has {n_case} cases, fewer than n_train {config.n_train} + n_val "
            f"{config.n_val}; lower them (e.g. a preset for smaller data)"
        )
    tr, va, te = split(ds, config.n_train, config.n_val, None, config.seed)
    device = resolve_device(config.device)

    with _deterministic(config.num_threads):
        # versions, commit, command line, device and the torch threads training runs on
        write_environment(out / ENVIRONMENT_FILE)
        torch.manual_seed(config.seed)
        gen = torch.Generator().manual_seed(config.seed)
        model = DensityLSTM(
            n_features=ds.sizes["feature"], hidden=config.hidden, layers=config.layers,
            dropout=config.dropout, n_outputs=ds.sizes["target_altitude"], inputs=config.inputs,
            baseline=config.baseline,
        )
        if init_model is not None:
            # A banded checkpoint's spread head and bands describe the old weights: they are
            # not carried over (refit them with ``rhoguide calibrate`` after training).
            model.load_state_dict({k: v for k, v in init_model.state_dict().items()
                                   if not k.startswith("spread")})
        else:
            model.fit_normalisation(
                tr["features"].values, tr["length"].values, tr["eta"].values
            )
        model.to(device)
        opt = torch.optim.Adam(model.parameters(), lr=config.lr0)
        decay = config.decay
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 1.0 / (1.0 + decay * k))
        history: dict[str, list[float]] = {
            "epoch": [], "train_loss": [], "val_loss": [], "lr": [], "epoch_time_s": []
        }
        start, best_val, best_epoch = 0, math.inf, 0
        if resume and last_path.exists():
            obj = torch.load(last_path, map_location=device, weights_only=True)
            # fields added since the checkpoint was written take their defaults
            saved = asdict(ModelConfig(**obj["model_config"]))
            if saved != asdict(model.config):
                raise ValueError(f"{last_path} has model {saved}, config asks "
                                 f"{asdict(model.config)}")
            _check_same_run(last_path, obj, config, str(ds.attrs.get("dataset_id", "")),
                            [int(v) for v in te["case_index"].values])
            model.load_state_dict(obj["state_dict"])
            opt.load_state_dict(obj["optimizer_state"])
            sched.load_state_dict(obj["scheduler_state"])
            _set_rng_state(gen, obj["rng_state"])
            history = {k: list(v) for k, v in obj["history"].items()}
            start, best_val, best_epoch = obj["epoch"], obj["best_val_loss"], obj["best_epoch"]
            if start > config.epochs:
                raise ValueError(f"{last_path} is at epoch {start}, beyond epochs "
                                 f"{config.epochs}: pass epochs >= {start}")

        train_data = prepare_split(model, tr, device, config.loss_weighting)
        val_data = prepare_split(model, va, device, config.loss_weighting)
        split_info = {
            "seed": config.seed, "n_train": config.n_train, "n_val": config.n_val,
            "dataset_id": str(ds.attrs.get("dataset_id", "")),
            "test_case_index": [int(v) for v in te["case_index"].values],
        }
        cfg = asdict(config)
        n_batches = math.ceil(config.n_train / config.batch_size)
        if resume and start and best_epoch == start and _saved_epoch(best_path) != start:
            # killed between the two saves of the best epoch: last.pt holds its weights
            save_checkpoint(best_path, model, cfg, None, start, history, split=split_info,
                            best_val_loss=best_val, best_epoch=best_epoch)
        plotted = time.monotonic()

        bar = _progress(progress)
        with bar, _plot_on_interrupt(history, plot_path):
            task = bar.add_task("training", total=(config.epochs - start) * n_batches,
                                loss="")
            for epoch in range(start, config.epochs):
                if _patience_spent(config.patience, epoch, best_epoch):
                    break  # stopped early (also when resuming a run that had stopped)
                t0 = time.perf_counter()
                model.train()
                total, steps = 0.0, 0
                for idx in length_batches(train_data.lengths_np, config.batch_size, gen):
                    x, y, ln, w = take_batch(train_data, idx)
                    opt.zero_grad(set_to_none=True)
                    loss = sequence_loss(model.normalised_forward(x), y, ln, w)
                    loss.backward()
                    clip_gradients(model.parameters(), config.clip_norm, config.clip)
                    opt.step()
                    sched.step()
                    n_steps = int(ln.sum())
                    total += float(loss.detach()) * n_steps
                    steps += n_steps
                    bar.advance(task)
                train_loss = total / max(steps, 1)
                val_loss = evaluate_loss(model, val_data)
                history["epoch"].append(epoch + 1)
                history["train_loss"].append(train_loss)
                history["val_loss"].append(val_loss)
                history["lr"].append(float(sched.get_last_lr()[0]))
                history["epoch_time_s"].append(time.perf_counter() - t0)
                bar.update(task, loss=f"epoch {epoch + 1}/{config.epochs} "
                                      f"train {train_loss:.4g} val {val_loss:.4g}")
                improved = val_loss < best_val
                if improved:
                    best_val, best_epoch = val_loss, epoch + 1
                # last.pt first: a kill before best.pt is written is repaired on resume
                save_checkpoint(
                    last_path, model, cfg, opt.state_dict(), epoch + 1, history,
                    scheduler_state=sched.state_dict(), rng_state=_rng_state(gen),
                    split=split_info, best_val_loss=best_val, best_epoch=best_epoch,
                )
                if improved:
                    save_checkpoint(best_path, model, cfg, None, epoch + 1, history,
                                    split=split_info, best_val_loss=best_val,
                                    best_epoch=best_epoch)
                write_json_atomic(history_path, history)
                if time.monotonic() - plotted > PLOT_EVERY_S:
                    plot_losses(history["train_loss"], history["val_loss"], plot_path)
                    plotted = time.monotonic()

    write_json_atomic(history_path, history)
    plot = plot_losses(history["train_loss"], history["val_loss"], plot_path) \
        if history["train_loss"] else None
    if not best_path.exists() and last_path.exists():  # epochs=0 on a resumed run
        model_b, _ = load_checkpoint(last_path)
        save_checkpoint(best_path, model_b, cfg, None, start, history, split=split_info)
    model.eval()
    return TrainResult(out, last_path, best_path, history_path, plot, history, best_epoch,
                       float(best_val), model.cpu())


def _patience_spent(patience: int | None, epochs_done: int, best_epoch: int) -> bool:
    """Whether early stopping ends a run after ``epochs_done`` epochs, the best at
    ``best_epoch`` (``TrainConfig.patience``)."""
    return patience is not None and epochs_done - best_epoch >= patience


#: Longest time between two redraws of ``loss.png`` during training, s.
PLOT_EVERY_S: float = 60.0
_TEMP_GLOBS: tuple[str, ...] = ("last.pt.*.tmp", "best.pt.*.tmp", ".history.json.*.tmp")


def _claim_folder(out: Path, resume: bool) -> None:
    """Create ``out``, refuse to overwrite a run in it and remove stale checkpoint temp files."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    out.mkdir(parents=True, exist_ok=True)
    if not os.access(out, os.W_OK):
        raise ValueError(f"--out {out} is not writable")
    last, best = out / "last.pt", out / "best.pt"
    if not resume and (last.exists() or best.exists()):
        held = last if last.exists() else best
        raise ValueError(f"{out} already holds a training run ({held.name}, epoch "
                         f"{_saved_epoch(held)}): pass --resume to continue it or choose "
                         "another --out; nothing was overwritten")
    if resume and not last.exists() and best.exists():
        raise ValueError(f"{out} holds best.pt but no last.pt to resume from; resuming would "
                         "overwrite best.pt: move it or choose another --out")
    for pattern in _TEMP_GLOBS:
        for tmp in out.glob(pattern):
            tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def _plot_on_interrupt(history: dict[str, list[float]], path: Path) -> Iterator[None]:
    """Draw ``loss.png`` from the epochs done when training is interrupted."""
    try:
        yield
    except KeyboardInterrupt:
        if history["train_loss"]:
            plot_losses(history["train_loss"], history["val_loss"], path)
        raise


def _saved_epoch(path: Path) -> int | None:
    """The epoch recorded in a checkpoint, None if it is missing or unreadable."""
    try:
        return int(torch.load(path, map_location="cpu", weights_only=True)["epoch"])
    except Exception:
        return None


def _check_same_run(
    path: Path, obj: dict[str, Any], config: TrainConfig, dataset_id: str, test_index: list[int]
) -> None:
    """Raise ValueError naming every result-changing option or data difference between the
    run that wrote ``path`` and ``config``."""
    saved = dict(obj.get("training_config") or {})
    saved.setdefault("clip", "global")  # written before the option existed: the global norm
    now = asdict(config)
    diffs = [f"{k} {saved[k]!r} (checkpoint) vs {now[k]!r} (now)"
             for k in RESUME_MUST_MATCH if k in saved and saved[k] != now[k]]
    sp = obj.get("split") or {}
    if sp.get("dataset_id") and dataset_id and sp["dataset_id"] != dataset_id:
        diffs.append(f"data set {sp['dataset_id']!r} (checkpoint) vs {dataset_id!r} (now)")
    elif "test_case_index" in sp and list(sp["test_case_index"]) != test_index:
        diffs.append("the data set's train/validation/test split differs")
    if diffs:
        raise ValueError(f"{path} was written by a different run: " + "; ".join(diffs)
                         + ". Resume with the same options or train into another --out")


def _progress(enabled: bool) -> Any:
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[loss]}"),
        disable=not enabled,
    )
