"""The density LSTM's configuration and input transform, without torch.

``ModelConfig`` and ``model_inputs`` describe a trained network completely enough to run it:
what ``rhoguide.learning.model`` (torch) trains, ``rhoguide.learning.export`` writes to a NumPy
archive, and ``rhoguide.learning.inference`` (NumPy) flies. Keeping them here lets the NumPy
inference path import nothing from torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rhoguide.learning.measured import density_deviation
from rhoguide.sensors import N_FEATURES

#: ``ModelConfig.inputs``: "measured" feeds the 10 measurements (the paper); "deviation" also
#: feeds d = log10(P02 / (K V^2)) - m(h), the measured log density less its training-mean trend
#: m(h) over altitude (see ``density_deviation``).
INPUTS: tuple[str, ...] = ("measured", "deviation")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and formulation of a ``DensityLSTM`` (what a checkpoint stores as
    ``model_config``)."""

    n_features: int = N_FEATURES
    hidden: int = 256
    layers: int = 2
    dropout: float = 0.2
    n_outputs: int = 39
    inputs: str = "measured"
    #: "none": the network outputs the profile (the paper); "measured": it outputs a correction
    #: to the measured-density baseline (``rhoguide.learning.measured``)
    baseline: str = "none"
    #: whether the model carries a spread head: the 1-sigma of its ln-density error at each
    #: target altitude, from the same hidden state (``rhoguide.learning.uncertainty``)
    spread: bool = False

    @property
    def n_inputs(self) -> int:
        """Width of the network's input: the features, plus the deviation when fed."""
        return self.n_features + (1 if self.inputs == "deviation" else 0)

    @property
    def needs_reference(self) -> bool:
        """Whether the model holds the fitted reference trend m(h) (buffer ``reference``)."""
        return self.inputs == "deviation" or self.baseline == "measured"


def model_inputs(features: np.ndarray, inputs: str, reference: np.ndarray | None,
                 deviation: np.ndarray | None = None) -> np.ndarray:
    """Raw features (..., 10) -> the network's raw inputs (..., n_inputs), float64.
    ``deviation``: ``density_deviation(features, reference)`` when the caller has it already."""
    x = np.asarray(features, dtype=np.float64)
    if inputs == "measured":
        return x
    if inputs == "deviation":
        if reference is None:
            raise ValueError("inputs='deviation' needs the fitted reference trend")
        d = density_deviation(x, reference) if deviation is None else deviation
        return np.concatenate([x, d[..., None]], axis=-1)
    raise ValueError(f"inputs must be one of {INPUTS}, got {inputs!r}")
