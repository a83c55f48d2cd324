"""What the 1 Hz measurements say about density, before any network: the sensed log density,
its reference trend over altitude, the "deviation" input, and the measured-density baseline that
a ``baseline="measured"`` network corrects.

The sensed log density is l = log10(P02 / (K V^2)), K the hypersonic limit of P02 / (rho V^2)
behind a normal shock (``P02_LIMIT``). The reference trend m(h) is the training-mean l per 1 km
altitude bin (``fit_reference``); the deviation input is d = l - m(h).

**The baseline.** Behind the vehicle the 1 Hz measurements already pin the density down to the
bridge error between two samples (``rhoguide.atmosphere.sampled_conditional_variance``):
linear interpolation of l between the two samples that bracket a target altitude comes within
0.91-0.97x of the 1 Hz ideal predictor's mean error at 68-80 km (1000 exponential-model test
cases at guidance start). A network asked to rebuild that profile from its hidden state alone
did 2x worse after 190 paper-preset epochs: it must learn to write each of the 39 target
altitudes into memory as the vehicle crosses it. With the baseline it learns only what the
measurements do not already say: the shape of the profile ahead of the vehicle and small
corrections behind it. The baseline at step t, per target altitude H (log10 rho):

* flown (the vehicle has crossed H between two valid samples): the linear interpolation in
  altitude of l between those two samples, refreshed whenever the vehicle crosses H again (a
  loft);
* not yet crossed: m(H) + d_t exp(-|h_t - H| / L), the reference trend plus the current
  deviation d_t = l_t - m(h_t), decayed over the perturbation's correlation length L
  (docs/design.md s.3).

It is causal and streams in O(targets) per step (``MeasuredBaseline.step``); the full-sequence
version (``baseline_sequence``) runs the same step over time, so training, evaluation and the
closed loop see identical numbers.
"""

from __future__ import annotations

import numpy as np

from rhoguide.atmosphere import CORRELATION_LENGTH
from rhoguide.constants import R_MARS
from rhoguide.dynamics.shock import hypersonic_pitot_factor
from rhoguide.learning.dataset import TARGET_ALTITUDES_M
from rhoguide.sensors import FEATURES

#: ``ModelConfig.baseline``: "none" (the paper: the network outputs the profile) or "measured"
#: (the network outputs a correction to ``MeasuredBaseline``).
BASELINES: tuple[str, ...] = ("none", "measured")
#: Floor of -log10 rho before the square root of eta (rho <= 1 kg/m^3 on Mars by far).
_ETA2_FLOOR = 1e-6

#: Hypersonic limit of P02 / (rho V^2) behind a normal shock (0.9403 for gamma = 1.28):
#: log10(P02 / (K V^2)) is the measured log density.
P02_LIMIT = hypersonic_pitot_factor()
#: Altitude grid of the reference trend m(h): -5..200 km every 1 km.
REFERENCE_H0_M, REFERENCE_DH_M, REFERENCE_COUNT = -5e3, 1e3, 206

_REFERENCE_ALT_M = REFERENCE_H0_M + REFERENCE_DH_M * np.arange(REFERENCE_COUNT)

_I_R, _I_V, _I_P02 = (FEATURES.index(k) for k in ("r", "V", "log10_p02"))


