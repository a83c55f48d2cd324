"""Density-prediction accuracy of a trained LSTM on a data set (paper s. IV.C, Fig. 5).

Each test sequence goes once through the full-sequence forward; because the LSTM is causal the
output at step i is the prediction from the measurements up to i. The error
``|rho_hat / rho - 1| * 100`` is taken against the truth density (``truth_density``; not the
extrapolated targets) and averaged over the cases still in flight at each step.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide.atmosphere.base import TRUTH_GRID, AltitudeGrid
from rhoguide.learning.dataset import TARGET_ALTITUDES_M


@dataclass
class DensityEvaluation:
    altitude_m: np.ndarray  # (39,)
    step_index: np.ndarray  # (T,)
    error_pct: np.ndarray  # (T, 39) mean over cases with step valid (NaN where none)
    count: np.ndarray  # (T,) cases with that step valid
    at_guidance_start_pct: np.ndarray  # (39,) mean over cases of the error at their own start
    at_end_pct: np.ndarray  # (39,) mean over cases of the error at their last step
    n_cases: int
    irreducible_pct: np.ndarray | None = None  # (39,) ideal predictor at guidance start
    irreducible_step_pct: np.ndarray | None = None  # (T, 39) ideal predictor per step
    band68_step_pct: np.ndarray | None = None  # (T, 39) mean 68 % band half-width (spread)
    figure: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def ratio_at_guidance_start(self) -> np.ndarray | None:
        """Network error / irreducible error per altitude at guidance start (acceptance)."""
        if self.irreducible_pct is None:
            return None
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.at_guidance_start_pct / self.irreducible_pct

    def to_dict(self) -> dict[str, Any]:
        def arr(a: np.ndarray | None) -> list[float] | None:
            return None if a is None else [round(float(v), 6) for v in a]

        return {
            "n_cases": self.n_cases,
            "altitude_km": [float(h) / 1e3 for h in self.altitude_m],
            "at_guidance_start_pct": arr(self.at_guidance_start_pct),
            "at_end_pct": arr(self.at_end_pct),
            "irreducible_at_guidance_start_pct": arr(self.irreducible_pct),
            "ratio_to_irreducible_at_guidance_start": arr(self.ratio_at_guidance_start()),
            "max_ratio_to_irreducible_at_guidance_start": (
                None if self.irreducible_pct is None
                else float(np.nanmax(self.ratio_at_guidance_start()))),
            "max_at_guidance_start_pct": float(np.nanmax(self.at_guidance_start_pct)),
            "mean_at_guidance_start_pct": float(np.nanmean(self.at_guidance_start_pct)),
            "max_at_end_pct": float(np.nanmax(self.at_end_pct)),
            "mean_at_end_pct": float(np.nanmean(self.at_end_pct)),
            "figure": str(self.figure) if self.figure else None,
            **self.extra,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


def _rpscale(ds: xr.Dataset) -> np.ndarray | float | None:
    """The perturbation scale a data set was flown with: a per-case variable, a number in its
    ``source_config``, or the rpscale of the campaign's uniform dispersion spec; None when
    the data set records none (synthetic data, MarsGRAM profiles)."""
    for name in ("rpscale", "perturbation_scale"):
        if name in ds:
            return np.asarray(ds[name].values, dtype=np.float64)

    def find(obj: Any) -> float | None:
        if isinstance(obj, dict):
            for k, v in obj.items():
                if k in ("rpscale", "perturbation_scale") and isinstance(v, int | float):
                    return float(v)
                r = find(v)
                if r is not None:
                    return r
        if isinstance(obj, list):
            for v in obj:
                r = find(v)
                if r is not None:
                    return r
        return None

    try:
        found = find(json.loads(ds.attrs.get("source_config", "") or "{}"))
    except (TypeError, ValueError):
        found = None
    if found is None:
        from rhoguide.campaign.config import CampaignConfig
        from rhoguide.errors import ConfigError

        try:
            spec = CampaignConfig.from_dict(
                json.loads(ds.attrs.get("source_config", "") or "{}")).spec
        except (TypeError, ValueError, KeyError, ConfigError):
            return None
        return float(spec.rpscale) if spec.kind == "uniform" else None
    return found


def dispersion_prior(ds: xr.Dataset) -> Any:
    """The ``DispersionPrior`` of the campaign a data set was built from (its
    ``source_config``), or None when that is not the built-in model with uniform dust and wave
    dispersions (MarsGRAM profiles, no perturbation, no config)."""
    from rhoguide.atmosphere.posterior import DispersionPrior
    from rhoguide.campaign.config import CampaignConfig
    from rhoguide.campaign.truth import truth_site
    from rhoguide.errors import ConfigError

    try:
        cfg = CampaignConfig.from_dict(json.loads(ds.attrs.get("source_config", "") or "{}"))
        spec = cfg.spec
    except (TypeError, ValueError, KeyError, ConfigError):
        return None
    if spec.kind != "uniform" or spec.rpscale <= 0.0:
        return None
    return DispersionPrior(spec.dust, spec.wave_offset, spec.rpscale, truth_site(cfg.mission)[0])


def _irreducible_table(rpscale: float, alt_bins: np.ndarray, n_samples: int) -> np.ndarray:
    """Continuous-profile ideal predictor's mean percent error (bins, 39): the truth known
    exactly at and above each vehicle altitude in ``alt_bins``."""
    from rhoguide.atmosphere import ideal_relative_error

    return np.asarray(ideal_relative_error(
        TARGET_ALTITUDES_M[None, :], alt_bins[:, None], float(rpscale), n_samples=n_samples
    ), dtype=np.float64)


def _sampled_irreducible(
    rpscale: float, alt: np.ndarray, n_samples: int, grid: AltitudeGrid | None = TRUTH_GRID
) -> np.ndarray:
    """The 1 Hz-sample ideal predictor's mean percent error (n, T, 39) after every step of
    every case (``rhoguide.atmosphere.sampled_ideal_relative_error``, the truth realised on
    ``grid``); ``alt`` (n, T) is NaN beyond each case's length."""
    from rhoguide.atmosphere import sampled_ideal_relative_error

    return np.asarray(sampled_ideal_relative_error(
        TARGET_ALTITUDES_M, alt, float(rpscale), n_samples=n_samples, grid=grid),
        dtype=np.float64)


