"""EDL quantities (issue 13 item 3) and output / CLI conventions (issue 13 item 4): a test
for each defect the issue lists."""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import rhoguide
from rhoguide.cli import app
from rhoguide.constants import SUTTON_GRAVES_K_MARS
from rhoguide.dynamics.eom import stagnation_heat_rate
from rhoguide.errors import ConfigError
from rhoguide.evaluation import DeployBox, summarize
from rhoguide.simulation import Status

runner = CliRunner()

#: UDUNITS-2 strings used in cases.nc and trajectory.nc (checked by hand against UDUNITS-2
#: syntax: products of units with integer powers, a scale factor, or a logarithmic unit).
UDUNITS = {"1", "m", "s", "rad", "Pa", "kg m-3", "m s-1", "m s-2", "9.80665 m s-2", "W m-2",
           "J m-2", "lg(re 1 Pa)"}


@pytest.fixture(scope="module")
def flight() -> rhoguide.Flight:
    return rhoguide.fly(estimator="oracle")


@pytest.fixture(scope="module")
def tiny_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One case, serially, under umask 022 (what a user's shell usually has)."""
    out = tmp_path_factory.mktemp("camp") / "c"
    old = os.umask(0o022)
    try:
        res = runner.invoke(app, ["campaign", "--estimator", "oracle", "--cases", "1",
                                  "--backend", "serial", "--no-progress", "--json", "--out",
                                  str(out), "--deploy-box", "mach=1.1..2.2,q_pa=250..850"])
    finally:
        os.umask(old)
    assert res.exit_code == 0, (res.stdout, res.stderr)
    return out


# --- EDL quantities ------------------------------------------------------------------------

def test_sutton_graves_against_a_hand_computation() -> None:
    """q = k sqrt(rho / r_n) V^3 with k = 1.9027e-4 kg^0.5/m (Sutton & Graves 1971, Mars):
    rho = 1e-4 kg/m^3, r_n = 4 m, V = 4000 m/s -> 1.9027e-4 * 5e-3 * 6.4e10 = 60886.4 W/m^2
    (6.08864 W/cm^2). Tolerance: float64 rounding."""
    assert SUTTON_GRAVES_K_MARS == 1.9027e-4
    assert float(stagnation_heat_rate(1e-4, 4000.0, 4.0)) == pytest.approx(60886.4, rel=1e-12)


def test_flight_heat_rate_heat_load_dynamic_pressure_and_mach(flight: rhoguide.Flight) -> None:
    traj, res = flight.trajectory, flight.result
    rho = traj["density_truth"].values
    v = traj["speed_mps"].values
    # every 1 Hz sample is the hand formula at the sampled state (float64 rounding)
    np.testing.assert_allclose(traj["heat_rate_w_m2"].values,
                               1.9027e-4 * np.sqrt(rho / 4.0) * v**3, rtol=1e-12)
    np.testing.assert_allclose(traj["dynamic_pressure_pa"].values, 0.5 * rho * v**2,
                               rtol=1e-12)
    # the kernel samples every 0.1 s RK4 step: its peaks bound the 1 Hz samples from above,
    # and the heat pulse is smooth on 1 s (measured difference 0.03 %), so 0.5 % above at most
    peak = float(res.peak_heat_rate[0])
    assert traj["heat_rate_w_m2"].max() <= peak <= 1.005 * float(traj["heat_rate_w_m2"].max())
    q_peak = float(res.peak_dynamic_pressure[0])
    assert traj["dynamic_pressure_pa"].max() <= q_peak <= 1.005 * float(
        traj["dynamic_pressure_pa"].max())
    # heat load: the 0.1 s trapezoid against the 1 Hz trapezoid of the same rate (measured
    # 0.1 % apart; 1 % bound), accumulated monotonically
    t = traj["time"].values
    load_1hz = np.trapezoid(traj["heat_rate_w_m2"].values, t)
    assert float(res.heat_load[0]) == pytest.approx(load_1hz, rel=0.01)
    assert np.all(np.diff(traj["heat_load_j_m2"].values) >= 0.0)
    # final Mach: the final speed over the truth sound speed at the final altitude
    a = float(flight.truth.state(np.array([res.final_altitude[0]])).sound_speed[0])
    assert float(res.final_mach[0]) == pytest.approx(res.final_speed[0] / a, rel=1e-6)
    s = flight.summary()
    assert s["peak_heat_rate_w_cm2"] == pytest.approx(peak * 1e-4, rel=1e-15)
    assert s["heat_load_j_cm2"] == pytest.approx(float(res.heat_load[0]) * 1e-4, rel=1e-15)
    # the nominal flight (measured: 13.70 W/cm^2, 692 J/cm^2, 10.85 kPa, Mach 5.47); 2 %
    # bounds catch a wrong constant, nose radius or unit, not RK4-level changes
    assert s["peak_heat_rate_w_cm2"] == pytest.approx(13.70, rel=0.02)
    assert s["heat_load_j_cm2"] == pytest.approx(692.0, rel=0.02)
    assert s["peak_dynamic_pressure_pa"] == pytest.approx(10848.0, rel=0.02)
    assert s["final_mach"] == pytest.approx(5.47, rel=0.02)


def test_nose_radius_scales_the_heat_rate_only() -> None:
    """q ~ r_n^-1/2; the dynamics do not see the nose radius (same miss, bit for bit)."""
    a = rhoguide.fly(estimator="oracle")
    b = rhoguide.fly(estimator="oracle", vehicle=rhoguide.Vehicle(nose_radius=1.0))
    assert b.miss_km == a.miss_km
    assert b.result.peak_heat_rate[0] == pytest.approx(2.0 * a.result.peak_heat_rate[0],
                                                       rel=1e-12)
    with pytest.raises(ConfigError, match="vehicle.nose_radius"):
        rhoguide.Vehicle(nose_radius=0.0)


def _synthetic(n: int = 4) -> xr.Dataset:
    return xr.Dataset({
        "status": ("case", np.array([0, 0, 0, 2], dtype=np.int8)[:n],
                   {"flag_values": np.arange(6, dtype=np.int8),
                    "flag_meanings": "landed skip_out crashed timeout guidance_failure "
                                     "numerical_failure"}),
        "miss_m": ("case", np.array([100.0, 200.0, 300.0, 5000.0])[:n]),
        "peak_heat_rate_w_m2": ("case", np.array([1e4, 3e4, 2e4, 4e4])[:n]),
        "final_mach": ("case", np.array([1.5, 2.0, 3.0, 1.2])[:n]),
        "final_dynamic_pressure_pa": ("case", np.array([500.0, 900.0, 600.0, 500.0])[:n]),
    })


def test_campaign_edl_statistics_and_deploy_box_by_hand() -> None:
    s = summarize(_synthetic(), deploy_box=DeployBox.parse("mach=1.1..2.2,q_pa=250..850"))
    d = s.to_dict()
    # 1, 3, 2, 4 W/cm^2 over all cases: mean 2.5, min 1, max 4
    assert d["peak_heat_rate_w_cm2"]["mean"] == pytest.approx(2.5, rel=1e-12)
    assert (d["peak_heat_rate_w_cm2"]["min"], d["peak_heat_rate_w_cm2"]["max"]) == \
        pytest.approx((1.0, 4.0), rel=1e-12)
    # inside: case 0 only (case 1: q 900 > 850; case 2: Mach 3; case 3 crashed)
    assert d["deploy_box"] == {"box": {"mach": [1.1, 2.2], "q_pa": [250.0, 850.0]},
                               "inside": 1, "fraction": 0.25}
    json.dumps(d, allow_nan=False)
    assert rhoguide.evaluation.Summary.from_dict(d).edl == s.edl


def test_edl_table_by_hand() -> None:
    from rhoguide.evaluation.tables import edl_table

    s = summarize(_synthetic(), deploy_box=DeployBox.parse("mach=1.1..2.2"))
    table = edl_table({"lstm": s})
    assert "peak heat rate (W/cm²), mean / max" in table
    assert "| 2.50 / 4.00 |" in table  # 1, 3, 2, 4 W/cm^2
    assert "1.20 .. 3.00" in table and "| 2 / 4 |" in table  # Mach range; cases 0, 1 inside
    assert edl_table({"old": rhoguide.evaluation.Summary(1, 1, 0, 1, 1, 1, 1)}) == ""


@pytest.mark.parametrize("text", ["mach=2..1", "speed=1..2", "mach=a..b", "", "mach=3"])
def test_deploy_box_rejects_bad_text(text: str) -> None:
    with pytest.raises(ConfigError, match="deploy.box"):
        DeployBox.parse(text)


def test_campaign_json_has_the_edl_keys_and_the_deploy_count(tiny_campaign: Path) -> None:
    summary = json.loads((tiny_campaign / "summary.json").read_text())
    for key in ("peak_heat_rate_w_cm2", "heat_load_j_cm2", "peak_dynamic_pressure_pa",
                "final_mach", "peak_load_g"):
        assert set(summary[key]) == {"mean", "std", "p01", "p99", "min", "max"}, key
    # the paper's HIAD ends near Mach 5.5 at about 6 kPa: outside the MSL parachute box
    assert summary["deploy_box"]["inside"] == 0


# --- output and CLI conventions --------------------------------------------------------------

def test_units_are_visible_in_help_texts() -> None:
    """Rich markup used to delete "[deg]"; help texts are plain text now."""
    for cmd, unit in (("fly", "(deg)"), ("campaign", "(deg)"), ("trim", "(deg)"),
                      ("fly", "(Pa)")):
        res = runner.invoke(app, [cmd, "--help"])
        assert res.exit_code == 0 and unit in res.stdout, (cmd, res.stdout)
    res = runner.invoke(app, ["fly", "--help"])
    assert "Exit codes" in res.stdout and "3" in res.stdout


def test_campaign_table_shows_units(tiny_campaign: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["campaign", "--estimator", "oracle", "--cases", "1",
                              "--backend", "serial", "--no-progress", "--resume", "--out",
                              str(tiny_campaign)])
    assert res.exit_code == 0, res.stdout
    assert "miss mean, all cases (km)" in res.stdout and "(W/cm²)" in res.stdout


def test_a_flight_that_does_not_land_prints_strict_json_and_exits_3() -> None:
    """``--gamma0 -0.27`` skips out: no guidance call, so first_sigma0 is NaN -> null."""
    res = runner.invoke(app, ["fly", "--gamma0", "-0.27", "--json"])
    assert res.exit_code == 3, (res.stdout, res.stderr)

    def refuse(token: str) -> None:
        raise AssertionError(f"non-strict JSON token {token}")

    out = json.loads(res.stdout, parse_constant=refuse)
    assert out["status"] == "skip_out" and out["first_sigma0_deg"] is None
    assert "did not reach its end condition" in res.stderr


def test_one_status_spelling() -> None:
    names = Status.names()
    assert names[int(Status.SKIP_OUT)] == "skip_out"
    assert all(n.isidentifier() and n == n.lower() for n in names.values())
    from rhoguide.campaign.schema import _status_attrs

    assert _status_attrs()["flag_meanings"].split() == [names[c] for c in sorted(names)]


def test_one_sign_convention_and_name(flight: rhoguide.Flight) -> None:
    """range_to_go (+ undershoot) and crossrange (+ right) in the JSON, the files and the
    scatter figure; no "downrange" with the opposite sign."""
    from rhoguide.evaluation.figures import miss_scatter_figure

    s = flight.summary()
    assert "downrange_km" not in s
    assert s["range_to_go_km"] == pytest.approx(flight.result.range_to_go[0] / 1e3)
    cases = flight.cases
    assert "+ undershoot" in cases["range_to_go_m"].attrs["long_name"]
    ax = miss_scatter_figure(cases).axes[0]
    assert ax.get_ylabel() == "range to go (km), + undershoot"
    assert "right" in ax.get_xlabel()


def test_version() -> None:
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.strip() == f"rhoguide {rhoguide.__version__}"


@pytest.mark.parametrize(("args", "option"), [
    (["fly", "--lateral", "sideways"], "--lateral"),
    (["campaign", "--estimator", "oracle", "--cases", "1", "--backend", "gpu"], "--backend"),
    (["fly", "--model", "x.pt"], "--model"),
    (["fly", "--estimator", "oracle", "--atmosphere", "exponential", "--seed", "1"], "--seed"),
    (["fly", "--case", "2"], "--case"),
    (["campaign", "--estimator", "oracle", "--cases", "1", "--backend", "serial",
      "--workers", "2"], "--workers"),
    (["fly", "--deploy-box", "mach=3..1"], "deploy box"),
])
def test_choices_and_options_that_do_not_apply_are_refused(args: list[str], option: str
                                                            ) -> None:
    res = runner.invoke(app, args)
    assert res.exit_code == 2, (res.stdout, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and option in lines[0], lines


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def test_output_files_follow_the_umask(tiny_campaign: Path, tmp_path: Path) -> None:
    for name in ("cases.nc", "summary.json", "config.json", "environment.json"):
        assert _mode(tiny_campaign / name) == 0o644, name
    assert _mode(next((tiny_campaign / "shards").iterdir())) == 0o644
    from rhoguide._io import write_json_atomic

    old = os.umask(0o077)
    try:
        p = write_json_atomic(tmp_path / "private.json", {"x": math.nan})
    finally:
        os.umask(old)
    assert _mode(p) == 0o600 and json.loads(p.read_text()) == {"x": None}


def test_cases_nc_has_a_case_coordinate_and_udunits(tiny_campaign: Path) -> None:
    with xr.open_dataset(tiny_campaign / "cases.nc", engine="h5netcdf") as ds:
        assert "case" in ds.coords
        np.testing.assert_array_equal(ds["case"].values, ds["case_index"].values)
        for name, var in ds.variables.items():
            if "units" in var.attrs:
                assert var.attrs["units"] in UDUNITS, (name, var.attrs["units"])
        assert ds["peak_load_g"].attrs["units"] == "9.80665 m s-2"


def test_environment_json_beside_campaign_and_flight(tiny_campaign: Path, tmp_path: Path
                                                     ) -> None:
    env = json.loads((tiny_campaign / "environment.json").read_text())
    for key in ("python", "numpy", "rhoguide", "platform", "command", "git"):
        assert key in env, key
    assert env["rhoguide"] == rhoguide.__version__
    res = runner.invoke(app, ["fly", "--estimator", "oracle", "--out", str(tmp_path / "f"),
                              "--json"])
    assert res.exit_code == 0, res.stderr
    assert "command" in json.loads((tmp_path / "f" / "environment.json").read_text())


def test_a_campaign_stored_before_the_edl_quantities_resumes(tmp_path: Path) -> None:
    """A campaign written before this change (config without vehicle.nose_radius, shards
    without the EDL variables and the case coordinate) resumes: the stored config is read
    with the default nose radius, the old shard's cases get NaN EDL values, the new ones
    real values, and cases.nc has the case coordinate."""
    from rhoguide.campaign import storage

    out = tmp_path / "old"
    args = ["campaign", "--estimator", "oracle", "--cases", "2", "--chunk-size", "1",
            "--backend", "serial", "--no-progress", "--json", "--out", str(out)]
    assert runner.invoke(app, args).exit_code == 0
    config = json.loads((out / "config.json").read_text())
    del config["vehicle"]["nose_radius"]
    storage.write_config(out, config)
    shard = storage.shard_path(out, 0)
    old = storage.read_shard(shard)
    old = old.drop_vars(["case", "peak_heat_rate_w_m2", "heat_load_j_m2", "final_mach",
                         "peak_dynamic_pressure_pa", "final_dynamic_pressure_pa"])
    old.attrs[storage.SHARD_HASH_ATTR] = storage.config_hash(config)
    shard.unlink()  # an earlier version's shard: netCDF, chunk-00000.nc
    old.to_netcdf(shard.with_suffix(".nc"), engine="h5netcdf")
    assert storage.shard_path(out, 0).suffix == ".nc"
    storage.shard_path(out, 1).unlink()
    (out / "cases.nc").unlink()
    res = runner.invoke(app, [*args, "--resume"])
    assert res.exit_code == 0, (res.stdout, res.stderr)
    with xr.open_dataset(out / "cases.nc", engine="h5netcdf") as ds:
        assert list(ds["case"].values) == [0, 1]
        heat = ds["peak_heat_rate_w_m2"].values
    assert np.isnan(heat[0]) and heat[1] > 0.0
