"""The public API (``rhoguide.fly``, ``rhoguide.campaign``, ``rhoguide.load_campaign``,
``rhoguide.register_estimator``): the same numbers as the CLI, custom estimators on worker
processes, scripts without a ``__main__`` guard, and the examples."""

from __future__ import annotations

import json
import runpy
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import rhoguide
from rhoguide.api import RUN_KEYS
from rhoguide.cli import app
from rhoguide.errors import ConfigError

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def cli_json(*args: str, codes: tuple[int, ...] = (0,)) -> dict:
    res = runner.invoke(app, list(args))
    assert res.exit_code in codes, (res.stdout, res.stderr, res.exception)
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_import_is_light_and_exports_the_api() -> None:
    """``import rhoguide`` loads no numerical stack (the API loads on first use)."""
    code = ("import sys, rhoguide; heavy = [m for m in ('numba', 'torch', 'xarray') "
            "if m in sys.modules]; print(heavy); rhoguide.fly; rhoguide.Estimator")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.strip() == "[]"
    for name in ("fly", "campaign", "load_campaign", "register_estimator", "Flight",
                 "CampaignResult", "nominal_atmosphere", "dispersed_atmosphere", "Estimator"):
        assert name in rhoguide.__all__ and hasattr(rhoguide, name)


def test_fly_summary_equals_the_cli_json() -> None:
    """Issue 12's acceptance: the API and the CLI fly the same thing (exact equality, the
    same code path)."""
    flight = rhoguide.fly(estimator="oracle")
    assert flight.summary() == cli_json("fly", "--estimator", "oracle", "--atmosphere",
                                        "mars", "--json")
    # measured 0.0278 km; the corrector stops within 1e-6 rad (3.4 m) of the predicted null,
    # so where it stops (warm start, step sizes) moves the nominal miss by metres
    assert flight.miss_km == pytest.approx(0.028, abs=0.004)
    traj = flight.trajectory
    assert traj["altitude_m"].attrs["units"] == "m"
    assert traj.sizes["time"] == int(flight.result.length[0])
    fig = flight.plot()
    assert len(fig.axes) >= 4


def test_dispersed_fly_equals_campaign_case_and_cli() -> None:
    """``fly(seed=S, case=i)`` flies campaign case i's atmosphere: the same truth table as
    ``dispersed_atmosphere`` and the same numbers as the CLI."""
    table = rhoguide.dispersed_atmosphere(seed=4, case=2)
    flight = rhoguide.fly(estimator="exponential", seed=4, case=2)
    np.testing.assert_array_equal(flight.truth.density, table.density)
    assert flight.summary() == cli_json("fly", "--seed", "4", "--case", "2", "--json",
                                        codes=(0, 3))


def test_small_campaign_summary_equals_the_cli_json(tmp_path: Path) -> None:
    """The same campaign through the API and the CLI: equal summaries but for where and how
    long (``RUN_KEYS``); ``load_campaign`` reads back the CLI's directory."""
    api = rhoguide.campaign(estimator="oracle", cases=3, backend="serial",
                            out=tmp_path / "api").summary()
    cli = cli_json("campaign", "--estimator", "oracle", "--cases", "3", "--backend", "serial",
                   "--no-progress", "--json", "--out", str(tmp_path / "cli"))
    drop = set(RUN_KEYS)
    assert {k: v for k, v in api.items() if k not in drop} == \
        {k: v for k, v in cli.items() if k not in drop}
    loaded = rhoguide.load_campaign(tmp_path / "cli")
    assert loaded.summary() == cli
    assert list(loaded.cases["case"].values) == [0, 1, 2]
    assert "oracle" in loaded.table().lower() and "peak heat rate" in loaded.table()
    assert loaded.plot().axes


def test_campaign_without_out_uses_a_temporary_directory() -> None:
    res = rhoguide.campaign(estimator="oracle", cases=2, backend="serial")
    assert res.out_dir is None and res.summary()["out"] is None
    assert res.cases.sizes["case"] == 2 and res.summary()["landed"] == 2


def test_api_rejects_what_does_not_apply() -> None:
    with pytest.raises(ConfigError, match="model"):
        rhoguide.fly(estimator="oracle", model="x.pt")
    with pytest.raises(ConfigError, match="seed and case"):
        rhoguide.fly(atmosphere="exponential", seed=3)
    with pytest.raises(ConfigError, match="workers"):
        rhoguide.campaign(estimator="oracle", cases=2, backend="serial", workers=2)
    with pytest.raises(ConfigError, match="estimator = 'nope'"):
        rhoguide.fly(estimator="nope")


