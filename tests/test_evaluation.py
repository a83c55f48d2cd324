"""Evaluation: statistics, paper values, tables, figures and reports on synthetic Datasets.

Every Dataset here is built in the test with the campaign-results schema of
docs/architecture.md (dim ``case``; ``status`` int8 with code -> name attributes).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from rhoguide.evaluation import (
    TABLE7_NOISELESS,
    TABLE9_NOISY,
    ReportSection,
    Summary,
    comparison_table,
    curriculum_converged,
    environment_info,
    landed_mask,
    load_results,
    paper_table,
    plot_curriculum,
    plot_density_error,
    plot_density_profiles,
    plot_flight,
    plot_loss_curves,
    plot_miss_scatter,
    plot_range_histogram,
    relative_change,
    status_names,
    stopping_rule,
    summarize,
    write_environment,
    write_report,
    write_table_csv,
)

STATUS_ATTRS = {"0": "landed", "1": "crashed", "2": "timeout"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def make_results(
    range_to_go_m: np.ndarray,
    crossrange_m: np.ndarray,
    status: np.ndarray,
    miss_m: np.ndarray | None = None,
    estimator: str = "exponential",
    status_attrs: dict | None = None,
) -> xr.Dataset:
    n = len(range_to_go_m)
    rtg = np.asarray(range_to_go_m, dtype=float)
    cr = np.asarray(crossrange_m, dtype=float)
    miss = np.abs(rtg) if miss_m is None else np.asarray(miss_m, dtype=float)
    st = xr.DataArray(np.asarray(status, dtype=np.int8), dims="case")
    st.attrs.update(STATUS_ATTRS if status_attrs is None else status_attrs)
    return xr.Dataset(
        {
            "case_index": ("case", np.arange(n)),
            "status": st,
            "range_to_go_m": ("case", rtg),
            "crossrange_m": ("case", cr),
            "miss_m": ("case", miss),
            "final_altitude_m": ("case", np.full(n, 10e3)),
            "final_speed_mps": ("case", np.full(n, 450.0)),
            "peak_load_g": ("case", np.full(n, 9.0)),
            "guidance_calls": ("case", np.full(n, 200)),
            "reversals": ("case", np.full(n, 3)),
            "time_of_flight_s": ("case", np.full(n, 400.0)),
        },
        attrs={"config": "{}", "estimator": estimator, "rhoguide_version": "0.1.0"},
    )


@pytest.fixture
def hand_case() -> xr.Dataset:
    # five landed cases with |s_f| = 0.1, 0.2, 0.3, 0.4, 2.5 km, one crashed with a huge miss
    # and one timeout with NaN: the last two must be counted but excluded from the statistics.
    miss = np.array([300.0, 100.0, 2500.0, 1e6, 400.0, np.nan, 200.0])
    rtg = np.array([300.0, -100.0, 2500.0, 1e6, -400.0, np.nan, 200.0])
    status = np.array([0, 0, 0, 1, 0, 2, 0])
    return make_results(rtg, np.zeros(7), status, miss_m=miss)


def random_results(seed: int, n: int, scale_m: float, estimator: str) -> xr.Dataset:
    rng = np.random.default_rng(seed)
    rtg = rng.normal(200.0, scale_m, n)
    cr = rng.normal(0.0, scale_m / 5, n)
    status = np.where(rng.random(n) < 0.05, 1, 0)
    return make_results(rtg, cr, status, miss_m=np.hypot(rtg, cr), estimator=estimator)


# ------------------------------------------------------------------------------ statistics


def test_summary_matches_hand_computed_values(hand_case: xr.Dataset) -> None:
    s = summarize(hand_case)
    # Landed-only fields, hand values over the landed cases [0.1, 0.2, 0.3, 0.4, 2.5] km:
    #   mean = 3.5 / 5 = 0.7; sample variance (ddof=1) = (0.36+0.25+0.16+0.09+3.24)/4 = 1.025;
    #   numpy "linear" percentiles: position p/100 * (n-1) -> 0.04 and 3.96, so
    #   p01 = 0.1 + 0.04 * 0.1 = 0.104, p99 = 0.4 + 0.96 * 2.1 = 2.416; 4 of 5 within 2 km.
    # rel=1e-12: a handful of float64 operations on exact decimals, error ~1e-15 at most.
    tol = {"rel": 1e-12}
    assert s.mean_landed_km == pytest.approx(0.7, **tol)
    assert s.std_landed_km == pytest.approx(math.sqrt(1.025), **tol)
    assert s.p01_landed_km == pytest.approx(0.104, **tol)
    assert s.p99_landed_km == pytest.approx(2.416, **tol)
    assert s.within_2km_landed == 0.8
    # All cases, [0.1, 0.2, 0.3, 0.4, 2.5, 1000 (crashed), inf (timeout, NaN miss)] km:
    #   4 of 7 within 2 km; p01 at position 0.06 -> 0.106; p99 at 5.94, between 1000 and
    #   inf -> inf; the mean is inf (one case has no finite miss) and its std undefined.
    assert s.within_2km == 4 / 7
    assert s.p01_km == pytest.approx(0.106, **tol)
    assert s.p99_km == math.inf
    assert s.mean_km == math.inf and math.isnan(s.std_km)
    assert s.cases == 7
    assert s.completed == 5 and s.landed == 5
    assert s.status_counts == {"landed": 5, "crashed": 1, "timeout": 1}


def test_all_case_statistics_by_hand() -> None:
    # two landed (0.5, 1.5 km), one crashed 0.3 km from the target, one skip-out at 10 km:
    # mean = 12.3 / 4 = 3.075 km; the crashed case is close but did not land: 1 of 4 within.
    miss = np.array([500.0, 1500.0, 300.0, 10_000.0])
    attrs = {"0": "landed", "1": "crashed", "2": "skip-out"}
    s = summarize(make_results(miss, np.zeros(4), np.array([0, 0, 1, 2]), status_attrs=attrs))
    assert s.mean_km == pytest.approx(3.075, rel=1e-12)
    assert s.std_km == pytest.approx(np.std([0.5, 1.5, 0.3, 10.0], ddof=1), rel=1e-12)
    assert s.within_2km == 0.5  # 2 of 4: the 0.3 km crash does not count
    assert s.mean_landed_km == pytest.approx(1.0, rel=1e-12)
    assert s.within_2km_landed == 1.0
    assert (s.landed, s.cases) == (2, 4)


def test_relabelling_the_worst_cases_as_failed_does_not_improve_statistics() -> None:
    # The probe: relabel the worst quarter of the cases as crashed. Before the fix this
    # raised within_2km (they left the denominator) and lowered the mean.
    rng = np.random.default_rng(3)
    miss = np.abs(rng.normal(0.0, 1800.0, 800))
    good = summarize(make_results(miss, np.zeros(800), np.zeros(800)))
    status = np.zeros(800, dtype=int)
    status[np.argsort(miss)[-200:]] = 1
    bad = summarize(make_results(miss, np.zeros(800), status))
    assert bad.within_2km <= good.within_2km
    assert bad.mean_km == pytest.approx(good.mean_km, rel=1e-12)
    assert bad.p99_km == pytest.approx(good.p99_km, rel=1e-12)
    assert (bad.landed, bad.cases) == (600, 800)
    assert bad.mean_landed_km < good.mean_landed_km  # only the landed-only field improves


def test_non_landed_cases_are_counted_outside(hand_case: xr.Dataset) -> None:
    mask = landed_mask(hand_case)
    assert mask.tolist() == [True, True, True, False, True, False, True]
    # a non-landed case at 0 m is still outside 2 km; landed-only fields ignore it
    changed = hand_case.copy(deep=True)
    changed["miss_m"][3] = 0.0
    changed["miss_m"][5] = 5.0
    a, b = summarize(hand_case), summarize(changed)
    assert a.within_2km == b.within_2km == 4 / 7
    for f in ("mean_landed_km", "std_landed_km", "p01_landed_km", "p99_landed_km",
              "within_2km_landed"):
        assert getattr(a, f) == getattr(b, f)
    assert b.mean_km == pytest.approx((0.1 + 0.2 + 0.3 + 0.4 + 2.5 + 0.005) / 7, rel=1e-12)
    assert sum(a.status_counts.values()) == a.cases


def test_within_2km_boundary_is_inclusive() -> None:
    ds = make_results(np.array([2000.0, 2000.001]), np.zeros(2), np.zeros(2))
    assert summarize(ds).within_2km == 0.5


def test_zero_landed_cases_gives_zero_within_and_nan_landed_stats() -> None:
    ds = make_results(np.array([1.0, 2.0, 3.0]), np.zeros(3), np.array([1, 1, 2]))
    s = summarize(ds)
    assert s.completed == 0 and s.cases == 3
    assert s.within_2km == 0.0  # nothing landed: nothing is within 2 km
    assert s.mean_km == pytest.approx(0.002, rel=1e-12)
    for v in (s.mean_landed_km, s.std_landed_km, s.p01_landed_km, s.p99_landed_km,
              s.within_2km_landed):
        assert math.isnan(v)
    d = s.to_dict()
    json.dumps(d, allow_nan=False)  # strict JSON: NaN became None
    assert d["mean_landed_km"] is None and d["landed"] == 0
    assert d["status_counts"] == {"landed": 0, "crashed": 2, "timeout": 1}


def test_single_landed_case_std_is_nan() -> None:
    ds = make_results(np.array([500.0, 1.0]), np.zeros(2), np.array([0, 1]))
    s = summarize(ds)
    assert s.mean_landed_km == pytest.approx(0.5, rel=1e-12)
    assert math.isnan(s.std_landed_km)  # ddof=1 is undefined for one sample
    assert s.mean_km == pytest.approx(0.2505, rel=1e-12)


def test_to_dict_keys_and_round_trip(hand_case: xr.Dataset) -> None:
    s = summarize(hand_case)
    d = s.to_dict()
    assert set(d) == {
        "mean_km",
        "std_km",
        "p01_km",
        "p99_km",
        "within_2km",
        "cases",
        "completed",
        "landed",
        "status_counts",
        "mean_landed_km",
        "std_landed_km",
        "p01_landed_km",
        "p99_landed_km",
        "within_2km_landed",
        "peak_load_g",  # the EDL statistics of the per-case variables present
    }
    assert set(d["peak_load_g"]) == {"mean", "std", "p01", "p99", "min", "max"}
    json.dumps(d, allow_nan=False)
    assert d["mean_km"] == "inf" and d["std_km"] is None
    assert json.loads(json.dumps(d)) == d
    r = Summary.from_dict(d)
    assert (r.mean_km, r.p99_km, r.within_2km, r.mean_landed_km) == \
        (s.mean_km, s.p99_km, s.within_2km, s.mean_landed_km)
    assert math.isnan(r.std_km)


def test_implausible_campaigns_are_flagged() -> None:
    from rhoguide.evaluation import implausible

    ok = summarize(make_results(np.array([500.0, 900.0]), np.zeros(2), np.zeros(2)))
    assert implausible(ok) == []
    none = summarize(make_results(np.array([1e3, 2e3]), np.zeros(2), np.array([1, 1])))
    assert any("no case landed" in w for w in implausible(none))
    far = summarize(make_results(np.array([5.1e4, 6e4]), np.zeros(2), np.zeros(2)))
    assert any("50 km" in w for w in implausible(far))


@pytest.mark.parametrize(
    "attrs",
    [
        {"0": "landed", "3": "skipped"},
        {"flag_values": np.array([0, 3], dtype=np.int8), "flag_meanings": "landed skipped"},
        {"landed": 0, "skipped": 3, "_FillValue": -1, "valid_min": 0},
        {
            "flag_values": np.array([0, 3], dtype=np.int8),
            "flag_meanings": "landed skipped",
            "_FillValue": -1,
            "long_name": "case outcome",
        },
    ],
)
def test_status_attribute_forms(attrs: dict) -> None:
    ds = make_results(
        np.array([100.0, 200.0, 9e5]), np.zeros(3), np.array([0, 0, 3]), status_attrs=attrs
    )
    assert status_names(ds["status"]) == {0: "landed", 3: "skipped"}
    s = summarize(ds)
    assert s.completed == 2
    assert s.status_counts == {"landed": 2, "skipped": 1}


def test_status_without_attrs_defaults_to_code_zero_landed() -> None:
    ds = make_results(np.array([100.0, 200.0]), np.zeros(2), np.array([0, 4]), status_attrs={})
    s = summarize(ds)
    assert s.completed == 1
    assert s.status_counts == {"landed": 1, "status_4": 1}


def test_relative_change_and_stopping_rule() -> None:
    assert relative_change(1.0, 1.02) == pytest.approx(0.02, rel=1e-12)
    assert relative_change(2.0, 1.0) == pytest.approx(0.5, rel=1e-12)
    assert relative_change(0.0, 0.0) == 0.0
    assert relative_change(0.0, 1.0) == math.inf
    assert math.isnan(relative_change(math.nan, 1.0))
    base = Summary(1.0, 1.0, 0.0, 3.0, 0.9, 10, 10, {"landed": 10})
    near = Summary(1.02, 0.98, 0.0, 3.0, 0.9, 10, 10, {"landed": 10})
    far = Summary(1.02, 0.90, 0.0, 3.0, 0.9, 10, 10, {"landed": 10})
    assert curriculum_converged(base, near)
    assert not curriculum_converged(base, far)
    # the rule the curriculum runs (learning.curriculum calls stopping_rule): the same decision
    d_mu, d_sigma, ok = stopping_rule(1.0, 1.0, 1.02, 0.98)
    assert (d_mu, d_sigma, ok) == (pytest.approx(0.02), pytest.approx(0.02), True)
    assert stopping_rule(1.0, 1.0, 1.02, 0.90)[2] is False
    assert stopping_rule(0.0, 0.0, 0.0, 0.0)[2] is True  # nothing changed: settled
    assert stopping_rule(math.nan, 1.0, 1.0, 1.0)[2] is False  # a failed campaign never settles


def test_load_results_concatenates_shards(tmp_path: Path) -> None:
    ds = random_results(0, 20, 500.0, "lstm")
    # campaigns write h5netcdf; fall back to netCDF3 (scipy) where h5py is absent
    engine = "h5netcdf" if importlib.util.find_spec("h5py") else "scipy"
    ds.isel(case=slice(10, 20)).to_netcdf(tmp_path / "b.nc", engine=engine)
    ds.isel(case=slice(0, 10)).to_netcdf(tmp_path / "a.nc", engine=engine)
    loaded = load_results([tmp_path / "b.nc", tmp_path / "a.nc"])
    np.testing.assert_array_equal(loaded["case_index"].values, np.arange(20))
    assert summarize(loaded) == summarize(ds)
    assert status_names(loaded["status"])[0] == "landed"


# ------------------------------------------------------------------------------ paper, tables


def test_paper_values_are_the_published_tables() -> None:
    t7, t9 = paper_table(noisy=False), paper_table(noisy=True)
    assert t7 is TABLE7_NOISELESS and t9 is TABLE9_NOISY
    assert (t7["exponential"].mean_km, t7["exponential"].p99_km) == (2.93, 10.13)
    assert (t7["fading-memory"].std_km, t7["fading-memory"].p99_km) == (1.66, 8.03)
    assert (t7["lstm"].mean_km, t7["lstm"].std_km, t7["lstm"].p99_km) == (0.17, 0.18, 1.23)
    assert (t9["fading-memory"].mean_km, t9["fading-memory"].p99_km) == (1.03, 9.15)
    assert (t9["lstm"].mean_km, t9["lstm"].std_km, t9["lstm"].p99_km) == (0.44, 0.48, 2.46)
    assert "Table 7" in t7["lstm"].source and "Table 9" in t9["lstm"].source


def test_comparison_table_contains_ours_and_the_papers() -> None:
    summaries = {
        "exponential": Summary(3.0, 2.5, 0.05, 10.0, 0.4, 100, 99, {"landed": 99}),
        "fading-memory": Summary(1.1, 1.7, 0.02, 8.0, 0.8, 100, 100, {"landed": 100}),
        "lstm": Summary(0.2, 0.2, 0.01, 1.2, 1.0, 100, 100, {"landed": 100}),
        "oracle": Summary(0.05, 0.04, 0.0, 0.2, 1.0, 100, 100, {"landed": 100}),
    }
    md = comparison_table(summaries, TABLE7_NOISELESS)
    rows = [r for r in md.splitlines() if r.startswith("|")]
    assert len(rows) == 2 + 4
    for name in ("Exponential", "Exponential w/ Filter", "LSTM", "oracle"):
        assert any(r.startswith(f"| {name} |") for r in rows)
    for v in ("2.93", "2.44", "0.04", "10.13", "1.02", "1.66", "8.03", "0.17", "0.18", "1.23"):
        assert v in md
    lstm_row = next(r for r in rows if r.startswith("| LSTM |"))
    assert "100.0 %" in lstm_row and "100 / 100" in lstm_row
    assert "9.15" in comparison_table(summaries, TABLE9_NOISY)
    assert "paper" not in comparison_table(summaries, None)
    # a row may also be given as a plain (mean, sigma, p01, p99) tuple
    assert "7.77" in comparison_table({"lstm": summaries["lstm"]}, {"lstm": (7.77, 1, 1, 1)})


def test_write_table_csv(tmp_path: Path, hand_case: xr.Dataset) -> None:
    nan_case = make_results(np.array([1.0]), np.zeros(1), np.array([1]))
    summaries = {"lstm": summarize(hand_case), "exponential": summarize(nan_case)}
    path = write_table_csv(summaries, tmp_path / "t" / "table.csv", paper=TABLE7_NOISELESS)
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["estimator"] for r in rows] == ["lstm", "exponential"]
    assert float(rows[0]["mean_landed_km"]) == pytest.approx(0.7, rel=1e-12)
    assert float(rows[0]["mean_km"]) == math.inf  # the timeout has no finite miss
    assert float(rows[0]["within_2km"]) == pytest.approx(4 / 7, rel=1e-12)
    assert rows[0]["completed"] == "5" and rows[0]["cases"] == "7"
    assert float(rows[0]["paper_p99_km"]) == 1.23
    assert rows[1]["mean_landed_km"] == ""  # NaN is an empty cell
    assert json.loads(rows[0]["status_counts"])["crashed"] == 1


# ------------------------------------------------------------------------------ figures


def assert_png(path: Path) -> None:
    assert path.exists() and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == PNG_MAGIC


@pytest.fixture
def campaign() -> dict[str, xr.Dataset]:
    return {
        "exponential": random_results(1, 300, 3000.0, "exponential"),
        "fading-memory": random_results(2, 300, 1500.0, "fading-memory"),
        "lstm": random_results(3, 300, 200.0, "lstm"),
    }


def test_result_figures(tmp_path: Path, campaign: dict[str, xr.Dataset]) -> None:
    assert_png(plot_miss_scatter(campaign, tmp_path / "scatter.png"))
    assert_png(plot_range_histogram(campaign, tmp_path / "hist.png"))
    # a single Dataset, and an estimator without any landed case, are drawn too
    assert_png(plot_miss_scatter(campaign["lstm"], tmp_path / "one.png"))
    none = make_results(np.array([1.0]), np.zeros(1), np.array([1]), estimator="ideal")
    assert_png(plot_range_histogram({**campaign, "ideal": none}, tmp_path / "hist2.png"))


def test_density_profile_figure(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    h = np.linspace(0.0, 120e3, 241)
    rho = 2e-2 * np.exp(-h / 10.5e3) * (1 + 0.1 * rng.standard_normal((20, h.size)))
    assert_png(plot_density_profiles(h, rho, tmp_path / "profiles.png"))
    assert_png(
        plot_density_profiles(h, rho, tmp_path / "p2.png", mean=rho.mean(0), exponential=False)
    )


def test_loss_and_curriculum_figures(tmp_path: Path) -> None:
    epochs = np.arange(1, 51)
    assert_png(plot_loss_curves(1.0 / epochs, 0.8 / epochs, tmp_path / "loss.png"))
    rng = np.random.default_rng(5)
    signed = {0: rng.normal(1000, 3000, 200), 5: rng.normal(100, 500, 200)}
    mean_km = np.array([3.0, 1.5, 0.8, 0.4, 0.2, 0.18])
    assert_png(plot_curriculum(mean_km, mean_km * 0.9, tmp_path / "cur.png", signed))
    assert_png(plot_curriculum(mean_km, mean_km * 0.9, tmp_path / "cur1.png"))


def test_density_error_figure(tmp_path: Path) -> None:
    steps = np.arange(0, 300, 5)
    h = np.arange(4e3, 82e3, 2e3)
    err = 30.0 * np.exp(-steps[:, None] / 60.0) + 0.5 + 0.01 * h[None, :] / 1e3
    err[0, 0] = np.nan  # NaN cells are masked, not fatal
    alt = 125e3 - 400.0 * np.arange(320)[None, :] * np.ones((60, 1))
    alt[:, 300:] = np.nan
    path = plot_density_error(
        err,
        steps,
        h,
        tmp_path / "err.png",
        trajectories_alt_m=alt,
        guidance_start_step=80,
        slices=(0, 50, 100, 200),
        irreducible_pct=0.5 * err,
    )
    assert_png(path)
    assert_png(plot_density_error(err, steps, h, tmp_path / "err2.png"))
    with pytest.raises(ValueError, match="steps, altitudes"):
        plot_density_error(err.T, steps, h, tmp_path / "bad.png")


def test_flight_figures(tmp_path: Path) -> None:
    t = np.arange(0.0, 300.0)
    onboard = 1e-3 * np.exp(-(120e3 - 380 * t) / 11e3)
    onboard[:60] = np.nan
    traj = xr.Dataset(
        {
            "altitude_m": ("time", 120e3 - 380.0 * t),
            "speed_mps": ("time", 5500.0 - 17.0 * t),
            "longitude_rad": ("time", np.radians(-90 + 0.03 * t)),
            "latitude_rad": ("time", np.radians(0.01 * t)),
            "bank_rad": ("time", np.radians(60 * np.sign(np.sin(t / 40)))),
            "density_truth": ("time", 1e-3 * np.exp(-(120e3 - 380 * t) / 10e3)),
            "density_onboard": ("time", onboard),
        },
        coords={"time": t},
        attrs={"target_longitude_rad": np.radians(-81.0), "target_latitude_rad": np.radians(3.0)},
    )
    paths = plot_flight(traj, tmp_path / "flight")
    assert len(paths) == 4 and len(set(paths)) == 4
    for p in paths:
        assert_png(p)


# ------------------------------------------------------------------------------ report


def test_report_links_figures_and_records_environment(tmp_path: Path, campaign) -> None:
    out = tmp_path / "report"
    fig = plot_miss_scatter(campaign, out / "figures" / "scatter.png")
    other = plot_loss_curves([1.0, 0.5], None, tmp_path / "elsewhere" / "loss.png")
    table = comparison_table({k: summarize(v) for k, v in campaign.items()}, TABLE7_NOISELESS)
    path = write_report(
        out,
        "Noiseless comparison",
        [
            ReportSection("Terminal accuracy", "5000-case campaigns.", table, figures=[fig]),
            ReportSection("Training", figures=[other]),
        ],
    )
    assert path == out / "report.md"
    text = path.read_text()
    assert text.startswith("# Noiseless comparison")
    assert "## Terminal accuracy" in text and "2.93" in text
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert links == ["figures/scatter.png", "../elsewhere/loss.png"]
    for link in links:
        assert (out / link).resolve() == (fig if "scatter" in link else other).resolve()
    env = environment_info()
    for key in ("python", "numpy", "torch", "numba", "platform", "device"):
        assert key in env
        assert f'"{key}"' in text
    saved = json.loads(write_environment(tmp_path / "env" / "environment.json").read_text())
    assert saved["numpy"] == np.__version__
