"""Calibrated density uncertainty for the LSTM: a spread head and its band multipliers.

The network predicts eta at the 39 target altitudes; the *spread head* predicts, from the same
last-layer hidden state, the 1-sigma of the network's own ln-density error at each of them,
ln sigma = W h + b (``DensityLSTM.spread_head``). It is fitted after training, with the
network frozen, by the Gaussian negative log-likelihood of the errors

    e = ln rho_hat - ln rho_true

on flights the network did not train on (every ``stride``-th step from guidance start to the
end of each flight). The errors of a network on atmospheres unlike its training set are
heavy-tailed, so the nominal bands are not +-1 and +-1.96 sigma: per altitude band
(``BANDS_KM``) the half-widths ``q68 sigma`` and ``q95 sigma`` use the empirical 68 % and 95 %
quantiles of |e| / sigma on the calibration flights (split-conformal calibration;
``calibrate_bands``). The density band at level p is then rho_hat exp(+-q_p sigma).

The bands are meant for atmospheres that no calibration flight came from, and a head fitted on
a source knows that source's error scale better than it knows a new one's. So by default
(``cross_source=True``) the quantiles are *cross-source*: each source's |e| / sigma is taken
under a head fitted on the other sources only (a jackknife over sources, the conformal
analogue of leave-one-source-out), and the pooled quantiles then cover the spread between
sources as well as the scatter within one. ``docs/robustness.md`` ("Calibrated density
bands") has the measured effect on held-out real sources.

Sources are weighted equally in both fits (each source's samples carry weight 1 / its count),
so a large set does not dominate. :func:`coverage` reports the share of truths inside each
band, per altitude band, on any data set; :func:`leave_one_source_out` runs the
leave-one-source-out protocol (fit on all sources but one, report coverage on the one left
out); ``rhoguide calibrate`` runs both from the command line.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from rhoguide.constants import R_MARS
from rhoguide.learning.dataset import TARGET_ALTITUDES_M

#: Altitude bands [km] of the target altitudes over which the band multipliers are calibrated
#: and coverage is reported (the target grid spans 4..80 km).
BANDS_KM: tuple[tuple[float, float], ...] = ((4.0, 20.0), (20.0, 40.0), (40.0, 60.0),
                                             (60.0, 80.0))
#: The nominal levels of the two bands.
LEVELS: tuple[float, float] = (0.68, 0.95)
#: Bounds on ln sigma (ln-density units): 0.25 % .. 7.4x, far outside anything fitted.
LOG_SIGMA_MIN, LOG_SIGMA_MAX = -6.0, 2.0
_LN10 = float(np.log(10.0))


#: Inputs of the spread head beside the hidden state (``spread_extra_sequence``).
SPREAD_EXTRA: tuple[str, ...] = ("deviation_mean", "deviation_abs_mean",
                                 "deviation_highpass_rms", "altitude_100km")
#: Gain of the exponential moving average that ``spread_extra_sequence`` subtracts from the
#: deviation (a time constant of 10 steps: ~1-3 km of descent, well inside GRAM's 8.1 km
#: correlation length, so the high-pass part is the perturbation's small-scale roughness).
HIGHPASS_GAIN = 0.1


def _deviation(x: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
    if reference is None:
        return np.full(x.shape[:-1], np.nan)
    from rhoguide.learning.measured import density_deviation

    return density_deviation(x, reference)


def spread_extra_sequence(x_raw: np.ndarray, reference: np.ndarray | None) -> np.ndarray:
    """The spread head's extra inputs (..., T, 4) after every step of raw sequences (..., T, 10).

    From the measured log10-density deviation d from the training trend: its running mean and
    |running mean| (how far this atmosphere lies from those trained on) and the running RMS of
    its high-pass part d - EMA(d) (``HIGHPASS_GAIN``; the amplitude of the small-scale
    perturbation, which sets the error of the prediction below the vehicle); then the
    vehicle altitude in units of 100 km. Zero before the first measurement, and the deviation
    features are always 0 for a model without a reference trend. Causal: step t uses steps
    0..t only; :class:`SpreadExtraState` is the same computation one step at a time.
    """
    x = np.asarray(x_raw, dtype=np.float64)
    lead = x.shape[:-2]
    t_max = x.shape[-2]
    state = SpreadExtraState(reference)
    flat = x.reshape((-1, t_max, x.shape[-1]))
    state.reset(flat.shape[0])
    out = np.empty((flat.shape[0], t_max, len(SPREAD_EXTRA)))
    for t in range(t_max):
        out[:, t] = state.step(flat[:, t])
    return out.reshape((*lead, t_max, len(SPREAD_EXTRA)))


class SpreadExtraState:
    """Streaming :func:`spread_extra_sequence` for N cases (one raw measurement row a step)."""

    def __init__(self, reference: np.ndarray | None) -> None:
        self.reference = reference
        self.reset(0)

    def reset(self, n: int) -> None:
        self.n = np.zeros(n)
        self.s1 = np.zeros(n)
        self.hp2 = np.zeros(n)
        self.ema = np.full(n, np.nan)
        self.current = np.zeros((n, len(SPREAD_EXTRA)))

    def step(self, x_raw: np.ndarray, rows: np.ndarray | slice | None = None,
             deviation: np.ndarray | None = None) -> np.ndarray:
        """Advance the rows ``rows`` (all when None); returns the current extras (N, 4).
        ``deviation``: the measured deviation of every row (N,), when the caller has it."""
        x = np.asarray(x_raw, dtype=np.float64)
        sel = slice(None) if rows is None else rows
        d = _deviation(x[sel], self.reference) if deviation is None else deviation[sel]
        ok = np.isfinite(d)
        ema = self.ema[sel]
        first = ok & ~np.isfinite(ema)
        hp = np.where(ok & ~first, d - ema, 0.0)
        ema = np.where(first, d, np.where(ok, ema + HIGHPASS_GAIN * hp, ema))
        self.ema[sel] = ema
        self.n[sel] += ok
        self.s1[sel] += np.where(ok, d, 0.0)
        self.hp2[sel] += hp * hp
        n = self.n[sel]
        mean = np.where(n > 0, self.s1[sel] / np.maximum(n, 1), 0.0)
        rms = np.where(n > 0, np.sqrt(self.hp2[sel] / np.maximum(n, 1)), 0.0)
        alt = np.nan_to_num((x[sel, 0] - R_MARS) / 1e5, nan=0.0)
        self.current[sel] = np.stack([mean, np.abs(mean), rms, alt], axis=-1)
        return self.current


def band_index(altitudes_m: np.ndarray = TARGET_ALTITUDES_M) -> np.ndarray:
    """Index into ``BANDS_KM`` of each target altitude (the top edge belongs to the top band)."""
    hk = np.asarray(altitudes_m, dtype=float) / 1e3
    idx = np.full(hk.shape, -1, dtype=np.int64)
    for b, (lo, hi) in enumerate(BANDS_KM):
        last = b == len(BANDS_KM) - 1
        idx[(hk >= lo) & ((hk < hi) | (last & (hk <= hi)))] = b
    return idx


@dataclass
class SpreadSamples:
    """Network errors at sampled steps of a set of flights.

    Attributes:
        error: (n, M) e = ln rho_hat - ln rho_true at the target altitudes.
        hidden: (n, H + 4) the spread head's inputs at the same steps: the last LSTM layer's
            output and the ``SPREAD_EXTRA`` features.
        log_sigma: (n, M) the spread head's ln sigma there (NaN without a head).
        ahead: (n, M) target altitude below the vehicle (a prediction, not a reconstruction).
        weight: (n,) sample weight (1 / samples of the source, so each source weighs 1).
        source: a name for reports.
    """

    error: np.ndarray
    hidden: np.ndarray
    log_sigma: np.ndarray
    ahead: np.ndarray
    weight: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return int(self.error.shape[0])


def spread_samples(model: Any, dataset: xr.Dataset, stride: int = 5, batch_size: int = 128,
                   source: str = "") -> SpreadSamples:
    """Fly the frozen network over ``dataset`` (from ``build_dataset``) and collect its errors
    at every ``stride``-th step from each case's guidance start (step 0 when guidance never
    started) to its last step."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    model.eval()
    feats = np.asarray(dataset["features"].values, dtype=np.float64)
    lengths = np.asarray(dataset["length"].values).astype(np.int64)
    gs = np.maximum(np.asarray(dataset["guidance_start"].values).astype(np.int64), 0)
    ln_rho = np.log(np.asarray(dataset["truth_density"].values, dtype=np.float64))
    errs, hids, sigs, aheads = [], [], [], []
    for b in range(0, feats.shape[0], batch_size):
        idx = np.arange(b, min(b + batch_size, feats.shape[0]))
        tb = int(lengths[idx].max())
        eta_np, hid = model.spread_features(feats[idx, :tb])
        ls = log_sigma(model, hid) if model.spread_head is not None else None
        for k, i in enumerate(idx):
            steps = np.arange(min(gs[i], lengths[i] - 1), lengths[i], stride)
            e = np.maximum(eta_np[k, steps], 0.0)
            errs.append(-(e * e) * _LN10 - ln_rho[i][None, :])
            hids.append(hid[k, steps])
            sigs.append(ls[k, steps] if ls is not None
                        else np.full((steps.size, ln_rho.shape[1]), np.nan))
            h_veh = feats[i, steps, 0] - R_MARS
            aheads.append(TARGET_ALTITUDES_M[None, :] < h_veh[:, None])
    error = np.concatenate(errs)
    n = error.shape[0]
    return SpreadSamples(error, np.concatenate(hids), np.concatenate(sigs),
                         np.concatenate(aheads), np.full(n, 1.0 / max(n, 1)), source)