def measured_log_density(features: np.ndarray) -> np.ndarray:
    """log10 of the density sensed through P02 (hypersonic limit), from raw features (..., 10)."""
    x = np.asarray(features, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return x[..., _I_P02] - 2.0 * np.log10(x[..., _I_V]) - np.log10(P02_LIMIT)


def reference_trend(alt: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """m(h): ``reference`` (on the -5..200 km grid) linearly interpolated at altitudes ``alt``
    (m), held beyond the grid; NaN altitudes give NaN."""
    return np.interp(np.asarray(alt, dtype=np.float64), _REFERENCE_ALT_M,
                     np.asarray(reference, dtype=np.float64))


def density_deviation(features: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The "deviation" input d = measured_log_density - m(h), m linear on the reference grid.

    Removing the trend (about 6 decades over the flight) leaves the case's dust, wave and
    perturbation signal, slowly varying in altitude (8 km correlation), which the network then
    stores at each target altitude without having to cancel two large inputs against each
    other to 1e-3.
    """
    x = np.asarray(features, dtype=np.float64)
    d = measured_log_density(x) - reference_trend(x[..., _I_R] - R_MARS, reference)
    return np.where(np.isfinite(d), d, np.nan)  # no measurement (V = 0, padding): NaN -> 0 later


def fit_reference(features: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """m(h): the mean measured log density per 1 km altitude bin over the valid steps of a
    training split, linearly interpolated across empty bins and held beyond the data."""
    x = np.asarray(features, dtype=np.float64)
    valid = np.arange(x.shape[1])[None, :] < np.asarray(lengths)[:, None]
    alt = (x[..., _I_R] - R_MARS)[valid]
    lrho = measured_log_density(x)[valid]
    ok = np.isfinite(alt) & np.isfinite(lrho)
    if not ok.any():
        raise ValueError("no valid steps to fit the deviation reference on")
    k = np.rint((alt[ok] - REFERENCE_H0_M) / REFERENCE_DH_M).astype(np.int64)
    k = np.clip(k, 0, REFERENCE_COUNT - 1)
    total = np.bincount(k, lrho[ok], REFERENCE_COUNT)
    count = np.bincount(k, None, REFERENCE_COUNT)
    have = count > 0
    grid = np.arange(REFERENCE_COUNT, dtype=np.float64)
    return np.interp(grid, grid[have], total[have] / count[have])


class MeasuredBaseline:
    """Streaming baseline log density on ``altitudes`` for N cases (see the module doc).

    Args:
        reference: the reference trend m on the grid of ``rhoguide.learning.model``
            (``fit_reference``).
        altitudes: target altitudes (m).
        decay_length: L of the decay of the current deviation ahead of the vehicle (m).
    """

    def __init__(
        self,
        reference: np.ndarray,
        altitudes: np.ndarray = TARGET_ALTITUDES_M,
        decay_length: float = CORRELATION_LENGTH,
    ) -> None:
        self.altitudes = np.asarray(altitudes, dtype=np.float64)
        self.decay_length = float(decay_length)
        self._reference = np.asarray(reference, dtype=np.float64)
        self._m_targets = reference_trend(self.altitudes, self._reference)
        self._e_up = np.exp(self.altitudes / self.decay_length)
        self._e_down = np.exp(-self.altitudes / self.decay_length)
        self.reset(0)

    def reset(self, n: int) -> None:
        """No measurement yet for ``n`` cases: the baseline is the reference trend."""
        n = int(n)
        k = self.altitudes.size
        self.value = np.zeros((n, k))  # interpolated log density where ``known``
        self.known = np.zeros((n, k), dtype=bool)  # target crossed between two samples
        self.h_prev = np.full(n, np.nan)
        self.l_prev = np.full(n, np.nan)
        self.deviation = np.zeros(n)
        self._e_h = np.ones(n)  # exp(-h_prev / L) (1 before the first sample: deviation is 0)

    def step(self, features: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """Feed one raw feature row per case (N, 10); rows not ``active`` or without a valid
        measurement (NaN, V = 0) hold their state. Returns the baseline (N, targets).

        Written for small chunks (N ~ 50 in a campaign), where the cost is the number of NumPy
        calls: no fancy indexing, and the decay exp(-|h - H| / L) as an outer product of
        per-case and per-target exponentials instead of N x targets ``exp`` calls."""
        x = np.asarray(features, dtype=np.float64)
        h = x[:, _I_R] - R_MARS
        lrho = measured_log_density(x)
        ok = np.isfinite(h + lrho)
        if active is not None:
            ok &= np.asarray(active, dtype=bool)
        h0, l0 = self.h_prev, self.l_prev
        if not ok.all():  # rows that hold: an empty span [h0, h0] that crosses nothing new
            h = np.where(ok, h, h0)
            lrho = np.where(ok, lrho, l0)
        big_h = self.altitudes
        lo = np.fmin(h0, h)[:, None]  # NaN (no previous sample) -> h: only H == h "crosses"
        hi = np.fmax(h0, h)[:, None]
        crossed = (big_h >= lo) & (big_h <= hi) & np.isfinite(h0)[:, None]
        dh = h - h0
        slope = np.divide(lrho - l0, dh, out=np.zeros_like(dh), where=dh != 0.0)
        interp = l0[:, None] + (big_h - h0[:, None]) * slope[:, None]
        np.copyto(self.value, interp, where=crossed)
        self.known |= crossed
        self.h_prev = h
        self.l_prev = lrho
        dev = lrho - reference_trend(h, self._reference)
        self.deviation = np.where(ok, dev, self.deviation)
        self._e_h = np.where(np.isfinite(h), np.exp(-np.nan_to_num(h) / self.decay_length),
                             self._e_h)
        return self.current()

    def current(self) -> np.ndarray:
        """The baseline log10 rho (N, targets) after the steps fed so far."""
        e_h = self._e_h[:, None]
        # exp(-|h - H| / L): e^(-h/L) e^(H/L) below the vehicle, e^(h/L) e^(-H/L) above it
        decay = np.minimum(e_h * self._e_up, self._e_down / e_h)
        ahead = self._m_targets + self.deviation[:, None] * decay
        return np.where(self.known, self.value, ahead)


def log_density_to_eta(log10_rho: np.ndarray) -> np.ndarray:
    """eta = sqrt(-log10 rho), floored so that the square root is always defined."""
    return np.sqrt(np.maximum(-np.asarray(log10_rho, dtype=np.float64), _ETA2_FLOOR))


def baseline_sequence(
    features: np.ndarray,
    reference: np.ndarray,
    altitudes: np.ndarray = TARGET_ALTITUDES_M,
    decay_length: float = CORRELATION_LENGTH,
) -> np.ndarray:
    """The baseline as eta (B, T, targets) after every step of raw feature sequences
    (B, T, 10); NaN-padded steps hold the last value."""
    x = np.asarray(features, dtype=np.float64)
    b, t = x.shape[:2]
    base = MeasuredBaseline(reference, altitudes, decay_length)
    base.reset(b)
    out = np.empty((b, t, base.altitudes.size))
    for i in range(t):
        out[:, i] = log_density_to_eta(base.step(x[:, i]))
    return out
