"""``LSTMEstimator``: the trained density LSTM behind the streaming estimator interface."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from rhoguide.atmosphere.base import ONBOARD_GRID, AltitudeGrid
from rhoguide.errors import ConfigError
from rhoguide.estimators.base import Estimator, EstimatorContext, OnboardDensity
from rhoguide.estimators.classical import FadingMemoryEstimator
from rhoguide.estimators.guard import DensityGuard, GuardConfig
from rhoguide.learning.dataset import TARGET_ALTITUDES_M
from rhoguide.learning.inference import row_blocks

#: The shipped pretrained model: the final curriculum model of ``reproduce --preset quick``.
DEFAULT_CHECKPOINT: Path = Path(__file__).resolve().parents[1] / "data" / "lstm_quick.pt"
#: The same model exported for NumPy inference (``rhoguide export --model lstm_quick.pt
#: --format npz``): what ``LSTMEstimator()`` flies by default, so that it never imports torch.
DEFAULT_EXPORT: Path = DEFAULT_CHECKPOINT.with_suffix(".npz")

_LN10 = float(np.log(10.0))


def eta_to_log_density_operator(
    grid: AltitudeGrid = ONBOARD_GRID, altitudes: np.ndarray = TARGET_ALTITUDES_M
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Precomputed linear maps from eta on ``altitudes`` to ln(rho) on ``grid``.

    Returns ``(M, low, slope_top, high)``: for grid points with ``h <= altitudes[-1]``
    (``low`` mask), eta(h) = eta @ M.T (linear interpolation in eta; linear extrapolation in eta
    below ``altitudes[0]`` from the two lowest points); above, ln rho continues log-linearly
    with the local scale height of the top two points: ln rho(h) = L_top + s (L_top - L_below),
    ``s = slope_top`` = (h - h_top) / (h_top - h_below).
    """
    g = grid.values
    low = g <= altitudes[-1]
    gl = g[low]
    j = np.clip(np.searchsorted(altitudes, gl, side="right") - 1, 0, altitudes.size - 2)
    w = (gl - altitudes[j]) / (altitudes[j + 1] - altitudes[j])
    m = np.zeros((gl.size, altitudes.size))
    rows = np.arange(gl.size)
    m[rows, j] = 1.0 - w
    m[rows, j + 1] += w
    slope_top = (g[~low] - altitudes[-1]) / (altitudes[-1] - altitudes[-2])
    return m, low, slope_top, ~low


def eta_to_log_density(eta: np.ndarray, grid: AltitudeGrid = ONBOARD_GRID) -> np.ndarray:
    """eta (N, 39) on ``TARGET_ALTITUDES_M`` -> natural log density (N, grid.count)."""
    m, low, slope_top, high = eta_to_log_density_operator(grid)
    return _apply(np.asarray(eta, np.float64), m, low, slope_top, high)


def _apply(
    eta: np.ndarray, m: np.ndarray, low: np.ndarray, slope_top: np.ndarray, high: np.ndarray
) -> np.ndarray:
    n = eta.shape[0]
    out = np.empty((n, low.size))
    n_low = m.shape[0]  # the grid points at or below the top target altitude come first
    e = np.maximum(eta @ m.T, 0.0)  # eta >= 0 <=> rho <= 1 kg/m^3 (guards the extrapolation)
    np.multiply(e, e, out=out[:, :n_low])
    out[:, :n_low] *= -_LN10
    top = -(eta[:, -1] ** 2) * _LN10
    below = -(eta[:, -2] ** 2) * _LN10
    out[:, n_low:] = top[:, None] + slope_top[None, :] * (top - below)[:, None]
    return out


