"""The study presets of ``rhoguide reproduce``: what each reproduction runs (``quick``,
``paper``), its training dispersions, the estimators it compares and the band sources."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from rhoguide.errors import ConfigError
from rhoguide.learning.curriculum import CurriculumConfig
from rhoguide.learning.train import TrainConfig

ESTIMATORS = ("exponential", "fading-memory", "ekf", "lstm", "ideal", "oracle")


#: The compare-predictive stage: estimators flown with the predictive lateral channel, and at
#: most this many of the comparison's cases (the first ones: the same draws), which keeps the
#: quick preset cheap (3 x 1000 flights beside the comparisons' 12 x 2000).
PREDICTIVE_ESTIMATORS = ("fading-memory", "lstm", "oracle")


@dataclass(frozen=True)
class StudyPreset:
    """What a reproduction runs. ``paper`` is the paper's study; ``quick`` scales it down so
    that it finishes in under 30 minutes on a 2-core laptop (see ``STUDY_PRESETS``)."""

    name: str
    curriculum: CurriculumConfig
    compare_cases: int
    compare_seed: int = 7
    noisy_epochs: int = 500
    density_test_cases: int = 200
    chunk_size: int | None = None  # None: campaign.config.auto_chunk_size
    lateral: str = "deadband"  # guidance lateral channel; the paper's tables: deadband

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["curriculum"] = self.curriculum.to_dict()
        if d["lateral"] == "deadband":  # reproductions stored before the field: deadband
            d.pop("lateral")
        if d["chunk_size"] is None:  # automatic (campaign.config.auto_chunk_size)
            d.pop("chunk_size")
        return d


#: The quick preset's training dispersions (the shipped model's): a three-way mixture of the
#: paper's Table 5, the same with the thermal-structure knob, and the latter at perturbation
#: scale 1. The knob is what lets the network meet other sites and seasons
#: (``docs/robustness.md`` s.5); the plain paper third keeps the paper's own distribution in.
TRAINING_DISPERSIONS = (
    "mix:paper"
    "|uniform:dust=0.1..3,wave=1.5..2.5,rpscale=2,thermal=-0.3..0.15,thermal_sd=0.08"
    "|uniform:dust=0.1..3,wave=1.5..2.5,rpscale=1,thermal=-0.3..0.15,thermal_sd=0.08")


def _quick() -> StudyPreset:
    train = TrainConfig(epochs=250, patience=40, batch_size=32, lr0=1e-3, decay=1e-3, hidden=64,
                        layers=2, dropout=0.2, n_train=1500, n_val=300, seed=0, num_threads=1,
                        inputs="deviation", baseline="measured")
    cur = CurriculumConfig(cases=2000, seed=100, train=train, retrain_epochs=60,
                           max_iterations=5, min_iterations=2, tolerance=0.03,
                           dispersions=TRAINING_DISPERSIONS)
    return StudyPreset("quick", cur, compare_cases=2000, noisy_epochs=40,
                       density_test_cases=200)


def _paper() -> StudyPreset:
    train = TrainConfig(epochs=500, batch_size=128, lr0=1e-3, decay=1e-3, hidden=256,
                        layers=2, dropout=0.2, n_train=4000, n_val=1000, seed=0,
                        inputs="deviation", baseline="measured")
    cur = CurriculumConfig(cases=6000, seed=100, train=train, retrain_epochs=500,
                           max_iterations=15, min_iterations=2, tolerance=0.03)
    return StudyPreset("paper", cur, compare_cases=5000, noisy_epochs=500,
                       density_test_cases=1000)


#: quick scales down: data campaigns 5000 -> 2000 cases (1500 train / 300 validation / 200
#: test; the paper's 4000/1000) and comparison campaigns 5000 -> 2000 cases; network
#: 2x256 -> 2x64 (~7x cheaper per step); epochs 500 -> 250 for the first training, 60 for
#: each warm-started retraining and 40 for the noisy retraining, each stopped early after 40
#: epochs without a better validation loss (in the one-thread reproduction before it the first
#: training's best epoch was 120 of 250 and no two improvements were more than 28 epochs apart
#: in any of its four trainings: patience 40 keeps every best.pt of that run and ends the first
#: training at epoch 160); mini-batch 128 -> 32 (more
#: optimiser steps on the smaller split); at most 5 curriculum iterations instead of "until
#: converged" (the paper needed 13); one torch thread: in the reproduction itself a second
#: thread did not shorten an epoch (median 3.39 s over 77 epochs with two, 3.34 s over 250 with
#: one, validation and checkpoints included, on this idle 2-core machine), the bare training
#: step measured 1.1-1.5x faster in isolated runs, and two threads are 2.6x slower than one
#: while another process keeps a core busy (they spin-wait). Physics, guidance, dispersions,
#: noise and statistics are the paper's.
#: quick also feeds the network the "deviation" input (the measured log density less its
#: altitude trend, ``rhoguide.learning.model.INPUTS``): on the same 2000-case data and split
#: after 250 epochs it lowered the mean error at guidance start from 9.25 to 8.71 % at the
#: altitudes ahead (ideal 7.65) and from 15.0 to 12.8 % at those flown (ideal 5.5), and at the
#: end of flight from 8.2 to 7.1 %. Both presets also train the network as a correction to the
#: measured-density baseline (``rhoguide.learning.measured``; see ``rhoguide.learning.presets``
#: for what it gained).
STUDY_PRESETS: dict[str, Callable[[], StudyPreset]] = {"quick": _quick, "paper": _paper}


def get_study_preset(name: str) -> StudyPreset:
    if name not in STUDY_PRESETS:
        raise ConfigError(f"--preset = {name!r}: allowed {', '.join(STUDY_PRESETS)}")
    return STUDY_PRESETS[name]()


#: The built-in flights the density bands are calibrated on: (name, dispersions, seed). Three
#: perturbation scales and the thermal-structure knob, so that the bands see atmospheres rougher,
#: smoother and further from the mean than the training set; seeds apart from every campaign
#: of the study.
BAND_SOURCES: tuple[tuple[str, str, int], ...] = (
    ("builtin-paper", "paper", 211),
    ("builtin-rp1", "uniform:rpscale=1", 212),
    ("builtin-rp0.5", "uniform:rpscale=0.5", 213),
    ("builtin-thermal", "uniform:thermal=-0.3..0.15,thermal_sd=0.08", 214),
)
