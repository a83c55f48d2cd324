"""Figures of the paper (Figs. 4-11) and of single flights, from stored results only.

Every function takes plain arrays or xarray Datasets (SI units, radians) and an output path,
writes one PNG (``plot_flight``: four) and returns its path. Figures are built on
matplotlib's Agg canvas directly (no pyplot, no global figure registry, no display needed)
and are cleared after saving. Axes show km and degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from os import PathLike
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from rhoguide._plotting import DPI, new_figure, save_figure
from rhoguide.atmosphere.exponential import EXPONENTIAL_RHO0, EXPONENTIAL_SCALE_HEIGHT
from rhoguide.campaign.summary import WITHIN_RADIUS_M, landed_mask
from rhoguide.constants import KM
from rhoguide.evaluation.paper import method_label
from rhoguide.learning.figures import plot_density_error, plot_loss_curves

PathArg = str | PathLike[str]
Results = Mapping[str, xr.Dataset] | xr.Dataset

#: Fixed colours for the estimators of the paper; others cycle through the default palette.
ESTIMATOR_COLORS: dict[str, str] = {
    "exponential": "tab:red",
    "fading-memory": "tab:blue",
    "lstm": "tab:green",
    "oracle": "tab:gray",
    "ideal": "tab:purple",
}
_CYCLE = ("tab:orange", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


__all__ = [
    "DPI",
    "ESTIMATOR_COLORS",
    "exponential_density",
    "flight_figure",
    "miss_scatter_figure",
    "plot_curriculum",
    "plot_density_error",
    "plot_density_profiles",
    "plot_flight",
    "plot_loss_curves",
    "plot_miss_scatter",
    "plot_range_histogram",
]


def _color(name: str, index: int) -> str:
    return ESTIMATOR_COLORS.get(name, _CYCLE[index % len(_CYCLE)])


def _as_mapping(results: Results) -> Mapping[str, xr.Dataset]:
    if isinstance(results, xr.Dataset):
        return {str(results.attrs.get("estimator", "results")): results}
    return results


def _landed(ds: xr.Dataset, variable: str) -> np.ndarray:
    return np.asarray(ds[variable].values, dtype=float)[landed_mask(ds)]


def miss_scatter_figure(results: Results, *, title: str | None = None) -> Figure:
    """Fig. 8 / 10 as a matplotlib Figure (not saved): terminal positions of landed cases in
    the target plane.

    x: crossrange [km] (``crossrange_m``, + right of the entry-to-target great circle); y:
    range to go [km] (``range_to_go_m``, + undershoot, short of the target), the one sign
    convention of the JSON, the files and the histogram. The 2 km circle is drawn; the legend
    gives each estimator's fraction of ``miss_m <= 2 km``.
    """
    fig, (ax,) = new_figure(width=6.4, height=6.0)
    for i, (name, ds) in enumerate(_as_mapping(results).items()):
        down = _landed(ds, "range_to_go_m") / KM
        cross = _landed(ds, "crossrange_m") / KM
        miss = _landed(ds, "miss_m")
        frac = np.count_nonzero(miss <= WITHIN_RADIUS_M) / miss.size if miss.size else math.nan
        label = f"{method_label(name)} (n={miss.size}, {100 * frac:.1f} % within 2 km)"
        ax.scatter(cross, down, s=6, alpha=0.5, color=_color(name, i), label=label, lw=0)
    theta = np.linspace(0.0, 2.0 * np.pi, 361)
    r_km = WITHIN_RADIUS_M / KM
    ax.plot(r_km * np.cos(theta), r_km * np.sin(theta), "k--", lw=1.0, label="2 km radius")
    ax.plot([0.0], [0.0], marker="+", color="k", ms=12, ls="none")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("crossrange (km), + right of track")
    ax.set_ylabel("range to go (km), + undershoot")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or "Terminal accuracy")
    return fig


def plot_miss_scatter(results: Results, path: PathArg, *, title: str | None = None) -> Path:
    """:func:`miss_scatter_figure` written to ``path`` (PNG)."""
    return save_figure(miss_scatter_figure(results, title=title), path)


def _gaussian_pdf(x: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * ((x - mu) / sigma) ** 2) / (sigma * math.sqrt(2.0 * math.pi))


def plot_range_histogram(
    results: Results, path: PathArg, *, bins: int = 60, title: str | None = None
) -> Path:
    """Fig. 9 / 11: histogram of signed terminal range-to-go [km] (+ undershoot) per estimator.

    Histograms are normalised to a pdf on shared bin edges; the solid line is the Gaussian with
    the sample mean and standard deviation (ddof = 1) of the landed cases.
    """
    data = {name: _landed(ds, "range_to_go_m") / KM for name, ds in _as_mapping(results).items()}
    pooled = np.concatenate([v for v in data.values() if v.size] or [np.zeros(1)])
    edges = np.histogram_bin_edges(pooled, bins=bins)
    if edges[0] == edges[-1]:
        edges = np.linspace(edges[0] - 0.5, edges[0] + 0.5, bins + 1)
    grid = np.linspace(edges[0], edges[-1], 400)
    fig, (ax,) = new_figure()
    for i, (name, s) in enumerate(data.items()):
        color = _color(name, i)
        if s.size == 0:
            ax.plot([], [], color=color, label=f"{method_label(name)} (no landed cases)")
            continue
        ax.hist(s, bins=edges, density=True, alpha=0.35, color=color, histtype="stepfilled")
        mu = float(np.mean(s))
        sigma = float(np.std(s, ddof=1)) if s.size > 1 else 0.0
        label = f"{method_label(name)}: μ={mu:.2f} km, σ={sigma:.2f} km"
        if sigma > 0.0:
            ax.plot(grid, _gaussian_pdf(grid, mu, sigma), color=color, lw=1.8, label=label)
        else:
            ax.axvline(mu, color=color, lw=1.8, label=label)
    ax.set_xlabel("signed range-to-go (km), + undershoot")
    ax.set_ylabel("probability density (1/km)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or "Terminal range-to-go")
    return save_figure(fig, path)


def exponential_density(altitude_m: ArrayLike) -> np.ndarray:
    """The paper's nominal model, eq. (exp_dens): 2.63e-2 exp(-h / 10.15 km) [kg/m^3]."""
    h = np.asarray(altitude_m, dtype=float)
    return EXPONENTIAL_RHO0 * np.exp(-h / EXPONENTIAL_SCALE_HEIGHT)