def _lookup(tab: np.ndarray, alt_bins: np.ndarray, alt: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``tab`` (bins, 39) at vehicle altitudes ``alt`` (...,)."""
    a = np.clip(alt, alt_bins[0], alt_bins[-1])
    j = np.clip(np.searchsorted(alt_bins, a, side="right") - 1, 0, alt_bins.size - 2)
    w = ((a - alt_bins[j]) / (alt_bins[j + 1] - alt_bins[j]))[..., None]
    return tab[j] * (1.0 - w) + tab[j + 1] * w


def evaluate_density(
    model: Any,
    dataset: xr.Dataset,
    cases: np.ndarray | None = None,
    batch_size: int = 256,
    out_dir: str | os.PathLike[str] | None = None,
    n_trajectories: int = 50,
    irreducible: bool = True,
    rpscale: float | None = None,
    irreducible_samples: int = 4000,
    truth_grid: AltitudeGrid | None = TRUTH_GRID,
    bayes: bool = True,
    bayes_draws: int = 600,
) -> DensityEvaluation:
    """Mean percent density error per (step, altitude) of ``model`` over ``dataset``.

    Args:
        model: a ``DensityLSTM`` (put in eval mode here).
        dataset: a data set from ``build_dataset``.
        cases: positional case indices to evaluate (default all).
        out_dir: when given, the contour + slices figure goes to ``out_dir/density_error.png``.
        irreducible: also compute the irreducible error of the ideal causal predictor
            (``irreducible_pct``, ``irreducible_step_pct``): it knows each case's mean profile
            and the truth exactly at every altitude measured so far, at the data set's 1 Hz
            samples, and predicts the rest by conditional median
            (``rhoguide.atmosphere.sampled_ideal_relative_error``; ``irreducible_samples``
            Monte Carlo draws, perturbation scale ``rpscale``, default the data set's own;
            when neither gives one the bound is skipped, ``extra["irreducible_skipped"]``
            says why). Between two samples the bridge error remains, so no estimator fed these
            measurements reaches 0 at flown altitudes. The continuous-profile version
            (``ideal_relative_error``: zero at and above the vehicle) goes to
            ``extra["irreducible_continuous_at_guidance_start_pct"]``.
        truth_grid: the grid the truth atmospheres were realised on (z at its nodes, linear
            in between; the built-in model's ``TRUTH_GRID``, 250 m), which the 1 Hz bound
            accounts for; ``None``: a continuous Gauss-Markov truth (a looser bound where
            samples are dense, 1.2-1.3x at the end of flight).
        bayes: also run, at each case's guidance start, the Bayes estimator that does not know
            the case's dust and wave offset (``rhoguide.atmosphere.posterior``; prior from the
            data set's campaign, ``dispersion_prior``; skipped when there is none): its
            realised error goes to ``extra["bayes_at_guidance_start_pct"]`` with the network's
            ratio to it, its posterior-expected error beside it. That, not the known-parameter
            bound, is the best any estimator fed these measurements can do.
    """
    import torch

    ds = dataset if cases is None else dataset.isel(case=np.asarray(cases))
    model.eval()
    feats = np.asarray(ds["features"].values, dtype=np.float64)
    lengths = np.asarray(ds["length"].values).astype(np.int64)
    gs = np.asarray(ds["guidance_start"].values).astype(np.int64)
    rho = np.asarray(ds["truth_density"].values, dtype=np.float64)
    n, t_max, _ = feats.shape
    n_alt = rho.shape[1]
    err_sum = np.zeros((t_max, n_alt))
    count = np.zeros(t_max, np.int64)
    at_gs = np.full((n, n_alt), np.nan)
    at_end = np.full((n, n_alt), np.nan)
    order = np.argsort(lengths, kind="stable")
    spread = getattr(model, "spread_head", None) is not None
    band_sum = np.zeros((t_max, n_alt)) if spread else None
    q68 = model.spread_q68.cpu().numpy() if spread else None
    with torch.inference_mode():
        for b in range(0, n, batch_size):
            idx = order[b : b + batch_size]
            tb = int(lengths[idx].max())
            valid = np.arange(tb)[None, :] < lengths[idx, None]
            if band_sum is not None:
                eta, ls, _ = model.predict_with_spread(feats[idx, :tb])
                half = (np.exp(q68 * np.exp(ls)) - 1.0) * 100.0
                band_sum[:tb] += np.where(valid[:, :, None], half, 0.0).sum(axis=0)
            else:
                eta = model(feats[idx, :tb]).cpu().numpy()  # (B, tb, 39) float64
            err = np.abs(10.0 ** (-(eta**2)) / rho[idx, None, :] - 1.0) * 100.0
            err_sum[:tb] += np.where(valid[:, :, None], err, 0.0).sum(axis=0)
            count[:tb] += valid.sum(axis=0)
            rows = np.arange(idx.size)
            at_end[idx] = err[rows, lengths[idx] - 1]
            has = gs[idx] >= 0
            at_gs[idx[has]] = err[rows[has], gs[idx][has]]
    with np.errstate(invalid="ignore", divide="ignore"):
        error_pct = err_sum / count[:, None]
    error_pct[count == 0] = np.nan
    band68 = None
    if band_sum is not None:
        from rhoguide.learning.uncertainty import coverage, spread_samples

        with np.errstate(invalid="ignore", divide="ignore"):
            band68 = band_sum / count[:, None]
        band68[count == 0] = np.nan
        cov = coverage(model, spread_samples(model, ds, stride=1))
        spread_extra = {"spread_coverage": cov["bands"]}
    else:
        spread_extra = {}
    has_gs = gs >= 0
    alt = feats[:, :, 0] - _r_mars()  # (n, T), NaN padded
    valid = np.arange(t_max)[None, :] < lengths[:, None]
    alt = np.where(valid, alt, np.nan)
    bound, irr_step, extra = None, None, {}
    rows = np.flatnonzero(has_gs)
    h_gs = alt[rows, gs[rows]]
    p_gs = None  # the bound at each case's guidance start (n_gs, 39)
    known = _rpscale(ds) if rpscale is None else rpscale
    if irreducible and known is None:
        irreducible = False
        extra["irreducible_skipped"] = ("the data set records no perturbation scale (rpscale) "
                                        "and none was given: no ideal-predictor bound")
    if irreducible:
        # per case: a mixture data set holds cases at several perturbation scales, each with
        # its own bound (a single scale broadcasts)
        scales = np.broadcast_to(np.asarray(known, dtype=np.float64).ravel()
                                 if np.ndim(known) else np.float64(known), (n,))
        scales = np.where(np.isfinite(scales), scales, float(np.nanmean(scales)))
        rps = float(np.mean(scales))
        per = np.empty((n, t_max, n_alt))
        for r in np.unique(scales):
            sel = scales == r
            per[sel] = _sampled_irreducible(float(r), alt[sel], irreducible_samples,
                                            truth_grid)  # (n_r, T, 39)
        with np.errstate(invalid="ignore", divide="ignore"):
            irr_step = np.where(valid[:, :, None], per, 0.0).sum(axis=0) / count[:, None]
        irr_step[count == 0] = np.nan
        extra["irreducible_at_end_pct"] = [
            round(float(v), 6) for v in per[np.arange(n), lengths - 1].mean(axis=0)
        ]
        if rows.size:
            p_gs = per[rows, gs[rows]]
            bound = p_gs.mean(axis=0)
            alt_bins = np.arange(0.0, 140e3 + 1.0, 1e3)
            cont = np.empty((rows.size, n_alt))
            for r in np.unique(scales[rows]):
                sel = scales[rows] == r
                cont[sel] = _lookup(_irreducible_table(float(r), alt_bins, irreducible_samples),
                                    alt_bins, h_gs[sel])
            extra["irreducible_continuous_at_guidance_start_pct"] = [
                round(float(v), 6) for v in cont.mean(axis=0)
            ]
        extra["perturbation_scale"] = rps
    b_gs = None  # the Bayes estimator's realised error at guidance start (n_gs, 39)
    prior = dispersion_prior(ds) if (bayes and rows.size) else None
    if prior is not None:
        from rhoguide.atmosphere.posterior import posterior_predictive_error
        from rhoguide.learning.measured import measured_log_density

        upto = np.arange(t_max)[None, :] <= gs[rows, None]
        pb = posterior_predictive_error(
            np.where(upto, alt[rows], np.nan),
            np.where(upto, measured_log_density(feats[rows]), np.nan),
            TARGET_ALTITUDES_M, prior, truth_density=rho[rows], n_draws=bayes_draws,
            grid=truth_grid)
        assert pb.realised_pct is not None
        b_gs = pb.realised_pct
        bayes_mean = b_gs.mean(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio_b = np.nanmean(at_gs[rows], axis=0) / bayes_mean
        extra["bayes_at_guidance_start_pct"] = [round(float(v), 6) for v in bayes_mean]
        extra["bayes_expected_at_guidance_start_pct"] = [
            round(float(v), 6) for v in pb.expected_pct.mean(axis=0)]
        extra["ratio_to_bayes_at_guidance_start"] = [round(float(v), 6) for v in ratio_b]
        extra["max_ratio_to_bayes_at_guidance_start"] = float(np.nanmax(ratio_b))
        extra["posterior_dust_sd_mean"] = float(np.mean(pb.dust_sd))
        extra["posterior_wave_sd_mean"] = float(np.mean(pb.wave_sd))
    if rows.size:
        flown = TARGET_ALTITUDES_M[None, :] >= h_gs[:, None]  # (n_gs, 39) reconstruction
        e_gs = at_gs[rows]
        extra["median_guidance_start_altitude_km"] = float(np.median(h_gs) / 1e3)
        for name, sel in (("reconstruction", flown), ("prediction", ~flown)):
            extra[f"{name}_at_guidance_start_pct"] = _mean_or_nan(e_gs[sel])
            if p_gs is not None:
                extra[f"irreducible_{name}_at_guidance_start_pct"] = _mean_or_nan(p_gs[sel])
            if b_gs is not None:
                extra[f"bayes_{name}_at_guidance_start_pct"] = _mean_or_nan(b_gs[sel])
    ev = DensityEvaluation(
        altitude_m=TARGET_ALTITUDES_M.copy(), step_index=np.arange(t_max), error_pct=error_pct,
        count=count,
        at_guidance_start_pct=np.nanmean(at_gs[has_gs], axis=0) if has_gs.any()
        else np.full(n_alt, np.nan),
        at_end_pct=np.nanmean(at_end, axis=0), n_cases=n, irreducible_pct=bound,
        irreducible_step_pct=irr_step, band68_step_pct=band68,
        extra={"median_guidance_start_step": int(np.median(gs[has_gs])) if has_gs.any() else -1,
               **extra, **spread_extra},
    )
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        alt_traj = feats[:n_trajectories, :, 0] - _r_mars()
        ev.figure = plot_error(ev, alt_traj, out / "density_error.png")
    return ev


def _mean_or_nan(a: np.ndarray) -> float:
    return float(np.mean(a)) if a.size else float("nan")


def _r_mars() -> float:
    from rhoguide.constants import R_MARS

    return R_MARS


def plot_error(ev: DensityEvaluation, trajectories_alt_m: np.ndarray, path: Path) -> Path:
    """Fig. 6: contour + slices (``rhoguide.learning.figures.plot_density_error``)."""
    gs_step = int(ev.extra.get("median_guidance_start_step", -1))
    # the last slice: the latest step at which at least half of the cases are still in flight
    # (beyond it the mean is over a handful of cases and says little)
    enough = ev.count >= max(1.0, 0.5 * float(ev.count.max(initial=0)))
    last = int(np.max(np.flatnonzero(enough))) if enough.any() else 0
    slices = sorted({0, max(gs_step, 0), last // 2, last})
    from rhoguide.learning.figures import plot_density_error

    return plot_density_error(
        ev.error_pct, ev.step_index, ev.altitude_m, path,
        trajectories_alt_m=trajectories_alt_m, guidance_start_step=gs_step,
        slices=slices, irreducible_pct=ev.irreducible_step_pct, band_pct=ev.band68_step_pct,
    )
