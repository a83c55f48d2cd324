"""Curriculum learning with the LSTM in the guidance loop (paper Algorithm 1, s. IV.D).

Iteration 0 trains on data flown with the exponential model in FNPEG. Iteration k >= 1 flies a
campaign with the model of iteration k-1 in the loop, computes the terminal miss mean and
standard deviation, and stops when both changed by less than ``tolerance`` (relative) since the
previous LSTM campaign; otherwise it builds a data set from that campaign and retrains,
warm-started from the previous model.

Common random numbers (``common_draws``, the default): every LSTM campaign flies the same
draws (seed + 1), so the change from one iteration to the next is the models' difference and
not sampling noise (with fresh draws at 2000 cases the mean's relative standard error, 2-3 %,
is the size of the 3 % tolerance). Each change is recorded with its standard error over the
paired cases (``se_delta_mean``, ``se_delta_std``: bootstrap over cases, both iterations
resampled together).

Data: each iteration retrains on the data of its own campaign only (``keep_previous=False``,
as the paper regenerates its data set): the point of the curriculum is to match the
distribution of measurement sequences that the current LSTM-in-the-loop produces, and older
iterations' sequences come from a different closed loop. ``keep_previous=True`` concatenates
the previous iteration's data as well (a larger, more diverse set at twice the cost).

Every stage writes its results atomically under ``out_dir/iter-KK/`` and ``state.json`` is
rewritten after each one, so an interrupted curriculum resumes in the iteration and stage where
it stopped (a campaign resumes chunk by chunk, training from its last epoch).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide._environment import ENVIRONMENT_FILE, write_environment
from rhoguide._io import write_json_atomic
from rhoguide.campaign.config import CampaignConfig, without_legacy_chunk
from rhoguide.campaign.executors import keep_workers
from rhoguide.campaign.runner import run_campaign
from rhoguide.campaign.summary import CURRICULUM_TOLERANCE, relative_change, stopping_rule
from rhoguide.learning.dataset import build_dataset, open_dataset, save_dataset
from rhoguide.learning.train import TrainConfig, train


@dataclass(frozen=True)
class CurriculumConfig:
    """Curriculum settings.

    cases: cases per data-generating campaign; seed: campaign seed of iteration 0;
    common_draws: every LSTM campaign flies seed + 1 (the same draws: common random numbers);
    False: iteration k flies seed + k, fresh draws each time; train: the training config of
    iteration 0;
    retrain_epochs: epochs of each warm-started retraining; max_iterations: LSTM campaigns at
    most; tolerance: relative change of mean and std that stops it (paper: 3 %); lateral:
    the guidance lateral channel its campaigns fly (``GuidanceConfig.lateral``).
    """

    cases: int = 5000
    seed: int = 100
    train: TrainConfig = field(default_factory=TrainConfig)
    retrain_epochs: int = 500
    max_iterations: int = 15
    min_iterations: int = 2
    tolerance: float = CURRICULUM_TOLERANCE
    dispersions: str = "paper"
    chunk_size: int | None = None
    keep_previous: bool = False
    lateral: str = "deadband"
    common_draws: bool = True

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["train"] = asdict(self.train)
        if d["lateral"] == "deadband":  # curricula stored before the field flew the deadband
            d.pop("lateral")
        if not d["common_draws"]:  # curricula stored before the field flew fresh draws
            d.pop("common_draws")
        if d["chunk_size"] is None:  # automatic (campaign.config.auto_chunk_size)
            d.pop("chunk_size")
        return d

    def campaign_seed(self, k: int) -> int:
        """Seed of iteration k's campaign (k = 0: the exponential-model data)."""
        return self.seed + (min(k, 1) if self.common_draws else k)


@dataclass
class CurriculumResult:
    out_dir: Path
    final_model: Path
    iterations: list[dict[str, Any]]
    converged: bool


def _dataset_for(campaign_dir: Path, path: Path, seed: int) -> Path:
    if not path.exists():
        with xr.open_dataset(campaign_dir / "cases.nc", engine="h5netcdf") as f:
            ds = build_dataset(f.load(), noise=False, seed=seed)
        save_dataset(ds, path)
    return path


#: Bootstrap resamples of ``paired_change``.
BOOTSTRAP: int = 400


