"""Streaming (one step at a time) inference of a trained ``DensityLSTM`` for N cases at once.

In the closed loop the LSTM state is carried forward one 1 Hz step per call for every case in
flight (docs/design.md s.5); re-running the whole sequence at each call is 100-150x dearer.
``NumpyLSTMStepper`` is the one the estimator uses (no torch dispatch overhead, which dominates
at small N); ``TorchLSTMStepper`` is kept for comparison (``benchmarks/bench_lstm.py``).
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from rhoguide.learning.measured import MeasuredBaseline, log_density_to_eta
from rhoguide.learning.model import DensityLSTM, model_inputs
from rhoguide.learning.uncertainty import LOG_SIGMA_MAX, LOG_SIGMA_MIN, SpreadExtraState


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

    def __init__(self, model: DensityLSTM, dtype: Any = np.float64) -> None:
        self.dtype = np.dtype(dtype)
        dt = self.dtype
        self.hidden = model.config.hidden
        self.n_outputs = model.config.n_outputs
        self._w_ih: list[np.ndarray] = []
        self._w_hh: list[np.ndarray] = []
        self._b: list[np.ndarray] = []
        for lstm in model.lstms:
            self._w_ih.append(lstm.weight_ih_l0.detach().cpu().double().numpy().T.astype(dt))
            self._w_hh.append(lstm.weight_hh_l0.detach().cpu().double().numpy().T.astype(dt))
            b = (lstm.bias_ih_l0 + lstm.bias_hh_l0).detach().cpu().double().numpy()
            self._b.append(b.astype(dt))
        self._w_out = model.head.weight.detach().cpu().double().numpy().T.astype(dt)
        self._b_out = model.head.bias.detach().cpu().double().numpy().astype(dt)
        ref = model.reference.cpu().numpy().copy() if model.config.needs_reference else None
        self._inputs = partial(model_inputs, inputs=model.config.inputs, reference=ref)
        self.baseline = _make_baseline(model)
        self._f_mean = model.feature_mean.cpu().numpy().astype(np.float64)
        self._f_std = model.feature_std.cpu().numpy().astype(np.float64)
        self._t_mean = model.target_mean.cpu().numpy().astype(np.float64)
        self._t_std = model.target_std.cpu().numpy().astype(np.float64)
        head = model.spread_head
        self.has_spread = head is not None
        if head is not None:
            self._w_sig = head.weight.detach().cpu().double().numpy().T
            self._b_sig = head.bias.detach().cpu().double().numpy()
            self.q68 = model.spread_q68.cpu().numpy().astype(np.float64)
            self.q95 = model.spread_q95.cpu().numpy().astype(np.float64)
            self._extra = SpreadExtraState(model.spread_reference())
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
            i = _sigmoid(gates[:, :hd])
            f = _sigmoid(gates[:, hd : 2 * hd])
            g = np.tanh(gates[:, 2 * hd : 3 * hd])
            o = _sigmoid(gates[:, 3 * hd :])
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
        x_in = self._inputs(raw)
        xn = np.nan_to_num((x_in - self._f_mean) / self._f_std, nan=0.0).astype(self.dtype)
        if active is None or bool(np.all(active)):
            self.eta = self._advance(xn, self.h, self.c)
            if base is not None:
                self.eta += log_density_to_eta(base)
            if self.log_sigma is not None:
                self.log_sigma = self._spread(self._top, self._extra.step(raw))
            self.steps += 1
            return self.eta
        rows = np.flatnonzero(active)
        if rows.size == 0:
            return self.eta
        h = [a[rows] for a in self.h]
        c = [a[rows] for a in self.c]
        self.eta[rows] = self._advance(xn[rows], h, c)
        if base is not None:
            self.eta[rows] += log_density_to_eta(base[rows])
        if self.log_sigma is not None:
            self.log_sigma[rows] = self._spread(self._top, self._extra.step(raw, rows)[rows])
        for layer in range(len(h)):
            self.h[layer][rows] = h[layer]
            self.c[layer][rows] = c[layer]
        self.steps[rows] += 1
        return self.eta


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


def _make_baseline(model: DensityLSTM) -> MeasuredBaseline | None:
    """The streaming baseline of a ``baseline="measured"`` model (None otherwise)."""
    if model.config.baseline == "none":
        return None
    return MeasuredBaseline(model.reference.cpu().numpy().copy())