class LSTMEstimator(Estimator):
    """Density from a trained ``DensityLSTM``, carried forward one step per ``update``.

    Args:
        checkpoint: path of a torch checkpoint written by ``save_checkpoint`` (``.pt``) or of
            its NumPy export (``.npz``, ``rhoguide export``; flown without importing torch).
            Default: the shipped quick-preset model, as its export ``DEFAULT_EXPORT`` (the
            checkpoint ``DEFAULT_CHECKPOINT`` when the export is missing or stale).
            A sequence of paths, or one string of comma-separated paths, flies an ensemble:
            every member steps on the same measurements and the estimate is the members'
            mean ln rho on the onboard grid (``docs/robustness.md``, "An ensemble").
        path: alias of ``checkpoint`` (what ``rhoguide campaign --model`` passes).
        model: a ``DensityLSTM`` or ``ModelArrays`` to use instead of a file.
        backend: ``"numpy"`` (default) or ``"torch"`` (imports torch). Measured
            (benchmarks/bench_lstm.py, 1 thread): NumPy float32 equals torch at N >= 100
            (2.6-4 us per case per step at hidden 64, 26-30 us at 256) and is 15x faster at
            N = 1 (46 vs 700 us).
        dtype: NumPy stepper precision: float32 (default; 2-2.5x faster than float64 and within
            1e-7 in eta of the float32 torch forward for the trained quick model) or float64.
        guard: the runaway guard (``rhoguide.estimators.guard``): ``True`` (default) for the
            default ``GuardConfig``, a ``GuardConfig`` or a dict of its fields, or ``False`` for
            the bare network. A
            guarded case whose network disagrees with the sensed drag beyond the tolerances
            flies on the fading-memory filter until the agreement returns.
    """

    name: ClassVar[str] = "lstm"
    needs_truth: ClassVar[bool] = False

    def __init__(
        self,
        checkpoint: str | os.PathLike[str] | None = None,
        *,
        path: str | os.PathLike[str] | None = None,
        model: Any = None,
        backend: str = "numpy",
        dtype: Any = np.float32,
        guard: bool | GuardConfig | Mapping[str, Any] = True,
    ) -> None:
        from rhoguide.learning.export import ModelArrays
        from rhoguide.learning.inference import NumpyLSTMStepper, TorchLSTMStepper

        if checkpoint is not None and path is not None:
            raise ValueError("give checkpoint or path, not both")
        checkpoint = checkpoint if checkpoint is not None else path
        members = ensemble_paths(checkpoint)
        if model is not None and len(members) > 1:
            raise ValueError("give a model or an ensemble of checkpoints, not both")
        if backend not in ("numpy", "torch"):
            raise ValueError(f"backend must be 'numpy' or 'torch', got {backend!r}")
        self.checkpoint: Path | None = None
        self.checkpoints: list[Path] = []
        self.meta: dict[str, Any] = {}
        steppers: list[Any] = []
        for i, member in enumerate(members if model is None else [None]):
            m = model if model is not None else self._load(member, first=i == 0)
            if backend == "numpy":
                if not isinstance(m, ModelArrays):
                    m.eval()
                steppers.append(NumpyLSTMStepper(m, dtype=dtype))
            else:
                m = m.to_torch() if isinstance(m, ModelArrays) else m.eval()
                steppers.append(TorchLSTMStepper(m))
        self.stepper: Any = steppers[0]
        #: the other members of an ensemble (none for one network)
        self.members: list[Any] = steppers[1:]
        self._op = eta_to_log_density_operator(ONBOARD_GRID)
        if guard is True:
            guard = GuardConfig()
        elif isinstance(guard, Mapping):  # JSON campaign options: {"consistency": 0.5, ...}
            guard = GuardConfig(**guard)
        self.guard_config: GuardConfig | None = guard if isinstance(guard, GuardConfig) else None
        self.guard: DensityGuard | None = None
        self.fallback: FadingMemoryEstimator | None = None
        self.n = 0
        self._od: OnboardDensity | None = None

    def _load(self, given: Path | None, first: bool = True) -> Any:
        """The model behind a file (``.npz``: arrays, no torch; else a torch checkpoint), or
        the shipped one; appends to ``checkpoints`` and, for the first, sets ``checkpoint``
        and ``meta``."""
        from rhoguide.learning.export import is_npz, load_npz

        ckpt = given if given is not None else _default_model()
        if not ckpt.exists():
            hint = (" (the shipped model is missing from this install: reinstall rhoguide, "
                    "or train one with `rhoguide reproduce --preset quick` and pass its "
                    "best.pt with --model)" if given is None else "")
            raise FileNotFoundError(f"LSTM checkpoint not found: {ckpt}{hint}")
        self.checkpoints.append(ckpt)
        if is_npz(ckpt):
            arrays = load_npz(ckpt)
            meta: dict[str, Any] = dict(arrays.meta)
            model: Any = arrays
        else:
            from rhoguide.learning.model import load_checkpoint

            model, meta = load_checkpoint(ckpt)
        if first:
            self.checkpoint, self.meta = ckpt, meta
        return model

    def reset(self, n: int, context: EstimatorContext | None = None) -> None:
        self.n = int(n)
        self.stepper.reset(self.n)
        for member in self.members:
            member.reset(self.n)
        self._od = None
        # the guard needs the onboard vehicle model (rho from drag); a bare network (unit tests
        # without a vehicle) runs unguarded
        self.guard = self.fallback = None
        if self.guard_config is not None and context is not None and context.vehicle is not None:
            self.guard = DensityGuard(self.guard_config)
            self.guard.reset(self.n, context)
            self.fallback = FadingMemoryEstimator()
            self.fallback.reset(self.n, context)

    def update(self, measurements: np.ndarray, active: np.ndarray) -> None:
        x = np.asarray(measurements, dtype=np.float64)
        if x.shape != (self.n, 10):
            raise ValueError(f"measurements must be ({self.n}, 10), got {x.shape}")
        act = np.asarray(active, dtype=bool)
        self.stepper.step(x, act)
        for member in self.members:
            member.step(x, act)
        self._od = None
        if self.guard is not None and self.fallback is not None:
            self.fallback.update(x, act)
            self.guard.update(x, act, self._primary_density, self.fallback.density)

    @property
    def eta(self) -> np.ndarray:
        """Current pseudodensity prediction (N, 39) on ``TARGET_ALTITUDES_M``; for an
        ensemble, that of the members' mean ln rho (eta = sqrt(mean max(eta_i, 0)^2))."""
        if not self.members:
            return self.stepper.eta
        e2 = [np.maximum(s.eta, 0.0) ** 2 for s in (self.stepper, *self.members)]
        return np.sqrt(np.mean(e2, axis=0))

    def _log_density(self, eta: np.ndarray) -> np.ndarray:
        blocks = row_blocks(eta.shape[0])  # the same row blocks as the stepper's products
        return (_apply(eta, *self._op) if len(blocks) == 1
                else np.concatenate([_apply(eta[b], *self._op) for b in blocks]))

    def _network_density(self) -> OnboardDensity:
        log_rho = self._log_density(self.stepper.eta)
        if self.members:  # the ensemble's mean ln rho on the onboard grid
            for member in self.members:
                log_rho += self._log_density(member.eta)
            log_rho /= 1 + len(self.members)
        ones = np.ones(self.n)
        return OnboardDensity(log_density=log_rho, lift_scale=ones, drag_scale=ones.copy(),
                              grid=ONBOARD_GRID)

    def _primary_density(self) -> OnboardDensity:
        """The network's density after the last update, built once per update."""
        if self._od is None:
            self._od = self._network_density()
        return self._od

    def density(self) -> OnboardDensity:
        od = self._primary_density()
        if self.guard is None or self.fallback is None:
            return od
        return self.guard.select(od, self.fallback.density())

    def diagnostics(self) -> dict[str, np.ndarray]:
        return self.guard.diagnostics() if self.guard is not None else {}

    def spread(self) -> np.ndarray | None:
        """ln sigma (N, 39) of the network's ln-density error on ``TARGET_ALTITUDES_M`` from
        its spread head (``rhoguide.learning.uncertainty``), or None for a model without one
        and for an ensemble (its members' bands were calibrated one network at a time)."""
        if self.members:
            return None
        ls = getattr(self.stepper, "log_sigma", None)
        return None if ls is None else np.array(ls)

    def band(self, level: float = 0.68) -> tuple[np.ndarray, np.ndarray] | None:
        """(low, high) natural-log density (N, 39) on ``TARGET_ALTITUDES_M`` of the network's
        calibrated ``level`` band (0.68 or 0.95), or None for a model without a spread head."""
        ls = self.spread()
        if ls is None:
            return None
        if level not in (0.68, 0.95):
            raise ValueError(f"band level must be 0.68 or 0.95, got {level}")
        from rhoguide.learning.uncertainty import band_log_density

        q = self.stepper.q68 if level == 0.68 else self.stepper.q95
        e = np.maximum(self.stepper.eta, 0.0)
        return band_log_density(-(e * e) * _LN10, ls, q)


