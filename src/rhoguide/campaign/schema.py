"""The campaign's per-case result schema: the drawn parameters and the flown outcome of each
case as an xarray Dataset (dim ``case``) with CF attributes, and the LSTM target grid."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import xarray as xr

from rhoguide.campaign.dispersions import CaseParams

__all__ = [
    "TARGET_ALTITUDES",
    "params_dataset",
    "result_to_dataset",
]


#: LSTM target grid, 4..80 km every 2 km [m] (docs/design.md s.5).
TARGET_ALTITUDES: np.ndarray = np.arange(4, 81, 2) * 1e3


_PARAM_FIELDS = ("dust", "wave_offset", "atmosphere_seed", "rpscale", "profile_index",
                 "noise_seed")


def params_dataset(params: Sequence[CaseParams]) -> xr.Dataset:
    """The drawn dispersion parameters of some cases, dim ``case`` (coordinate: the case
    indices)."""
    data = {
        "case_index": ("case", np.array([p.case_index for p in params], dtype=np.int64)),
        "dust": ("case", np.array([p.dust for p in params], dtype=float)),
        "wave_offset": ("case", np.array([p.wave_offset for p in params], dtype=float)),
        "atmosphere_seed": ("case", np.array([p.atmosphere_seed for p in params], np.int64)),
        "rpscale": ("case", np.array([p.rpscale for p in params], dtype=float)),
        "profile_index": ("case", np.array([p.profile_index for p in params], np.int64)),
        "noise_seed": ("case", np.array([p.noise_seed for p in params], dtype=np.int64)),
        "density_scale": ("case", np.array([p.density_scale for p in params], dtype=float)),
        "thermal_offset": ("case", np.array([p.thermal_offset for p in params], dtype=float)),
        "thermal_sd": ("case", np.array([p.thermal_sd for p in params], dtype=float)),
        "thermal_seed": ("case", np.array([p.thermal_seed for p in params], dtype=np.int64)),
        "component": ("case", np.array([p.component for p in params], dtype=np.int64)),
    }
    ds = xr.Dataset(data, coords={"case": ("case", data["case_index"][1])})
    ds["case"].attrs.update(long_name="case index within the campaign", units="1")
    for name, (units, desc) in _PARAM_ATTRS.items():
        ds[name].attrs.update(units=units, long_name=desc)
    return ds


_PARAM_ATTRS = {
    "case_index": ("1", "case index within the campaign"),
    "dust": ("1", "dust optical depth drawn"),
    "wave_offset": ("1", "wave offset drawn"),
    "atmosphere_seed": ("1", "seed of the truth perturbation"),
    "rpscale": ("1", "perturbation scale drawn"),
    "profile_index": ("1", "MarsGRAM profile flown (-1: none)"),
    "noise_seed": ("1", "seed of the measurement-noise stream"),
    "density_scale": ("1", "factor on the truth column's density and pressure"),
    "thermal_offset": ("1", "relative mean-temperature offset drawn"),
    "thermal_sd": ("1", "standard deviation of the thermal structure"),
    "thermal_seed": ("1", "seed of the thermal structure"),
    "component": ("1", "mixture component flown (-1: not a mixture)"),
}


def _status_attrs() -> dict[str, Any]:
    from rhoguide.simulation import Status

    members = sorted(Status, key=int)
    names = Status.names()
    return {
        "flag_values": np.array([int(m) for m in members], dtype=np.int8),
        "flag_meanings": " ".join(names[int(m)] for m in members),
    }


def result_to_dataset(params: Sequence[CaseParams], result: Any,
                      tables: Sequence[Any] | None = None, record: bool = False,
                      status_attrs: Mapping[str, Any] | None = None, measured: bool = False
                      ) -> xr.Dataset:
    """Per-case Dataset (campaign results schema of docs/architecture.md) from a
    ``SimulationResult`` of the cases ``params`` (same order).

    With ``record``: ``features`` (noiseless), ``length``, ``guidance_start``,
    ``truth_density`` (from ``tables``) and ``min_altitude_m``; with ``measured`` also
    ``features_measured`` (what the estimator saw, noise included)."""
    ds = params_dataset(params)
    # every per-case variable built first and added in one update (one alignment: adding them
    # one by one cost about 1 ms per case)
    new: dict[str, xr.Variable] = {"status": xr.Variable(
        "case", np.asarray(result.status).astype(np.int8),
        attrs=dict(status_attrs if status_attrs is not None else _status_attrs()))}
    scalars = {
        "range_to_go_m": ("range_to_go", float, "m",
                          "signed terminal range to go, + undershoot (short of the target)"),
        "crossrange_m": ("crossrange", float, "m",
                         "terminal crossrange, + right of the entry-to-target great circle"),
        "miss_m": ("miss", float, "m", "terminal miss distance"),
        "final_altitude_m": ("final_altitude", float, "m", "altitude at termination"),
        "final_speed_mps": ("final_speed", float, "m s-1", "Mars-relative speed at termination"),
        "peak_load_g": ("peak_load_g", float, "9.80665 m s-2",
                        "peak sensed aerodynamic load, in standard gravities"),
        "guidance_calls": ("guidance_calls", np.int32, "1", "FNPEG calls"),
        "reversals": ("reversals", np.int32, "1", "bank reversals"),
        "time_of_flight_s": ("time_of_flight", float, "s", "time of flight"),
        "peak_heat_rate_w_m2": ("peak_heat_rate", float, "W m-2",
                                "peak convective stagnation-point heat rate (Sutton-Graves)"),
        "heat_load_j_m2": ("heat_load", float, "J m-2",
                           "convective stagnation-point heat load (Sutton-Graves)"),
        "peak_dynamic_pressure_pa": ("peak_dynamic_pressure", float, "Pa",
                                     "peak dynamic pressure"),
        "final_mach": ("final_mach", float, "1", "Mach number at termination"),
        "final_dynamic_pressure_pa": ("final_dynamic_pressure", float, "Pa",
                                      "dynamic pressure at termination"),
    }
    for name, (attr, dtype, units, desc) in scalars.items():
        values = getattr(result, attr, None)
        if values is None:  # a result without this quantity (a test double)
            continue
        new[name] = xr.Variable("case", np.asarray(values).astype(dtype),
                                attrs={"units": units, "long_name": desc})
    for key, values in getattr(result, "extra", {}).get("estimator", {}).items():
        new[f"estimator_{key}"] = xr.Variable(
            "case", np.asarray(values),
            attrs={"units": "1", "long_name": f"estimator diagnostic {key}"})
    ds = ds.assign(new)
    if record:
        from rhoguide.constants import R_MARS
        from rhoguide.sensors import FEATURES

        length = np.asarray(result.length).astype(np.int32)
        steps = np.arange(np.asarray(result.features).shape[1])
        valid = steps[None, :] < length[:, None]
        for name in ("features", "features_measured") if measured else ("features",):
            x = getattr(result, name, None)
            if x is None:
                continue
            x = np.array(x, dtype=float)
            x[~valid] = np.nan
            ds[name] = (("case", "step", "feature"), x)
        ds = ds.assign_coords(step=steps, feature=list(FEATURES))
        ds["length"] = ("case", length)
        ds["guidance_start"] = ("case", np.asarray(result.guidance_start).astype(np.int32))
        if tables is not None:
            ds["truth_density"] = (("case", "target_altitude"),
                                   np.stack([np.asarray(t.state(TARGET_ALTITUDES).density)
                                             for t in tables]))
            ds = ds.assign_coords(target_altitude=TARGET_ALTITUDES)
            ds["truth_density"].attrs.update(units="kg m-3", long_name="truth density")
            ds["target_altitude"].attrs.update(units="m")
        r = np.where(valid, np.asarray(result.features)[..., 0], np.nan)
        with np.errstate(invalid="ignore"):
            lowest = np.nanmin(np.where(valid, r, np.inf), axis=1) - R_MARS
        ds["min_altitude_m"] = ("case", np.fmin(lowest, ds["final_altitude_m"].values))
        ds["min_altitude_m"].attrs.update(units="m", long_name="lowest altitude flown")
    return ds
