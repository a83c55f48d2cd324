"""Terminal-accuracy statistics of one stored Monte Carlo campaign: the campaign's own
summary (``summary.json``), which evaluation, the API and the CLI read.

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
from rhoguide.simulation import Status

#: Status code and name of a case that reached the target energy normally.
LANDED_CODE: int = int(Status.LANDED)
LANDED_NAME: str = Status.names()[LANDED_CODE]
#: Radius of the paper's accuracy circle [m] (paper, Results: "2-km radius circle").
WITHIN_RADIUS_M: float = 2_000.0
#: The curriculum's stopping tolerance on the relative change of mean and std (paper, s.IV.D).
CURRICULUM_TOLERANCE: float = 0.03
_CF_NUMERIC_ATTRS = frozenset({"valid_min", "valid_max", "valid_range", "missing_value"})


@dataclass(frozen=True)
class Summary:
    """Statistics of the terminal miss distance ``|s_f|`` (``miss_m``) of a campaign.

    Every case counts. ``mean_km``, ``std_km``, ``p01_km``, ``p99_km`` are over *all*
    ``cases``, each case at the point where it ended: a case that did not land (crashed,
    skipped out, timed out, guidance or numerical failure) counts with its miss where it was
    stopped, and one without a finite miss counts as infinitely far (so the mean becomes
    ``inf``). ``within_2km`` is the fraction of *all* cases that landed with
    ``miss_m <= 2000 m``: a case that did not land is never within 2 km.
    ``completed`` (also ``landed``) is the number of landed cases, reported beside ``cases``.

    The same statistics over the landed cases only are separate, explicitly named fields:
    ``mean_landed_km``, ``std_landed_km``, ``p01_landed_km``, ``p99_landed_km`` and
    ``within_2km_landed`` (fraction of landed cases within 2 km); NaN with no landed case.
    ``status_counts`` maps every status name to its count over all cases. ``std`` is the
    sample standard deviation (ddof = 1); percentiles use numpy's default (linear) method.

    ``edl`` holds the entry quantities of every case with a finite value (:data:`EDL_FIELDS`:
    peak heat rate [W/cm^2], heat load [J/cm^2], peak dynamic pressure [Pa], final Mach
    number, peak load [g]), each as ``{mean, std, p01, p99, min, max}``; ``to_dict`` writes
    each under its own key. ``deploy_box``: the end-condition check when one was asked for
    (:class:`DeployBox`): the box, the cases that ended landed inside it, their fraction of
    all cases.
    """

    mean_km: float
    std_km: float
    p01_km: float
    p99_km: float
    within_2km: float
    cases: int
    completed: int
    status_counts: dict[str, int] = field(default_factory=dict)
    mean_landed_km: float = math.nan
    std_landed_km: float = math.nan
    p01_landed_km: float = math.nan
    p99_landed_km: float = math.nan
    within_2km_landed: float = math.nan
    edl: dict[str, dict[str, float]] = field(default_factory=dict)
    deploy_box: dict[str, Any] | None = None

    @property
    def landed(self) -> int:
        """Number of landed cases (same as ``completed``)."""
        return self.completed

    @property
    def landed_fraction(self) -> float:
        return self.completed / self.cases if self.cases else math.nan

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; NaN statistics become ``None`` and infinite ones the string
        ``"inf"`` (strict JSON has neither; ``float("inf")`` reads it back)."""
        out: dict[str, Any] = {k: _num(getattr(self, k)) for k in _STAT_FIELDS}
        out.update(cases=int(self.cases), completed=int(self.completed),
                   landed=int(self.completed),
                   status_counts={str(k): int(v) for k, v in self.status_counts.items()})
        for key, stats in self.edl.items():
            out[key] = {k: _num(float(v)) for k, v in stats.items()}
        if self.deploy_box is not None:
            out["deploy_box"] = dict(self.deploy_box)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Summary:
        """Inverse of :meth:`to_dict` (``None`` back to NaN, ``"inf"`` back to inf); dicts
        written before the landed-only fields existed read those as NaN."""

        def num(x: Any) -> float:
            return math.nan if x is None else float(x)

        counts = {str(k): int(v) for k, v in dict(d.get("status_counts", {})).items()}
        stats = {k: num(d.get(k)) for k in _STAT_FIELDS}
        landed = d.get("completed", d.get("landed", counts.get(LANDED_NAME, 0)))
        edl = {k: {s: num(v) for s, v in dict(d[k]).items()} for k in EDL_FIELDS
               if isinstance(d.get(k), Mapping)}
        box = d.get("deploy_box")
        return cls(cases=int(d["cases"]), completed=int(landed), status_counts=counts,
                   edl=edl, deploy_box=dict(box) if isinstance(box, Mapping) else None,
                   **stats)


_STAT_FIELDS = ("mean_km", "std_km", "p01_km", "p99_km", "within_2km", "mean_landed_km",
                "std_landed_km", "p01_landed_km", "p99_landed_km", "within_2km_landed")


def _num(x: float) -> float | str | None:
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return float(x)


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


