"""Smoke tests of the commands and options no other test invoked (issue 15 item 6):
``fly --rotation``, ``--gamma0 auto``, ``campaign --model``, ``compare --noise``,
``evaluate-density --subset``, ``rhoguide curriculum`` and ``rhoguide reproduce`` (``fly
--noise`` is in test_noise). Each checks that the option reaches what it claims to change.

Flights are single cases, campaigns 2 cases; curriculum and reproduce are run end to end by
test_study through the API, so here their commands are checked with the study itself replaced
by a recorder (what the command hands over is the point)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rhoguide.cli import app

run = CliRunner().invoke


def _json(r) -> dict:
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_fly_rotation_changes_the_flight():
    plain = _json(run(app, ["fly", "--json"]))
    rot = _json(run(app, ["fly", "--rotation", "--json"]))
    assert rot["status"] == "landed"
    # the rotation-aware predictor flies another bank profile: another miss (measured 12.6 km
    # without, and it must differ by more than the predictor's 10 m accuracy)
    assert abs(rot["miss_km"] - plain["miss_km"]) > 0.01


def test_fly_gamma0_auto_is_the_trimmed_angle():
    auto = _json(run(app, ["fly", "--atmosphere", "exponential", "--gamma0", "auto",
                           "--json"]))
    assert auto["gamma0_deg"] != pytest.approx(-15.65, abs=1e-3)  # not the default
    assert -60.0 <= auto["gamma0_deg"] <= 0.0
    fixed = _json(run(app, ["fly", "--atmosphere", "exponential", "--gamma0",
                            repr(auto["gamma0_deg"]), "--json"]))
    # auto is exactly the trim's angle: the same flight (float64 print/parse round trip)
    assert fixed["miss_km"] == pytest.approx(auto["miss_km"], rel=1e-9)


def test_campaign_model_flies_that_checkpoint(tmp_path):
    from rhoguide.learning.estimator import DEFAULT_CHECKPOINT

    args = ["campaign", "--estimator", "lstm", "--cases", "2", "--chunk-size", "2",
            "--backend", "serial", "--no-progress", "--json"]
    r = _json(run(app, args + ["--model", str(DEFAULT_CHECKPOINT), "--out",
                                str(tmp_path / "a")]))
    assert r["cases"] == 2
    cfg = json.loads((tmp_path / "a" / "config.json").read_text())
    assert Path(json.dumps(cfg)).name and str(DEFAULT_CHECKPOINT) in json.dumps(cfg)
    bad = run(app, args + ["--model", str(tmp_path / "none.pt"), "--out", str(tmp_path / "b")])
    assert bad.exit_code == 2 and "none.pt" in bad.output


def test_compare_noisy_uses_table9(tmp_path):
    from rhoguide.campaign import CampaignConfig, run_campaign
    from test_campaign_hardening import fake_chunk

    d = tmp_path / "lstm"
    run_campaign(CampaignConfig(estimator="lstm", cases=4, chunk_size=2), d, backend="serial",
                 progress=False, chunk_fn=fake_chunk)
    quiet = run(app, ["compare", str(d), "--out", str(tmp_path / "q")])
    noisy = run(app, ["compare", str(d), "--noise", "--out", str(tmp_path / "n")])
    assert quiet.exit_code == 0 and noisy.exit_code == 0, noisy.output
    # the paper's LSTM mean miss: 0.17 km noiseless (Table 7), 0.44 km noisy (Table 9)
    assert "0.44" in noisy.output and "0.17" not in noisy.output
    assert "0.17" in quiet.output
    assert "0.44" in (tmp_path / "n" / "table.md").read_text()


def test_evaluate_density_subset(tmp_path):
    import torch

    from rhoguide.learning.dataset import build_dataset, save_dataset, synthetic_cases
    from rhoguide.learning.train import TrainConfig, train

    torch.set_num_threads(1)
    ds = build_dataset(synthetic_cases(n_case=30, n_step=20, seed=1))
    dpath = tmp_path / "ds.nc"
    save_dataset(ds, dpath)
    train(ds, TrainConfig(epochs=1, batch_size=8, hidden=4, layers=1, n_train=16, n_val=6,
                          device="cpu"), tmp_path / "m", progress=False)
    base = ["evaluate-density", "--model", str(tmp_path / "m" / "best.pt"), "--dataset",
            str(dpath), "--json"]
    test = _json(run(app, base + ["--subset", "test"]))
    every = _json(run(app, base + ["--subset", "all"]))
    assert (test["subset"], test["n_cases"]) == ("test", 30 - 16 - 6)
    assert (every["subset"], every["n_cases"]) == ("all", 30)
    other = build_dataset(synthetic_cases(n_case=30, n_step=20, seed=2))
    other.attrs["dataset_id"] = "another"
    save_dataset(other, tmp_path / "other.nc")
    r = run(app, base[:4] + [str(tmp_path / "other.nc"), "--subset", "test"])
    assert r.exit_code == 2 and "not trained on this data set" in r.output


def test_curriculum_command_hands_over_its_options(tmp_path, monkeypatch):
    # imported before the patch: the command imports rhoguide.reproduce, which binds
    # run_curriculum by name at its first import and would otherwise keep the recorder for
    # every later test (test_study's reproduction then finds no curriculum state)
    import rhoguide.learning.curriculum as cur
    import rhoguide.reproduce  # noqa: F401
    from rhoguide.learning.curriculum import CurriculumResult

    seen = {}

    def recorder(cfg, out, **kw):
        seen.update(cfg=cfg, out=out, **kw)
        return CurriculumResult(Path(out), Path(out) / "m.pt", [], True)

    monkeypatch.setattr(cur, "run_curriculum", recorder)
    r = run(app, ["curriculum", "--preset", "quick", "--out", str(tmp_path), "--backend",
                  "serial", "--device", "cpu", "--lateral", "predictive", "--json"])
    d = _json(r)
    assert d["converged"] is True and d["final_model"].endswith("m.pt")
    cfg = seen["cfg"]
    assert cfg.lateral == "predictive" and cfg.train.device == "cpu"
    assert seen["backend"] == "serial" and seen["out"] == tmp_path
    assert run(app, ["curriculum", "--backend", "cloud"]).exit_code == 2


def test_reproduce_command_hands_over_its_options(tmp_path, monkeypatch):
    import rhoguide.reproduce as rp

    seen = {}

    class Result:
        tables: dict = {}
        report = tmp_path / "report.md"

    def recorder(study, out, **kw):
        seen.update(study=study, out=out, **kw)
        return Result()

    monkeypatch.setattr(rp, "reproduce", recorder)
    r = run(app, ["reproduce", "--preset", "quick", "--out", str(tmp_path), "--backend",
                  "serial", "--device", "cpu", "--lateral", "predictive", "--resume",
                  "--sources", "gram:x.txt"])
    assert r.exit_code == 0, r.output
    assert seen["study"].lateral == "predictive" and seen["device"] == "cpu"
    assert seen["resume"] is True and tuple(seen["sources"]) == ("gram:x.txt",)
    assert "report:" in r.output
    r = run(app, ["reproduce", "--out", str(tmp_path), "--backend", "serial", "--json"])
    d = _json(r)
    assert d["report"] == str(tmp_path / "report.md") and d["tables"] == {}
