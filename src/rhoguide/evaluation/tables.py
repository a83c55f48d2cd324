"""Markdown and CSV tables in the format of the paper's Tables 7 and 9."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from os import PathLike
from pathlib import Path

import numpy as np
import xarray as xr

from rhoguide.campaign.summary import Summary, landed_mask, summarize
from rhoguide.evaluation.paper import PaperStats, method_label

#: A paper row: a :class:`PaperStats` or ``(mean, sigma, p01, p99)`` in km.
PaperRow = PaperStats | Sequence[float]

_FIELDS = ("mean_km", "std_km", "p01_km", "p99_km")
_LANDED_FIELDS = ("mean_landed_km", "std_landed_km", "p01_landed_km", "p99_landed_km",
                  "within_2km_landed")


def _paper_values(row: PaperRow) -> tuple[float, float, float, float]:
    if isinstance(row, PaperStats):
        return (row.mean_km, row.std_km, row.p01_km, row.p99_km)
    vals = [float(v) for v in row]
    if len(vals) != 4:
        raise ValueError(f"a paper row needs (mean, sigma, p01, p99) in km, got {row!r}")
    return (vals[0], vals[1], vals[2], vals[3])


def _km(x: float) -> str:
    if math.isinf(x):
        return "inf"
    return "n/a" if not math.isfinite(x) else f"{x:.2f}"


def _km3(x: float) -> str:
    if math.isinf(x):
        return "inf"
    return "n/a" if not math.isfinite(x) else f"{x:.3f}"


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100.0 * x:.1f} %"


def comparison_table(
    summaries: Mapping[str, Summary], paper: Mapping[str, PaperRow] | None = None
) -> str:
    """Markdown table of range-to-go magnitude statistics, one row per estimator.

    Columns: Method, Mean, sigma, 1st pct, 99th pct (km) over all cases (a case that did not
    land counts with its miss where it stopped), within 2 km (% of all cases; a case that did
    not land is never within), landed/cases; with ``paper``, the paper's mean, sigma, 1st
    and 99th percentiles beside ours (blank where the paper has no such method).
    """
    header = [
        "Method",
        "Mean (km)",
        "σ (km)",
        "1st pct (km)",
        "99th pct (km)",
        "within 2 km",
        "landed / cases",
    ]
    if paper is not None:
        header += ["paper Mean (km)", "paper σ (km)", "paper 1st pct (km)", "paper 99th pct (km)"]
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join([":---"] + [" ---: "] * (len(header) - 1)) + "|",
    ]
    for name, s in summaries.items():
        cells = [
            row_label(name),
            _km(s.mean_km),
            _km(s.std_km),
            _km(s.p01_km),
            _km(s.p99_km),
            _pct(s.within_2km),
            f"{s.completed} / {s.cases}",
        ]
        if paper is not None:
            row = paper.get(name)
            cells += [_km(v) for v in _paper_values(row)] if row is not None else [""] * 4
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: Columns of :func:`edl_table`: Summary.edl key -> header.
_EDL_COLUMNS = {
    "peak_heat_rate_w_cm2": "peak heat rate (W/cm²)",
    "heat_load_j_cm2": "heat load (J/cm²)",
    "peak_dynamic_pressure_pa": "peak dynamic pressure (kPa)",
    "peak_load_g": "peak load (g)",
    "final_mach": "final Mach",
}
_EDL_SCALE = {"peak_dynamic_pressure_pa": 1e-3}


def edl_table(summaries: Mapping[str, Summary]) -> str:
    """Markdown table of the EDL quantities, one row per estimator: mean and max over all
    cases of the peak heat rate, heat load, peak dynamic pressure and peak load, and the
    final Mach number's range, plus the deploy-box count when one was checked. Empty string
    when no summary holds EDL statistics (campaigns stored before they existed)."""
    if not any(s.edl for s in summaries.values()):
        return ""
    boxes = any(s.deploy_box is not None for s in summaries.values())
    header = ["Method", *(f"{h}, mean / max" if k != "final_mach" else f"{h}, min .. max"
                          for k, h in _EDL_COLUMNS.items())]
    if boxes:
        header.append("in deploy box")
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join([":---"] + [" ---: "] * (len(header) - 1)) + "|"]

    def fmt(x: float | None) -> str:
        return "n/a" if x is None or not math.isfinite(x) else f"{x:.2f}"

    for name, s in summaries.items():
        cells = [row_label(name)]
        for key in _EDL_COLUMNS:
            st = s.edl.get(key)
            if st is None:
                cells.append("")
                continue
            f = _EDL_SCALE.get(key, 1.0)
            if key == "final_mach":
                cells.append(f"{fmt(st['min'])} .. {fmt(st['max'])}")
            else:
                cells.append(f"{fmt(st['mean'] * f)} / {fmt(st['max'] * f)}")
        if boxes:
            box = s.deploy_box
            cells.append(f"{box['inside']} / {s.cases}" if box is not None else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_table_csv(
    summaries: Mapping[str, Summary],
    path: str | PathLike[str],
    paper: Mapping[str, PaperRow] | None = None,
) -> Path:
    """CSV of the same table with full-precision numbers (km; within_2km as a fraction).

    Columns: estimator, method, mean_km, std_km, p01_km, p99_km, within_2km (all cases, see
    :class:`Summary`), cases, completed (landed), status_counts (JSON), the landed-only
    mean_landed_km .. p99_landed_km and within_2km_landed, and with ``paper`` paper_mean_km ..
    paper_p99_km. NaN is written as an empty cell, infinity as ``inf``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = ["estimator", "method", *_FIELDS, "within_2km", "cases", "completed", "status_counts",
            *_LANDED_FIELDS]
    if paper is not None:
        cols += [f"paper_{f}" for f in _FIELDS]

    def num(x: float) -> str:
        return "" if math.isnan(x) else repr(float(x))

    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(cols)
        for name, s in summaries.items():
            row = [
                name,
                row_label(name),
                num(s.mean_km),
                num(s.std_km),
                num(s.p01_km),
                num(s.p99_km),
                num(s.within_2km),
                str(s.cases),
                str(s.completed),
                json.dumps(s.status_counts, sort_keys=True),
                *[num(getattr(s, f)) for f in _LANDED_FIELDS],
            ]
            if paper is not None:
                prow = paper.get(name)
                row += [num(v) for v in _paper_values(prow)] if prow is not None else [""] * 4
            writer.writerow(row)
    return path