def ensemble_paths(checkpoint: str | os.PathLike[str] | Sequence[Any] | None
                   ) -> list[Path | None]:
    """The checkpoints of ``checkpoint``: one path, a sequence of paths (an ensemble), or a
    string of comma-separated paths (what ``--model a.npz,b.npz`` passes; a string naming an
    existing file is one path even with a comma in it). None: the shipped model."""
    if checkpoint is None:
        return [None]
    if isinstance(checkpoint, (list, tuple)):
        if not checkpoint:
            raise ConfigError("model: an empty list of checkpoints")
        return [Path(c) for c in checkpoint]
    text = os.fspath(checkpoint)
    if "," in text and not Path(text).exists():
        parts = [p.strip() for p in text.split(",")]
        if any(not p for p in parts):
            raise ConfigError(f"model = {text!r}: an empty path in the comma-separated list")
        return [Path(p) for p in parts]
    return [Path(text)]


def _default_model() -> Path:
    """``DEFAULT_EXPORT`` when it exists and was exported from the ``DEFAULT_CHECKPOINT`` beside
    it (its recorded SHA-256), else ``DEFAULT_CHECKPOINT`` (with a warning for a stale export)."""
    if not DEFAULT_EXPORT.is_file():
        return DEFAULT_CHECKPOINT
    if not DEFAULT_CHECKPOINT.is_file():
        return DEFAULT_EXPORT
    from rhoguide.learning.export import load_npz, sha256_file

    try:
        source = load_npz(DEFAULT_EXPORT).meta.get("source", {})
    except (ConfigError, OSError):
        source = {}
    if isinstance(source, dict) and source.get("sha256") == sha256_file(DEFAULT_CHECKPOINT):
        return DEFAULT_EXPORT
    import warnings

    warnings.warn(f"{DEFAULT_EXPORT.name} was not exported from the {DEFAULT_CHECKPOINT.name} "
                  "beside it; flying the checkpoint (re-export: rhoguide export --model "
                  f"{DEFAULT_CHECKPOINT} --format npz)", stacklevel=3)
    return DEFAULT_CHECKPOINT


def _register() -> None:
    """Register as ``make_estimator("lstm", checkpoint=..., backend=...)``."""
    from rhoguide.estimators.registry import register

    register(LSTMEstimator.name, LSTMEstimator)


_register()
