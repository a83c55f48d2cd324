"""Training hardening (issue 15 items 3, 9, 12, 18): every option changes what it claims to,
a resume refuses a different run, the paper's per-parameter gradient clipping, and a training
folder that is never silently overwritten.

All on a tiny synthetic data set and a 16-unit network: each training here takes well under a
second on one core.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import numpy as np
import pytest
import torch

from rhoguide.learning.dataset import build_dataset, synthetic_cases
from rhoguide.learning.losses import clip_gradients
from rhoguide.learning.model import load_checkpoint
from rhoguide.learning.train import RESUME_MUST_MATCH, TrainConfig, train

TINY = TrainConfig(epochs=1, batch_size=16, hidden=16, layers=2, dropout=0.2, n_train=48,
                   n_val=16, seed=7, device="cpu")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(autouse=True)
def _no_figures(monkeypatch):
    """Drawing loss.png costs ~1 s of matplotlib per training, 10x a tiny training itself:
    record the call with an empty file instead (the figure itself is tested in test_learning)."""
    import rhoguide.learning.train as tr

    def stub(train_loss, val_loss, path):
        path.write_bytes(b"")
        return path

    monkeypatch.setattr(tr, "plot_losses", stub)


@pytest.fixture(scope="module")
def ds():
    return build_dataset(synthetic_cases(n_case=80, n_step=40, seed=3))


@pytest.fixture(scope="module")
def reference(ds, tmp_path_factory):
    return train(ds, TINY, tmp_path_factory.mktemp("ref"), progress=False)


# -- item 3: options that change results must change them -------------------------------------
#: An alternative value for every TrainConfig field in RESUME_MUST_MATCH. clip_norm 1e-4 is far
#: below any gradient norm of an untrained network, so that clipping certainly binds.
ALTERNATIVES = {
    "batch_size": 8, "lr0": 5e-3, "decay": 0.5, "clip_norm": 1e-4, "clip": "global",
    "seed": 8, "hidden": 12, "layers": 1, "dropout": 0.0, "n_train": 40, "n_val": 20,
    "loss_weighting": "information", "inputs": "deviation", "baseline": "measured",
}


def test_every_result_changing_option_has_an_alternative():
    assert set(ALTERNATIVES) == set(RESUME_MUST_MATCH)


@pytest.mark.parametrize("name", sorted(ALTERNATIVES))
def test_option_changes_the_training(ds, reference, tmp_path, name):
    """Each option, changed alone, changes the losses (an option hard-coded or dropped on the
    way to the optimiser leaves them bit-identical) and is recorded in the checkpoint."""
    if name == "clip":  # the clipping rule matters only where clipping binds
        base = replace(TINY, clip_norm=1e-3)
        reference = train(ds, base, tmp_path / "base", progress=False)
    else:
        base = TINY
    r = train(ds, replace(base, **{name: ALTERNATIVES[name]}), tmp_path / "alt", progress=False)
    if name == "n_val":  # the first n_train of the permutation are unchanged: only the
        # validation set grows
        assert r.history["val_loss"] != reference.history["val_loss"]
    else:
        assert not _same_weights(r.model, reference.model), (
            f"{name}={ALTERNATIVES[name]!r} left the trained weights bit-identical")
    _, meta = load_checkpoint(r.best_checkpoint)
    assert meta["training_config"][name] == ALTERNATIVES[name]
    if name in ("hidden", "layers", "dropout", "inputs", "baseline"):
        assert meta["model_config"][name] == ALTERNATIVES[name]


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(
        sa[k].shape == sb[k].shape and torch.equal(sa[k], sb[k]) for k in sa)


def test_loss_weighting_reaches_training_and_validation(ds, tmp_path):
    """The validation loss reported is the information-weighted loss of the trained model, and
    the weights differ from a run whose training loss alone is uniform."""
    from rhoguide.learning.batching import evaluate_loss, prepare_split
    from rhoguide.learning.dataset import split

    cfg = replace(TINY, loss_weighting="information")
    r = train(ds, cfg, tmp_path, progress=False)
    _, va, _ = split(ds, cfg.n_train, cfg.n_val, None, cfg.seed)
    cpu = torch.device("cpu")
    weighted = evaluate_loss(r.model, prepare_split(r.model, va, cpu, "information"))
    uniform = evaluate_loss(r.model, prepare_split(r.model, va, cpu, "uniform"))
    # the same model and data evaluated again: equal to float64 summation round-off
    assert r.history["val_loss"][-1] == pytest.approx(weighted, rel=1e-9)
    assert abs(weighted - uniform) > 1e-3 * uniform


def test_seed_and_sizes_change_the_split(ds, reference, tmp_path):
    ref_test = load_checkpoint(reference.best_checkpoint)[1]["split"]["test_case_index"]
    for i, change in enumerate(({"seed": 8}, {"n_train": 40}, {"n_val": 20})):
        r = train(ds, replace(TINY, **change), tmp_path / str(i), progress=False)
        sp = load_checkpoint(r.best_checkpoint)[1]["split"]
        assert sp["test_case_index"] != ref_test, change
        assert len(sp["test_case_index"]) == 80 - sp["n_train"] - sp["n_val"]


def test_decay_sets_the_learning_rate_schedule(ds, tmp_path):
    cfg = replace(TINY, decay=0.5, lr0=2e-3)
    r = train(ds, cfg, tmp_path, progress=False)
    k = -(-cfg.n_train // cfg.batch_size)  # optimiser steps in the epoch
    # lr after k steps of lr0 / (1 + decay k): float32 round-off only
    assert r.history["lr"][-1] == pytest.approx(2e-3 / (1 + 0.5 * k), rel=1e-6)


# -- item 12: the paper's gradient clipping -----------------------------------------------------
def _grads(*norms: float) -> list[torch.nn.Parameter]:
    ps = []
    for n in norms:
        p = torch.nn.Parameter(torch.zeros(4))
        p.grad = torch.full((4,), n / 2.0)  # L2 norm of 4 equal entries n/2 is n
        ps.append(p)
    return ps


def test_parameter_clipping_limits_each_gradient_separately():
    ps = _grads(0.8, 0.6, 3.0)
    clip_gradients(ps, 1.0, "parameter")
    norms = [float(p.grad.norm()) for p in ps]
    # the two under the limit are untouched; the third is scaled to 1 (1e-6 guard in the
    # divisor and float32 rounding: 1e-5)
    assert norms[:2] == pytest.approx([0.8, 0.6], rel=1e-6)
    assert norms[2] == pytest.approx(1.0, rel=1e-5)


def test_global_clipping_scales_all_gradients_together():
    ps = _grads(0.8, 0.6)  # joint norm 1.0; with a limit of 0.5 all are halved
    clip_gradients(ps, 0.5, "global")
    assert [float(p.grad.norm()) for p in ps] == pytest.approx([0.4, 0.3], rel=1e-5)


def test_paper_preset_clips_each_parameter():
    from rhoguide.learning.presets import TRAINING_PRESETS

    assert TrainConfig().clip == "parameter" and TRAINING_PRESETS["paper"].clip == "parameter"
    assert TRAINING_PRESETS["paper"].clip_norm == 1.0
    with pytest.raises(ValueError, match="clip"):
        TrainConfig(clip="layer")


# -- item 9: a resume must continue the same run ------------------------------------------------
@pytest.mark.parametrize("name", ["lr0", "seed", "n_val", "clip"])
def test_resume_refuses_a_different_option(ds, tmp_path, name):
    train(ds, TINY, tmp_path, progress=False)
    with pytest.raises(ValueError, match=f"different run: {name} ") as exc:
        train(ds, replace(TINY, epochs=2, **{name: ALTERNATIVES[name]}), tmp_path,
              resume=True, progress=False)
    assert "(checkpoint)" in str(exc.value) and str(ALTERNATIVES[name]) in str(exc.value)
    # nothing was overwritten: last.pt still holds epoch 1 of the first run
    assert load_checkpoint(tmp_path / "last.pt")[1]["epoch"] == 1


def test_resume_names_every_difference_and_accepts_more_epochs(ds, tmp_path):
    train(ds, TINY, tmp_path, progress=False)
    with pytest.raises(ValueError) as exc:
        train(ds, replace(TINY, epochs=2, lr0=2e-3, seed=9), tmp_path, resume=True,
              progress=False)
    assert "lr0" in str(exc.value) and "seed" in str(exc.value)
    # epochs, device and num_threads may change
    r = train(ds, replace(TINY, epochs=2, num_threads=1), tmp_path, resume=True, progress=False)
    assert r.history["epoch"] == [1, 2]


def test_resume_refuses_another_data_set(ds, tmp_path):
    train(ds, TINY, tmp_path, progress=False)
    shuffled = ds.isel(case=np.r_[1:80, 0])  # same cases, another order: another split
    shuffled.attrs = {k: v for k, v in ds.attrs.items() if k != "dataset_id"}
    with pytest.raises(ValueError, match="split differs"):
        train(shuffled, replace(TINY, epochs=2), tmp_path, resume=True, progress=False)
    assert ds.attrs.get("dataset_id")
    relabelled = ds.copy()
    relabelled.attrs = {**ds.attrs, "dataset_id": "another"}
    with pytest.raises(ValueError, match="data set 'another'|'another' \\(now\\)"):
        train(relabelled, replace(TINY, epochs=2), tmp_path, resume=True, progress=False)


def test_resume_accepts_a_checkpoint_written_before_the_clip_option(ds, tmp_path):
    train(ds, replace(TINY, clip="global"), tmp_path, progress=False)
    obj = torch.load(tmp_path / "last.pt", weights_only=False)
    del obj["training_config"]["clip"]
    torch.save(obj, tmp_path / "last.pt")
    r = train(ds, replace(TINY, epochs=2, clip="global"), tmp_path, resume=True,
              progress=False)
    assert r.history["epoch"] == [1, 2]
    with pytest.raises(ValueError, match="clip 'global'"):
        train(ds, replace(TINY, epochs=3), tmp_path, resume=True, progress=False)


# -- item 18: a training folder is never silently overwritten -----------------------------------
def test_train_without_resume_refuses_a_folder_with_a_run(ds, tmp_path):
    first = train(ds, TINY, tmp_path, progress=False)
    before = {p: (tmp_path / p).read_bytes() for p in ("last.pt", "best.pt")}
    with pytest.raises(ValueError, match="already holds a training run.*--resume"):
        train(ds, replace(TINY, seed=1), tmp_path, progress=False)
    assert {p: (tmp_path / p).read_bytes() for p in before} == before
    assert first.history["epoch"] == [1]


def test_resume_without_last_pt_refuses_to_overwrite_best_pt(ds, tmp_path):
    train(ds, TINY, tmp_path, progress=False)
    (tmp_path / "last.pt").unlink()
    best = (tmp_path / "best.pt").read_bytes()
    with pytest.raises(ValueError, match="no last.pt"):
        train(ds, TINY, tmp_path, resume=True, progress=False)
    assert (tmp_path / "best.pt").read_bytes() == best


def test_resume_into_an_empty_folder_starts_from_the_beginning(ds, tmp_path, reference):
    r = train(ds, TINY, tmp_path / "new", resume=True, progress=False)
    assert r.history["train_loss"] == reference.history["train_loss"]


def test_stale_temp_files_are_removed(ds, tmp_path):
    tmp_path.mkdir(exist_ok=True)
    for name in ("last.pt.abc123.tmp", "best.pt.x.tmp", ".history.json.q.tmp"):
        (tmp_path / name).write_bytes(b"half a checkpoint")
    train(ds, TINY, tmp_path, progress=False)
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*.tmp"))


def test_history_is_written_after_every_epoch(ds, tmp_path, monkeypatch):
    """Interrupt training in its third epoch: history.json holds the two finished epochs and
    loss.png exists; a resume then ends bit-identical to an uninterrupted run."""
    import rhoguide.learning.train as tr

    cfg = replace(TINY, epochs=4)
    calls = {"n": 0}
    real = tr.evaluate_loss

    def interrupting(*a, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*a, **kw)

    monkeypatch.setattr(tr, "evaluate_loss", interrupting)
    with pytest.raises(KeyboardInterrupt):
        train(ds, cfg, tmp_path / "a", progress=False)
    monkeypatch.setattr(tr, "evaluate_loss", real)
    h = json.loads((tmp_path / "a" / "history.json").read_text())
    assert h["epoch"] == [1, 2]
    assert (tmp_path / "a" / "loss.png").exists()
    resumed = train(ds, cfg, tmp_path / "a", resume=True, progress=False)
    whole = train(ds, cfg, tmp_path / "b", progress=False)
    assert resumed.history["val_loss"] == whole.history["val_loss"]


def test_kill_between_the_two_saves_of_a_best_epoch_is_repaired(ds, tmp_path):
    """last.pt is written before best.pt; when a kill falls between them the resume rewrites
    best.pt from last.pt's weights (the best epoch's)."""
    train(ds, replace(TINY, epochs=2), tmp_path, progress=False)
    meta = load_checkpoint(tmp_path / "last.pt")[1]
    assert meta["best_epoch"] == 2  # the synthetic loss falls every epoch at this size
    (tmp_path / "best.pt").unlink()
    train(ds, TINY, tmp_path / "x", progress=False)  # a best.pt of epoch 1
    (tmp_path / "x" / "best.pt").replace(tmp_path / "best.pt")
    train(ds, replace(TINY, epochs=2), tmp_path, resume=True, progress=False)
    last, _ = load_checkpoint(tmp_path / "last.pt")
    best, bmeta = load_checkpoint(tmp_path / "best.pt")
    assert bmeta["epoch"] == 2
    for k, v in last.state_dict().items():
        assert torch.equal(v, best.state_dict()[k]), k


def test_epochs_must_be_positive_and_a_resume_cannot_go_back(ds, tmp_path):
    with pytest.raises(ValueError, match="epochs must be >= 1"):
        TrainConfig(epochs=0)
    for bad in ({"lr0": 0.0}, {"lr0": float("nan")}, {"clip_norm": -1.0}, {"decay": -0.1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(**bad)
    train(ds, replace(TINY, epochs=2), tmp_path, progress=False)
    with pytest.raises(ValueError, match="beyond epochs 1"):
        train(ds, TINY, tmp_path, resume=True, progress=False)


def test_out_that_is_a_file_is_refused(ds, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        train(ds, TINY, f, progress=False)


def test_config_fields_round_trip():
    assert set(RESUME_MUST_MATCH) <= set(asdict(TINY))


def test_checkpoint_is_fsynced_before_the_rename(tmp_path, monkeypatch):
    """A power cut after the rename must not leave an empty last.pt: the data reach the disk
    (fsync) before ``os.replace`` publishes the file."""
    import os

    from rhoguide.learning import model as model_mod
    from rhoguide.learning.model import DensityLSTM, save_checkpoint

    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(model_mod.os, "fsync", lambda fd: (events.append("fsync"),
                                                           real_fsync(fd))[1])
    monkeypatch.setattr(model_mod.os, "replace", lambda a, b: (events.append("replace"),
                                                               real_replace(a, b))[1])
    save_checkpoint(tmp_path / "last.pt", DensityLSTM(hidden=4, layers=1))
    assert events[:2] == ["fsync", "replace"]


# -- item 3, campaigns: every option that changes results changes them ---------------------------
#: (base overrides, the option changed). Noise is compared on the fading-memory filter: the
#: exponential model takes no measurements, so noise cannot change its flights (the paper's
#: Tables 7 and 9 give it the same numbers). Chunking and backends are shown not to change
#: results in test_campaign; the rotation flag in test_hardening_commands.
CAMPAIGN_ALTERNATIVES = {
    "noise": ({"estimator": "fading-memory"}, {"noise": True}),
    "gamma0": ({}, {"gamma0": -15.0 * np.pi / 180.0}),
    "dispersions": ({}, {"dispersions": "uniform:dust=0.1..0.9,wave=1..2,rpscale=1"}),
    "seed": ({}, {"seed": 1}),
    "estimator": ({}, {"estimator": "fading-memory"}),
    "lateral": ({}, {"guidance": {"lateral": "predictive"}}),
}


_BASE_MISS: dict[str, float] = {}


def _one_case(out, **kw) -> float:
    from rhoguide.campaign import CampaignConfig, run_campaign

    cfg = CampaignConfig(**{"estimator": "exponential", "cases": 1, "chunk_size": 1, **kw})
    res = run_campaign(cfg, out, backend="serial", progress=False)
    return float(res.dataset["miss_m"].values[0])


@pytest.mark.parametrize("name", sorted(CAMPAIGN_ALTERNATIVES))
def test_campaign_option_changes_the_flight(tmp_path, name):
    """One case flown with one option changed: a different miss (an option lost between the
    config and the chunk that flies leaves it bit-identical)."""
    base, change = CAMPAIGN_ALTERNATIVES[name]
    key = repr(sorted(base.items()))
    if key not in _BASE_MISS:  # the same base flight serves several options
        _BASE_MISS[key] = _one_case(tmp_path / "base", **base)
    a = _BASE_MISS[key]
    b = _one_case(tmp_path / "alt", **base, **change)
    assert a != b, f"{name} left the miss at {a} m"


def test_training_threads_are_capped_at_the_cpus_and_recorded(ds, tmp_path, monkeypatch):
    """A thread count above the CPUs this process may use is capped (oversubscribed threads
    spin-wait against each other); the count training ran on is in environment.json."""
    import os

    from rhoguide.learning.train import effective_threads

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert effective_threads(8) == 2
    assert effective_threads(1) == 1
    assert effective_threads(2) == 2
    before = torch.get_num_threads()
    train(ds, replace(TINY, epochs=1, num_threads=1), tmp_path, progress=False)
    env = json.loads((tmp_path / "environment.json").read_text())
    assert env["torch_threads"] == 1
    assert torch.get_num_threads() == before  # restored after training


def test_early_stopping_runs_the_same_epochs_and_resumes_stopped(ds, tmp_path):
    """``patience`` ends a run once that many epochs have not improved on the best; the epochs
    it ran are those of the full run bit for bit (the schedule counts mini-batches), and a
    resumed run that had stopped trains nothing more."""
    full = train(ds, replace(TINY, epochs=12, lr0=3e-2), tmp_path / "full", progress=False)
    val = full.history["val_loss"]
    best, best_epoch, stop = float("inf"), 0, len(val)
    for e, v in enumerate(val, start=1):  # where patience 2 ends the full run's history
        if v < best:
            best, best_epoch = v, e
        if e - best_epoch >= 2:
            stop = e
            break
    assert stop < 12  # lr0 3e-2 on this small set: the validation loss stalls within 12
    short = train(ds, replace(TINY, epochs=12, lr0=3e-2, patience=2), tmp_path / "short",
                  progress=False)
    assert len(short.history["epoch"]) == stop and short.best_epoch == best_epoch
    assert short.history["val_loss"] == val[:stop]
    again = train(ds, replace(TINY, epochs=12, lr0=3e-2, patience=2), tmp_path / "short",
                  resume=True, progress=False)
    assert again.history["epoch"] == short.history["epoch"]
    with pytest.raises(ValueError, match="patience"):
        TrainConfig(patience=0)
