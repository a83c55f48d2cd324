"""``rhoguide fly`` and ``rhoguide trim`` through the real command line (typer's CliRunner)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rhoguide.cli import app

runner = CliRunner()

#: Keys the summary promises (README / CLI help); more may be present.
SUMMARY_KEYS = {"miss_km", "range_to_go_km", "crossrange_km", "final_altitude_km",
                "final_speed_mps", "peak_load_g", "guidance_calls", "reversals", "status",
                "peak_heat_rate_w_cm2", "heat_load_j_cm2", "peak_dynamic_pressure_pa",
                "final_mach"}


def invoke_json(*args: str, codes: tuple[int, ...] = (0,)) -> dict:
    res = runner.invoke(app, list(args))
    assert res.exit_code in codes, (res.stdout, res.stderr, res.exception)
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stdout  # --json prints exactly one JSON document, one line
    return json.loads(lines[0])


def test_fly_oracle_json() -> None:
    """Oracle through the nominal built-in atmosphere: measured miss 0.029 km, status landed,
    79 guidance calls, 2 reversals. Bound 0.5 km (as tests/test_guidance.py)."""
    out = invoke_json("fly", "--estimator", "oracle", "--atmosphere", "mars", "--json")
    assert SUMMARY_KEYS <= out.keys()
    assert out["status"] == "landed"
    assert 0.0 <= out["miss_km"] < 0.5
    assert isinstance(out["guidance_calls"], int) and out["guidance_calls"] > 0
    assert isinstance(out["reversals"], int)
    for k in SUMMARY_KEYS - {"status", "guidance_calls", "reversals"}:
        assert isinstance(out[k], float), k
    # miss is the length of (downrange, crossrange) to ~1e-6 (flat vs spherical triangle
    # over < 1 km: relative difference ~ (0.5 km / 3396 km)^2)
    assert out["miss_km"] == pytest.approx(
        (out["range_to_go_km"] ** 2 + out["crossrange_km"] ** 2) ** 0.5, rel=1e-6, abs=1e-9)
    assert out["gamma0_deg"] == pytest.approx(-15.65)  # the mission default


def test_fly_human_readable_table() -> None:
    res = runner.invoke(app, ["fly", "--estimator", "oracle"])
    assert res.exit_code == 0, res.stdout
    assert "miss_km" in res.stdout and "landed" in res.stdout


def test_fly_out_writes_trajectory_and_figures(tmp_path: Path) -> None:
    import xarray as xr

    out = tmp_path / "run"
    res = runner.invoke(app, ["fly", "--estimator", "oracle", "--out", str(out), "--json"])
    assert res.exit_code == 0, (res.stdout, res.stderr, res.exception)
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert (out / "trajectory.nc").is_file()
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 4, pngs
    assert all(p.stat().st_size > 1000 for p in pngs)  # real images, not empty files
    assert [str(p) for p in pngs] == sorted(summary["figures"])
    assert not list(out.glob("*.tmp"))  # atomic write left no temporary behind
    with xr.open_dataset(out / "trajectory.nc", engine="h5netcdf") as ds:
        assert ds.attrs["status"] == "landed"
        assert json.loads(ds.attrs["summary"])["miss_km"] == summary["miss_km"]
        n = ds.sizes["time"]
        # 1 Hz samples over the flight (measured 141 s)
        assert abs(n - summary["time_of_flight_s"]) <= 2
        assert float(ds["altitude_m"][0]) == pytest.approx(130e3, abs=1.0)
    assert json.loads((out / "summary.json").read_text())["miss_km"] == summary["miss_km"]
    assert "mission" in json.loads((out / "config.json").read_text())


def test_fly_real_marsgram_profile(marsgram_dir: Path) -> None:
    """Profile 3 of the real 60 N MarsGRAM file with the default (exponential) estimator and
    with the oracle. Measured: oracle 0.164 km; bound 1 km (docs/design.md s.4: a feasible
    preset)."""
    path = marsgram_dir / "LAT60N.txt.gz"
    out = invoke_json("fly", "--atmosphere", f"gram:{path}", "--seed", "3", "--json",
                      codes=(0, 3))  # 3: did not land (fly --help)
    assert SUMMARY_KEYS <= out.keys()
    assert out["atmosphere"] == "gram" and out["profile"] == 3
    assert out["status"] in {"landed", "crashed", "skip_out", "timeout"}
    oracle = invoke_json("fly", "--atmosphere", f"gram:{path}", "--seed", "3",
                         "--estimator", "oracle", "--json")
    assert oracle["status"] == "landed" and oracle["miss_km"] < 1.0


@pytest.mark.parametrize(
    ("args", "names"),
    [
        (["--atmosphere", "venus"], ("--atmosphere", "venus")),
        (["--gamma0", "5"], ("--gamma0", "5")),
        (["--gamma0", "steep"], ("--gamma0", "steep")),
        # the message says "estimator = 'nope'" (no leading dashes): see the report
        (["--estimator", "nope"], ("estimator", "nope")),
        (["--case", "-1"], ("--case",)),
    ],
)
def test_fly_bad_input_is_one_line_exit_2(args: list[str], names: tuple[str, ...]) -> None:
    res = runner.invoke(app, ["fly", *args])
    assert res.exit_code == 2, (res.stdout, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ")
    for name in names:
        assert name in lines[0]
    assert "Traceback" not in res.stdout + res.stderr
    assert res.stdout.strip() == ""


def test_bad_input_through_the_installed_entry_point() -> None:
    """The same through a real process: no traceback (typer's pretty exceptions off)."""
    exe = Path(sys.executable).with_name("rhoguide")
    if not exe.exists():
        pytest.skip("rhoguide console script not installed in this environment")
    proc = subprocess.run([str(exe), "fly", "--atmosphere", "venus"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --atmosphere = 'venus': allowed exponential, mars, gram:PATH"]
    assert "Traceback" not in proc.stderr


def test_trim_json() -> None:
    """docs/design.md s.2: the mission is feasible for gamma0 about -15.5 .. -16.2 deg; the trim
    aims
    its first sigma0 at 90 deg, the middle of the control range, so its answer lies inside
    that window, and on the paper preset's nominal atmosphere it reproduces the committed
    default (mission.TRIMMED_GAMMA0_DEG = -15.65). Measured: -15.6495 deg, first sigma0
    90.03 deg, nominal miss 0.030 km, 15 trials. Asserted: inside the window, -15.65 to
    0.01 deg (the default is rounded to 2 decimals), first sigma0 within 0.5 deg of 90."""
    out = invoke_json("trim", "--json")
    assert -16.2 < out["gamma0_deg"] < -15.5
    assert out["gamma0_deg"] == pytest.approx(-15.65, abs=0.01)
    assert abs(out["first_sigma0_deg"] - 90.0) < 0.5
    assert out["miss_km"] < 0.5
    assert out["dispersions"] == "paper"
    assert len(out["trials"]) >= 3
    assert {"gamma0_deg", "sigma0_deg", "miss_km"} <= out["trials"][0].keys()


def test_trim_bad_target_sigma0() -> None:
    res = runner.invoke(app, ["trim", "--target-sigma0", "200"])
    assert res.exit_code == 2
    assert "--target-sigma0" in res.stderr and "Traceback" not in res.stderr
