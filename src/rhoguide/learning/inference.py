"""Streaming (one step at a time) inference of a trained ``DensityLSTM`` for N cases at once.

In the closed loop the LSTM state is carried forward one 1 Hz step per call for every case in
flight (docs/design.md s.5); re-running the whole sequence at each call is 100-150x dearer.
``NumpyLSTMStepper`` is the one the estimator uses (no torch dispatch overhead, which dominates
at small N); it reads the network as plain arrays (``rhoguide.learning.export.ModelArrays``,
from a torch model or an exported ``.npz``) and never imports torch. ``TorchLSTMStepper`` is
kept for comparison (``benchmarks/bench_lstm.py``).
"""

from __future__ import annotations

from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from rhoguide.learning.export import ModelArrays, arrays_from_model
from rhoguide.learning.measured import (
    MeasuredBaseline,
    density_deviation,
    log_density_to_eta,
)
from rhoguide.learning.spec import model_inputs
from rhoguide.learning.uncertainty import LOG_SIGMA_MAX, LOG_SIGMA_MIN, SpreadExtraState

if TYPE_CHECKING:
    from rhoguide.learning.model import DensityLSTM

#: Rows of every matrix product of a step. BLAS rounds a row's float32 dot products
#: differently with the number and position of the rows multiplied with it, so a chunk is
#: stepped in blocks of 50 cases (each block, or its active rows, one set of products): a
#: case flies bit for bit alike in any chunk whose size is a multiple of 50 (the campaign
#: chunk sizes, ``campaign.config.auto_chunk_size``), as in the chunks of 50 that
#: campaigns used before choosing their size.
BLOCK_ROWS = 50


def row_blocks(n: int) -> list[slice]:
    """The ``BLOCK_ROWS`` row blocks of a chunk of ``n`` cases (one, possibly empty, for
    ``n`` <= 50)."""
    return [slice(b, min(b + BLOCK_ROWS, n)) for b in range(0, max(n, 1), BLOCK_ROWS)]


