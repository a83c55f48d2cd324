"""The paper's whole study in one resumable pipeline: ``rhoguide reproduce``.

Stages (each skipped on ``--resume`` once finished; each campaign and training resumes inside):
  1. curriculum   exponential-model data, first training, LSTM-in-the-loop iterations
                  (paper s. IV, Algorithm 1)
  2. noisy-model  the final network retrained once on noisy measurements (paper s. V.A); with
                  a local or Dask backend in a process of its own, beside stages 3-6
  3. density      density accuracy of the first network on held-out cases (paper Fig. 6),
                  beside the ideal causal predictor's irreducible error
  4. compare      exponential, fading-memory, ekf, lstm, ideal and oracle on the same draws,
                  noiseless (paper Table 7)
  5. compare-predictive  (beyond the paper) fading-memory, lstm and oracle with the predictive
                  lateral channel on the first ``PREDICTIVE_CASES`` of the same draws, beside
                  their deadband rows on those cases (only when the study flies the deadband)
  6. bands        the final network's density bands calibrated on built-in sets
  7. compare-noisy  the same with the noise of Table 4 and the noisy model (paper Table 9)
  8. generalize   (with ``sources``) the final model on real MarsGRAM sets
  9. report       tables (Markdown + CSV), figures 4-11, config, versions, wall times, device

This package module is the pipeline; ``reproduce.presets`` holds what each study runs and
``reproduce.report`` writes the report from the stages' stored results.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import xarray as xr

from rhoguide._io import write_json_atomic
from rhoguide.campaign.config import CampaignConfig, without_legacy_chunk
from rhoguide.campaign.executors import keep_workers
from rhoguide.campaign.runner import run_campaign
from rhoguide.campaign.truth import nominal_truth
from rhoguide.errors import ConfigError
from rhoguide.learning.curriculum import run_curriculum
from rhoguide.learning.train import TrainConfig
from rhoguide.reproduce.presets import (
    BAND_SOURCES,
    ESTIMATORS,
    PREDICTIVE_ESTIMATORS,
    STUDY_PRESETS,
    TRAINING_DISPERSIONS,
    StudyPreset,
    get_study_preset,
)
from rhoguide.reproduce.report import write_study_report

__all__ = [
    "BAND_SOURCES",
    "ESTIMATORS",
    "PREDICTIVE_CASES",
    "PREDICTIVE_ESTIMATORS",
    "STUDY_PRESETS",
    "TRAINING_DISPERSIONS",
    "ReproduceResult",
    "StudyPreset",
    "calibrate_bands_stage",
    "get_study_preset",
    "reproduce",
    "write_study_report",
]

PREDICTIVE_CASES = 1000


@dataclass
class ReproduceResult:
    out_dir: Path
    report: Path
    tables: dict[str, dict[str, dict[str, Any]]]
    stage_seconds: dict[str, float] = field(default_factory=dict)


def reproduce(
    preset: StudyPreset,
    out_dir: str | os.PathLike[str],
    workers: int | None = None,
    backend: str = "local",
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    device: str = "auto",
    log: Callable[[str], None] = print,
    sources: Sequence[str] = (),
) -> ReproduceResult:
    """Run (or resume) the study of ``preset`` into ``out_dir``; with ``sources`` (real
    MarsGRAM ``gram:PATH`` sets that training did not use) also the generalisation protocol
    (``rhoguide.generalize``) on the final model, in ``OUT/generalize`` and the report."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / "state.json"
    cfg = preset.to_dict()
    cfg["curriculum"]["train"]["device"] = device
    if state_path.exists():
        state = json.loads(state_path.read_text())
        if not resume:
            raise ConfigError(f"{out} already holds a reproduction: pass --resume to continue "
                              "it or choose another --out")
        if (without_legacy_chunk(state["preset"])
                != without_legacy_chunk(json.loads(json.dumps(cfg, default=float)))):
            raise ConfigError(f"{out} holds a reproduction with another preset/config; "
                              "choose another --out")
    else:
        state = {"preset": cfg, "stages": {}}
        write_json_atomic(state_path, state)
    from rhoguide._environment import write_environment

    write_environment(out / "environment.json")  # versions, git commit, command line
    stages: dict[str, float] = state["stages"]
    curriculum_cfg = replace(preset.curriculum, lateral=preset.lateral,
                             train=replace(preset.curriculum.train, device=device))

    def stage(name: str, fn: Callable[[], None]) -> None:
        if name in stages:
            log(f"reproduce: stage {name} already finished ({stages[name]:.1f} s), skipped")
            return
        log(f"reproduce: stage {name}")
        t0 = time.perf_counter()
        with keep_workers():  # one set of local workers flies every campaign of the stage
            fn()
        stages[name] = time.perf_counter() - t0
        write_json_atomic(state_path, state)

    cur_dir = out / "curriculum"

    def do_curriculum() -> None:
        run_curriculum(curriculum_cfg, cur_dir, workers=workers, backend=backend,
                       scheduler=scheduler, resume=True if cur_dir.exists() else resume,
                       progress=progress, log=log)

    stage("curriculum", do_curriculum)
    cstate = json.loads((cur_dir / "state.json").read_text())
    final_model = Path(cstate["final_model"])

    def do_density() -> None:
        from rhoguide.learning.dataset import open_dataset, split
        from rhoguide.learning.evaluate import evaluate_density
        from rhoguide.learning.model import load_checkpoint

        ds = open_dataset(cur_dir / "iter-00" / "dataset.nc")
        tc = curriculum_cfg.train
        n_test = min(preset.density_test_cases, ds.sizes["case"] - tc.n_train - tc.n_val)
        if n_test < 1:
            raise ConfigError("no cases left for the density test split")
        _, _, test = split(ds, tc.n_train, tc.n_val, n_test, tc.seed)
        model, _ = load_checkpoint(cur_dir / "iter-00" / "model" / "best.pt")
        ev = evaluate_density(model, test, out_dir=out / "density")
        write_json_atomic(out / "density" / "density_error.json", ev.to_dict())


    noisy_dir = out / "noisy-model"
    noisy_model = noisy_dir / "model" / "best.pt"
    noisy_args = (cur_dir, final_model, noisy_dir,
                  replace(curriculum_cfg.train, epochs=preset.noisy_epochs, seed=99))
    # The noisy model's training (one torch thread) needs nothing that the density, noiseless
    # comparison and bands stages make, and they need nothing of it: beside a local or Dask
    # backend it trains in a process of its own while those stages run, so the two cores are
    # both busy; the serial backend keeps every stage in this process, in order.
    beside = None
    if "noisy-model" not in stages and backend != "serial":
        log("reproduce: stage noisy-model (in a process of its own, beside the next stages)")
        beside = _BesideStage(_train_noisy_model, *noisy_args)

    def comparison(noise: bool) -> Callable[[], None]:
        def run() -> None:
            for est in ESTIMATORS:
                opts: dict[str, Any] = {}
                if est == "lstm":
                    opts = {"checkpoint": str(noisy_model if noise else final_model)}
                d = out / ("compare-noisy" if noise else "compare") / est
                if (d / "cases.nc").exists():
                    continue
                cc = CampaignConfig(estimator=est, cases=preset.compare_cases,
                                    seed=preset.compare_seed, noise=noise,
                                    chunk_size=preset.chunk_size, estimator_options=opts,
                                    guidance={"lateral": preset.lateral})
                log(f"reproduce: {'noisy' if noise else 'noiseless'} campaign {est}")
                run_campaign(cc, d, workers=workers, backend=backend, scheduler=scheduler,
                             resume=(d / "config.json").exists(), progress=progress)
        return run

    def do_noisy() -> None:
        _train_noisy_model(*noisy_args, progress=progress)

    def do_bands() -> None:
        calibrate_bands_stage(final_model, out / "bands", preset, list(sources),
                              workers=workers, backend=backend, scheduler=scheduler,
                              progress=progress, log=log)

    try:
        stage("density", do_density)
        stage("compare", comparison(False))
        if preset.lateral == "deadband":
            stage("compare-predictive", lambda: _predictive_comparison(
                out, preset, final_model, workers, backend, scheduler, progress, log))
        stage("bands", do_bands)
        if beside is not None:
            log("reproduce: waiting for the noisy model")
            stages["noisy-model"] = beside.result()
            write_json_atomic(state_path, state)
        else:
            stage("noisy-model", do_noisy)
    finally:
        if beside is not None:
            beside.stop()
    stage("compare-noisy", comparison(True))
    if sources:
        from rhoguide.generalize import generalize

        def do_generalize() -> None:
            generalize(list(sources), out / "generalize", model=final_model,
                       cases=preset.compare_cases, workers=workers, backend=backend,
                       progress=progress, lateral=preset.lateral)

        stage("generalize", do_generalize)

    tables: dict[str, dict[str, dict[str, Any]]] = {}

    def do_report() -> None:
        tables.update(write_study_report(out, preset, state))

    # the report is cheap: always rewrite it so it carries every stage's wall time
    stages.pop("report", None)
    stage("report", do_report)
    return ReproduceResult(out, out / "report.md", tables, dict(stages))



