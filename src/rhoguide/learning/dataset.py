"""LSTM training data sets built from campaign results (paper s. IV.A-B).

A data set is an ``xarray.Dataset`` with dims ``case``, ``step``, ``feature`` and
``target_altitude``:

* ``features (case, step, feature)``: the 1 Hz measurement vector (``rhoguide.sensors.FEATURES``),
  NaN padded beyond ``length``; with measurement noise when built with ``noise=True``.
* ``eta (case, target_altitude)``: pseudodensity targets ``sqrt(-log10 rho)`` on
  ``TARGET_ALTITUDES_M``; below the lowest altitude flown, linearly extrapolated (see
  ``extrapolate_below``).
* ``truth_density (case, target_altitude)``: the truth density itself (for evaluation).
* ``length``, ``guidance_start``, ``min_altitude_m``, ``case_index`` (case).

Attributes: ``config`` (JSON of the generating options), ``source_config`` (the campaign's
config attribute, when present), ``dataset_id`` (hash of both), ``rhoguide_version``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import xarray as xr

import rhoguide
from rhoguide._io import atomic_path
from rhoguide.atmosphere.exponential import EXPONENTIAL_RHO0, EXPONENTIAL_SCALE_HEIGHT
from rhoguide.campaign.schema import TARGET_ALTITUDES
from rhoguide.sensors import FEATURES, N_FEATURES, NoiseModel

#: LSTM target altitudes: 4..80 km every 2 km (39 values), paper s. IV.B.
#: The LSTM's target altitudes [m]: the campaign's grid (``campaign.schema.TARGET_ALTITUDES``).
TARGET_ALTITUDES_M: np.ndarray = TARGET_ALTITUDES
N_TARGETS: int = TARGET_ALTITUDES_M.size

#: How targets below the lowest altitude flown are filled (recorded in ``attrs["config"]``).
EXTRAPOLATION = (
    "linear in eta, fitted through the two lowest target altitudes at or above min_altitude_m"
)

_REQUIRED = ("features", "length", "guidance_start", "truth_density", "min_altitude_m")


def pseudodensity(rho: np.ndarray) -> np.ndarray:
    """eta = sqrt(-log10 rho) (paper eq. 21); rho in kg/m^3 (< 1 at Mars)."""
    return np.sqrt(-np.log10(rho))


def extrapolate_below(
    eta: np.ndarray, min_altitude_m: np.ndarray, altitudes: np.ndarray = TARGET_ALTITUDES_M
) -> np.ndarray:
    """Replace eta at target altitudes below each case's lowest flown altitude.

    For each case, the two lowest grid altitudes ``h_k0 < h_k0+1`` with ``h >= min_altitude_m``
    define a line in eta(h); every ``h_j < min_altitude_m`` takes that line's value. Cases whose
    ``min_altitude_m`` is NaN, or with fewer than two grid points flown, are left unchanged.
    Vectorised over cases.
    """
    eta = np.array(eta, dtype=np.float64, copy=True)
    hmin = np.asarray(min_altitude_m, dtype=np.float64)
    n_alt = altitudes.size
    k0 = np.searchsorted(altitudes, np.nan_to_num(hmin, nan=-np.inf), side="left")
    ok = np.isfinite(hmin) & (k0 >= 1) & (k0 <= n_alt - 2)
    if not ok.any():
        return eta
    rows = np.nonzero(ok)[0]
    k = k0[rows]
    e0 = eta[rows, k]
    e1 = eta[rows, k + 1]
    slope = (e1 - e0) / (altitudes[k + 1] - altitudes[k])
    line = e0[:, None] + slope[:, None] * (altitudes[None, :] - altitudes[k][:, None])
    below = np.arange(n_alt)[None, :] < k[:, None]
    eta[rows] = np.where(below, line, eta[rows])
    return eta


def _dataset_id(config: dict, source_config: str) -> str:
    blob = json.dumps(config, sort_keys=True) + "\n" + source_config
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def build_dataset(cases: xr.Dataset, noise: bool = False, seed: int = 0) -> xr.Dataset:
    """Training data set from campaign results saved with ``--save-dataset``.

    Args:
        cases: per-case campaign Dataset carrying ``features (case, step, feature)`` (NaN padded
            beyond ``length``), ``length``, ``guidance_start``, ``truth_density
            (case, target_altitude)`` on ``TARGET_ALTITUDES_M`` and ``min_altitude_m``.
        noise: add the paper's Table 4 measurement noise (``NoiseModel().apply``) to the
            features; the padding stays NaN.
        seed: seed of the noise generator (``numpy.random.default_rng(seed)``).
    """
    missing = [v for v in _REQUIRED if v not in cases]
    if missing:
        raise ValueError(
            f"campaign results lack {missing}: run the campaign with --save-dataset"
        )
    feats = np.asarray(cases["features"].values, dtype=np.float64)
    if feats.ndim != 3 or feats.shape[2] != N_FEATURES:
        raise ValueError(f"features must be (case, step, {N_FEATURES}), got {feats.shape}")
    n_case, n_step, _ = feats.shape
    length = np.asarray(cases["length"].values).astype(np.int64)
    if length.min(initial=1) < 1 or length.max(initial=0) > n_step:
        raise ValueError("length must be in [1, n_step] for every case")
    rho = np.asarray(cases["truth_density"].values, dtype=np.float64)
    if rho.shape != (n_case, N_TARGETS):
        raise ValueError(f"truth_density must be (case, {N_TARGETS}), got {rho.shape}")
    if "target_altitude" in cases.coords:
        alt = np.asarray(cases["target_altitude"].values, dtype=np.float64)
        if not np.allclose(alt, TARGET_ALTITUDES_M, rtol=0, atol=1.0):
            raise ValueError("truth_density is not on TARGET_ALTITUDES_M (4..80 km, 2 km)")
    hmin = np.asarray(cases["min_altitude_m"].values, dtype=np.float64)

    valid = np.arange(n_step)[None, :] < length[:, None]
    feats = np.where(valid[:, :, None], feats, np.nan)
    noise_model = NoiseModel()
    if noise:
        rng = np.random.default_rng(seed)
        feats = noise_model.apply(feats, rng)  # NaN padding stays NaN

    eta = extrapolate_below(pseudodensity(rho), hmin)
    config = {
        "noise": bool(noise),
        "seed": int(seed),
        "noise_sigmas_1sigma": noise_model.sigmas().tolist() if noise else None,
        "extrapolation": EXTRAPOLATION,
        "target_altitudes_m": TARGET_ALTITUDES_M.tolist(),
        "n_cases": int(n_case),
    }
    source_config = str(cases.attrs.get("config", ""))
    case_index = (
        np.asarray(cases["case_index"].values) if "case_index" in cases else np.arange(n_case)
    )
    gs = np.asarray(cases["guidance_start"].values).astype(np.int64)
    per_case = {}
    if "rpscale" in cases and np.isfinite(np.asarray(cases["rpscale"].values, float)).any():
        # the evaluation's bound depends on it; a mixture campaign holds several
        per_case["rpscale"] = ("case", np.asarray(cases["rpscale"].values, dtype=np.float64))
    ds = xr.Dataset(
        {
            "features": (("case", "step", "feature"), feats.astype(np.float64)),
            "eta": (("case", "target_altitude"), eta),
            "truth_density": (("case", "target_altitude"), rho),
            "length": ("case", length),
            "guidance_start": ("case", gs),
            "min_altitude_m": ("case", hmin),
            "case_index": ("case", case_index),
            **per_case,
        },
        coords={
            "feature": list(FEATURES),
            "target_altitude": TARGET_ALTITUDES_M.copy(),
        },
    )
    ds["eta"].attrs["description"] = "pseudodensity sqrt(-log10 rho[kg/m^3]); " + EXTRAPOLATION
    ds["target_altitude"].attrs["units"] = "m"
    ds.attrs["config"] = json.dumps(config, sort_keys=True)
    ds.attrs["source_config"] = source_config
    ds.attrs["source_estimator"] = str(cases.attrs.get("estimator", ""))
    ds.attrs["dataset_id"] = _dataset_id(config, source_config)
    ds.attrs["rhoguide_version"] = rhoguide.__version__
    return ds


def save_dataset(ds: xr.Dataset, path: str | os.PathLike[str], chunk_cases: int = 256) -> Path:
    """Write ``ds`` as netCDF4 (h5netcdf), chunked along ``case``, zlib-compressed, atomically
    (``rhoguide._io.atomic_path``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n_case = ds.sizes.get("case", 1)
    encoding = {}
    for name, var in ds.data_vars.items():
        if var.dtype.kind not in "fiub":
            continue
        chunks = tuple(
            max(1, min(chunk_cases, n_case)) if d == "case" else max(1, ds.sizes[d])
            for d in var.dims
        )
        encoding[name] = {"zlib": True, "complevel": 4, "shuffle": True, "chunksizes": chunks}
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
    return path


def open_dataset(path: str | os.PathLike[str]) -> xr.Dataset:
    """Read a data set written by ``save_dataset`` fully into memory (the file is closed)."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


def split(
    ds: xr.Dataset, n_train: int, n_val: int, n_test: int | None = None, seed: int = 0
) -> tuple[xr.Dataset, xr.Dataset, xr.Dataset]:
    """Deterministic random train/validation/test split along ``case``.

    ``n_test=None`` takes every case left over. The permutation is
    ``numpy.random.default_rng(seed).permutation(n_case)``; train, val, test are consecutive
    slices of it, so the same seed and sizes always give the same cases.
    """
    n = ds.sizes["case"]
    rest = n - n_train - n_val
    if n_test is None:
        n_test = rest
    if min(n_train, n_val, n_test) < 0 or n_train + n_val + n_test > n:
        raise ValueError(
            f"cannot split {n} cases into train {n_train} + val {n_val} + test {n_test}"
        )
    perm = np.random.default_rng(seed).permutation(n)
    i_tr = np.sort(perm[:n_train])
    i_va = np.sort(perm[n_train : n_train + n_val])
    i_te = np.sort(perm[n_train + n_val : n_train + n_val + n_test])
    return ds.isel(case=i_tr), ds.isel(case=i_va), ds.isel(case=i_te)


def synthetic_cases(
    n_case: int = 64, n_step: int = 140, seed: int = 0, min_len: int | None = None
) -> xr.Dataset:
    """A small campaign-results Dataset in the ``--save-dataset`` schema from a simple physical
    generator (for tests and benchmarks; not a flight simulation).

    Each case has an exponential atmosphere ``rho0 exp(-h/H)`` with random ``rho0`` and ``H``;
    the vehicle descends from 130 km with a random constant-ish sink profile; the sensed drag
    ``0.5 rho V^2 / beta`` and ``log10 P02 ~ log10(rho V^2)`` carry the density information.
    """
    from rhoguide.constants import R_MARS

    rng = np.random.default_rng(seed)
    min_len = min_len or max(2, n_step * 2 // 3)
    length = rng.integers(min_len, n_step + 1, n_case)
    rho0 = EXPONENTIAL_RHO0 * np.exp(rng.uniform(-0.3, 0.3, n_case))
    scale_h = EXPONENTIAL_SCALE_HEIGHT * np.exp(rng.uniform(-0.1, 0.1, n_case))
    beta = 380.0  # ballistic coefficient [kg/m^2]
    h_end = rng.uniform(6e3, 14e3, n_case)
    t = np.arange(n_step)[None, :] / (length[:, None] - 1)
    t = np.minimum(t, 1.0)
    h = 130e3 + (h_end[:, None] - 130e3) * np.sin(0.5 * np.pi * t)  # (case, step)
    rho = rho0[:, None] * np.exp(-h / scale_h[:, None])
    v = 4000.0 - 2800.0 * t**1.5
    drag = 0.5 * rho * v**2 / beta
    lon = np.deg2rad(90.0) + 0.19 * t
    lat = np.deg2rad(45.0) + 0.04 * t
    gamma = -np.deg2rad(10.0) * (1 - t) - 0.01
    psi = np.full_like(t, np.deg2rad(70.0))
    feats = np.stack(
        [R_MARS + h, lon, lat, v, gamma, psi, -drag * 0.6, -drag * 0.7, drag * 0.3,
         np.log10(np.maximum(rho * v**2, 1e-30))],
        axis=-1,
    )
    valid = np.arange(n_step)[None, :] < length[:, None]
    feats = np.where(valid[:, :, None], feats, np.nan)
    truth = rho0[:, None] * np.exp(-TARGET_ALTITUDES_M[None, :] / scale_h[:, None])
    gs = np.clip((0.3 * length).astype(np.int64), 0, length - 1)
    return xr.Dataset(
        {
            "case_index": ("case", np.arange(n_case)),
            "features": (("case", "step", "feature"), feats),
            "length": ("case", length.astype(np.int64)),
            "guidance_start": ("case", gs),
            "truth_density": (("case", "target_altitude"), truth),
            "min_altitude_m": ("case", h_end),
        },
        coords={"feature": list(FEATURES), "target_altitude": TARGET_ALTITUDES_M.copy()},
        attrs={"config": json.dumps({"synthetic": True, "seed": seed}), "estimator": "none"},
    )