def _stats_km(miss_m: np.ndarray) -> tuple[float, float, float, float]:
    """(mean, std, p01, p99) in km of miss distances [m]; a non-finite miss is +inf."""
    n = int(miss_m.size)
    if n == 0:
        return (math.nan,) * 4
    km = np.where(np.isfinite(miss_m), miss_m / KM, math.inf)
    km.sort()
    p01, p99 = (_percentile_sorted(km, q) for q in (1.0, 99.0))
    if np.isinf(km[-1]):
        return math.inf, math.nan, p01, p99
    std = float(np.std(km, ddof=1)) if n > 1 else math.nan
    return float(np.mean(km)), std, p01, p99


def _percentile_sorted(a: np.ndarray, q: float) -> float:
    """numpy's "linear" percentile of a sorted array that may end in +inf (no inf*0)."""
    pos = q / 100.0 * (a.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    frac = pos - lo
    if frac == 0.0 or a[lo] == a[hi]:
        return float(a[lo])
    if np.isinf(a[hi]):
        return math.inf
    return float(a[lo] + (a[hi] - a[lo]) * frac)


#: EDL quantities of :attr:`Summary.edl`: summary key -> (per-case variable in ``cases.nc``,
#: factor from its SI unit to the summary's unit).
EDL_FIELDS: dict[str, tuple[str, float]] = {
    "peak_heat_rate_w_cm2": ("peak_heat_rate_w_m2", 1e-4),
    "heat_load_j_cm2": ("heat_load_j_m2", 1e-4),
    "peak_dynamic_pressure_pa": ("peak_dynamic_pressure_pa", 1.0),
    "final_mach": ("final_mach", 1.0),
    "peak_load_g": ("peak_load_g", 1.0),
}


def edl_statistics(ds: xr.Dataset) -> dict[str, dict[str, float]]:
    """``{key: {mean, std, p01, p99, min, max}}`` of each :data:`EDL_FIELDS` quantity present
    in ``ds``, over the cases with a finite value (all statuses), in the summary's units."""
    out: dict[str, dict[str, float]] = {}
    for key, (var, factor) in EDL_FIELDS.items():
        if var not in ds:
            continue
        x = np.asarray(ds[var].values, dtype=float) * factor
        x = x[np.isfinite(x)]
        if x.size == 0:
            out[key] = dict.fromkeys(("mean", "std", "p01", "p99", "min", "max"), math.nan)
            continue
        out[key] = {
            "mean": float(np.mean(x)),
            "std": float(np.std(x, ddof=1)) if x.size > 1 else math.nan,
            "p01": float(np.percentile(x, 1.0)),
            "p99": float(np.percentile(x, 99.0)),
            "min": float(np.min(x)),
            "max": float(np.max(x)),
        }
    return out


@dataclass(frozen=True)
class DeployBox:
    """An end-condition box (a parachute-deploy box): ranges of the final Mach number, the
    final dynamic pressure [Pa], altitude [m] and speed [m/s]; None leaves one open.

    A case is inside when it landed (reached the target energy) and its final values lie in
    every given range (bounds included). Example: the Mars Science Laboratory's supersonic
    parachute box, Mach 1.1-2.2 at 250-850 Pa (Way et al., "Mars Science Laboratory: Entry,
    Descent, and Landing System Performance", IEEE Aerospace Conference 2007); the paper's
    HIAD ends at about Mach 5 and far above 850 Pa, outside that box by design."""

    mach: tuple[float, float] | None = None
    dynamic_pressure: tuple[float, float] | None = None
    altitude: tuple[float, float] | None = None
    speed: tuple[float, float] | None = None

    #: name in :meth:`parse` text -> (field, factor from the text's unit to SI, variable).
    KEYS = {
        "mach": ("mach", 1.0, "final_mach"),
        "q_pa": ("dynamic_pressure", 1.0, "final_dynamic_pressure_pa"),
        "altitude_km": ("altitude", 1e3, "final_altitude_m"),
        "speed_mps": ("speed", 1.0, "final_speed_mps"),
    }

    def __post_init__(self) -> None:
        from rhoguide.errors import ConfigError

        given = False
        for name, (attr, _f, _v) in self.KEYS.items():
            rng = getattr(self, attr)
            if rng is None:
                continue
            given = True
            lo, hi = (float(v) for v in rng)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ConfigError(f"deploy box {name} = {rng!r}: need finite LO <= HI")
            object.__setattr__(self, attr, (lo, hi))
        if not given:
            raise ConfigError("deploy box: give at least one of " + ", ".join(self.KEYS))

    @classmethod
    def parse(cls, text: str) -> DeployBox:
        """``"mach=1.1..2.2,q_pa=250..850"`` (keys: mach, q_pa, altitude_km, speed_mps)."""
        from rhoguide.errors import ConfigError

        fields: dict[str, tuple[float, float]] = {}
        for part in (p.strip() for p in str(text).split(",") if p.strip()):
            key, _, rng = part.partition("=")
            key = key.strip()
            if key not in cls.KEYS or ".." not in rng:
                raise ConfigError(
                    f"--deploy-box = {text!r}: each item is KEY=LO..HI with KEY one of "
                    f"{', '.join(cls.KEYS)} (for example mach=1.1..2.2,q_pa=250..850)")
            attr, factor, _ = cls.KEYS[key]
            try:
                lo, hi = (float(v) * factor for v in rng.split("..", 1))
            except ValueError:
                raise ConfigError(f"--deploy-box {key} = {rng!r}: LO..HI must be numbers"
                                  ) from None
            fields[attr] = (lo, hi)
        return cls(**fields)

    def to_dict(self) -> dict[str, list[float]]:
        """The box in the units of :meth:`parse` (km for altitude)."""
        out = {}
        for name, (attr, factor, _) in self.KEYS.items():
            rng = getattr(self, attr)
            if rng is not None:
                out[name] = [rng[0] / factor, rng[1] / factor]
        return out

    def inside(self, ds: xr.Dataset) -> np.ndarray:
        """Boolean mask (case,): landed and inside every given range."""
        mask = landed_mask(ds)
        for _name, (attr, _f, var) in self.KEYS.items():
            rng = getattr(self, attr)
            if rng is None:
                continue
            x = np.asarray(ds[var].values, dtype=float) if var in ds else \
                np.full(mask.shape, np.nan)
            mask &= (x >= rng[0]) & (x <= rng[1])
        return mask

    def count(self, ds: xr.Dataset) -> dict[str, Any]:
        """``{"box": ..., "inside": n, "fraction": n / cases}`` of a campaign's cases."""
        mask = self.inside(ds)
        n = int(mask.size)
        return {"box": self.to_dict(), "inside": int(np.count_nonzero(mask)),
                "fraction": float(np.count_nonzero(mask) / n) if n else None}


def summarize(ds: xr.Dataset, deploy_box: DeployBox | None = None) -> Summary:
    """Summary of the terminal miss ``miss_m``: over all cases, and over landed cases (the
    ``*_landed_*`` fields). See :class:`Summary` for how a case that did not land counts.
    With the EDL statistics of the variables present, and the ``deploy_box`` count."""
    counts = status_counts(ds)
    mask = landed_mask(ds)
    miss_all = np.asarray(ds["miss_m"].values, dtype=float)
    miss = miss_all[mask]
    n, n_all = int(miss.size), int(mask.size)
    within = int(np.count_nonzero(miss <= WITHIN_RADIUS_M))
    mean, std, p01, p99 = _stats_km(miss_all)
    mean_l, std_l, p01_l, p99_l = _stats_km(miss)
    return Summary(
        mean_km=mean,
        std_km=std,
        p01_km=p01,
        p99_km=p99,
        within_2km=within / n_all if n_all else math.nan,
        cases=n_all,
        completed=n,
        status_counts=counts,
        mean_landed_km=mean_l,
        std_landed_km=std_l,
        p01_landed_km=p01_l,
        p99_landed_km=p99_l,
        within_2km_landed=within / n if n else math.nan,
        edl=edl_statistics(ds),
        deploy_box=deploy_box.count(ds) if deploy_box is not None else None,
    )


#: A campaign whose mean miss over all cases exceeds this [km] is reported as implausible.
IMPLAUSIBLE_MEAN_KM: float = 50.0


def implausible(summary: Summary) -> list[str]:
    """Warnings for a campaign whose results cannot be meant: no case landed, or the mean
    miss over all cases exceeds :data:`IMPLAUSIBLE_MEAN_KM` (empty list when plausible)."""
    out = []
    if summary.cases and summary.completed == 0:
        counts = ", ".join(f"{k} {v}" for k, v in summary.status_counts.items() if v)
        out.append(f"no case landed: 0 of {summary.cases} ({counts})")
    if not math.isnan(summary.mean_km) and summary.mean_km > IMPLAUSIBLE_MEAN_KM:
        out.append(f"the mean miss over all {summary.cases} cases is {summary.mean_km:.1f} km "
                   f"(> {IMPLAUSIBLE_MEAN_KM:g} km: guidance did not reach the target)")
    return out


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


def stopping_rule(prev_mean: float, prev_std: float, mean: float, std: float,
                  tolerance: float = CURRICULUM_TOLERANCE) -> tuple[float, float, bool]:
    """The paper's stopping rule (Alg. 1): ``(delta_mu, delta_sigma, converged)``, converged
    when the relative change of the miss mean and of its std (:func:`relative_change`) are
    both <= ``tolerance``. The one definition: ``learning.curriculum`` runs it."""
    d_mu = relative_change(prev_mean, mean)
    d_sigma = relative_change(prev_std, std)
    return d_mu, d_sigma, bool(d_mu <= tolerance and d_sigma <= tolerance)


def curriculum_converged(
    prev: Summary, cur: Summary, tolerance: float = CURRICULUM_TOLERANCE
) -> bool:
    """:func:`stopping_rule` between two campaign summaries."""
    return stopping_rule(prev.mean_km, prev.std_km, cur.mean_km, cur.std_km, tolerance)[2]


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
