"""Entry-state and vehicle dispersions (campaign.entry): draws after every existing variate,
per-case entry states and truth vehicles flown (guidance keeps the nominal ones), the flown
values in cases.nc, the same serially and in processes, and resume refusing another mission."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rhoguide.campaign import CampaignConfig, draw, parse_dispersions, run_campaign
from rhoguide.campaign.entry import ENTRY_FIELDS, Distribution, EntryDispersions
from rhoguide.constants import DEG
from rhoguide.errors import ConfigError
from rhoguide.mission import Mission
from rhoguide.vehicle import Vehicle

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "dispersed_mission.toml"

ALL = EntryDispersions(
    flight_path_angle=Distribution("normal", sd=0.1 * DEG),
    speed=Distribution("uniform", low=-10.0, high=10.0),
    heading=Distribution("normal", sd=0.05 * DEG, truncate_sd=2.0),
    latitude=Distribution("uniform", low=-0.05 * DEG, high=0.05 * DEG),
    longitude=Distribution("uniform", low=-0.05 * DEG, high=0.05 * DEG),
    ballistic_coefficient=Distribution("normal", sd=3.0),
    lift_to_drag=Distribution("normal", sd=0.005),
)


def test_entry_draws_do_not_move_the_existing_draws() -> None:
    """The entry variates come after every atmosphere and noise variate: a campaign without
    them draws exactly what it drew before (the thermal knob's test pattern)."""
    for spec in ("paper", "uniform:thermal=-0.3..0.15,thermal_sd=0.08",
                 "mix:paper|nominal"):
        s = parse_dispersions(spec)
        for i in range(6):
            a, b = draw(s, 4, i), draw(s, 4, i, ALL)
            assert a.entry_offsets == {} and set(b.entry_offsets) == set(ENTRY_FIELDS)
            for name in ("dust", "wave_offset", "atmosphere_seed", "noise_seed",
                         "density_scale", "thermal_offset", "thermal_seed", "component"):
                assert getattr(a, name) == getattr(b, name), (spec, i, name)


def test_each_field_draws_its_own_variate_within_its_bounds() -> None:
    spec = parse_dispersions("paper")
    only_speed = EntryDispersions(speed=ALL.speed)
    for i in range(50):
        full = draw(spec, 9, i, ALL).entry_offsets
        one = draw(spec, 9, i, only_speed).entry_offsets
        # dispersing the other fields leaves the speed's draw as it is
        assert one["speed"] == full["speed"]
        assert all(one[f] == 0.0 for f in ENTRY_FIELDS if f != "speed")
        for f in ENTRY_FIELDS:
            lo, hi = getattr(ALL, f).bounds
            assert lo <= full[f] <= hi, (f, full[f])
        assert draw(spec, 9, i, ALL).entry_offsets == full  # reproducible from (seed, i)


def test_truncated_normal_has_the_stated_spread() -> None:
    """4000 draws of a normal truncated at 3 sd: sample sd within 5 % of the truncated
    normal's 0.9866 sd (the sampling error of an sd estimate is about 1.1 % here)."""
    d = Distribution("normal", sd=2.0)
    u = np.random.default_rng(1).random(4000)
    x = np.array([d.offset(v) for v in u])
    assert abs(x).max() <= 6.0
    assert np.std(x) == pytest.approx(2.0 * 0.9866, rel=0.05)
    assert Distribution("uniform", low=-1.0, high=3.0).offset(0.25) == 0.0


def test_distribution_and_range_checks() -> None:
    with pytest.raises(ConfigError, match="sd = 0.0 must be > 0"):
        Distribution("normal", sd=0.0)
    with pytest.raises(ConfigError, match="allowed normal, uniform"):
        Distribution("lognormal", sd=1.0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="low = 2.0 is above high = 1.0"):
        Distribution("uniform", low=2.0, high=1.0)
    with pytest.raises(ConfigError, match="dispersions.lift_to_drag: the offset -0.3 1"):
        CampaignConfig("oracle", 2, entry_dispersions={
            "lift_to_drag": {"kind": "uniform", "low": -0.3, "high": 0.0}})
    with pytest.raises(ConfigError, match="unknown fields \\['mass'\\]"):
        EntryDispersions.from_dict({"mass": {"kind": "normal", "sd": 1.0}})


def test_config_without_entry_dispersions_is_stored_as_before() -> None:
    """No ``entry_dispersions`` key unless some field is dispersed: the stored config, and so
    the shard hash of every existing campaign, is unchanged."""
    plain = CampaignConfig("oracle", 3)
    assert "entry_dispersions" not in plain.to_dict()
    assert CampaignConfig("oracle", 3, entry_dispersions=EntryDispersions()).to_dict() == \
        plain.to_dict()
    with_entry = CampaignConfig("oracle", 3, entry_dispersions=ALL)
    back = CampaignConfig.from_dict(json.loads(with_entry.to_json()))
    assert back.entry_dispersions == ALL and back.to_dict() == with_entry.to_dict()


def test_simulate_flies_the_truth_vehicle_and_guidance_keeps_the_nominal(monkeypatch) -> None:
    import rhoguide.simulation as sim
    from rhoguide.api import nominal_atmosphere
    from rhoguide.estimators.classical import OracleEstimator
    from rhoguide.guidance.fnpeg import GuidanceConfig

    seen = []

    class Recording(sim.FNPEG):
        def __init__(self, mission, vehicle, config):  # noqa: ANN001 - FNPEG's signature
            seen.append((mission, vehicle))
            super().__init__(mission, vehicle, config)

    monkeypatch.setattr(sim, "FNPEG", Recording)
    truth = nominal_atmosphere()
    m, v, g = Mission(), Vehicle(), GuidanceConfig()
    base = sim.simulate(m, v, g, [truth, truth], OracleEstimator(), record=True)
    same = sim.simulate(m, v, g, [truth, truth], OracleEstimator(), record=True,
                        entry_states=np.tile(m.entry_cartesian(), (2, 1)), vehicles=[v, v])
    for name in ("miss", "range_to_go", "crossrange", "peak_load_g", "heat_load", "status"):
        np.testing.assert_array_equal(getattr(base, name), getattr(same, name), err_msg=name)
    heavy = Vehicle(ballistic_coefficient=170.0, lift_to_drag=0.16)
    res = sim.simulate(m, v, g, [truth, truth], OracleEstimator(), record=True,
                       vehicles=[v, heavy])
    assert all(seen_v == v and seen_m == m for seen_m, seen_v in seen)
    # at t = 0 both cases are in the same state: the sensed drag scales as 1/beta and the lift
    # as L/D / beta (same bank), to rounding (1e-12 relative)
    a0, a1 = res.features[0, 0, 6:9], res.features[1, 0, 6:9]
    drag0 = np.linalg.norm(a0) / np.hypot(1.0, 0.15)
    drag1 = np.linalg.norm(a1) / np.hypot(1.0, 0.16)
    assert drag1 / drag0 == pytest.approx(155.0 / 170.0, rel=1e-12)
    assert res.miss[0] == base.miss[0] and res.miss[1] != base.miss[1]


def test_campaign_from_a_file_stores_the_flown_inputs_and_is_the_same_everywhere(
        tmp_path: Path) -> None:
    """A small campaign with every entry and vehicle dispersion of
    examples/dispersed_mission.toml: cases.nc holds what each case flew (nominal + its
    drawn offsets, with units); serial, two local worker processes and a Dask local cluster
    give identical numbers."""
    import rhoguide
    from rhoguide.campaign.entry import ENTRY_VARIABLES
    from rhoguide.missionfile import load_config

    cfg = load_config(EXAMPLE)
    serial = rhoguide.campaign(estimator="oracle", cases=4, chunk_size=2, seed=3,
                               config=EXAMPLE, backend="serial", workers=None,
                               out=tmp_path / "serial")
    local = rhoguide.campaign(estimator="oracle", cases=4, chunk_size=2, seed=3,
                              config=cfg, workers=2, out=tmp_path / "local")
    dask = rhoguide.campaign(estimator="oracle", cases=4, chunk_size=2, seed=3,
                             config=cfg, workers=2, backend="dask", out=tmp_path / "dask")
    ds = serial.cases
    spec = parse_dispersions(cfg.dispersions)
    for i in range(4):
        p = draw(spec, 3, i, cfg.entry_dispersions)
        m = cfg.entry_dispersions.case_mission(cfg.mission, p.entry_offsets)
        v = cfg.entry_dispersions.case_vehicle(cfg.vehicle, p.entry_offsets)
        assert ds["entry_speed_mps"].values[i] == m.entry_speed
        assert ds["entry_flight_path_angle_rad"].values[i] == m.entry_flight_path_angle
        assert ds["ballistic_coefficient_kg_m2"].values[i] == v.ballistic_coefficient
        assert ds["lift_to_drag"].values[i] == v.lift_to_drag
    for other in (local, dask):
        for name, _, units, _ in ENTRY_VARIABLES:
            assert ds[name].attrs["units"] == units
            np.testing.assert_array_equal(ds[name].values, other.cases[name].values)
        for name in ("miss_m", "range_to_go_m", "crossrange_m", "peak_load_g", "status"):
            np.testing.assert_array_equal(ds[name].values, other.cases[name].values,
                                          err_msg=name)
    assert (ds["status"].values == 0).all()
    assert serial.summary()["entry_dispersions"] == sorted(ENTRY_FIELDS)
    assert np.ptp(ds["entry_speed_mps"].values) > 0.0  # the inputs really vary per case
    stored = json.loads((tmp_path / "serial" / "config.json").read_text())
    assert set(stored["entry_dispersions"]) == set(ENTRY_FIELDS)
    assert load_config(tmp_path / "serial" / "config.toml").entry_dispersions == \
        cfg.entry_dispersions


def test_resume_with_another_mission_is_refused(tmp_path: Path) -> None:
    import dataclasses

    from rhoguide.api._campaigns import campaign
    from rhoguide.missionfile import load_config

    cfg = load_config(EXAMPLE)
    campaign(estimator="oracle", cases=1, config=cfg, backend="serial", workers=None,
             out=tmp_path / "c")
    other = dataclasses.replace(cfg, mission=dataclasses.replace(cfg.mission,
                                                                 entry_speed=4050.0))
    with pytest.raises(ConfigError, match=r"cannot resume: the stored config differs in "
                                          r"mission.entry_speed .* In .*dispersed_mission.toml: "
                                          r"\[mission\] entry_speed_mps\.$"):
        campaign(estimator="oracle", cases=1, config=other, backend="serial", workers=None,
                 out=tmp_path / "c", resume=True)
    fewer = dataclasses.replace(cfg, entry_dispersions=EntryDispersions())
    with pytest.raises(ConfigError, match="differs in entry_dispersions"):
        run_campaign(CampaignConfig("oracle", 1, mission=cfg.mission, vehicle=cfg.vehicle,
                                    guidance=cfg.guidance,
                                    entry_dispersions=fewer.entry_dispersions),
                     tmp_path / "c", backend="serial", resume=True, progress=False)


def test_fly_with_a_seed_reflies_the_campaign_case_of_the_file(tmp_path: Path) -> None:
    """``rhoguide.fly(config=..., seed=S, case=I)`` flies campaign case I of seed S of the
    file: its atmosphere, entry state and truth vehicle (the same numbers, exactly)."""
    import rhoguide
    from rhoguide.constants import DEG as D

    res = rhoguide.campaign(estimator="oracle", cases=3, seed=5, config=EXAMPLE,
                            backend="serial", workers=None)
    flight = rhoguide.fly(estimator="oracle", config=EXAMPLE, seed=5, case=2)
    ds = res.cases.sel(case=2)
    assert flight.result.miss[0] == ds["miss_m"].values
    assert flight.result.peak_load_g[0] == ds["peak_load_g"].values
    flown = flight.summary()["flown"]
    assert flown["entry_speed_mps"] == ds["entry_speed_mps"].values
    assert flown["entry_flight_path_angle_deg"] * D == pytest.approx(
        float(ds["entry_flight_path_angle_rad"]), rel=1e-15)  # one division, one product
    assert flown["ballistic_coefficient_kg_m2"] == ds["ballistic_coefficient_kg_m2"].values
