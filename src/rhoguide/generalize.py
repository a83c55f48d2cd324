"""The generalisation protocol: a density estimator on real atmospheres that it never saw.

For each real MarsGRAM source (``gram:PATH``: a LAT file, a CPEG directory or tarball, and
``gram:PATH,rpscale=K`` for its profiles at another perturbation scale) the model under test,
the fading-memory filter and the oracle fly the same cases (profile i is case i, ``--gamma0
auto`` trimmed on the source's own mean profile), and the report gives per source:
mean, p99 and max miss, the share within 2 km, the number of cases where the model is worse
than the filter by more than 1 km (paired by case), and, for a guarded model, the share of
cases whose guard switched to the filter and the share of checked steps flown on it.

A source may also be any other dispersion spec (``uniform:...``, ``mix:...``): a stress set of
the built-in model outside the training distribution, for example
``uniform:thermal=-0.45..-0.35``; it needs ``cases``, and is trimmed on its own nominal truth.

Leave-one-source-out is the standard evaluation: a model is scored only on the sources that its
training did not use. The shipped model was trained on the built-in atmosphere only, so every
real source is held out for it; a model trained on a mixture must be scored with its own
training sources left out (``sources``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rhoguide._io import write_json_atomic, write_text_atomic
from rhoguide.campaign.config import CampaignConfig
from rhoguide.campaign.dispersions import (
    NAMED_SPECS,
    gram_profile_count,
    parse_dispersions,
    source_tag,
)
from rhoguide.campaign.runner import run_campaign
from rhoguide.campaign.truth import nominal_truth
from rhoguide.errors import ConfigError

#: What flies beside the model under test.
REFERENCES: tuple[str, ...] = ("fading-memory", "oracle")
#: A case counts against the model when it misses by this much more than the filter [m].
WORSE_MARGIN_M = 1000.0


@dataclass(frozen=True)
class SourceReport:
    """Per-estimator statistics on one source (km; shares in [0, 1])."""

    source: str
    cases: int
    rows: dict[str, dict[str, float]]

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "cases": self.cases, "estimators": self.rows}


def _stats(miss_m: np.ndarray, landed: np.ndarray) -> dict[str, float]:
    km = miss_m / 1e3
    return {
        "mean_km": float(np.mean(km)),
        "p99_km": float(np.quantile(km, 0.99)),
        "max_km": float(np.max(km)),
        "within_2km": float(np.mean((km <= 2.0) & landed)),
    }


def source_name(source: str) -> str:
    """A short, file-system-safe tag of a ``gram:PATH[,rpscale=K]`` source (``LAT00N``,
    ``LAT00N_rp2``): :func:`rhoguide.campaign.dispersions.source_tag`."""
    return source_tag(source)


def generalize(
    sources: Sequence[str],
    out: str | Path,
    model: str | Path | None = None,
    estimator: str = "lstm",
    cases: int | None = None,
    seed: int = 2,
    workers: int | None = 1,
    backend: str = "local",
    progress: bool = False,
    resume: bool = True,
    estimator_options: dict[str, Any] | None = None,
    lateral: str = "deadband",
) -> dict[str, Any]:
    """Fly ``estimator`` (``model`` for the lstm), the fading-memory filter and the oracle on
    each source and write ``OUT/generalize.json`` and ``OUT/generalize.md``.

    Args:
        sources: ``gram:PATH[,rpscale=K]`` specs of real atmospheres the model did not train
            on (a bare path is read as ``gram:PATH``), or built-in dispersion specs.
        out: directory; each source's campaigns go to ``OUT/<source>/<estimator>``.
        cases: cases per source (default: every profile of a gram source; required for a
            built-in one).
        seed: campaign seed (the noise stream; profiles are taken in order).
        resume: reuse finished campaigns in ``out`` (they are checked against the config).
        lateral: the guidance lateral channel of every flight (``GuidanceConfig.lateral``):
            "deadband" (the paper's) or "predictive".
    """
    if not sources:
        raise ConfigError("--sources: give at least one gram:PATH source")
    from rhoguide.guidance.fnpeg import LATERAL_MODES

    if lateral not in LATERAL_MODES:
        raise ConfigError(f"lateral = {lateral!r}: allowed {', '.join(LATERAL_MODES)}")
    out = Path(out)
    options = dict(estimator_options or {})
    if model is not None:
        if estimator != "lstm":
            raise ConfigError("--model is for --estimator lstm only")
        options["path"] = str(model)
    reports = []
    for src in sources:
        # a bare path is a gram source; a spec name or kind:... is parsed as it is
        spec = parse_dispersions(src if ":" in src or src in NAMED_SPECS else f"gram:{src}")
        if spec.kind == "gram":
            available = gram_profile_count(spec)
            n = available if cases is None else min(int(cases), available)
        elif cases is None:
            raise ConfigError(f"--sources {src}: a built-in source has no fixed number of "
                              "profiles; give --cases")
        else:
            n = int(cases)
        from rhoguide.trim import trim_gamma0

        gamma0 = float(trim_gamma0(nominal_truth(spec.name)).gamma0)
        tag = source_name(spec.name)
        miss: dict[str, np.ndarray] = {}
        rows: dict[str, dict[str, float]] = {}
        for est in (estimator, *REFERENCES):
            cfg = CampaignConfig(estimator=est, cases=n, dispersions=spec.name, seed=seed,
                                 gamma0=gamma0, guidance={"lateral": lateral},
                                 estimator_options=options if est == estimator else {})
            camp_dir = out / tag / est
            res = run_campaign(cfg, camp_dir, workers=workers, backend=backend,  # type: ignore[arg-type]
                               progress=progress,
                               resume=resume and (camp_dir / "config.json").exists())
            ds = res.dataset
            landed = np.asarray(ds["status"].values) == 0
            miss[est] = np.asarray(ds["miss_m"].values, dtype=float)
            rows[est] = _stats(miss[est], landed)
            if "estimator_guard_trips" in ds:
                rows[est]["guard_case_share"] = float(np.mean(ds["estimator_guard_trips"] > 0))
                checked = float(ds["estimator_guard_checked_steps"].sum())
                rows[est]["guard_step_share"] = (
                    float(ds["estimator_guard_fallback_steps"].sum()) / checked if checked
                    else 0.0)
        worse = miss[estimator] - miss["fading-memory"] > WORSE_MARGIN_M
        rows[estimator]["worse_than_filter_by_1km"] = int(np.sum(worse))
        filt_ok = miss["fading-memory"] <= 2e3
        rows[estimator]["lost_where_filter_lands"] = int(
            np.sum(filt_ok & (miss[estimator] > 2e3)))
        rows[estimator]["mean_ratio_to_filter"] = (rows[estimator]["mean_km"]
                                                   / rows["fading-memory"]["mean_km"])
        reports.append(SourceReport(tag, n, rows))
    result = {"estimator": estimator, "model": None if model is None else str(model),
              "seed": seed, "lateral": lateral, "sources": [r.to_dict() for r in reports]}
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "generalize.json", result)
    write_text_atomic(out / "generalize.md", markdown_table(result))
    return result


def markdown_table(result: dict[str, Any]) -> str:
    """The per-source table of a :func:`generalize` result."""
    est = result["estimator"]
    lines = [] if result.get("lateral", "deadband") == "deadband" else [
        f"Lateral channel: {result['lateral']}.", ""]
    lines += [
        f"| source | cases | {est} mean / p99 / max km | within 2 km | filter mean / p99 km "
        "| oracle mean km | worse than filter by >1 km | guard cases / steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in result["sources"]:
        r = s["estimators"]
        m, f, o = r[est], r["fading-memory"], r["oracle"]
        guard = (f"{m['guard_case_share']:.0%} / {m['guard_step_share']:.1%}"
                 if "guard_case_share" in m else "-")
        lines.append(
            f"| {s['source']} | {s['cases']} | {m['mean_km']:.3f} / {m['p99_km']:.2f} / "
            f"{m['max_km']:.2f} | {m['within_2km']:.1%} | {f['mean_km']:.3f} / "
            f"{f['p99_km']:.2f} | {o['mean_km']:.3f} | {m['worse_than_filter_by_1km']} | "
            f"{guard} |")
    return "\n".join(lines) + "\n"


def load_generalize(path: str | Path) -> dict[str, Any]:
    """Read ``generalize.json`` (a directory or the file)."""
    p = Path(path)
    return json.loads((p / "generalize.json" if p.is_dir() else p).read_text())


__all__ = ["REFERENCES", "SourceReport", "generalize", "load_generalize", "markdown_table",
           "source_name"]