def test_register_estimator_by_class_instance_and_name() -> None:
    from rhoguide.estimators import ExponentialEstimator, make_estimator

    class Mine(ExponentialEstimator):
        name = "mine-test"

    assert rhoguide.register_estimator(Mine) == "mine-test"
    assert isinstance(make_estimator("mine-test"), Mine)
    proto = Mine()
    assert rhoguide.register_estimator(proto, name="mine-proto") == "mine-proto"
    a, b = make_estimator("mine-proto"), make_estimator("mine-proto")
    assert isinstance(a, Mine) and a is not b and a is not proto  # deep copies
    # flying an instance equals flying the built-in it derives from
    assert rhoguide.fly(estimator=Mine()).miss_km == rhoguide.fly(estimator="exponential").miss_km
    with pytest.raises(ConfigError, match="name"):
        rhoguide.register_estimator(lambda: proto)
    # a built-in's name is not taken over (it would replace the built-in process-wide)
    from rhoguide.estimators import FadingMemoryEstimator

    with pytest.raises(ConfigError, match="built-in"):
        rhoguide.fly(estimator=FadingMemoryEstimator(beta=0.5))
    with pytest.raises(ConfigError, match="built-in"):
        rhoguide.register_estimator(Mine, name="oracle")
    assert make_estimator("fading-memory", beta=0.5).beta == 0.5  # untouched
    assert rhoguide.fly(estimator=FadingMemoryEstimator).estimator == "fading-memory"


def test_examples_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                      capsys: pytest.CaptureFixture[str]) -> None:
    """The examples, in this process (fast): fly and plot; a campaign and its table. The
    custom-estimator example's 20-case campaign on 2 workers runs in
    ``test_custom_estimator_example_without_main_guard`` (a real script process)."""
    for script, argv in (("fly_and_plot.py", [str(tmp_path)]),
                         ("campaign_table.py", ["3"])):
        monkeypatch.setattr(sys, "argv", [str(EXAMPLES / script), *argv])
        runpy.run_path(str(EXAMPLES / script), run_name="__main__")
    out = capsys.readouterr().out
    assert "landed: miss" in out and (tmp_path / "flight.png").stat().st_size > 10_000
    assert "| Method |" in out and "3 / 3" in out


def test_custom_estimator_through_the_cli_on_two_workers(tmp_path: Path) -> None:
    """``--estimator FILE.py:CLASS``: every worker imports the file itself."""
    spec = f"{EXAMPLES / 'custom_estimator.py'}:ScaledExponential"
    out = cli_json("campaign", "--estimator", spec, "--cases", "20", "--workers", "2",
                   "--chunk-size", "10", "--no-progress", "--json", "--out", str(tmp_path / "c"))
    assert out["cases"] == 20 and out["landed"] == 20
    assert json.loads((tmp_path / "c" / "config.json").read_text())["estimator"] == spec


def test_custom_estimator_example_without_main_guard(tmp_path: Path) -> None:
    """Issue 12: a script without ``if __name__ == "__main__":`` flies the example's custom
    estimator (a class that no worker could import by name) in a 20-case campaign on 2
    worker processes; the workers do not re-run the script."""
    script = tmp_path / "unguarded.py"
    script.write_text(textwrap.dedent(f"""
        import runpy
        import rhoguide

        ns = runpy.run_path({str(EXAMPLES / "custom_estimator.py")!r})  # the class only
        print("top level ran")
        res = rhoguide.campaign(estimator=ns["ScaledExponential"](), cases=20, workers=2,
                                chunk_size=10)
        s = res.summary()
        print("landed", s["landed"], "of", s["cases"], "mean", s["mean_km"])
    """))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("top level ran") == 1  # printed by this process only
    # measured: 20 of 20 landed, mean 0.72 km (as examples/custom_estimator.py)
    assert "landed 20 of 20" in proc.stdout


def test_estimators_from_entry_points_and_module_specs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The entry-point group ``rhoguide.estimators`` and ``MODULE:ATTR`` specs, found by name
    in any process (no registration needed)."""
    from rhoguide.estimators import ExponentialEstimator, registry

    class FromPlugin(ExponentialEstimator):
        name = "from-plugin"

    class EntryPoint:
        def load(self):
            return FromPlugin

    monkeypatch.setattr(registry, "_entry_points", lambda: {"from-plugin": EntryPoint()})
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    assert "from-plugin" in registry.available()
    assert isinstance(registry.make_estimator("from-plugin"), FromPlugin)
    spec = "rhoguide.estimators.classical:FadingMemoryEstimator"
    assert registry.make_estimator(spec, beta=0.5).beta == 0.5
    with pytest.raises(ConfigError, match="no callable"):
        registry.make_estimator("rhoguide.estimators.classical:Nope")
    with pytest.raises(ConfigError, match="no file"):
        registry.make_estimator("missing_file.py:Nope")