def _sigmoid(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    # 0.5 * (1 + tanh(x/2)): exact identity, no overflow, one transcendental
    out = np.multiply(x, 0.5, out=out)
    np.tanh(out, out=out)
    out += 1.0
    out *= 0.5
    return out


class NumpyLSTMStepper:
    """NumPy copy of a trained ``DensityLSTM`` that advances (h, c) of N cases one step a call.

    Measured against the torch float32 full-sequence forward of the trained quick model over
    300 steps: max |d eta| 1e-7 with ``dtype`` float32, 1.6e-7 with float64 (torch itself
    rounds to float32); float32 is 2-2.5x faster (``benchmarks/bench_lstm.py``), and is what
    ``LSTMEstimator`` uses. Gates in torch's order (i, f, g, o); b = b_ih + b_hh.
    """

    def __init__(self, model: DensityLSTM | ModelArrays, dtype: Any = np.float64) -> None:
        arrays = model if isinstance(model, ModelArrays) else arrays_from_model(model)
        st = arrays.state
        cfg = arrays.config
        self.dtype = np.dtype(dtype)
        dt = self.dtype
        self.hidden = cfg.hidden
        self.n_outputs = cfg.n_outputs
        self._w_ih: list[np.ndarray] = []
        self._w_hh: list[np.ndarray] = []
        self._b: list[np.ndarray] = []
        for i in range(cfg.layers):
            pre = f"lstms.{i}."
            self._w_ih.append(_f64(st[pre + "weight_ih_l0"]).T.astype(dt))
            self._w_hh.append(_f64(st[pre + "weight_hh_l0"]).T.astype(dt))
            # summed in the stored precision (float32), as torch sums them
            b = np.asarray(st[pre + "bias_ih_l0"]) + np.asarray(st[pre + "bias_hh_l0"])
            self._b.append(_f64(b).astype(dt))
        self._w_out = _f64(st["head.weight"]).T.astype(dt)
        self._b_out = _f64(st["head.bias"]).astype(dt)
        ref = arrays.reference
        self._reference = None if ref is None else np.array(ref, dtype=np.float64)
        self._inputs = partial(model_inputs, inputs=cfg.inputs, reference=self._reference)
        self.baseline = _make_baseline(arrays)
        self._f_mean = _f64(st["feature_mean"])
        self._f_std = _f64(st["feature_std"])
        self._t_mean = _f64(st["target_mean"])
        self._t_std = _f64(st["target_std"])
        self.has_spread = bool(cfg.spread)
        if self.has_spread:
            self._w_sig = _f64(st["spread_head.weight"]).T
            self._b_sig = _f64(st["spread_head.bias"])
            self.q68 = _f64(st["spread_q68"])
            self.q95 = _f64(st["spread_q95"])
            self._extra = SpreadExtraState(ref)
        self.reset(0)

    def reset(self, n: int) -> None:
        """Zero state for ``n`` cases; the current output is the training-mean profile."""
        self.n = int(n)
        layers = len(self._w_ih)
        self.h = [np.zeros((n, self.hidden), self.dtype) for _ in range(layers)]
        self.c = [np.zeros((n, self.hidden), self.dtype) for _ in range(layers)]
        self.steps = np.zeros(n, np.int64)
        self.eta = np.tile(self._t_mean, (n, 1))
        if self.baseline is not None:
            self.baseline.reset(n)
            self.eta += log_density_to_eta(self.baseline.current())
        #: ln sigma (N, M) of the ln-density error from the spread head (None without one);
        #: before the first step, that of a zero hidden state
        self.log_sigma: np.ndarray | None = None
        if self.has_spread:
            self._extra.reset(n)
            self.log_sigma = np.tile(
                self._spread(np.zeros((1, self.hidden), self.dtype), np.zeros((1, 4))), (n, 1))

    def _spread(self, top: np.ndarray, extra: np.ndarray) -> np.ndarray:
        phi = np.concatenate([top.astype(np.float64), extra], axis=1)
        ls = phi @ self._w_sig + self._b_sig
        return np.clip(ls, LOG_SIGMA_MIN, LOG_SIGMA_MAX)

    def _advance(self, x: np.ndarray, h: list[np.ndarray], c: list[np.ndarray]) -> np.ndarray:
        inp = x
        hd = self.hidden
        for layer in range(len(h)):
            gates = inp @ self._w_ih[layer]
            gates += h[layer] @ self._w_hh[layer]
            gates += self._b[layer]
            # in place, the input and forget gates together (adjacent columns)
            _sigmoid(gates[:, : 2 * hd], out=gates[:, : 2 * hd])
            np.tanh(gates[:, 2 * hd : 3 * hd], out=gates[:, 2 * hd : 3 * hd])
            _sigmoid(gates[:, 3 * hd :], out=gates[:, 3 * hd :])
            i, f = gates[:, :hd], gates[:, hd : 2 * hd]
            g, o = gates[:, 2 * hd : 3 * hd], gates[:, 3 * hd :]
            c_new = f * c[layer] + i * g
            h_new = o * np.tanh(c_new)
            c[layer] = c_new
            h[layer] = h_new
            inp = h_new
        self._top = inp
        y = inp @ self._w_out + self._b_out
        return y.astype(np.float64) * self._t_std + self._t_mean

    def step(self, x_raw: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """Feed one raw measurement row per case ``(N, 10)``; only ``active`` rows advance.
        Returns eta ``(N, 39)`` (float64; inactive rows keep their last output)."""
        raw = np.asarray(x_raw, dtype=np.float64)
        base = None if self.baseline is None else self.baseline.step(raw, active)
        # the measured deviation, once for the inputs and the spread features
        dev = None if self._reference is None else density_deviation(raw, self._reference)
        x_in = self._inputs(raw, deviation=dev)
        xn = np.nan_to_num((x_in - self._f_mean) / self._f_std, nan=0.0).astype(self.dtype)
        act = None if active is None else np.asarray(active, dtype=bool)
        # the spread head's extra features are per row (no products): one call for the chunk
        extra = None if self.log_sigma is None else self._extra.step(
            raw, None if act is None or act.all() else np.flatnonzero(act), dev)
        for sl in row_blocks(xn.shape[0]):
            self._step_block(sl, xn, base, extra, act)
        return self.eta

    def _step_block(self, sl: slice, xn: np.ndarray, base: np.ndarray | None,
                    extra: np.ndarray | None, active: np.ndarray | None) -> None:
        """One step of the rows ``sl`` (at most ``BLOCK_ROWS``): the whole block when all of
        it is active, else its active rows, each as one set of matrix products; ``extra``:
        the spread head's extra features of every row, already advanced."""
        if active is None or bool(np.all(active[sl])):
            if sl.start == 0 and sl.stop == xn.shape[0]:  # the whole chunk: no copies
                self.eta = self._advance(xn, self.h, self.c)
                if base is not None:
                    self.eta += log_density_to_eta(base)
                if extra is not None:
                    self.log_sigma = self._spread(self._top, extra)
                self.steps += 1
                return
            idx: slice | np.ndarray = sl
        else:
            idx = sl.start + np.flatnonzero(active[sl])
            if idx.size == 0:
                return
        h = [a[idx] for a in self.h]
        c = [a[idx] for a in self.c]
        eta = self._advance(xn[idx], h, c)
        if base is not None:
            eta += log_density_to_eta(base[idx])
        self.eta[idx] = eta
        if extra is not None and self.log_sigma is not None:
            self.log_sigma[idx] = self._spread(self._top, extra[idx])
        for layer in range(len(h)):
            self.h[layer][idx] = h[layer]
            self.c[layer][idx] = c[layer]
        self.steps[idx] += 1


class TorchLSTMStepper:
    """The same streaming step with the model's own ``nn.LSTM`` modules (``inference_mode``)."""

    def __init__(self, model: DensityLSTM, device: str = "cpu") -> None:
        import torch

        self._torch = torch
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.baseline = _make_baseline(self.model)
        self.reset(0)

    def reset(self, n: int) -> None:
        torch = self._torch
        self.n = int(n)
        hd, layers = self.model.config.hidden, self.model.config.layers
        self.state = [
            (torch.zeros(1, n, hd, device=self.device), torch.zeros(1, n, hd, device=self.device))
            for _ in range(layers)
        ]
        self.eta = np.tile(self.model.target_mean.cpu().numpy(), (n, 1))
        if self.baseline is not None:
            self.baseline.reset(n)
            self.eta += log_density_to_eta(self.baseline.current())

    def step(self, x_raw: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        torch = self._torch
        base = None if self.baseline is None else self.baseline.step(x_raw, active)
        with torch.inference_mode():
            inp = self.model.normalise_features(x_raw)[:, None, :]
            new_state = []
            for lstm, (h, c) in zip(self.model.lstms, self.state, strict=True):
                inp, (h2, c2) = lstm(inp, (h, c))
                new_state.append((h2, c2))
            y = self.model.denormalise_targets(self.model.head(inp[:, 0])).cpu().numpy()
            if base is not None:
                y = y + log_density_to_eta(base)
            if active is None or bool(np.all(active)):
                self.state = new_state
                self.eta = y
            else:
                m = torch.as_tensor(np.asarray(active, bool), device=self.device)[None, :, None]
                self.state = [
                    (torch.where(m, h2, h), torch.where(m, c2, c))
                    for (h, c), (h2, c2) in zip(self.state, new_state, strict=True)
                ]
                self.eta = np.where(np.asarray(active, bool)[:, None], y, self.eta)
        return self.eta


def _f64(a: Any) -> np.ndarray:
    """A float64 copy of a stored array."""
    return np.array(a, dtype=np.float64)


def _make_baseline(model: DensityLSTM | ModelArrays) -> MeasuredBaseline | None:
    """The streaming baseline of a ``baseline="measured"`` model (None otherwise)."""
    if model.config.baseline == "none":
        return None
    ref = model.reference if isinstance(model, ModelArrays) else model.reference.cpu().numpy()
    return MeasuredBaseline(np.array(ref, dtype=np.float64))