def _pool(samples: Sequence[SpreadSamples]) -> SpreadSamples:
    if not samples:
        raise ValueError("no samples to pool")
    return SpreadSamples(
        np.concatenate([s.error for s in samples]), np.concatenate([s.hidden for s in samples]),
        np.concatenate([s.log_sigma for s in samples]),
        np.concatenate([s.ahead for s in samples]),
        np.concatenate([s.weight for s in samples]), "+".join(s.source for s in samples))


def fit_spread(model: Any, samples: Sequence[SpreadSamples], l2: float = 1e-3,
               iterations: int = 200) -> dict[str, float]:
    """Fit the spread head (added if missing) by weighted Gaussian NLL of the errors, the
    network frozen; L2 penalty ``l2`` on the weights (not the bias). Refreshes the samples'
    ``log_sigma``. Returns the final mean NLL and the mean fitted sigma."""
    import torch

    if model.spread_head is None:
        model.add_spread_head()
    pool = _pool(samples)
    dev = model.target_mean.device
    # the head is fitted on z-scored inputs (the L2 penalty then weighs every input alike:
    # the extras are ~1e-2 in size, the hidden state ~1) and folded back into W, b at the end
    mu = pool.hidden.mean(axis=0)
    sd = pool.hidden.std(axis=0)
    sd = np.where(sd > 1e-12, sd, 1.0)
    h = torch.as_tensor((pool.hidden - mu) / sd, dtype=torch.float64, device=dev)
    e2 = torch.as_tensor(pool.error**2, dtype=torch.float64, device=dev)
    w = torch.as_tensor(pool.weight / pool.weight.sum(), dtype=torch.float64, device=dev)
    m = e2.shape[1]
    # start from the per-altitude log RMS error: the head then only learns the variation
    rms = np.sqrt(np.average(pool.error**2, axis=0, weights=pool.weight))
    weight = torch.zeros((m, h.shape[1]), dtype=torch.float64, device=dev, requires_grad=True)
    bias = torch.as_tensor(np.log(np.maximum(rms, 1e-3)), dtype=torch.float64,
                           device=dev).clone().requires_grad_(True)
    opt = torch.optim.LBFGS([weight, bias], lr=1.0, max_iter=iterations,
                            line_search_fn="strong_wolfe")

    def nll() -> torch.Tensor:
        ls = (h @ weight.T + bias).clamp(LOG_SIGMA_MIN, LOG_SIGMA_MAX)
        per = ls + 0.5 * e2 * torch.exp(-2.0 * ls)
        return (per.mean(dim=1) * w).sum() + l2 * (weight**2).sum()

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = nll()
        loss.backward()
        return loss

    with torch.enable_grad():
        opt.step(closure)
    with torch.no_grad():
        final = float(nll())
        w_fit = weight.detach().cpu().numpy() / sd[None, :]
        b_fit = bias.detach().cpu().numpy() - w_fit @ mu
        head = model.spread_head
        head.weight.copy_(torch.as_tensor(w_fit, dtype=head.weight.dtype))
        head.bias.copy_(torch.as_tensor(b_fit, dtype=head.bias.dtype))
    for s in samples:
        s.log_sigma = log_sigma(model, s.hidden)
    sig = np.exp(_pool(samples).log_sigma)
    return {"nll": final, "mean_sigma": float(np.mean(sig))}