def paired_change(prev: np.ndarray, cur: np.ndarray, seed: int = 0) -> dict[str, float]:
    """Relative changes of the mean and standard deviation of the miss from ``prev`` to
    ``cur`` (per-case misses [m], the same cases in the same order), with their standard
    errors: the spread of the two changes over ``BOOTSTRAP`` resamples of the cases, the same
    resample for both iterations (so a common draw's difficulty cancels)."""
    prev, cur = np.asarray(prev, float), np.asarray(cur, float)
    if prev.shape != cur.shape:
        raise ValueError(f"paired_change needs the same cases: {prev.shape} vs {cur.shape}")
    ok = np.isfinite(prev) & np.isfinite(cur)
    prev, cur = prev[ok], cur[ok]
    idx = np.random.default_rng(seed).integers(0, prev.size, (BOOTSTRAP, prev.size))
    pm, cm = prev[idx].mean(axis=1), cur[idx].mean(axis=1)
    ps, cs = prev[idx].std(axis=1), cur[idx].std(axis=1)
    return {"delta_mean": relative_change(prev.mean(), cur.mean()),
            "delta_std": relative_change(prev.std(), cur.std()),
            "se_delta_mean": float(np.std((cm - pm) / pm)),
            "se_delta_std": float(np.std((cs - ps) / ps))}


def _load_miss(it_dir: Path) -> np.ndarray | None:
    p = it_dir / "miss_m.npy"
    return np.load(p) if p.exists() else None