def _train_noisy_model(cur_dir: Path, final_model: Path, noisy_dir: Path, train: TrainConfig,
                       progress: bool = False) -> float:
    """The noisy-model stage (paper s. V.A): the last curriculum campaign's flights with the
    noise of Table 4 as a data set, and the final network retrained on it (warm start; the
    training resumes from ``last.pt``). Returns its wall time [s]."""
    from rhoguide.learning.dataset import build_dataset, open_dataset, save_dataset
    from rhoguide.learning.model import load_checkpoint
    from rhoguide.learning.train import train as train_model

    t0 = time.perf_counter()
    last_campaign = sorted(p for p in cur_dir.glob("iter-*/campaign") if
                           (p / "cases.nc").exists())[-1]
    path = noisy_dir / "dataset.nc"
    noisy_dir.mkdir(parents=True, exist_ok=True)
    if not path.exists():
        with xr.open_dataset(last_campaign / "cases.nc", engine="h5netcdf") as f:
            save_dataset(build_dataset(f.load(), noise=True, seed=1), path)
    init, _ = load_checkpoint(final_model)
    train_model(open_dataset(path), train, noisy_dir / "model",
                resume=(noisy_dir / "model" / "last.pt").exists(), progress=progress,
                init_model=init)
    return time.perf_counter() - t0