def log_sigma(model: Any, hidden: np.ndarray) -> np.ndarray:
    """The spread head's ln sigma (..., M) at its inputs ``hidden`` (..., H + 4), clipped to
    [LOG_SIGMA_MIN, LOG_SIGMA_MAX]."""
    w = model.spread_head.weight.detach().double().cpu().numpy()
    b = model.spread_head.bias.detach().double().cpu().numpy()
    return np.clip(hidden @ w.T + b, LOG_SIGMA_MIN, LOG_SIGMA_MAX)


def _weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    order = np.argsort(x)
    cw = np.cumsum(w[order])
    cw /= cw[-1]
    return float(x[order][min(int(np.searchsorted(cw, q)), x.size - 1)])


#: LBFGS iterations of the heads that cross-source calibration fits on all sources but one
#: (the mean NLL is within 1e-3 of the 200-iteration fit after 50; 60 keeps a margin).
CROSS_SOURCE_ITERATIONS = 60


def _cross_source_z(model: Any, samples: Sequence[SpreadSamples],
                    iterations: int = CROSS_SOURCE_ITERATIONS) -> np.ndarray:
    """|e| / sigma of every sample set under a copy of ``model`` whose spread head is fitted
    on all the other sets (pooled in the order of ``samples``)."""
    import copy

    zs = []
    for k, held in enumerate(samples):
        m = copy.deepcopy(model)
        others = [copy.copy(s) for j, s in enumerate(samples) if j != k]
        fit_spread(m, others, iterations=iterations)
        zs.append(np.abs(held.error) / np.exp(log_sigma(m, held.hidden)))
    return np.concatenate(zs)