def run_curriculum(
    config: CurriculumConfig,
    out_dir: str | os.PathLike[str],
    workers: int | None = None,
    backend: str = "local",
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    initial_campaign: Path | None = None,
    log: Callable[[str], None] = print,
) -> CurriculumResult:
    """Run (or resume) the curriculum into ``out_dir``; returns the final model's path.

    ``initial_campaign``: an existing exponential-model campaign directory (saved with
    ``save_dataset``) to use as iteration 0's data instead of flying a new one. Writes
    ``environment.json`` (``rhoguide._environment``) in ``out_dir`` on every run; with the
    local backend, one set of worker processes flies every campaign of the run
    (``campaign.executors.keep_workers``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with keep_workers() if backend == "local" else nullcontext():
        return _run(config, out, workers, backend, scheduler, resume, progress,
                    initial_campaign, log)


def _run(config: CurriculumConfig, out: Path, workers: int | None, backend: str,
         scheduler: str | None, resume: bool, progress: bool, initial_campaign: Path | None,
         log: Callable[[str], None]) -> CurriculumResult:
    """The body of :func:`run_curriculum` (its local workers kept for every campaign)."""
    state_path = out / "state.json"
    cfg_dict = config.to_dict()
    if state_path.exists():
        state = json.loads(state_path.read_text())
        if not resume:
            raise FileExistsError(f"{out} holds a curriculum: pass resume=True (--resume) "
                                  "or choose another --out")
        if (without_legacy_chunk(state["config"])
                != without_legacy_chunk(json.loads(json.dumps(cfg_dict, default=float)))):
            raise ValueError(f"{out} holds a curriculum with a different config")
    else:
        state = {"config": cfg_dict, "iterations": [], "converged": False, "final_model": None}
        write_json_atomic(state_path, state)
    write_environment(out / ENVIRONMENT_FILE)

    def campaign(name: str, estimator: str, seed: int, options: dict[str, Any]) -> Path:
        d = out / name
        cc = CampaignConfig(estimator=estimator, cases=config.cases, seed=seed,
                            dispersions=config.dispersions, chunk_size=config.chunk_size,
                            save_dataset=True, estimator_options=options,
                            guidance={"lateral": config.lateral})
        done = (d / "cases.nc").exists()
        if not done:
            run_campaign(cc, d, workers=workers, backend=backend, scheduler=scheduler,
                         resume=(d / "config.json").exists(), progress=progress)
        return d

    # iteration 0: exponential-model data, first training
    it0 = out / "iter-00"
    it0.mkdir(exist_ok=True)
    camp0 = initial_campaign or campaign("iter-00/campaign", "exponential",
                                         config.campaign_seed(0), {})
    ds0 = _dataset_for(camp0, it0 / "dataset.nc", config.seed)
    model_path = it0 / "model" / "best.pt"
    if not model_path.exists() or not (it0 / "model" / "done").exists():
        log("curriculum: iteration 0, training on exponential-model data")
        train(ds0, config.train, it0 / "model", resume=(it0 / "model" / "last.pt").exists(),
              progress=progress)
        (it0 / "model" / "done").write_text("ok")
    iterations: list[dict[str, Any]] = list(state["iterations"])
    prev_stats: tuple[float, float] | None = None
    prev_miss: np.ndarray | None = None
    if iterations:
        last = iterations[-1]
        prev_stats = (last["mean_km"], last["std_km"])
        prev_miss = _load_miss(out / f"iter-{last['iteration']:02d}")
        model_path = Path(last["model"]) if last.get("model") else model_path
        if state["converged"]:
            return CurriculumResult(out, Path(state["final_model"]), iterations, True)

    converged = False
    for k in range(len(iterations) + 1, config.max_iterations + 1):
        name = f"iter-{k:02d}"
        it = out / name
        it.mkdir(exist_ok=True)
        log(f"curriculum: iteration {k}, campaign with the LSTM of iteration {k - 1}")
        camp = campaign(f"{name}/campaign", "lstm", config.campaign_seed(k),
                        {"checkpoint": str(model_path)})
        summary = json.loads((camp / "summary.json").read_text())
        with xr.open_dataset(camp / "cases.nc", engine="h5netcdf") as f:
            signed = np.asarray(f["range_to_go_m"].values, dtype=float)
            miss = np.asarray(f["miss_m"].values, dtype=float)
        np.save(it / "signed_range_to_go_m.npy", signed)
        np.save(it / "miss_m.npy", miss)
        mean, std = float(summary["mean_km"]), float(summary["std_km"])
        record: dict[str, Any] = {"iteration": k, "mean_km": mean, "std_km": std,
                                  "p99_km": summary["p99_km"],
                                  "within_2km": summary["within_2km"],
                                  "flown_with": str(model_path), "model": None}
        if prev_stats is not None:
            dm, dsd, settled = stopping_rule(prev_stats[0], prev_stats[1], mean, std,
                                             config.tolerance)
            record.update(delta_mean=dm, delta_std=dsd)
            if config.common_draws and prev_miss is not None and prev_miss.shape == miss.shape:
                pc = paired_change(prev_miss, miss, seed=k)
                record.update(se_delta_mean=pc["se_delta_mean"],
                              se_delta_std=pc["se_delta_std"], paired=True)
            if settled and k >= config.min_iterations:
                converged = True
        change = ""
        if "se_delta_mean" in record:
            change = (f" (changes {record['delta_mean']:.1%} +- {record['se_delta_mean']:.1%}, "
                      f"{record['delta_std']:.1%} +- {record['se_delta_std']:.1%} on the same "
                      "draws)")
        elif "delta_mean" in record:
            change = f" (changes {record['delta_mean']:.1%}, {record['delta_std']:.1%})"
        log(f"curriculum: iteration {k}: mean {mean:.3f} km, std {std:.3f} km{change}")
        if converged or k == config.max_iterations:
            record["model"] = str(model_path)
            iterations.append(record)
            state.update(iterations=iterations, converged=converged,
                         final_model=str(model_path))
            write_json_atomic(state_path, state)
            break
        ds = open_dataset(_dataset_for(camp, it / "dataset.nc", config.campaign_seed(k)))
        if config.keep_previous:
            prev_ds = open_dataset(out / f"iter-{k - 1:02d}" / "dataset.nc")
            ds = xr.concat([prev_ds, ds], dim="case", join="outer")
        from rhoguide.learning.model import load_checkpoint

        init, _ = load_checkpoint(model_path)
        tc = replace(config.train, epochs=config.retrain_epochs, seed=config.train.seed + k)
        if not (it / "model" / "done").exists():
            train(ds, tc, it / "model", resume=(it / "model" / "last.pt").exists(),
                  progress=progress, init_model=init)
            (it / "model" / "done").write_text("ok")
        model_path = it / "model" / "best.pt"
        record["model"] = str(model_path)
        iterations.append(record)
        prev_stats, prev_miss = (mean, std), miss
        state.update(iterations=iterations)
        write_json_atomic(state_path, state)
    return CurriculumResult(out, Path(state["final_model"] or model_path), iterations, converged)
