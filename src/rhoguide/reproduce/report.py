"""The report of ``rhoguide reproduce``: tables (Markdown + CSV), figures and sections from the
stages' stored results."""

from __future__ import annotations

import json
import math
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide._io import write_json_atomic
from rhoguide.campaign.truth import truth_site
from rhoguide.reproduce.presets import ESTIMATORS, PREDICTIVE_ESTIMATORS, StudyPreset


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
                "the spread head fitted on all the sources below (in sample), the band "
                "multipliers from each source's errors under a head fitted on the others "
                "(cross-source).")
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
    def num(v: float) -> str:  # a missing reference is a dash, not "nan"
        return f"{v:.2f}" if math.isfinite(v) else "-"

    for h, a, b, g, c, e, f in zip(d["altitude_km"], d["at_guidance_start_pct"], irr, bay,
                                   cont, d["at_end_pct"], irr_end, strict=True):
        rows.append(f"| {h:.0f} | {num(a)} | {num(b)} | {num(a / b)} | {num(g)} | "
                    f"{num(a / g)} | {num(c)} | {num(e)} | {num(f)} |")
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
    if not any(math.isfinite(v) for v in bay):
        text += (" No Bayes estimate here (a dash): it exists for the built-in model's "
                 "uniform dust and wave dispersions only, and these cases were drawn from "
                 "another distribution (a mixture, or the thermal knob, whose unknown mean "
                 "profile is also why the ideal, which knows it, is further ahead).")
    if "reconstruction_at_guidance_start_pct" in d:
        text += (
            f" At guidance start (median altitude {d['median_guidance_start_altitude_km']:.1f} km)"
            f": altitudes already flown {d['reconstruction_at_guidance_start_pct']:.2f} % "
            f"(ideal {d.get('irreducible_reconstruction_at_guidance_start_pct', float('nan')):.2f}"
            f" %), altitudes ahead {d['prediction_at_guidance_start_pct']:.2f} % (ideal "
            f"{d.get('irreducible_prediction_at_guidance_start_pct', float('nan')):.2f} %); "
            "largest ratio to the ideal "
            f"{num(d.get('max_ratio_to_irreducible_at_guidance_start') or float('nan'))}, to "
            "the Bayes estimate "
            f"{num(d.get('max_ratio_to_bayes_at_guidance_start') or float('nan'))}.")
    return ReportSection("Density accuracy of the first network (Figs. 5-6)", text,
                         table_md="\n".join(rows), figures=figures)
