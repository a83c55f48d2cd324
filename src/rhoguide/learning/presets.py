"""Training presets.

``paper``: the paper's network and schedule (s. II, IV.C): 2 x 256 LSTM, dropout 0.2, 500 epochs,
batch 128, 4000 train / 1000 validation cases. On this 2-core CPU that is ~60 s per epoch
(~8 h; docs/design.md s.5): meant for a GPU.

``quick``: fits data + training + evaluation in a few minutes on 2 CPU cores. Scaled down:
hidden 256 -> 64 (~7x cheaper per step, docs/design.md s.5), 2 layers kept (the paper's mean +
perturbation split; 2 x 64 costs 1.5 s per epoch, cheap enough), epochs 500 -> 60,
split 4000/1000 -> 800/200 (a quick campaign of ~1000-1200 cases), batch 128 -> 32 (4x more
optimiser iterations per epoch for the small training split: 25 per epoch, 1500 in all, so lr
decays to lr0/2.5), lr0, decay, dropout and clipping as in the paper, 1 torch thread.
Measured (synthetic data in the campaign schema, 1100 cases of 120-140 steps, noise on, this
2-core machine while other jobs ran, load ~4.5): 1.55 s per epoch, 96 s for 60 epochs, val loss
1.02 -> 0.114 and still falling; evaluation of the 100 test cases 2 s. With 2 torch threads on
the same loaded machine an epoch took 15-38 s (spin-waiting threads), hence ``num_threads=1``.
On a real 1100-case campaign (exponential-model FNPEG, paper dispersions, seed 0, noiseless;
``rhoguide campaign --save-dataset`` 10 s, ``rhoguide dataset`` 1.5 s): training 59 s (0.9 s
per epoch), val loss 1.09 -> 0.771, ``evaluate-density`` on the 100 test cases 6 s. Variants
measured on the same data (best val loss, train time, machine shared with another run):
1 layer x 64 0.774 (67 s); lr0 3e-3 0.742 (113 s); 120 epochs 0.744 (170 s); 2 x 128 0.759
(216 s): none worth the time, so the preset keeps the paper's lr and 2 layers.
Both presets feed the "deviation" input (``rhoguide.learning.model.INPUTS``) and train the
network as a correction to the measured-density baseline (``baseline="measured"``,
``rhoguide.learning.measured``): the paper's architecture, loss and schedule are kept, only
what goes in and what comes out changes. On the paper preset's 6000-case exponential-model data
(1000 test cases, guidance start) a 2 x 64 network with both reached, after 100 epochs, 5.98 %
mean error at the altitudes flown (1 Hz ideal 5.31) and 8.56 % ahead (ideal 7.59), within
1.30x of the ideal at every altitude, and 2.3 % at the end of flight; the paper's formulation at
2 x 256 after 183 epochs: 11.0 % flown, 8.95 % ahead, 2.14x, 6.5 % at the end. The quick study
(``rhoguide reproduce --preset quick``) gets 5.60 / 8.30 % (ideal 5.25 / 7.64), 1.22x.
``--inputs measured --baseline none`` trains the paper's formulation exactly.
Gradient clipping is the paper's rule in both presets: the L2 norm of each parameter's gradient
limited to 1 (``TrainConfig.clip="parameter"``; ``"global"`` clips the norm of all gradients
together, as the shipped ``lstm_quick.pt`` was trained). Measured on a 400-case exponential-model
campaign (seed 21, 280 train / 80 validation, quick preset, 40 epochs), best validation loss
per-parameter vs global: 0.9558 vs 0.9619 (seed 0), 0.9029 vs 0.9032 (seed 1): no worse, and
within the 5 % spread between seeds, so the paper's rule is kept.
See ``benchmarks/bench_lstm.py`` for the per-epoch times at 4000 cases.
"""

from __future__ import annotations

from dataclasses import replace

from rhoguide.learning.train import TrainConfig

TRAINING_PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(
        epochs=500, batch_size=128, lr0=1e-3, decay=1e-3, hidden=256, layers=2, dropout=0.2,
        n_train=4000, n_val=1000, inputs="deviation", baseline="measured",
    ),
    "quick": TrainConfig(
        epochs=60, batch_size=32, lr0=1e-3, decay=1e-3, hidden=64, layers=2, dropout=0.2,
        n_train=800, n_val=200, num_threads=1, inputs="deviation", baseline="measured",
    ),
}


def get_preset(name: str, **overrides: object) -> TrainConfig:
    """A preset with fields overridden (``None`` values are ignored)."""
    if name not in TRAINING_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {sorted(TRAINING_PRESETS)}")
    return replace(TRAINING_PRESETS[name], **{k: v for k, v in overrides.items() if v is not None})
