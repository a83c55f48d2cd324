"""End-to-end study tests: real campaigns, real training, curriculum and reproduce (tiny sizes)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
import xarray as xr

from rhoguide.campaign.config import CampaignConfig
from rhoguide.campaign.runner import run_campaign
from rhoguide.learning.curriculum import CurriculumConfig, run_curriculum
from rhoguide.learning.dataset import build_dataset
from rhoguide.learning.train import TrainConfig, train

# the presets' formulation (deviation input, measured baseline), so the curriculum's warm starts
# and the in-loop estimator run it end to end
TINY_TRAIN = TrainConfig(epochs=3, batch_size=8, hidden=8, layers=2, dropout=0.0, n_train=24,
                         n_val=8, device="cpu", seed=0, num_threads=1, inputs="deviation",
                         baseline="measured")


@pytest.fixture(scope="module")
def exp_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exp") / "campaign"
    run_campaign(CampaignConfig(estimator="exponential", cases=40, seed=3, chunk_size=20,
                                save_dataset=True), out, backend="serial", progress=False)
    return out


def test_training_on_a_real_campaign_reduces_the_loss(exp_campaign: Path, tmp_path: Path) -> None:
    with xr.open_dataset(exp_campaign / "cases.nc", engine="h5netcdf") as f:
        ds = build_dataset(f.load())
    cfg = replace(TINY_TRAIN, epochs=40, batch_size=4, hidden=16, lr0=1e-2)
    res = train(ds, cfg, tmp_path / "model", progress=False)
    tr = res.history["train_loss"]
    first, last = tr[0], min(tr[-5:])
    # Normalised targets have unit variance, so the first epoch's loss is ~1; 240 optimiser
    # steps on 24 real sequences must cut it clearly (threshold 0.85: measured well below).
    assert last < 0.85 * first, (first, last)
    assert res.best_val_loss < res.history["val_loss"][0]


def test_curriculum_runs_two_iterations_and_applies_the_stopping_rule(
    exp_campaign: Path, tmp_path: Path
) -> None:
    base = CurriculumConfig(cases=40, seed=3, train=TINY_TRAIN, retrain_epochs=1,
                            max_iterations=2, min_iterations=2, tolerance=1e9, chunk_size=20)
    # a tolerance no change can exceed: converged at the first comparison (iteration 2)
    res = run_curriculum(base, tmp_path / "loose", backend="serial", progress=False,
                         initial_campaign=exp_campaign, log=lambda s: None)
    assert [it["iteration"] for it in res.iterations] == [1, 2]
    assert res.converged
    assert "delta_mean" in res.iterations[1] and "delta_mean" not in res.iterations[0]
    # both iterations flew real LSTM campaigns of all cases
    for k in (1, 2):
        summary = json.loads((tmp_path / "loose" / f"iter-{k:02d}" / "campaign"
                              / "summary.json").read_text())
        assert summary["cases"] == 40 and summary["estimator"] == "lstm"
    # iteration 1's data retrained a model (warm start), which iteration 2 flew
    assert res.iterations[1]["flown_with"].endswith("iter-01/model/best.pt")

    # a zero tolerance cannot be met: it stops at max_iterations, not converged
    strict = replace(base, tolerance=0.0)
    res2 = run_curriculum(strict, tmp_path / "strict", backend="serial", progress=False,
                          initial_campaign=exp_campaign, log=lambda s: None)
    assert not res2.converged and len(res2.iterations) == 2
    d = res2.iterations[1]
    assert d["delta_mean"] > 0.0 or d["delta_std"] > 0.0

    # resuming a finished curriculum redoes nothing
    res3 = run_curriculum(strict, tmp_path / "strict", backend="serial", progress=False,
                          initial_campaign=exp_campaign, resume=True, log=lambda s: None)
    assert res3.iterations == res2.iterations
    with pytest.raises(FileExistsError):
        run_curriculum(strict, tmp_path / "strict", backend="serial", progress=False,
                       initial_campaign=exp_campaign, log=lambda s: None)


def test_reproduce_end_to_end_and_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import rhoguide.reproduce as rp

    cur = CurriculumConfig(cases=40, seed=3, train=TINY_TRAIN, retrain_epochs=1,
                           max_iterations=2, min_iterations=2, tolerance=1e9, chunk_size=20)
    preset = rp.StudyPreset("tiny", cur, compare_cases=6, noisy_epochs=1,
                            density_test_cases=8, chunk_size=6)
    out = tmp_path / "study"
    logged: list[str] = []
    # the local backend: the noisy model trains in a process of its own beside the next stages
    res = rp.reproduce(preset, out, backend="local", workers=1, progress=False, device="cpu",
                       log=logged.append)
    assert any("noisy-model (in a process of its own" in line for line in logged)
    report = (out / "report.md").read_text()
    for est in rp.ESTIMATORS:
        assert est in res.tables["noiseless"] and est in res.tables["noisy"]
        assert res.tables["noiseless"][est]["cases"] == 6
    assert "Table 7" in report and "2.93" in report  # the paper's values side by side
    assert (out / "table_noiseless.csv").exists() and (out / "table_noisy.csv").exists()
    figs = list((out / "figures").glob("*.png"))
    assert len(figs) >= 7, figs
    # the density stage ran on real campaign data: its paper dispersions give the Bayes bound
    dens = json.loads((out / "density" / "density_error.json").read_text())
    assert len(dens["bayes_at_guidance_start_pct"]) == 39
    assert all(v > 0 for v in dens["bayes_at_guidance_start_pct"])
    assert 0.0 < dens["posterior_dust_sd_mean"] < 1.0
    assert "Bayes, dust and wave unknown" in report
    # the bands stage fitted the final model's density bands on the four built-in sets
    bands = json.loads((out / "bands" / "bands.json").read_text())
    assert [r["source"] for r in bands["in_sample"]] == [n for n, _, _ in rp.BAND_SOURCES]
    assert (out / "bands" / "model.pt").exists() and "Density bands" in report
    state = json.loads((out / "state.json").read_text())
    assert state["stages"]["noisy-model"] > 0.0
    # the noisy model trained beside the other stages equals one trained here, in order (as
    # the serial backend does): the same data, seed and single torch thread, bit for bit
    import torch

    cur = json.loads((out / "curriculum" / "state.json").read_text())
    tc = replace(preset.curriculum.train, epochs=preset.noisy_epochs, seed=99, device="cpu")
    rp._train_noisy_model(out / "curriculum", Path(cur["final_model"]), tmp_path / "noisy2", tc)
    a = torch.load(out / "noisy-model" / "model" / "best.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "noisy2" / "model" / "best.pt", weights_only=True)["state_dict"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    # interrupt after the comparison: forget the last stages, then resume; nothing earlier may
    # run again (the curriculum and campaigns would raise if called)
    state = json.loads((out / "state.json").read_text())
    for stage in ("compare-noisy", "report"):
        state["stages"].pop(stage)
    (out / "state.json").write_text(json.dumps(state))
    import shutil

    shutil.rmtree(out / "compare-noisy" / "oracle")

    def boom(*a: object, **k: object) -> None:
        raise AssertionError("a finished stage was redone")

    monkeypatch.setattr(rp, "run_curriculum", boom)
    calls: list[str] = []
    real = rp.run_campaign

    def counting(cfg: CampaignConfig, *a: object, **k: object):  # noqa: ANN202
        calls.append(f"{cfg.estimator}-{cfg.noise}")
        return real(cfg, *a, **k)

    monkeypatch.setattr(rp, "run_campaign", counting)
    res2 = rp.reproduce(preset, out, backend="serial", progress=False, device="cpu",
                        resume=True, log=lambda s: None)
    assert calls == ["oracle-True"]
    assert res2.tables["noisy"]["oracle"]["cases"] == 6
    # with a real source the generalisation stage runs on the final model and reaches the
    # report (the earlier stages are still not redone)
    lat = Path(__file__).resolve().parents[2] / "shared" / "data" / "marsgram" / "LAT20N.txt.gz"
    if lat.exists():
        rp.reproduce(preset, out, backend="serial", progress=False, device="cpu", resume=True,
                     log=lambda s: None, sources=[f"gram:{lat}"])
        report = (out / "report.md").read_text()
        assert "Generalisation to real MarsGRAM atmospheres" in report
        assert "| LAT20N | 6 |" in report
    with pytest.raises(Exception, match="--resume"):
        rp.reproduce(preset, out, backend="serial", progress=False, device="cpu",
                     log=lambda s: None)


def test_compare_command_writes_table_and_figures(exp_campaign: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from rhoguide.cli import app

    out = tmp_path / "cmp"
    res = CliRunner().invoke(app, ["compare", str(exp_campaign), str(exp_campaign),
                                   "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output.strip().splitlines()[-1])
    assert data["exponential"]["cases"] == 40 and "exponential (2)" in data
    for name in ("table.md", "table.csv", "miss_scatter.png", "range_histogram.png",
                 "density_profiles.png"):
        assert (out / name).stat().st_size > 0, name
    assert "2.93" in (out / "table.md").read_text()  # the paper's exponential row beside ours
    bad = CliRunner().invoke(app, ["compare", str(tmp_path / "nope")])
    assert bad.exit_code == 2 and "cases.nc" in bad.output


def test_a_stage_beside_the_driver_hands_its_error_back(tmp_path: Path) -> None:
    """The noisy-model stage in its own process: an error there (here, a curriculum folder
    without campaigns) reaches the driver as the stage's exception, and stopping the stage
    afterwards neither hangs nor leaves the process running."""
    import rhoguide.reproduce as rp

    beside = rp._BesideStage(rp._train_noisy_model, tmp_path / "no-curriculum",
                             tmp_path / "none.pt", tmp_path / "noisy", TINY_TRAIN)
    with pytest.raises(IndexError):
        beside.result()
    procs = list((getattr(beside._pool, "_processes", None) or {}).values())
    beside.stop()
    assert not any(p.is_alive() for p in procs)


def test_density_section_shows_a_dash_where_a_reference_is_missing():
    """A mixture's data set has no Bayes reference: the report's table and text say so with
    a dash and a sentence, never "nan"."""
    from rhoguide.reproduce.report import _density_section

    d = {"altitude_km": [4.0, 6.0], "at_guidance_start_pct": [4.2, 3.5],
         "irreducible_at_guidance_start_pct": [2.7, 2.8], "at_end_pct": [2.9, 2.2],
         "irreducible_at_end_pct": [1.5, 0.7]}
    sec = _density_section(d, [])
    assert "nan" not in sec.table_md.lower() and "nan" not in sec.text.lower()
    assert "| 4 | 4.20 | 2.70 | 1.56 | - | - | - | 2.90 | 1.50 |" in sec.table_md
    assert "No Bayes estimate here" in sec.text