def calibrate_bands(model: Any, samples: Sequence[SpreadSamples],
                    cross_source: bool = False) -> dict[str, list[float]]:
    """Set ``spread_q68``/``spread_q95`` per altitude band: the weighted 68 % and 95 %
    quantiles of |e| / sigma over the samples' target altitudes in the band.

    sigma is the model's own (fitted) spread head, or with ``cross_source`` (two or more
    sample sets) the head refitted on all sets but the one the sample comes from
    (:data:`CROSS_SOURCE_ITERATIONS`; the model's head is left as it is)."""
    import torch

    pool = _pool(samples)
    if np.isnan(pool.log_sigma).any():
        raise ValueError("samples lack log_sigma: fit the spread head first (fit_spread)")
    if cross_source and len(samples) >= 2:
        z = _cross_source_z(model, samples)
    else:
        z = np.abs(pool.error) / np.exp(pool.log_sigma)
    bands = band_index()
    q68 = np.ones(TARGET_ALTITUDES_M.size)
    q95 = np.full(TARGET_ALTITUDES_M.size, 1.959964)
    per_band = {"q68": [], "q95": []}
    for b in range(len(BANDS_KM)):
        cols = bands == b
        zb = z[:, cols].ravel()
        wb = np.repeat(pool.weight, int(cols.sum()))
        q68[cols] = _weighted_quantile(zb, wb, LEVELS[0])
        q95[cols] = _weighted_quantile(zb, wb, LEVELS[1])
        per_band["q68"].append(float(q68[cols][0]))
        per_band["q95"].append(float(q95[cols][0]))
    with torch.no_grad():
        model.spread_q68.copy_(torch.as_tensor(q68, dtype=torch.float64))
        model.spread_q95.copy_(torch.as_tensor(q95, dtype=torch.float64))
    return per_band