def plot_density_profiles(
    altitude_m: ArrayLike,
    densities: ArrayLike,
    path: PathArg,
    mean: ArrayLike | None = None,
    exponential: ArrayLike | bool | None = None,
    *,
    max_profiles: int = 200,
) -> Path:
    """Fig. 4: sampled truth density profiles and their percent deviation from the mean.

    ``altitude_m`` (M,), ``densities`` (K, M) [kg/m^3]. ``mean`` (M,) defaults to the mean over
    the K profiles. ``exponential`` (M,) is overlaid; ``None``/``True`` draws the paper's
    nominal exponential model, ``False`` draws none. At most ``max_profiles`` are drawn (the
    deviation is computed for all K).
    """
    h = np.asarray(altitude_m, dtype=float)
    rho = np.atleast_2d(np.asarray(densities, dtype=float))
    if rho.shape[-1] != h.size:
        raise ValueError(f"densities must be (K, {h.size}), got {rho.shape}")
    rho_mean = np.nanmean(rho, axis=0) if mean is None else np.asarray(mean, dtype=float)
    h_km = h / KM
    fig, (ax, ax_dev) = new_figure(ncols=2)
    shown = rho[:max_profiles]
    for k, prof in enumerate(shown):
        label = "sampled" if k == 0 else None
        ax.plot(prof, h_km, color="tab:blue", lw=0.5, alpha=0.3, label=label)
    ax.plot(rho_mean, h_km, color="k", lw=1.5, label="mean")
    if exponential is None or exponential is True:
        ax.plot(exponential_density(h), h_km, "r--", lw=1.5, label="exponential model")
    elif exponential is not False:
        ax.plot(np.asarray(exponential, dtype=float), h_km, "r--", lw=1.5, label="exponential")
    ax.set_xscale("log")
    ax.set_xlabel("density (kg/m³)")
    ax.set_ylabel("altitude (km)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(f"Density profiles (K={rho.shape[0]})")
    dev = 100.0 * (rho - rho_mean) / rho_mean
    for prof in dev[:max_profiles]:
        ax_dev.plot(prof, h_km, color="tab:blue", lw=0.5, alpha=0.3)
    ax_dev.axvline(0.0, color="k", lw=1.0)
    ax_dev.set_xlabel("deviation from mean (%)")
    ax_dev.set_ylabel("altitude (km)")
    ax_dev.grid(True, alpha=0.3)
    ax_dev.set_title("Deviation from mean")
    return save_figure(fig, path)


def plot_curriculum(
    mean_km: ArrayLike,
    std_km: ArrayLike,
    path: PathArg,
    signed_by_iteration: Mapping[int, np.ndarray] | None = None,
    *,
    iterations: Sequence[int] | None = None,
    bins: int = 60,
) -> Path:
    """Fig. 7: curriculum learning, statistics of ``|s_f|`` per outer iteration.

    Left: mean and standard deviation [km] against ``iterations`` (default 0, 1, ...).
    Right (when ``signed_by_iteration`` is given): histograms of the signed range-to-go at the
    chosen iterations; the arrays are in metres, as stored (``range_to_go_m``).
    """
    mu = np.asarray(mean_km, dtype=float).ravel()
    sd = np.asarray(std_km, dtype=float).ravel()
    if mu.size != sd.size:
        raise ValueError(f"mean_km and std_km differ in length: {mu.size} != {sd.size}")
    it = np.arange(mu.size) if iterations is None else np.asarray(iterations)
    fig, axes = new_figure(ncols=2 if signed_by_iteration else 1)
    ax = axes[0]
    ax.plot(it, mu, "o-", label="mean |s_f|")
    ax.plot(it, sd, "s-", label="σ |s_f|")
    ax.set_xlabel("curriculum iteration")
    ax.set_ylabel("terminal range-to-go (km)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("Range-to-go statistics")
    if signed_by_iteration:
        ax_h = axes[1]
        data = {k: np.asarray(v, dtype=float).ravel() / KM for k, v in signed_by_iteration.items()}
        pooled = np.concatenate([v[np.isfinite(v)] for v in data.values()] + [np.zeros(1)])
        edges = np.histogram_bin_edges(pooled, bins=bins)
        if edges[0] == edges[-1]:
            edges = np.linspace(edges[0] - 0.5, edges[0] + 0.5, bins + 1)
        for i, (k, v) in enumerate(sorted(data.items())):
            v = v[np.isfinite(v)]
            if v.size:
                ax_h.hist(
                    v,
                    bins=edges,
                    histtype="step",
                    lw=1.5,
                    color=f"C{i % 10}",
                    label=f"iteration {k}",
                )
        ax_h.set_xlabel("signed range-to-go (km), + undershoot")
        ax_h.set_ylabel("cases")
        ax_h.grid(True, alpha=0.3)
        ax_h.legend(loc="best", fontsize="small")
        ax_h.set_title("Distribution")
    return save_figure(fig, path)


def plot_flight(traj: xr.Dataset, out_dir: PathArg, *, prefix: str = "flight") -> list[Path]:
    """Four figures of one flight (dim ``time``): altitude-speed, ground track, bank, density.

    Variables: ``altitude_m``, ``speed_mps``, ``longitude_rad``, ``latitude_rad``,
    ``bank_rad``, ``density_truth``, ``density_onboard`` (NaN before guidance is fine);
    attributes ``target_longitude_rad`` and ``target_latitude_rad`` (optional: the target is
    drawn when present). Files: ``<prefix>_altitude_speed.png``, ``_ground_track``,
    ``_bank``, ``_density``.
    """
    out = Path(out_dir)
    t = np.asarray(traj["time"].values, dtype=float)
    h_km = np.asarray(traj["altitude_m"].values, dtype=float) / KM
    v_kms = np.asarray(traj["speed_mps"].values, dtype=float) / KM
    lon = np.degrees(np.asarray(traj["longitude_rad"].values, dtype=float))
    lat = np.degrees(np.asarray(traj["latitude_rad"].values, dtype=float))
    bank = np.degrees(np.asarray(traj["bank_rad"].values, dtype=float))
    paths: list[Path] = []

    fig, (ax,) = new_figure()
    ax.plot(v_kms, h_km, color="tab:blue")
    ax.set_xlabel("speed (km/s)")
    ax.set_ylabel("altitude (km)")
    ax.grid(True, alpha=0.3)
    ax.set_title("Altitude vs speed")
    paths.append(save_figure(fig, out / f"{prefix}_altitude_speed.png"))

    fig, (ax,) = new_figure()
    ax.plot(lon, lat, color="tab:blue", label="ground track")
    ax.plot(lon[:1], lat[:1], "o", color="tab:blue", label="entry interface")
    if "target_longitude_rad" in traj.attrs and "target_latitude_rad" in traj.attrs:
        ax.plot(
            [math.degrees(float(traj.attrs["target_longitude_rad"]))],
            [math.degrees(float(traj.attrs["target_latitude_rad"]))],
            "r*",
            ms=14,
            label="target",
        )
    ax.set_xlabel("longitude (deg)")
    ax.set_ylabel("latitude (deg)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("Ground track")
    paths.append(save_figure(fig, out / f"{prefix}_ground_track.png"))

    fig, (ax,) = new_figure()
    ax.plot(t, bank, color="tab:blue")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("bank angle (deg)")
    ax.grid(True, alpha=0.3)
    ax.set_title("Bank angle")
    paths.append(save_figure(fig, out / f"{prefix}_bank.png"))

    fig, (ax,) = new_figure()
    ax.plot(np.asarray(traj["density_truth"].values, dtype=float), h_km, color="k", label="truth")
    onboard = np.asarray(traj["density_onboard"].values, dtype=float)
    if np.isfinite(onboard).any():
        ax.plot(onboard, h_km, "--", color="tab:orange", label="onboard estimate")
    ax.set_xscale("log")
    ax.set_xlabel("density (kg/m³)")
    ax.set_ylabel("altitude (km)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("Density along the flight")
    paths.append(save_figure(fig, out / f"{prefix}_density.png"))
    return paths


def flight_figure(traj: xr.Dataset) -> Figure:
    """One flight on one matplotlib Figure (not saved), four panels: altitude against speed,
    ground track (with the target when the attributes hold it), bank angle, and the
    stagnation-point heat rate with the dynamic pressure (when the trajectory holds them)."""
    t = np.asarray(traj["time"].values, dtype=float)
    h_km = np.asarray(traj["altitude_m"].values, dtype=float) / KM
    fig = Figure(figsize=(11.0, 8.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 2)
    ax[0, 0].plot(np.asarray(traj["speed_mps"].values, dtype=float) / KM, h_km)
    ax[0, 0].set(xlabel="speed (km/s)", ylabel="altitude (km)", title="Altitude vs speed")
    lon = np.degrees(np.asarray(traj["longitude_rad"].values, dtype=float))
    lat = np.degrees(np.asarray(traj["latitude_rad"].values, dtype=float))
    ax[0, 1].plot(lon, lat, label="ground track")
    if "target_longitude_rad" in traj.attrs and "target_latitude_rad" in traj.attrs:
        ax[0, 1].plot([math.degrees(float(traj.attrs["target_longitude_rad"]))],
                      [math.degrees(float(traj.attrs["target_latitude_rad"]))], "r*", ms=12,
                      label="target")
    ax[0, 1].set(xlabel="longitude (deg)", ylabel="latitude (deg)", title="Ground track")
    ax[0, 1].legend(loc="best")
    ax[1, 0].plot(t, np.degrees(np.asarray(traj["bank_rad"].values, dtype=float)))
    ax[1, 0].axhline(0.0, color="k", lw=0.8)
    ax[1, 0].set(xlabel="time (s)", ylabel="bank angle (deg)", title="Bank angle")
    if "heat_rate_w_m2" in traj:
        ax[1, 1].plot(t, np.asarray(traj["heat_rate_w_m2"].values, dtype=float) * 1e-4,
                      color="tab:red", label="heat rate")
        ax[1, 1].set(xlabel="time (s)", title="Heating and dynamic pressure")
        ax[1, 1].set_ylabel("stagnation heat rate (W/cm²)", color="tab:red")
        if "dynamic_pressure_pa" in traj:
            q = ax[1, 1].twinx()
            q.plot(t, np.asarray(traj["dynamic_pressure_pa"].values, dtype=float) / 1e3,
                   color="tab:blue", label="dynamic pressure")
            q.set_ylabel("dynamic pressure (kPa)", color="tab:blue")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    return fig
