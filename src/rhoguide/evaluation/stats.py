"""Terminal-accuracy statistics of one stored Monte Carlo campaign.

Reads the per-case campaign Dataset (dim ``case``; see docs/architecture.md, "campaign
results"). Everything here is SI (metres) except the fields of :class:`Summary`, which are
what the paper reports (km, fractions).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide.constants import KM

#: Status code of a case that reached the target energy normally (``simulation.Status``).
LANDED_CODE: int = 0
LANDED_NAME: str = "landed"
#: Radius of the paper's accuracy circle [m] (paper, Results: "2-km radius circle").
WITHIN_RADIUS_M: float = 2_000.0
#: The curriculum's stopping tolerance on the relative change of mean and std (paper, s.IV.D).
CURRICULUM_TOLERANCE: float = 0.03
_CF_NUMERIC_ATTRS = frozenset({"valid_min", "valid_max", "valid_range", "missing_value"})


@dataclass(frozen=True)
class Summary:
    """Statistics of the terminal range-to-go magnitude ``|s_f|`` (``miss_m``).

    ``mean_km``, ``std_km``, ``p01_km``, ``p99_km`` and ``within_2km`` are computed over the
    *completed* (status "landed") cases only; ``cases`` counts every case in the campaign and
    ``status_counts`` maps every status name to its count over all cases. ``std_km`` is the
    sample standard deviation (ddof = 1); percentiles use numpy's default (linear) method;
    ``within_2km`` is the fraction (0..1) of completed cases with ``miss_m <= 2000 m``.
    With no completed case the statistics are NaN.
    """

    mean_km: float
    std_km: float
    p01_km: float
    p99_km: float
    within_2km: float
    cases: int
    completed: int
    status_counts: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; NaN statistics become ``None`` (strict JSON has no NaN)."""

        def num(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)

        return {
            "mean_km": num(self.mean_km),
            "std_km": num(self.std_km),
            "p01_km": num(self.p01_km),
            "p99_km": num(self.p99_km),
            "within_2km": num(self.within_2km),
            "cases": int(self.cases),
            "completed": int(self.completed),
            "status_counts": {str(k): int(v) for k, v in self.status_counts.items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Summary:
        """Inverse of :meth:`to_dict` (``None`` back to NaN)."""

        def num(x: Any) -> float:
            return math.nan if x is None else float(x)

        counts = {str(k): int(v) for k, v in dict(d.get("status_counts", {})).items()}
        return cls(
            mean_km=num(d["mean_km"]),
            std_km=num(d["std_km"]),
            p01_km=num(d["p01_km"]),
            p99_km=num(d["p99_km"]),
            within_2km=num(d["within_2km"]),
            cases=int(d["cases"]),
            completed=int(d.get("completed", counts.get(LANDED_NAME, 0))),
            status_counts=counts,
        )


def status_names(status: xr.DataArray) -> dict[int, str]:
    """Code -> name map of a ``status`` variable, read from its attributes.

    Accepted forms: keys that are integer strings (``{"0": "landed", "1": "crashed"}``),
    CF flags (``flag_values`` + space-separated ``flag_meanings``), or name -> integer code
    (``{"landed": 0}``). Code 0 is "landed" when the attributes do not say otherwise.
    """
    attrs = dict(status.attrs)
    names: dict[int, str] = {}
    if "flag_values" in attrs and "flag_meanings" in attrs:
        values = np.atleast_1d(np.asarray(attrs["flag_values"])).astype(int).tolist()
        meanings = str(attrs["flag_meanings"]).split()
        names.update({int(v): m for v, m in zip(values, meanings, strict=False)})
    for key, value in attrs.items():
        k = str(key).strip()
        if k.lstrip("-").isdigit():
            names[int(k)] = str(value)
    if not names:  # name -> code form; CF/netCDF bookkeeping attributes are not names
        for key, value in attrs.items():
            k = str(key).strip()
            if k.startswith("_") or k in _CF_NUMERIC_ATTRS:
                continue
            if isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_):
                names.setdefault(int(value), k)
    names.setdefault(LANDED_CODE, LANDED_NAME)
    return dict(sorted(names.items()))


def _landed_code(names: Mapping[int, str]) -> int:
    for code, name in names.items():
        if name == LANDED_NAME:
            return code
    return LANDED_CODE


def landed_mask(ds: xr.Dataset) -> np.ndarray:
    """Boolean mask (case,) of the cases whose status is the "landed" code."""
    status = ds["status"]
    code = _landed_code(status_names(status))
    return np.asarray(status.values).astype(int) == code


def status_counts(ds: xr.Dataset) -> dict[str, int]:
    """Count of cases per status name over all cases (every named code, zeros included).

    A code without a name in the attributes is reported as ``"status_<code>"``.
    """
    status = ds["status"]
    names = status_names(status)
    codes = np.asarray(status.values).astype(int)
    counts = {name: 0 for name in names.values()}
    for code, n in zip(*np.unique(codes, return_counts=True), strict=True):
        name = names.get(int(code), f"status_{int(code)}")
        counts[name] = counts.get(name, 0) + int(n)
    return counts


def landed_values(ds: xr.Dataset, variable: str) -> np.ndarray:
    """Values of ``variable`` over landed cases, as float64 (SI, as stored)."""
    return np.asarray(ds[variable].values, dtype=float)[landed_mask(ds)]


def summarize(ds: xr.Dataset) -> Summary:
    """Summary of the terminal range-to-go magnitude ``miss_m`` over landed cases."""
    counts = status_counts(ds)
    mask = landed_mask(ds)
    miss = np.asarray(ds["miss_m"].values, dtype=float)[mask]
    n = int(miss.size)
    if n == 0:
        nan = math.nan
        return Summary(nan, nan, nan, nan, nan, int(mask.size), 0, counts)
    km = miss / KM
    p01, p99 = np.percentile(km, [1.0, 99.0])
    std = float(np.std(km, ddof=1)) if n > 1 else math.nan
    return Summary(
        mean_km=float(np.mean(km)),
        std_km=std,
        p01_km=float(p01),
        p99_km=float(p99),
        within_2km=float(np.count_nonzero(miss <= WITHIN_RADIUS_M) / n),
        cases=int(mask.size),
        completed=n,
        status_counts=counts,
    )


def summarize_all(results: Mapping[str, xr.Dataset]) -> dict[str, Summary]:
    """:func:`summarize` for each estimator's Dataset, order kept."""
    return {name: summarize(ds) for name, ds in results.items()}


def relative_change(prev: float, cur: float) -> float:
    """``|cur - prev| / |prev|``: the curriculum's Delta-mu and Delta-sigma (paper, Alg. 1).

    0 when both are 0, ``inf`` when only ``prev`` is 0, NaN when either is NaN.
    """
    prev, cur = float(prev), float(cur)
    if math.isnan(prev) or math.isnan(cur):
        return math.nan
    if prev == 0.0:
        return 0.0 if cur == 0.0 else math.inf
    return abs(cur - prev) / abs(prev)


def curriculum_converged(
    prev: Summary, cur: Summary, tolerance: float = CURRICULUM_TOLERANCE
) -> bool:
    """The paper's stopping rule: relative change of mean and of std both <= ``tolerance``."""
    d_mu = relative_change(prev.mean_km, cur.mean_km)
    d_sigma = relative_change(prev.std_km, cur.std_km)
    return bool(d_mu <= tolerance and d_sigma <= tolerance)


def load_results(paths: str | PathLike[str] | Sequence[str | PathLike[str]]) -> xr.Dataset:
    """Load one stored per-case result file, or several shards concatenated along ``case``.

    Shards are ordered by ``case_index`` when present. Data are loaded into memory.
    """
    if isinstance(paths, str | PathLike):
        paths = [paths]
    parts = [xr.load_dataset(Path(p)) for p in paths]
    if not parts:
        raise ValueError("load_results needs at least one path")
    ds = parts[0] if len(parts) == 1 else xr.concat(parts, dim="case", combine_attrs="override")
    if "case_index" in ds and len(parts) > 1:
        ds = ds.isel(case=np.argsort(np.asarray(ds["case_index"].values), kind="stable"))
    return ds
