"""The runaway guard (``rhoguide.estimators.guard``) and the generalisation protocol."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rhoguide.atmosphere.base import AtmosphereTable
from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
from rhoguide.campaign.truth import nominal_truth, truth_site
from rhoguide.errors import ConfigError
from rhoguide.estimators import make_estimator
from rhoguide.estimators.guard import DensityGuard, GuardConfig, GuardedEstimator
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import simulate
from rhoguide.trim import trim_gamma0
from rhoguide.vehicle import Vehicle

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "marsgram"


def _scaled(t: AtmosphereTable, f: float) -> AtmosphereTable:
    """The same atmosphere with density and pressure times f (temperature unchanged)."""
    return AtmosphereTable(t.grid, t.density * f, t.pressure * f, t.temperature, t.sound_speed)


def _draws(n: int, factor: float) -> tuple[Mission, list[AtmosphereTable]]:
    """n paper-dispersion atmospheres times ``factor``, and the mission trimmed on the
    scaled nominal atmosphere (as ``--gamma0 auto`` would: otherwise the scaled entry is not
    flyable even with perfect density)."""
    spec = DispersionSpec.paper()
    lat, lon = truth_site(Mission())
    tabs = [_scaled(truth_table(draw(spec, 5, i), spec, lat, lon), factor) for i in range(n)]
    g0 = trim_gamma0(_scaled(nominal_truth("paper"), factor)).gamma0
    return Mission().with_gamma0(g0), tabs


@pytest.fixture(scope="module")
def dense() -> dict[str, np.ndarray]:
    """8 cases of an atmosphere 3x denser than the built-in model (its paper dispersions
    reach at most ~2x the central mean at 50-80 km): raw network, guarded network, filter."""
    mission, tabs = _draws(8, 3.0)
    v, g = Vehicle(), GuidanceConfig()
    out: dict[str, np.ndarray] = {}
    for key, name, opts in (("raw", "lstm", {"guard": False}), ("guarded", "lstm", {}),
                            ("filter", "fading-memory", {})):
        est = make_estimator(name, **opts)
        res = simulate(mission, v, g, tabs, est)
        out[key] = res.miss
        out[f"{key}_status"] = res.status
        if key == "guarded":
            out.update(est.diagnostics())
    return out


def test_guard_triggers_out_of_distribution_and_the_flight_lands(dense):
    # the bare network reverts to its training mean ahead of the vehicle and misses by
    # 10-20 km here; the guard must switch every case and land where the filter lands
    assert (dense["guarded_status"] == 0).all()
    assert (dense["guard_trips"] > 0).all()
    assert np.mean(dense["guard_fallback_steps"] / dense["guard_checked_steps"]) > 0.3
    assert dense["raw"].mean() > 5e3  # the failure the guard exists for (measured 15 km)
    # the requirement: no case that the filter lands within 2 km ends beyond 2 km because of
    # the network; and on average it flies like the filter (measured: 1.64 vs 1.59 km; the
    # network flies the first seconds of guidance before the switch, hence the 25 % margin)
    filter_lands = dense["filter"] < 2e3
    assert (dense["guarded"][filter_lands] < 2e3).all()
    assert dense["guarded"].mean() < 1.25 * dense["filter"].mean()


def test_guard_is_silent_in_distribution():
    # on the built-in model the guard must leave the network alone: a few short switches
    # (measured at 100 cases: 1 % of the checked steps on the filter) and the mean miss of
    # the bare network within 50 m (measured: 0.374 vs 0.380 km)
    mission, tabs = _draws(10, 1.0)
    v, g = Vehicle(), GuidanceConfig()
    raw = simulate(mission, v, g, tabs, make_estimator("lstm", guard=False)).miss
    est = make_estimator("lstm")
    guarded = simulate(mission, v, g, tabs, est).miss
    d = est.diagnostics()
    assert d["guard_fallback_steps"].sum() < 0.05 * d["guard_checked_steps"].sum()
    assert abs(guarded.mean() - raw.mean()) < 0.05e3


def test_bias_correction_shifts_the_primary_by_the_gain_beyond_the_deadzone():
    from rhoguide.estimators.base import OnboardDensity

    g = DensityGuard(GuardConfig(bias_gain=0.5, bias_deadzone=0.1, bias_skill_dense=None))
    g.reset(3, None)
    g.bias[:] = [0.3, -0.05, -0.4]  # ln, + = the primary forecast too dense
    log_rho = np.zeros((3, 5))
    ones = np.ones(3)
    od = g.select(OnboardDensity(log_rho, ones, ones), OnboardDensity(log_rho, ones, ones))
    np.testing.assert_allclose(od.log_density[:, 0], [-0.1, 0.0, 0.15], atol=1e-15)
    assert GuardConfig().bias_gain == 0.25  # the default (docs/robustness.md s.7)
    off = DensityGuard(GuardConfig(bias_gain=0.0))  # no correction: the primary as it is
    off.reset(3, None)
    off.bias[:] = 0.3
    assert off.select(OnboardDensity(log_rho, ones, ones),
                      OnboardDensity(log_rho, ones, ones)).log_density is log_rho


def test_bias_correction_on_a_thinner_whole_column():
    """A column 0.8x the built-in model at every altitude (a lower surface pressure): the
    network forecasts the deviation it measures to shrink toward the ground, as it does in
    every training column, so it forecasts too dense; the bias state sees it, the default
    gain takes part of the overshoot out and a gain of 0.5 most of it."""
    mission, tabs = _draws(8, 0.8)
    v, g = Vehicle(), GuidanceConfig()
    plain = make_estimator("lstm", guard={"bias_gain": 0.0})
    miss_plain = simulate(mission, v, g, tabs, plain).miss
    fixed = make_estimator("lstm", guard={"bias_gain": 0.5})
    miss_fixed = simulate(mission, v, g, tabs, fixed).miss
    # a quarter of the bias (GuardConfig.bias_gain = 0.25), without the significant gain
    miss_default = simulate(mission, v, g, tabs, make_estimator(
        "lstm", guard={"bias_gain_significant": 0.0, "bias_skill_dense": None})).miss
    # the bias is recorded whether or not it is applied: on these draws its largest size is
    # 0.14-0.27 in every case, against a median of 0.12 on the paper's dispersions
    assert (plain.diagnostics()["guard_max_bias"] > 0.1).all()
    # measured on these 8 draws: 1.91 km uncorrected, 0.48 km corrected, 1.64 km for the
    # filter (60 cases: 1.91 -> 0.70 km, docs/robustness.md s.7); the bound leaves room for
    # a different BLAS in the last bits of the network
    assert miss_fixed.mean() < 0.5 * miss_plain.mean()
    # measured 1.09 km with the default (0.48 at gain 0.5, 1.91 uncorrected): 0.35 km below
    # the upper bound, 0.6 km above the lower
    assert miss_fixed.mean() < miss_default.mean() < 0.75 * miss_plain.mean()


def test_significant_bias_gain_ramps_with_the_bias_in_sd_of_its_altitude():
    """``bias_gain_significant``: the gain goes from ``bias_gain`` at z0 to it at z1, z the
    bias in units of its training-distribution sd at the altitude of the last check."""
    from rhoguide.estimators.base import OnboardDensity
    from rhoguide.estimators.guard import BIAS_SD, BIAS_SD_ALTITUDE_M

    g = DensityGuard(GuardConfig(bias_gain=0.25, bias_gain_significant=0.75,
                                 bias_z=(2.5, 4.0), bias_skill=None, bias_skill_dense=None))
    g.reset(4, None)
    sd_low, sd_top = BIAS_SD[0], BIAS_SD[-1]
    # at 7.5 km (the lowest band centre): z = 1.5 (the base gain), 3.0 (a third of the way),
    # 6 (the significant gain); no check yet (NaN altitude): the top band's sd
    g.altitude[:] = [BIAS_SD_ALTITUDE_M[0]] * 3 + [np.nan]
    g.bias[:] = [1.5 * sd_low, 3.0 * sd_low, -6.0 * sd_low, 3.0 * sd_top]
    z = np.array([1.5, 3.0, 6.0, 3.0])
    gain = 0.25 + 0.5 * np.clip((z - 2.5) / 1.5, 0.0, 1.0)
    log_rho = np.zeros((4, 5))
    ones = np.ones(4)
    od = g.select(OnboardDensity(log_rho, ones, ones), OnboardDensity(log_rho, ones, ones))
    np.testing.assert_allclose(od.log_density[:, 0], -gain * g.bias, rtol=1e-12)
    # the defaults (docs/robustness.md s.7), and a JSON list is read as the (z0, z1) pair
    assert GuardConfig().bias_gain_significant == 0.75
    assert GuardConfig().bias_skill == (-0.05, 0.05)
    assert GuardConfig().bias_skill_dense == (-0.25, -0.1)
    assert GuardConfig(bias_z=[2, 3]).bias_z == (2.0, 3.0)  # type: ignore[arg-type]
    for bad in ((3.0, 2.0), (-1.0, 2.0), (1.0,), "ab"):
        with pytest.raises(ConfigError, match="guard.bias_z"):
            GuardConfig(bias_z=bad)  # type: ignore[arg-type]
    assert GuardConfig(bias_skill=[-0.1, 0]).bias_skill == (-0.1, 0.0)  # type: ignore[arg-type]
    for bad in ((0.1, -0.1), (-6.0, 0.0), (1.0,), "ab"):
        with pytest.raises(ConfigError, match="guard.bias_skill "):
            GuardConfig(bias_skill=bad)  # type: ignore[arg-type]
        with pytest.raises(ConfigError, match="guard.bias_skill_dense"):
            GuardConfig(bias_skill_dense=bad)  # type: ignore[arg-type]
    # bias_gain 0 turns the correction off, the significant gain included
    off = DensityGuard(GuardConfig(bias_gain=0.0))
    off.reset(4, None)
    off.altitude[:] = BIAS_SD_ALTITUDE_M[0]
    off.bias[:] = 10.0 * sd_low
    assert off.select(OnboardDensity(log_rho, ones, ones),
                      OnboardDensity(log_rho, ones, ones)).log_density is log_rho


def test_skill_gate_weights_the_significant_gain_by_the_fallbacks_relative_skill():
    """``bias_skill`` (s0, s1): the significant gain is weighted by clip((d - s0) / (s1 - s0),
    0, 1), d = skill(primary) - skill(fallback) at lead ``lag``, and by 0 before the skill
    comparison has scored ``_MIN_SCORED`` checks."""
    from rhoguide.estimators.base import OnboardDensity
    from rhoguide.estimators.guard import _MIN_SCORED, BIAS_SD, BIAS_SD_ALTITUDE_M

    g = DensityGuard(GuardConfig(bias_gain=0.25, bias_gain_significant=0.75, bias_z=(2.5, 4.0),
                                 bias_skill=(-0.05, 0.05), bias_skill_dense=None))
    g.reset(5, None)
    g.altitude[:] = BIAS_SD_ALTITUDE_M[0]
    g.bias[:] = 6.0 * BIAS_SD[0]  # z = 6: fully significant
    g.scored[:] = [_MIN_SCORED] * 4 + [_MIN_SCORED - 1]
    # d = primary - fallback: the fallback much worse, 0.05 worse, as good, better; not ready
    g.skill[0, 0] = 0.2
    g.skill[0, 1] = [0.6, 0.25, 0.2, 0.1, 0.1]
    ws = np.array([0.0, 0.0, 0.5, 1.0, 0.0])
    gain = 0.25 + 0.5 * ws
    log_rho = np.zeros((5, 5))
    ones = np.ones(5)
    od = g.select(OnboardDensity(log_rho, ones, ones), OnboardDensity(log_rho, ones, ones))
    np.testing.assert_allclose(od.log_density[:, 0], -gain * g.bias, rtol=1e-12)


def test_dense_skill_gate_weights_the_whole_correction_where_the_primary_forecasts_too_dense():
    """``bias_skill_dense`` (s0, s1): where b > 0 the whole gain (base included) is weighted
    by clip((d - s0) / (s1 - s0), 0, 1), by 0 before the skill comparison is ready; where
    b < 0 the gain is left as it is."""
    from rhoguide.estimators.base import OnboardDensity
    from rhoguide.estimators.guard import _MIN_SCORED

    g = DensityGuard(GuardConfig(bias_gain=0.25, bias_gain_significant=0.0,
                                 bias_skill_dense=(-0.25, -0.1)))
    g.reset(6, None)
    g.bias[:] = [0.1, 0.1, 0.1, 0.1, -0.1, 0.1]
    g.scored[:] = [_MIN_SCORED] * 5 + [_MIN_SCORED - 1]
    # d = primary - fallback: 0.3 worse (shut), 0.175 worse (half), 0.05 worse (open), as
    # good (open); a too-thin forecast with a much worse fallback (no gate); not ready (shut)
    g.skill[0, 0] = 0.1
    g.skill[0, 1] = [0.4, 0.275, 0.15, 0.1, 0.4, 0.1]
    w = np.array([0.0, 0.5, 1.0, 1.0, 1.0, 0.0])
    log_rho = np.zeros((6, 5))
    ones = np.ones(6)
    od = g.select(OnboardDensity(log_rho, ones, ones), OnboardDensity(log_rho, ones, ones))
    np.testing.assert_allclose(od.log_density[:, 0], -0.25 * w * g.bias, rtol=1e-12,
                               atol=1e-15)


def test_significant_bias_gain_on_a_thinner_column_and_in_distribution():
    """On the 0.8x column of the test above the default's significant gain lands closer than
    the base gain alone; on the paper's own draws its gates stay shut and the flights are
    those of the base gain alone."""
    v, g = Vehicle(), GuidanceConfig()
    base = {"bias_gain_significant": 0.0, "bias_skill_dense": None}
    mission, tabs = _draws(8, 0.8)
    thin = simulate(mission, v, g, tabs, make_estimator("lstm")).miss
    ungated = simulate(mission, v, g, tabs, make_estimator(
        "lstm", guard={"bias_skill": None, "bias_skill_dense": None})).miss
    quarter = simulate(mission, v, g, tabs, make_estimator("lstm", guard=base)).miss
    # measured on these 8 draws: 0.81 km (0.71 without the skill gates) against 1.09 with the
    # base gain alone (0.48 at a uniform gain of 0.5, 1.91 uncorrected); 0.8x leaves 0.06 km
    # for another BLAS's last bits; the skill gates give back some of the gain, not all
    assert thin.mean() < 0.8 * quarter.mean()
    assert thin.mean() < 1.2 * ungated.mean()
    mission, tabs = _draws(8, 1.0)
    paper = simulate(mission, v, g, tabs, make_estimator("lstm")).miss
    # the bias on the paper's draws stays under 2.5 sd of its altitude on every step of
    # these 8 cases, so the gain is that of the default without the significant gain exactly
    np.testing.assert_array_equal(paper, simulate(mission, v, g, tabs, make_estimator(
        "lstm", guard={"bias_gain_significant": 0.0})).miss)


def test_guarded_estimator_wraps_any_estimator():
    # the exponential model is 2-20x off the built-in atmosphere: guarded, it flies the filter
    mission, tabs = _draws(3, 1.0)
    v, g = Vehicle(), GuidanceConfig()
    est = GuardedEstimator(make_estimator("exponential"))
    res = simulate(mission, v, g, tabs, est)
    filt = simulate(mission, v, g, tabs, make_estimator("fading-memory"))
    assert (est.diagnostics()["guard_trips"] > 0).all()
    assert np.allclose(res.miss, filt.miss, atol=0.5e3)
    with pytest.raises(ValueError, match="truth"):
        GuardedEstimator(make_estimator("oracle"))


@pytest.mark.parametrize("field,value", [("consistency", 0.0), ("forecast", 9.0), ("lag", 0),
                                         ("bias_skill", (0.0, 9.0)),
                                         ("recover", 0), ("skill_weight", 2.0),
                                         ("bias_gain", 3.0), ("bias_weight", 0.0),
                                         ("bias_deadzone", -0.1),
                                         ("bias_gain_significant", 2.5)])
def test_bad_guard_settings_name_the_field(field, value):
    with pytest.raises(ConfigError, match=f"guard.{field}"):
        GuardConfig(**{field: value})
    with pytest.raises(ConfigError, match=f"guard.{field}"):
        make_estimator("lstm", guard={field: value})


@pytest.mark.skipif(not SHARED.is_dir(), reason="needs ../shared/data/marsgram")
def test_generalize_on_two_small_sources(tmp_path):
    from typer.testing import CliRunner

    from rhoguide.cli import app

    args = ["generalize", "--cases", "4", "--out", str(tmp_path), "--json"]
    # the second source at twice its file's perturbation scale and with its whole column
    # 10 % thinner (gram:PATH,rpscale=K,scale=F)
    for f in ("LAT20N.txt.gz", "LAT60N.txt.gz,rpscale=2,scale=0.9"):
        args += ["--sources", f"gram:{SHARED / f}"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    result = json.loads(r.output.strip().splitlines()[-1])
    assert [s["source"] for s in result["sources"]] == ["LAT20N", "LAT60N_rp2_sc0.9"]
    cfg = json.loads((tmp_path / "LAT60N_rp2_sc0.9" / "lstm" / "config.json").read_text())
    assert cfg["dispersions"].endswith("LAT60N.txt.gz,rpscale=2,scale=0.9")
    ds = xr.open_dataset(tmp_path / "LAT60N_rp2_sc0.9" / "oracle" / "cases.nc")
    np.testing.assert_array_equal(ds.density_scale.values, 0.9)
    for s in result["sources"]:
        rows = s["estimators"]
        assert set(rows) == {"lstm", "fading-memory", "oracle"} and s["cases"] == 4
        # the oracle (perfect density) lands every case of these sources within 0.3 km
        # (measured 0.11 km mean at 200 cases, 0.10 km at perturbation scale 2)
        assert rows["oracle"]["max_km"] < 0.3
        assert 0 <= rows["lstm"]["guard_case_share"] <= 1
        assert rows["lstm"]["worse_than_filter_by_1km"] >= 0
    assert (tmp_path / "generalize.md").read_text().count("| LAT") == 2
    r = CliRunner().invoke(app, ["generalize", "--sources", "gram:/nonexistent.txt.gz",
                                 "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "Traceback" not in r.output


@pytest.mark.skipif(not SHARED.is_dir(), reason="needs ../shared/data/marsgram")
def test_generalize_flies_the_lateral_channel_it_is_given(tmp_path):
    """``--lateral predictive`` reaches every campaign of the protocol (their config.json) and
    the result; a bad channel is refused before anything flies."""
    from typer.testing import CliRunner

    from rhoguide.cli import app

    args = ["generalize", "--cases", "2", "--out", str(tmp_path), "--json", "--lateral",
            "predictive", "--sources", f"gram:{SHARED / 'LAT20N.txt.gz'}"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    result = json.loads(r.output.strip().splitlines()[-1])
    assert result["lateral"] == "predictive"
    for est in ("lstm", "fading-memory", "oracle"):
        cfg = json.loads((tmp_path / "LAT20N" / est / "config.json").read_text())
        assert cfg["guidance"]["lateral"] == "predictive"
    # perfect density and the predictive channel: within 0.1 km (0.027 km mean measured on
    # 200 LAT20N cases, p99 0.061 km)
    assert result["sources"][0]["estimators"]["oracle"]["max_km"] < 0.1
    assert (tmp_path / "generalize.md").read_text().startswith("Lateral channel: predictive")
    r = CliRunner().invoke(app, ["generalize", "--lateral", "sideways", "--sources",
                                 f"gram:{SHARED / 'LAT20N.txt.gz'}", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "Traceback" not in r.output


def test_generalize_takes_a_built_in_stress_source(tmp_path):
    """A built-in spec is a source too (a stress set outside the training distribution): it
    needs --cases, is trimmed on its own nominal truth (colder: a shallower or steeper entry
    than the paper's), and gets a file-system-safe tag."""
    from typer.testing import CliRunner

    from rhoguide.cli import app
    from rhoguide.generalize import generalize

    src = "uniform:thermal=-0.4..-0.35,thermal_sd=0.08"
    result = generalize([src], tmp_path, cases=2)
    s = result["sources"][0]
    assert s["source"] == "uniform_dust=0.1..3_wave=1.5..2.5_rpscale=2_thermal=-0.4..-0.35_" \
        "thermal_sd=0.08" and s["cases"] == 2
    cfg = json.loads((tmp_path / s["source"] / "oracle" / "config.json").read_text())
    g_paper = float(trim_gamma0(nominal_truth("paper")).gamma0)
    g_cold = float(trim_gamma0(nominal_truth(src)).gamma0)
    assert cfg["gamma0"] == pytest.approx(g_cold) and abs(g_cold - g_paper) > 1e-4
    for rows in s["estimators"].values():
        assert np.isfinite(rows["mean_km"])
    r = CliRunner().invoke(app, ["generalize", "--sources", src, "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "give --cases" in r.output and "Traceback" not in r.output