class _BesideStage:
    """A stage function run in a spawned process of its own while the driver goes on
    (``result`` waits for it; ``stop`` ends it if it still runs, e.g. on Ctrl-C)."""

    def __init__(self, fn: Callable[..., float], *args: Any) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        self._future = self._pool.submit(fn, *args)

    def result(self) -> float:
        return float(self._future.result())

    def stop(self) -> None:
        procs = list(getattr(self._pool, "_processes", {}).values())
        self._pool.shutdown(wait=self._future.done(), cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join()

def calibrate_bands_stage(model_path: Path, out: Path, preset: StudyPreset,
                          sources: Sequence[str] = (), workers: int | None = None,
                          backend: str = "local", scheduler: str | None = None,
                          progress: bool = True, log: Callable[[str], None] = print) -> Path:
    """Fly the model on ``BAND_SOURCES`` (and the real ``gram:`` ``sources``, trimmed on their
    own mean), fit its density bands on all of them (``rhoguide.learning.uncertainty``) and
    write ``out/model.pt`` and ``out/bands.json`` (in-sample coverage, and with two or more
    real sources their leave-one-source-out coverage)."""
    from rhoguide.campaign.dispersions import gram_profile_count, parse_dispersions, source_tag
    from rhoguide.learning.dataset import build_dataset
    from rhoguide.learning.model import load_checkpoint
    from rhoguide.learning.uncertainty import (
        coverage,
        fit_and_calibrate,
        leave_one_source_out,
        save_banded,
        spread_samples,
    )
    from rhoguide.trim import trim_gamma0

    plan = [(n, d, s, None) for n, d, s in BAND_SOURCES]
    for src in sources:
        spec = src if src.startswith("gram:") else f"gram:{src}"
        n = min(preset.density_test_cases, gram_profile_count(parse_dispersions(spec)))
        g0 = float(trim_gamma0(nominal_truth(spec)).gamma0)
        plan.append((source_tag(spec), spec, 2, (n, g0)))
    net, meta = load_checkpoint(model_path)
    samples = {}
    for name, disp, seed, extra in plan:
        d = out / name
        cases = preset.density_test_cases if extra is None else extra[0]
        cc = CampaignConfig(estimator="lstm", cases=cases, seed=seed, dispersions=disp,
                            chunk_size=preset.chunk_size, save_dataset=True,
                            estimator_options={"checkpoint": str(model_path)},
                            gamma0=None if extra is None else extra[1],
                            guidance={"lateral": preset.lateral})
        if not (d / "cases.nc").exists():
            log(f"reproduce: band-calibration campaign {name}")
            run_campaign(cc, d, workers=workers, backend=backend, scheduler=scheduler,
                         resume=(d / "config.json").exists(), progress=progress)
        with xr.open_dataset(d / "cases.nc", engine="h5netcdf") as f:
            samples[name] = spread_samples(net, build_dataset(f.load()), source=name)
    fitted = fit_and_calibrate(net, list(samples.values()))
    report: dict[str, Any] = {"sources": [p[:3] for p in plan],
                              "in_sample": [coverage(fitted, s) for s in samples.values()]}
    if sum(not n.startswith("builtin") for n in samples) >= 2:
        report["leave_one_source_out"] = leave_one_source_out(
            net, samples, never_held=lambda n: n.startswith("builtin"))
    path = save_banded(out / "model.pt", fitted, meta, {"sources": [p[0] for p in plan],
                                                        "bands": "cross-source"})
    write_json_atomic(out / "bands.json", report)
    return path


def _predictive_comparison(out: Path, preset: StudyPreset, model: Path, workers: int | None,
                           backend: str, scheduler: str | None, progress: bool,
                           log: Callable[[str], None]) -> None:
    """The compare-predictive stage: ``PREDICTIVE_ESTIMATORS`` with the predictive lateral
    channel (its defaults) on the first ``PREDICTIVE_CASES`` comparison cases, noiseless,
    into ``OUT/compare-predictive/EST``; each campaign resumes inside."""
    for est in PREDICTIVE_ESTIMATORS:
        d = out / "compare-predictive" / est
        if (d / "cases.nc").exists():
            continue
        opts: dict[str, Any] = {"checkpoint": str(model)} if est == "lstm" else {}
        cc = CampaignConfig(estimator=est, cases=min(preset.compare_cases, PREDICTIVE_CASES),
                            seed=preset.compare_seed, chunk_size=preset.chunk_size,
                            estimator_options=opts, guidance={"lateral": "predictive"})
        log(f"reproduce: noiseless campaign {est}, predictive lateral channel")
        run_campaign(cc, d, workers=workers, backend=backend, scheduler=scheduler,
                     resume=(d / "config.json").exists(), progress=progress)


