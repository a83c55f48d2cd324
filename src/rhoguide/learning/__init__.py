"""LSTM density estimation: data sets, model, training, streaming inference, estimator.

Importing this package is cheap (torch loads on first use of a torch-backed name).
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "TARGET_ALTITUDES_M": "dataset",
    "build_dataset": "dataset",
    "save_dataset": "dataset",
    "open_dataset": "dataset",
    "split": "dataset",
    "synthetic_cases": "dataset",
    "DensityLSTM": "model",
    "save_checkpoint": "model",
    "load_checkpoint": "model",
    "TrainConfig": "train",
    "TrainResult": "train",
    "train": "train",
    "TRAINING_PRESETS": "presets",
    "get_preset": "presets",
    "NumpyLSTMStepper": "inference",
    "TorchLSTMStepper": "inference",
    "LSTMEstimator": "estimator",
    "DEFAULT_CHECKPOINT": "estimator",
    "ModelArrays": "export",
    "export_npz": "export",
    "load_npz": "export",
    "load_model_arrays": "export",
    "evaluate_density": "evaluate",
    "DensityEvaluation": "evaluate",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'rhoguide.learning' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rhoguide.learning.{mod}"), name)