#: Suffix of a row key flown with the predictive lateral channel (``lateral_key``): such a
#: row is beyond the paper, so it never matches a paper row.
PREDICTIVE_SUFFIX = ", predictive"


def lateral_mode(ds: xr.Dataset) -> str:
    """The guidance lateral channel a campaign flew, from its stored config (the ``config``
    attribute of ``cases.nc``): ``"deadband"`` (also for campaigns stored before the
    predictive channel existed) or ``"predictive"``."""
    raw = ds.attrs.get("config")
    if not raw:
        return "deadband"
    try:
        cfg = json.loads(raw)
    except (TypeError, ValueError):
        return "deadband"
    guidance = cfg.get("guidance") if isinstance(cfg, dict) else None
    mode = guidance.get("lateral") if isinstance(guidance, dict) else None
    return str(mode) if mode else "deadband"


def lateral_key(name: str, mode: str) -> str:
    """Row key of an estimator flown with lateral channel ``mode``: the estimator's name for
    the paper's deadband (so the paper's row matches), ``"NAME, predictive"`` otherwise."""
    return name if mode == "deadband" else f"{name}, {mode}"


def row_label(key: str) -> str:
    """Table label of a row key: the paper's method name, with the lateral channel appended
    for a predictive row (``"LSTM, predictive lateral"``)."""
    for mode in ("predictive",):
        suffix = f", {mode}"
        if key.endswith(suffix):
            return f"{method_label(key[: -len(suffix)])}, {mode} lateral"
    return method_label(key)


