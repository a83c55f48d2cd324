"""Predictive rows beside the deadband ones (issue 11): ``rhoguide compare`` and the
``reproduce`` report's compare-predictive stage, on tiny real campaigns."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import xarray as xr

from rhoguide.campaign.config import CampaignConfig
from rhoguide.campaign.runner import run_campaign
from rhoguide.evaluation import tables
from rhoguide.learning.estimator import DEFAULT_CHECKPOINT


def _campaign(out: Path, estimator: str, lateral: str, cases: int) -> Path:
    opts = {"checkpoint": str(DEFAULT_CHECKPOINT)} if estimator == "lstm" else {}
    run_campaign(CampaignConfig(estimator=estimator, cases=cases, seed=7, chunk_size=cases,
                                estimator_options=opts, guidance={"lateral": lateral}),
                 out, backend="serial", progress=False)
    return out


@pytest.fixture(scope="module")
def filter_pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("lateral")
    return (_campaign(root / "db", "fading-memory", "deadband", 3),
            _campaign(root / "pred", "fading-memory", "predictive", 3))


def test_lateral_mode_is_read_from_the_stored_config(filter_pair) -> None:
    db, pred = filter_pair
    with xr.open_dataset(db / "cases.nc", engine="h5netcdf") as f:
        assert tables.lateral_mode(f) == "deadband"
    with xr.open_dataset(pred / "cases.nc", engine="h5netcdf") as f:
        assert tables.lateral_mode(f) == "predictive"
    # a campaign stored before the predictive channel existed has no lateral field
    assert tables.lateral_mode(xr.Dataset(attrs={"config": json.dumps({"guidance": {}})})) \
        == "deadband"
    assert tables.lateral_mode(xr.Dataset()) == "deadband"


def test_group_by_estimator_puts_predictive_after_deadband() -> None:
    keys = ["lstm, predictive", "oracle", "lstm", "oracle, predictive"]
    assert tables.group_by_estimator(keys) == [
        "lstm", "lstm, predictive", "oracle", "oracle, predictive"]
    assert tables.row_label("lstm, predictive").endswith(", predictive lateral")


def test_compare_puts_predictive_rows_beside_deadband(filter_pair, tmp_path: Path) -> None:
    """The predictive campaign is its own row right after the deadband one, with the
    paper's columns blank (the paper flew the deadband) while the deadband row carries
    them; the downrange/crossrange table names each row's lateral channel."""
    from typer.testing import CliRunner

    from rhoguide.cli import app

    db, pred = filter_pair
    out = tmp_path / "cmp"
    res = CliRunner().invoke(app, ["compare", str(pred), str(db), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output.strip().splitlines()[-1])
    assert data["fading-memory"]["cases"] == 3
    assert data["fading-memory, predictive"]["cases"] == 3
    md = (out / "table.md").read_text().splitlines()
    rows = [ln for ln in md if ln.startswith("| Exponential w/ Filter")]
    # comparison table: deadband first (given second on the command line), then predictive
    assert "predictive" not in rows[0] and "predictive lateral" in rows[1]
    paper_db = rows[0].split("|")[-5:-1]
    paper_pred = rows[1].split("|")[-5:-1]
    assert all(c.strip() for c in paper_db), rows[0]  # the paper's filter row beside ours
    assert not any(c.strip() for c in paper_pred), rows[1]
    lat_rows = [ln for ln in md if ln.startswith("| Exponential w/ Filter | ")]
    assert [r.split("|")[2].strip() for r in lat_rows[-2:]] == ["deadband", "predictive"]
    assert "reversals" in (out / "table.md").read_text()


def test_reproduce_predictive_stage_and_report(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """The compare-predictive stage flies ``PREDICTIVE_ESTIMATORS`` predictive on the first
    ``PREDICTIVE_CASES`` of the comparison's draws; the report pairs each with its deadband
    campaign restricted to those cases; a finished campaign is not flown again."""
    import rhoguide.reproduce as rp
    from rhoguide.reproduce.report import _predictive_section

    monkeypatch.setattr(rp, "PREDICTIVE_CASES", 2)
    preset = rp.StudyPreset("tiny", rp.STUDY_PRESETS["quick"]().curriculum, compare_cases=3,
                            chunk_size=3)
    out = tmp_path / "study"
    for est in rp.PREDICTIVE_ESTIMATORS:
        _campaign(out / "compare" / est, est, "deadband", 3)
    assert _predictive_section(out, preset) is None  # the stage has not run
    rp._predictive_comparison(out, preset, DEFAULT_CHECKPOINT, None, "serial", None, False,
                              lambda s: None)
    for est in rp.PREDICTIVE_ESTIMATORS:
        stored = json.loads((out / "compare-predictive" / est / "config.json").read_text())
        assert stored["guidance"]["lateral"] == "predictive" and stored["cases"] == 2
        assert stored["seed"] == preset.compare_seed
    section, summaries = _predictive_section(out, preset)
    assert list(summaries) == ["fading-memory", "fading-memory, predictive", "lstm",
                               "lstm, predictive", "oracle", "oracle, predictive"]
    assert all(s["cases"] == 2 for s in summaries.values())  # deadband restricted to 2
    assert "predictive" in section.table_md and "reversals" in section.table_md
    assert (out / "table_predictive.csv").exists()

    def boom(*a: object, **k: object) -> None:
        raise AssertionError("a finished predictive campaign was flown again")

    monkeypatch.setattr(rp, "run_campaign", boom)
    rp._predictive_comparison(out, preset, DEFAULT_CHECKPOINT, None, "serial", None, False,
                              lambda s: None)
