"""The paper's whole study in one resumable pipeline: ``rhoguide reproduce``.

Stages (each skipped on ``--resume`` once finished; each campaign and training resumes inside):
  1. curriculum   exponential-model data, first training, LSTM-in-the-loop iterations
                  (paper s. IV, Algorithm 1)
  2. density      density accuracy of the first network on held-out cases (paper Fig. 6),
                  beside the ideal causal predictor's irreducible error
  3. noisy-model  the final network retrained once on noisy measurements (paper s. V.A)
  4. compare      exponential, fading-memory, lstm, ideal and oracle on the same draws,
                  noiseless and with the noise of Table 4 (paper Tables 7 and 9)
  5. compare-predictive  (beyond the paper) fading-memory, lstm and oracle with the predictive
                  lateral channel on the first ``PREDICTIVE_CASES`` of the same draws, beside
                  their deadband rows on those cases (only when the study flies the deadband)
  6. report       tables (Markdown + CSV), figures 4-11, config, versions, wall times, device
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide._io import write_json_atomic
from rhoguide.campaign.config import CampaignConfig
from rhoguide.campaign.executors import keep_workers
from rhoguide.campaign.runner import run_campaign
from rhoguide.campaign.truth import nominal_truth, truth_site
from rhoguide.errors import ConfigError
from rhoguide.learning.curriculum import CurriculumConfig, run_curriculum
from rhoguide.learning.train import TrainConfig

ESTIMATORS = ("exponential", "fading-memory", "ekf", "lstm", "ideal", "oracle")
#: The compare-predictive stage: estimators flown with the predictive lateral channel, and at
#: most this many of the comparison's cases (the first ones: the same draws), which keeps the
#: quick preset cheap (3 x 1000 flights beside the comparisons' 12 x 2000).
PREDICTIVE_ESTIMATORS = ("fading-memory", "lstm", "oracle")
PREDICTIVE_CASES = 1000


@dataclass(frozen=True)
class StudyPreset:
    """What a reproduction runs. ``paper`` is the paper's study; ``quick`` scales it down so
    that it finishes in under 30 minutes on a 2-core laptop (see ``PRESETS``)."""

    name: str
    curriculum: CurriculumConfig
    compare_cases: int
    compare_seed: int = 7
    noisy_epochs: int = 500
    density_test_cases: int = 200
    chunk_size: int = 50
    lateral: str = "deadband"  # guidance lateral channel; the paper's tables: deadband

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["curriculum"] = self.curriculum.to_dict()
        if d["lateral"] == "deadband":  # reproductions stored before the field: deadband
            d.pop("lateral")
        return d


#: The quick preset's training dispersions (the shipped model's): a three-way mixture of the
#: paper's Table 5, the same with the thermal-structure knob, and the latter at perturbation
#: scale 1. The knob is what lets the network meet other sites and seasons
#: (``docs/robustness.md`` s.5); the plain paper third keeps the paper's own distribution in.
TRAINING_DISPERSIONS = (
    "mix:paper"
    "|uniform:dust=0.1..3,wave=1.5..2.5,rpscale=2,thermal=-0.3..0.15,thermal_sd=0.08"
    "|uniform:dust=0.1..3,wave=1.5..2.5,rpscale=1,thermal=-0.3..0.15,thermal_sd=0.08")


def _quick() -> StudyPreset:
    train = TrainConfig(epochs=250, batch_size=32, lr0=1e-3, decay=1e-3, hidden=64, layers=2,
                        dropout=0.2, n_train=1500, n_val=300, seed=0, num_threads=1,
                        inputs="deviation", baseline="measured")
    cur = CurriculumConfig(cases=2000, seed=100, train=train, retrain_epochs=60,
                           max_iterations=5, min_iterations=2, tolerance=0.03,
                           dispersions=TRAINING_DISPERSIONS)
    return StudyPreset("quick", cur, compare_cases=2000, noisy_epochs=40,
                       density_test_cases=200)


def _paper() -> StudyPreset:
    train = TrainConfig(epochs=500, batch_size=128, lr0=1e-3, decay=1e-3, hidden=256,
                        layers=2, dropout=0.2, n_train=4000, n_val=1000, seed=0,
                        inputs="deviation", baseline="measured")
    cur = CurriculumConfig(cases=6000, seed=100, train=train, retrain_epochs=500,
                           max_iterations=15, min_iterations=2, tolerance=0.03)
    return StudyPreset("paper", cur, compare_cases=5000, noisy_epochs=500,
                       density_test_cases=1000)


#: quick scales down: data campaigns 5000 -> 2000 cases (1500 train / 300 validation / 200
#: test; the paper's 4000/1000) and comparison campaigns 5000 -> 2000 cases; network
#: 2x256 -> 2x64 (~7x cheaper per step); epochs 500 -> 250 for the first training, 60 for
#: each warm-started retraining and 40 for the noisy retraining; mini-batch 128 -> 32 (more
#: optimiser steps on the smaller split); at most 5 curriculum iterations instead of "until
#: converged" (the paper needed 13); one torch thread (two spin-wait on a busy 2-core CPU,
#: measured 8-20x slower). Physics, guidance, dispersions, noise and statistics are the paper's.
#: quick also feeds the network the "deviation" input (the measured log density less its
#: altitude trend, ``rhoguide.learning.model.INPUTS``): on the same 2000-case data and split
#: after 250 epochs it lowered the mean error at guidance start from 9.25 to 8.71 % at the
#: altitudes ahead (ideal 7.65) and from 15.0 to 12.8 % at those flown (ideal 5.5), and at the
#: end of flight from 8.2 to 7.1 %. Both presets also train the network as a correction to the
#: measured-density baseline (``rhoguide.learning.measured``; see ``rhoguide.learning.presets``
#: for what it gained).
PRESETS: dict[str, Callable[[], StudyPreset]] = {"quick": _quick, "paper": _paper}


def get_study_preset(name: str) -> StudyPreset:
    if name not in PRESETS:
        raise ConfigError(f"--preset = {name!r}: allowed {', '.join(PRESETS)}")
    return PRESETS[name]()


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
        if state["preset"] != json.loads(json.dumps(cfg, default=float)):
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

    stage("density", do_density)

    noisy_dir = out / "noisy-model"

    def do_noisy() -> None:
        from rhoguide.learning.dataset import build_dataset, open_dataset, save_dataset
        from rhoguide.learning.model import load_checkpoint
        from rhoguide.learning.train import train

        last_campaign = sorted(p for p in cur_dir.glob("iter-*/campaign") if
                               (p / "cases.nc").exists())[-1]
        path = noisy_dir / "dataset.nc"
        noisy_dir.mkdir(parents=True, exist_ok=True)
        if not path.exists():
            with xr.open_dataset(last_campaign / "cases.nc", engine="h5netcdf") as f:
                save_dataset(build_dataset(f.load(), noise=True, seed=1), path)
        init, _ = load_checkpoint(final_model)
        tc = replace(curriculum_cfg.train, epochs=preset.noisy_epochs, seed=99)
        train(open_dataset(path), tc, noisy_dir / "model",
              resume=(noisy_dir / "model" / "last.pt").exists(), progress=progress,
              init_model=init)

    stage("noisy-model", do_noisy)
    noisy_model = noisy_dir / "model" / "best.pt"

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

    stage("compare", comparison(False))
    stage("compare-noisy", comparison(True))
    if preset.lateral == "deadband":
        stage("compare-predictive", lambda: _predictive_comparison(
            out, preset, final_model, workers, backend, scheduler, progress, log))

    def do_bands() -> None:
        calibrate_bands_stage(final_model, out / "bands", preset, list(sources),
                              workers=workers, backend=backend, scheduler=scheduler,
                              progress=progress, log=log)

    stage("bands", do_bands)
    if sources:
        from rhoguide.generalize import generalize

        def do_generalize() -> None:
            generalize(list(sources), out / "generalize", model=final_model,
                       cases=preset.compare_cases, workers=workers, backend=backend,
                       progress=progress)

        stage("generalize", do_generalize)

    tables: dict[str, dict[str, dict[str, Any]]] = {}

    def do_report() -> None:
        tables.update(write_study_report(out, preset, state))

    # the report is cheap: always rewrite it so it carries every stage's wall time
    stages.pop("report", None)
    stage("report", do_report)
    return ReproduceResult(out, out / "report.md", tables, dict(stages))


#: The built-in flights the density bands are calibrated on: (name, dispersions, seed). Three
#: perturbation scales and the thermal-structure knob, so that the bands see atmospheres rougher,
#: smoother and further from the mean than the training set; seeds apart from every campaign
#: of the study.
BAND_SOURCES: tuple[tuple[str, str, int], ...] = (
    ("builtin-paper", "paper", 211),
    ("builtin-rp1", "uniform:rpscale=1", 212),
    ("builtin-rp0.5", "uniform:rpscale=0.5", 213),
    ("builtin-thermal", "uniform:thermal=-0.3..0.15,thermal_sd=0.08", 214),
)


def calibrate_bands_stage(model_path: Path, out: Path, preset: StudyPreset,
                          sources: Sequence[str] = (), workers: int | None = None,
                          backend: str = "local", scheduler: str | None = None,
                          progress: bool = True, log: Callable[[str], None] = print) -> Path:
    """Fly the model on ``BAND_SOURCES`` (and the real ``gram:`` ``sources``, trimmed on their
    own mean), fit its density bands on all of them (``rhoguide.learning.uncertainty``) and
    write ``out/model.pt`` and ``out/bands.json`` (in-sample coverage, and with two or more
    real sources their leave-one-source-out coverage)."""
    from rhoguide.campaign.dispersions import gram_profile_count, parse_dispersions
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
        plan.append((Path(spec[5:]).name.split(".")[0], spec, 2, (n, g0)))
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
    path = save_banded(out / "model.pt", fitted, meta, {"sources": [p[0] for p in plan]})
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


def _predictive_section(out: Path, preset: StudyPreset) -> tuple[Any, dict[str, Any]] | None:
    """Report section and summaries (also ``table_predictive.csv``) of the compare-predictive
    stage, None when it did not run: each estimator's deadband row on the cases flown
    predictive, then its predictive row (``evaluation.tables.paired_lateral_results``)."""
    from rhoguide.campaign.summary import summarize
    from rhoguide.evaluation import tables as tb
    from rhoguide.evaluation.report import ReportSection

    runs: dict[str, dict[str, xr.Dataset]] = {"compare": {}, "compare-predictive": {}}
    for sub, found in runs.items():
        for est in PREDICTIVE_ESTIMATORS:
            if not (out / sub / est / "cases.nc").exists():
                return None
            with xr.open_dataset(out / sub / est / "cases.nc", engine="h5netcdf") as f:
                found[est] = f.load()
    results = tb.paired_lateral_results(runs["compare"], runs["compare-predictive"])
    summaries = {k: summarize(v) for k, v in results.items()}
    tb.write_table_csv(summaries, out / "table_predictive.csv")
    n = runs["compare-predictive"][PREDICTIVE_ESTIMATORS[0]].sizes["case"]
    return ReportSection(
        "Predictive lateral channel (beyond the paper)",
        f"The first {n} noiseless comparison cases (seed {preset.compare_seed}) flown again "
        "with `--lateral predictive` (docs/guidance.md), each beside its deadband row on the "
        "same cases. The paper's tables above fly the paper's deadband.",
        table_md=tb.comparison_table(summaries) + "\n" + tb.lateral_table(results)), {
            k: v.to_dict() for k, v in summaries.items()}


def write_study_report(out: Path, preset: StudyPreset, state: dict[str, Any]
                       ) -> dict[str, dict[str, dict[str, Any]]]:
    """Tables, figures and report.md from the stored results of a reproduction."""
    from rhoguide.atmosphere import MarsAtmosphere
    from rhoguide.campaign.dispersions import DispersionSpec, draw
    from rhoguide.campaign.summary import summarize
    from rhoguide.evaluation import figures, paper
    from rhoguide.evaluation.report import ReportSection, environment_info, write_report
    from rhoguide.evaluation.tables import comparison_table, edl_table, write_table_csv
    from rhoguide.mission import Mission

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    sections: list[ReportSection] = []
    tables: dict[str, dict[str, dict[str, Any]]] = {}
    stages = state["stages"]
    sections.append(ReportSection(
        "Configuration",
        f"Preset `{preset.name}`. Wall time per stage (s): "
        + ", ".join(f"{k} {v:.1f}" for k, v in stages.items())
        + f". Machine: {platform.platform()}, {os.cpu_count()} CPU cores.\n\n"
        + "```json\n" + json.dumps(state["preset"], indent=1) + "\n```"))

    # Fig. 4: sampled truth profiles
    spec = DispersionSpec.paper()
    lat, lon = truth_site(Mission())
    tabs = []
    for i in range(100):
        p = draw(spec, preset.compare_seed, i)
        tabs.append(MarsAtmosphere(dust=p.dust, wave_offset=p.wave_offset,
                                   seed=p.atmosphere_seed, rpscale=p.rpscale, latitude=lat,
                                   longitude=lon).table())
    alt = np.arange(0.0, 130e3 + 1, 1e3)
    dens = np.stack([t.density_at(alt) for t in tabs])
    mean = np.stack([MarsAtmosphere(dust=1.55, wave_offset=2.0, rpscale=0.0, latitude=lat,
                                    longitude=lon).density(alt)])[0]
    f4 = figures.plot_density_profiles(alt, dens, fig_dir / "fig4_density_profiles.png",
                                       mean=mean)
    sections.append(ReportSection(
        "Truth atmospheres (Fig. 4)",
        "100 paper-dispersion draws of the built-in model (dust U(0.1, 3), wave offset "
        "U(1.5, 2.5), perturbation scale 2) with the paper's exponential model.",
        figures=[f4]))

    cur = json.loads((out / "curriculum" / "state.json").read_text())
    hist0 = json.loads((out / "curriculum" / "iter-00" / "model" / "history.json").read_text())
    f5 = figures.plot_loss_curves(hist0["train_loss"], hist0["val_loss"],
                                  fig_dir / "fig5_loss.png")
    dens_json = json.loads((out / "density" / "density_error.json").read_text())
    sections.append(_density_section(dens_json, [f5, out / "density" / "density_error.png"]))

    its = cur["iterations"]
    signed = {}
    for it in its:
        f = out / "curriculum" / f"iter-{it['iteration']:02d}" / "signed_range_to_go_m.npy"
        if f.exists():
            signed[it["iteration"]] = np.load(f)
    f7 = figures.plot_curriculum([i["mean_km"] for i in its], [i["std_km"] for i in its],
                                 fig_dir / "fig7_curriculum.png", signed_by_iteration=signed,
                                 iterations=[i["iteration"] for i in its])
    it_rows = ["| iteration | mean (km) | std (km) | p99 (km) | change mean | change std |",
               "|---|---|---|---|---|---|"]
    for i in its:
        it_rows.append(f"| {i['iteration']} | {i['mean_km']:.3f} | {i['std_km']:.3f} | "
                       f"{i['p99_km']:.3f} | {i.get('delta_mean', float('nan')):.1%} | "
                       f"{i.get('delta_std', float('nan')):.1%} |")
    sections.append(ReportSection(
        "Curriculum (Fig. 7)",
        f"Converged: {cur['converged']} (tolerance {preset.curriculum.tolerance:.0%} on mean "
        "and std of the terminal miss).", table_md="\n".join(it_rows), figures=[f7]))

    for noise, sub, ptab in ((False, "compare", paper.TABLE7_NOISELESS),
                             (True, "compare-noisy", paper.TABLE9_NOISY)):
        results = {}
        for est in ESTIMATORS:
            with xr.open_dataset(out / sub / est / "cases.nc", engine="h5netcdf") as f:
                results[est] = f.load()
        summaries = {k: summarize(v) for k, v in results.items()}
        tag = "noisy" if noise else "noiseless"
        tables[tag] = {k: s.to_dict() for k, s in summaries.items()}
        write_table_csv(summaries, out / f"table_{tag}.csv", paper=ptab)
        fs = figures.plot_miss_scatter(results, fig_dir / f"miss_scatter_{tag}.png")
        fh = figures.plot_range_histogram(results, fig_dir / f"range_histogram_{tag}.png")
        sections.append(ReportSection(
            f"Comparison, {tag} measurements ({'Table 9, Figs. 10-11' if noise else 'Table 7, Figs. 8-9'})",  # noqa: E501
            f"{preset.compare_cases} cases per estimator on the same draws (seed "
            f"{preset.compare_seed}). Statistics of the terminal range-to-go magnitude.",
            table_md=comparison_table(summaries, ptab) + "\n" + edl_table(summaries),
            figures=[fs, fh]))
    predictive = _predictive_section(out, preset)
    if predictive is not None:
        sections.append(predictive[0])
        tables["predictive"] = predictive[1]
    gen = out / "generalize" / "generalize.json"
    if gen.exists():
        from rhoguide.generalize import load_generalize, markdown_table

        sections.append(ReportSection(
            "Generalisation to real MarsGRAM atmospheres",
            "The final model, the fading-memory filter and the oracle on the same cases of "
            "each real source (none used in training), entry angle trimmed on each source's "
            "mean profile.", table_md=markdown_table(load_generalize(gen))))
    bands = out / "bands" / "bands.json"
    if bands.exists():
        from rhoguide.learning.uncertainty import coverage_table

        b = json.loads(bands.read_text())
        text = ("Share of truths inside the final model's calibrated 68 % and 95 % density "
                "bands, per target-altitude band, at every 5th step from guidance start; "
                "fitted on all the sources below (in sample).")
        md = coverage_table(b["in_sample"])
        if "leave_one_source_out" in b:
            text += (" The second table holds each real source out of the fit in turn "
                     "(leave-one-source-out).")
            md += "\n\n" + coverage_table(b["leave_one_source_out"])
        sections.append(ReportSection("Density bands", text, table_md=md))
    env = environment_info()
    write_report(out, f"rhoguide reproduction ({preset.name} preset)", sections,
                 environment=env)
    write_json_atomic(out / "tables.json", tables)
    return tables


def _density_section(d: dict, figures: list[Path]) -> Any:
    """Figs. 5-6: the network's density error beside the irreducible error of the ideal
    predictor fed the same 1 Hz samples (and, for reference, the continuous-profile one)."""
    from rhoguide.evaluation.report import ReportSection

    nan = [float("nan")] * len(d["altitude_km"])
    irr = d.get("irreducible_at_guidance_start_pct") or nan
    cont = d.get("irreducible_continuous_at_guidance_start_pct") or nan
    irr_end = d.get("irreducible_at_end_pct") or nan
    bay = d.get("bayes_at_guidance_start_pct") or nan
    rows = ["| altitude (km) | LSTM at guidance start (%) | ideal, 1 Hz samples (%) | ratio | "
            "Bayes, dust and wave unknown (%) | ratio | ideal, continuous profile (%) | "
            "LSTM at end (%) | ideal at end (%) |",
            "|---|---|---|---|---|---|---|---|---|"]
    for h, a, b, g, c, e, f in zip(d["altitude_km"], d["at_guidance_start_pct"], irr, bay,
                                   cont, d["at_end_pct"], irr_end, strict=True):
        rows.append(f"| {h:.0f} | {a:.2f} | {b:.2f} | {a / b:.2f} | {g:.2f} | {a / g:.2f} | "
                    f"{c:.2f} | {e:.2f} | {f:.2f} |")
    text = (
        "Mean percent error of the density predicted from the measurements so far, on held-out "
        "exponential-model cases, beside the irreducible error of the ideal causal predictor "
        "that knows each case's mean profile and the truth at every altitude measured so far "
        "(1 Hz samples; between two samples the truth's Gauss-Markov perturbation keeps a "
        "bridge error). The Bayes column is the best estimate from the same samples without "
        "knowing the case's dust and wave offset (exact posterior under the dispersions' "
        "uniform prior, ``rhoguide.atmosphere.posterior``): what any onboard estimator can "
        "reach. The continuous-profile column assumes the whole profile above the vehicle "
        "known, which no 1 Hz estimator can reach.")
    if "reconstruction_at_guidance_start_pct" in d:
        text += (
            f" At guidance start (median altitude {d['median_guidance_start_altitude_km']:.1f} km)"
            f": altitudes already flown {d['reconstruction_at_guidance_start_pct']:.2f} % "
            f"(ideal {d.get('irreducible_reconstruction_at_guidance_start_pct', float('nan')):.2f}"
            f" %), altitudes ahead {d['prediction_at_guidance_start_pct']:.2f} % (ideal "
            f"{d.get('irreducible_prediction_at_guidance_start_pct', float('nan')):.2f} %); "
            "largest ratio to the ideal "
            f"{d.get('max_ratio_to_irreducible_at_guidance_start') or float('nan'):.2f}, to "
            "the Bayes estimate "
            f"{d.get('max_ratio_to_bayes_at_guidance_start') or float('nan'):.2f}.")
    return ReportSection("Density accuracy of the first network (Figs. 5-6)", text,
                         table_md="\n".join(rows), figures=figures)