def group_by_estimator(keys: Sequence[str]) -> list[str]:
    """``keys`` reordered so that each predictive row follows the deadband row of its
    estimator (first appearance order otherwise kept)."""
    def base(k: str) -> str:
        return k[: -len(PREDICTIVE_SUFFIX)] if k.endswith(PREDICTIVE_SUFFIX) else k

    order: list[str] = []
    for k in keys:
        if base(k) not in order:
            order.append(base(k))
    return sorted(keys, key=lambda k: (order.index(base(k)), k.endswith(PREDICTIVE_SUFFIX)))


def lateral_table(results: Mapping[str, xr.Dataset]) -> str:
    """Markdown table that splits the miss into its downrange and crossrange parts, one row
    per campaign: mean and 99th percentile of the miss over all cases (as
    :func:`comparison_table`, to the metre), landed/cases, the mean signed and mean
    absolute downrange (``range_to_go_m``, + undershoot) and crossrange (``crossrange_m``,
    + right of the target's line) over landed cases, mean bank reversals, and mean / max
    peak load (g): what the lateral channel changes (docs/guidance.md)."""
    header = ["Method", "lateral", "Mean (km)", "99th pct (km)", "landed / cases",
              "downrange bias / abs (km)", "crossrange bias / abs (km)", "reversals",
              "peak load mean / max (g)"]
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join([":---", ":---"] + [" ---: "] * (len(header) - 2)) + "|"]

    def pair(ds: xr.Dataset, var: str, mask: np.ndarray, scale: float = 1e-3) -> str:
        if var not in ds or not mask.any():
            return "n/a"
        v = np.asarray(ds[var].values, dtype=float)[mask] * scale
        v = v[np.isfinite(v)]
        if v.size == 0:
            return "n/a"
        return f"{np.mean(v):+.3f} / {np.mean(np.abs(v)):.3f}"

    for key, ds in results.items():
        s = summarize(ds)
        mask = landed_mask(ds)
        rev = (f"{float(np.mean(ds['reversals'].values)):.2f}" if "reversals" in ds
               else "n/a")
        if "peak_load_g" in ds:
            load = np.asarray(ds["peak_load_g"].values, dtype=float)
            load = load[np.isfinite(load)]
            load_cell = f"{load.mean():.2f} / {load.max():.2f}" if load.size else "n/a"
        else:
            load_cell = "n/a"
        base = key[: -len(PREDICTIVE_SUFFIX)] if key.endswith(PREDICTIVE_SUFFIX) else key
        cells = [method_label(base), lateral_mode(ds), _km3(s.mean_km), _km3(s.p99_km),
                 f"{s.completed} / {s.cases}", pair(ds, "range_to_go_m", mask),
                 pair(ds, "crossrange_m", mask), rev, load_cell]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def paired_lateral_results(deadband: Mapping[str, xr.Dataset],
                           predictive: Mapping[str, xr.Dataset]) -> dict[str, xr.Dataset]:
    """Rows for a lateral-channel comparison on the same cases: for each estimator of
    ``predictive`` (name -> campaign flown predictive), its ``deadband`` campaign restricted
    to the case indices flown predictive (key: the name), then the predictive one (key
    ``"NAME, predictive"``). An estimator without a deadband campaign is left out."""
    rows: dict[str, xr.Dataset] = {}
    for name, p in predictive.items():
        d = deadband.get(name)
        if d is None:
            continue
        keep = np.isin(np.asarray(d["case_index"].values), np.asarray(p["case_index"].values))
        rows[name] = d.isel(case=np.flatnonzero(keep))
        rows[lateral_key(name, "predictive")] = p
    return rows