def coverage(model: Any, samples: SpreadSamples) -> dict[str, Any]:
    """Share of truths inside the model's 68 % and 95 % bands per altitude band, over all
    sampled target altitudes and over those ahead of (below) the vehicle only."""
    if model.spread_head is None:
        raise ValueError("this model has no spread head")
    ls = log_sigma(model, samples.hidden)
    sig = np.exp(ls)
    q68 = model.spread_q68.cpu().numpy()
    q95 = model.spread_q95.cpu().numpy()
    in68 = np.abs(samples.error) <= q68[None, :] * sig
    in95 = np.abs(samples.error) <= q95[None, :] * sig
    bands = band_index()
    out: dict[str, Any] = {"source": samples.source, "samples": len(samples), "bands": []}
    for b, (lo, hi) in enumerate(BANDS_KM):
        cols = bands == b
        row: dict[str, Any] = {"band_km": [lo, hi]}
        for name, sel in (("all", np.ones_like(samples.ahead[:, cols])),
                          ("ahead", samples.ahead[:, cols])):
            k = int(sel.sum())
            row[f"cover68_{name}"] = float(in68[:, cols][sel].mean()) if k else None
            row[f"cover95_{name}"] = float(in95[:, cols][sel].mean()) if k else None
            row[f"n_{name}"] = k
        row["median_halfwidth68_pct"] = float(
            np.median((np.exp(q68[cols][None, :] * sig[:, cols]) - 1.0) * 100.0))
        out["bands"].append(row)
    return out


def band_log_density(log_density: np.ndarray, log_sigma: np.ndarray, q: np.ndarray,
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) ln rho of a band: ln rho_hat -+ q sigma (same shapes)."""
    half = np.asarray(q) * np.exp(np.asarray(log_sigma))
    return log_density - half, log_density + half


def fit_and_calibrate(model: Any, samples: Sequence[SpreadSamples],
                      cross_source: bool = True) -> Any:
    """A copy of ``model`` with its spread head fitted (:func:`fit_spread`) and its band
    multipliers calibrated (:func:`calibrate_bands`, cross-source by default) on ``samples``;
    ``model`` is unchanged and each sample set keeps the log_sigma of the copy."""
    import copy

    m = copy.deepcopy(model)
    fit_spread(m, samples)
    calibrate_bands(m, samples, cross_source=cross_source)
    return m


def leave_one_source_out(model: Any, samples: Mapping[str, SpreadSamples],
                         never_held: Callable[[str], bool] = lambda name: False,
                         cross_source: bool = True) -> list[dict[str, Any]]:
    """Coverage on each source held out from the fit: for every name (except those
    ``never_held``) the head is fitted and calibrated (:func:`fit_and_calibrate`, with
    ``cross_source``) on all the other sources and its coverage measured on the one left out.
    One row per held-out source (``coverage``'s dict plus ``held_out``)."""
    import copy

    rows = []
    for held in samples:
        if never_held(held):
            continue
        # shallow copies: the fit refreshes the samples' log_sigma, the caller's are kept
        fitted = fit_and_calibrate(model, [copy.copy(s) for n, s in samples.items()
                                           if n != held], cross_source=cross_source)
        rows.append({"held_out": held, **coverage(fitted, samples[held])})
    return rows


def coverage_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """A Markdown table of coverage rows: per source, the 68 % / 95 % shares per band."""
    head = "| source | " + " | ".join(f"{lo:g}-{hi:g} km 68 / 95 %" for lo, hi in BANDS_KM)
    lines = [head + " |", "|---|" + "---|" * len(BANDS_KM)]
    for r in rows:
        cells = [f"{100 * b['cover68_all']:.1f} / {100 * b['cover95_all']:.1f}"
                 for b in r["bands"]]
        lines.append(f"| {r.get('held_out', r.get('source', ''))} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def save_banded(path: str | os.PathLike[str], model: Any, meta: Mapping[str, Any],
                calibration: Mapping[str, Any]) -> Path:
    """Write a calibrated ``model`` as a checkpoint carrying the metadata ``meta`` of the one
    it came from (training config, history, split, best epoch) and ``spread_calibration``."""
    from rhoguide.learning.model import save_checkpoint

    regenerated = ("model_config", "format", "format_version", "state_dict", "training_config",
                   "history", "epoch", "optimizer_state", "rhoguide_version", "torch_version")
    keep = {k: v for k, v in meta.items() if k not in regenerated}
    keep["spread_calibration"] = dict(calibration)
    return save_checkpoint(path, model, config=meta.get("training_config", {}),
                           history=meta.get("history", {}), epoch=int(meta.get("epoch", 0)),
                           **keep)
