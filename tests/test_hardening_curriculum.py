"""The curriculum's stopping rule on common random numbers (issue 15 item 10).

With fresh draws every iteration, the change of the mean miss between two iterations carries
the sampling noise of two independent campaigns (2-3 % relative at 2000 cases, the size of
the 3 % tolerance). On the same draws the noise of the draws cancels in the paired change.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import rhoguide.learning.curriculum as cur
from rhoguide.learning.curriculum import CurriculumConfig, paired_change, run_curriculum


def test_every_lstm_campaign_flies_the_same_draws():
    c = CurriculumConfig(seed=100)
    assert [c.campaign_seed(k) for k in range(4)] == [100, 101, 101, 101]
    fresh = CurriculumConfig(seed=100, common_draws=False)
    assert [fresh.campaign_seed(k) for k in range(4)] == [100, 101, 102, 103]
    # a curriculum stored before the option (fresh draws) still resumes with fresh draws
    assert "common_draws" not in fresh.to_dict() and c.to_dict()["common_draws"] is True


def test_paired_change_cancels_the_draws_noise():
    rng = np.random.default_rng(0)
    prev = rng.lognormal(0.0, 0.8, 2000) * 1e3  # per-case misses [m], heavy tailed
    cur_ = prev * 1.01 + rng.normal(0.0, 5.0, prev.size)  # 1 % worse on every draw
    pc = paired_change(prev, cur_)
    assert pc["delta_mean"] == pytest.approx(0.01, abs=2e-3)  # the 5 m jitter: < 0.2 %
    # unpaired, two campaigns of 2000 draws: SE of a relative mean change ~ sqrt(2) cv/sqrt(n)
    unpaired = np.sqrt(2.0) * prev.std() / prev.mean() / np.sqrt(prev.size)
    assert unpaired > 0.02  # the 2-3 %: as large as the 3 % tolerance
    assert pc["se_delta_mean"] < 0.1 * unpaired and pc["se_delta_std"] < 0.1 * unpaired
    with pytest.raises(ValueError, match="same cases"):
        paired_change(prev, prev[:-1])


def test_run_curriculum_uses_common_draws_and_records_the_standard_errors(tmp_path, monkeypatch):
    """The loop with stand-ins for campaigns and training: every LSTM campaign gets seed + 1,
    and each change is recorded with its paired standard error."""
    seeds: list[int] = []

    def fake_campaign(cc, out, **kw):
        seeds.append(cc.seed)
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        draws = np.random.default_rng(cc.seed).lognormal(0.0, 0.8, cc.cases) * 1e3
        quality = 1.0 + 0.01 * len(seeds)  # each model a little different
        miss = draws * quality
        xr.Dataset({"miss_m": ("case", miss), "range_to_go_m": ("case", miss)}).to_netcdf(
            out / "cases.nc", engine="h5netcdf")
        (out / "summary.json").write_text(json.dumps({
            "mean_km": miss.mean() / 1e3, "std_km": miss.std() / 1e3,
            "p99_km": 0.0, "within_2km": 0.5}))

    def fake_train(ds, config, out, **kw):
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "best.pt").write_text("model")

    monkeypatch.setattr(cur, "run_campaign", fake_campaign)
    monkeypatch.setattr(cur, "train", fake_train)
    monkeypatch.setattr(cur, "_dataset_for", lambda camp, path, seed: path)
    monkeypatch.setattr(cur, "open_dataset", lambda path: None)
    import rhoguide.learning.model as model_mod

    monkeypatch.setattr(model_mod, "load_checkpoint", lambda path: (None, {}))
    cfg = CurriculumConfig(cases=500, seed=7, max_iterations=3, min_iterations=2,
                           tolerance=0.0)
    logs: list[str] = []
    res = run_curriculum(cfg, tmp_path, backend="serial", progress=False, log=logs.append)
    assert seeds == [7, 8, 8, 8]  # exponential data, then the same draws three times
    for rec in res.iterations[1:]:
        assert rec["paired"] and rec["se_delta_mean"] < 1e-3  # identical draws: only the
        # model's 1 % changes, no draw noise
        assert rec["delta_mean"] == pytest.approx(0.01 / (1.0 + 0.01 * (rec["iteration"])),
                                                  rel=1e-6)
    assert any("on the same draws" in s for s in logs)
