"""The learning stage's own figures, from plain arrays: the loss curves (paper Fig. 5) and the
density error over time step and altitude (Fig. 6). ``rhoguide.evaluation.figures``
re-exports them for reports.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.colors import LogNorm
from numpy.typing import ArrayLike

from rhoguide._plotting import PathArg, new_figure, save_figure
from rhoguide.constants import KM


def plot_loss_curves(
    train_loss: ArrayLike, val_loss: ArrayLike | None, path: PathArg, *, title: str | None = None
) -> Path:
    """Fig. 5: training and validation loss per epoch on a log y axis."""
    train = np.asarray(train_loss, dtype=float).ravel()
    fig, (ax,) = new_figure()
    ax.plot(np.arange(1, train.size + 1), train, label="training", color="tab:blue")
    if val_loss is not None:
        val = np.asarray(val_loss, dtype=float).ravel()
        ax.plot(np.arange(1, val.size + 1), val, label="validation", color="tab:orange")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(title or "Training and validation loss")
    return save_figure(fig, path)


def _nearest_rows(step_index: np.ndarray, wanted: Sequence[int]) -> list[int]:
    rows: list[int] = []
    for s in wanted:
        r = int(np.argmin(np.abs(step_index - float(s))))
        if r not in rows:
            rows.append(r)
    return rows


def plot_density_error(
    error_pct: ArrayLike,
    step_index: ArrayLike,
    altitude_m: ArrayLike,
    path: PathArg,
    trajectories_alt_m: ArrayLike | None = None,
    guidance_start_step: float | None = None,
    slices: Sequence[int] | None = None,
    irreducible_pct: ArrayLike | None = None,
    *,
    max_trajectories: int = 50,
    band_pct: ArrayLike | None = None,
) -> Path:
    """Fig. 6: mean percent density error over time step and target altitude.

    ``error_pct`` (S, J): mean ``100 |rho_hat - rho| / rho`` at step ``step_index`` (S,) and
    target altitude ``altitude_m`` (J,). Left: filled contour (log colour scale) with
    ``trajectories_alt_m`` (n, T) altitude histories (NaN padded, step = column index; at most
    ``max_trajectories``) in red and a white vertical line at ``guidance_start_step``. Right:
    error profiles at the steps ``slices`` (nearest stored step; default five evenly spaced);
    ``irreducible_pct`` (S, J), the error of the ideal causal predictor, dashed in the same
    colour at the same steps; ``band_pct`` (S, J), the mean half-width of the network's
    calibrated 68 % density band, dotted in the same colour.
    """
    err = np.asarray(error_pct, dtype=float)
    steps = np.asarray(step_index, dtype=float).ravel()
    h_km = np.asarray(altitude_m, dtype=float).ravel() / KM
    if err.shape != (steps.size, h_km.size):
        raise ValueError(
            f"error_pct must be (steps, altitudes) = {(steps.size, h_km.size)}, got {err.shape}"
        )
    irr = None if irreducible_pct is None else np.asarray(irreducible_pct, dtype=float)
    if irr is not None and irr.shape != err.shape:
        raise ValueError(f"irreducible_pct must have shape {err.shape}, got {irr.shape}")
    band = None if band_pct is None else np.asarray(band_pct, dtype=float)
    if band is not None and band.shape != err.shape:
        raise ValueError(f"band_pct must have shape {err.shape}, got {band.shape}")

    fig, (ax, ax_s) = new_figure(ncols=2)
    finite = err[np.isfinite(err) & (err > 0)]
    masked = np.ma.masked_invalid(err.T)
    if finite.size and finite.max() > finite.min():
        lo, hi = float(finite.min()), float(finite.max())
        levels = np.geomspace(lo, hi, 16)
        cs = ax.contourf(
            steps,
            h_km,
            np.ma.masked_less_equal(masked, 0.0),
            levels=levels,
            norm=LogNorm(vmin=lo, vmax=hi),
            cmap="viridis",
            extend="both",
        )
        nice = [m * 10.0**e for e in range(-3, 4) for m in (1.0, 2.0, 5.0)]
        ticks = [v for v in nice if lo <= v <= hi] or [lo, hi]
        fig.colorbar(cs, ax=ax, label="mean density error (%)", ticks=ticks, format="%.3g")
    else:
        cs = ax.contourf(steps, h_km, masked, cmap="viridis")
        fig.colorbar(cs, ax=ax, label="mean density error (%)")
    if trajectories_alt_m is not None:
        traj = np.atleast_2d(np.asarray(trajectories_alt_m, dtype=float))[:max_trajectories]
        t = np.arange(traj.shape[1])
        for k, alt in enumerate(traj):
            ax.plot(
                t,
                alt / KM,
                color="red",
                lw=0.6,
                alpha=0.7,
                label="trajectories" if k == 0 else None,
            )
    if guidance_start_step is not None:
        ax.axvline(float(guidance_start_step), color="white", lw=1.5, label="guidance start")
    ax.set_xlim(steps.min(), steps.max())
    ax.set_ylim(h_km.min(), h_km.max())
    ax.set_xlabel("time step (s)")
    ax.set_ylabel("altitude (km)")
    if trajectories_alt_m is not None or guidance_start_step is not None:
        ax.legend(loc="upper right", fontsize="small")
    ax.set_title("Mean density error")

    if slices is None:
        wanted = np.linspace(steps.min(), steps.max(), 5).round().astype(int).tolist()
    else:
        wanted = [int(s) for s in slices]
    rows = _nearest_rows(steps, wanted)
    for i, r in enumerate(rows):
        color = f"C{i % 10}"
        ax_s.plot(err[r], h_km, color=color, lw=1.5, label=f"step {steps[r]:g}")
        if irr is not None:
            ax_s.plot(
                irr[r],
                h_km,
                color=color,
                lw=1.2,
                ls="--",
                label="ideal predictor" if i == 0 else None,
            )
        if band is not None:
            ax_s.plot(band[r], h_km, color=color, lw=1.0, ls=":",
                      label="68 % band half-width" if i == 0 else None)
    pos = np.concatenate([err[rows].ravel(), irr[rows].ravel() if irr is not None else []])
    pos = pos[np.isfinite(pos)]
    if pos.size and pos.min() > 0:
        ax_s.set_xscale("log")
    ax_s.set_xlabel("mean density error (%)")
    ax_s.set_ylabel("altitude (km)")
    ax_s.grid(True, which="both", alpha=0.3)
    ax_s.legend(loc="best", fontsize="small")
    ax_s.set_title("Slices at selected steps")
    return save_figure(fig, path)
