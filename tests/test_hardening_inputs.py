"""Malformed inputs end in one clear message and a non-zero exit, never a traceback and never
silently accepted (issue 15 item 20). ``scripts/bad_inputs.py`` tries the full list through
real subprocesses and writes the table in docs/hardening.md; the cases here are the fast ones,
in process."""

from __future__ import annotations

import pytest

from rhoguide.campaign.dispersions import parse_dispersions
from rhoguide.errors import ConfigError


@pytest.mark.parametrize(("spec", "match"), [
    ("uniform:rpscale=1..2", "rpscale = '1..2': one number"),
    ("uniform:thermal_sd=1..3", "thermal_sd = '1..3': one number"),
    ("uniform:dust=0.1..0.5,dust=0.2..0.3", "dust is given twice"),
    ("uniform:wave=1..2,wave_offset=1.5..2", "wave_offset is given twice"),
])
def test_dispersion_specs_that_were_silently_reinterpreted(spec, match):
    with pytest.raises(ConfigError, match=match):
        parse_dispersions(spec)


def test_single_values_still_parse():
    s = parse_dispersions("uniform:dust=0.5..1,wave=2,rpscale=1")
    assert s.rpscale == 1.0 and s.wave_offset == (2.0, 2.0)


# -- files that are not what they claim to be ---------------------------------------------------
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from rhoguide.learning.model import DensityLSTM, save_checkpoint

    d = tmp_path_factory.mktemp("ckpt")
    return save_checkpoint(d / "best.pt", DensityLSTM(hidden=4, layers=1))


def _bad_files(tmp_path, checkpoint):
    import torch

    text = tmp_path / "text.pt"
    text.write_text("hello\n")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(checkpoint.read_bytes()[: checkpoint.stat().st_size // 3])
    other = tmp_path / "linear.pt"
    torch.save(torch.nn.Linear(3, 2).state_dict(), other)
    return {"a text file": text, "a truncated checkpoint": cut, "an unrelated torch model": other,
            "a folder": tmp_path}


def test_bad_checkpoints_raise_config_errors(tmp_path, checkpoint):
    from rhoguide.learning.model import load_checkpoint

    for what, path in _bad_files(tmp_path, checkpoint).items():
        with pytest.raises(ConfigError, match=str(path)):
            load_checkpoint(path)
        assert what  # each kind named in the parametrisation above


def test_bad_checkpoints_in_the_cli_end_in_one_line(tmp_path, checkpoint):
    from typer.testing import CliRunner

    from rhoguide.cli import app

    ds = tmp_path / "none.nc"
    for path in _bad_files(tmp_path, checkpoint).values():
        r = CliRunner().invoke(app, ["evaluate-density", "--model", str(path), "--dataset",
                                     str(ds)])
        assert r.exit_code == 2, r.output
        assert "Traceback" not in r.output and r.output.startswith("error: ")


def test_training_data_that_is_not_a_data_set(tmp_path):
    import numpy as np
    import xarray as xr
    from typer.testing import CliRunner

    from rhoguide.cli import app

    cases = tmp_path / "cases.nc"
    xr.Dataset({"miss_m": ("case", np.ones(3))}).to_netcdf(cases, engine="h5netcdf")
    text = tmp_path / "text.nc"
    text.write_text("not netcdf\n")
    for path, msg in ((cases, "per-case results"), (text, "cannot be read"),
                      (tmp_path / "none.nc", "no such file"), (tmp_path, "is a folder")):
        r = CliRunner().invoke(app, ["train", "--dataset", str(path), "--out",
                                     str(tmp_path / "run"), "--no-progress"])
        assert r.exit_code == 2 and msg in r.output, r.output
    assert not (tmp_path / "run" / "last.pt").exists()


def test_malformed_campaign_config_json(tmp_path):
    from rhoguide.campaign import storage

    (tmp_path / "config.json").write_text('{"estimator": "exponential", "cases": ')
    with pytest.raises(ConfigError, match="not valid JSON"):
        storage.read_config(tmp_path)
    (tmp_path / "config.json").write_text("[1, 2]")
    with pytest.raises(ConfigError, match="not a campaign config"):
        storage.read_config(tmp_path)


def test_gram_rows_out_of_order_are_not_silent(tmp_path):
    import warnings

    from rhoguide.atmosphere.marsgram import MarsGramWarning, load_marsgram
    from test_marsgram_loader import _rows, _write

    rows = _rows(3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an ordered file loads without a word
        load_marsgram(_write(tmp_path / "LATok.txt", rows))
    i = 36 + 20  # profile 1, two levels swapped
    rows[[i, i + 1]] = rows[[i + 1, i]]
    with pytest.warns(MarsGramWarning, match="1 profile.*profile 1 at data row 58"):
        got = load_marsgram(_write(tmp_path / "LATswap.txt", rows))
    assert len(got) == 3


@pytest.mark.parametrize(("argv", "msg"), [
    (["campaign", "--estimator", "exponential", "--cases", "1000000000"], "at most"),
    (["curriculum", "--device", "tpu"], "'--device': Value error, 'tpu' is not one of"),
    (["reproduce", "--device", "tpu"], "'--device': Value error, 'tpu' is not one of"),
])
def test_options_refused_before_any_work(argv, msg, tmp_path):
    from typer.testing import CliRunner

    from rhoguide.cli import app

    r = CliRunner().invoke(app, [*argv, "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and msg in r.output, r.output
    assert not (tmp_path / "out").exists()


def test_compare_a_corrupt_cases_file(tmp_path):
    from typer.testing import CliRunner

    from rhoguide.cli import app

    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "cases.nc").write_bytes(b"\x89HDF\r\n")
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "c"), "--out", str(tmp_path / "r")])
    assert r.exit_code == 2 and "cannot be read" in r.output, r.output


def test_a_campaign_refused_before_any_work_leaves_no_config(tmp_path, monkeypatch):
    """An executor that refuses to start (an unreachable scheduler) must not leave the
    config.json that would refuse the corrected rerun without --resume."""
    import rhoguide.campaign.runner as runner
    from rhoguide.campaign import CampaignConfig, run_campaign

    def unreachable(*a, **kw):
        raise ConfigError("--scheduler 'tcp://127.0.0.1:9': cannot connect")

    cfg = CampaignConfig(estimator="exponential", cases=1, chunk_size=1)
    monkeypatch.setattr(runner, "execute", unreachable)
    with pytest.raises(ConfigError, match="cannot connect"):
        run_campaign(cfg, tmp_path / "c", backend="serial", progress=False)
    assert not (tmp_path / "c" / "config.json").exists()
    monkeypatch.undo()
    res = run_campaign(cfg, tmp_path / "c", backend="serial", progress=False)  # no --resume
    assert res.chunks_run == 1


def test_a_gram_file_out_of_order_warns_in_one_line(tmp_path):
    import subprocess
    import sys

    from test_marsgram_loader import _rows, _write

    rows = _rows(2)
    rows[[20, 21]] = rows[[21, 20]]
    path = _write(tmp_path / "LATswap.txt", rows)
    code = "from rhoguide.cli import app; app(prog_name='rhoguide')"
    r = subprocess.run([sys.executable, "-c", code, "fly", "--atmosphere", f"gram:{path}",
                        "--seed", "0", "--json"], capture_output=True, text=True, timeout=300)
    warn = [ln for ln in r.stderr.splitlines() if "altitudes do not increase" in ln]
    assert len(warn) == 1 and warn[0].startswith("warning: "), r.stderr
    assert "warnings.warn" not in r.stderr and "marsgram.py" not in r.stderr
