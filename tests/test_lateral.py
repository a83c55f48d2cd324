"""The predictive lateral channel (GuidanceConfig.lateral = "predictive"; docs/guidance.md):
crossrange prediction against the flown crossrange, return from an off-track start, the
reversal limit, the planned-reversal predictor, and validation of the lateral settings."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rhoguide.campaign.truth import nominal_truth
from rhoguide.constants import DEG, R_MARS
from rhoguide.errors import ConfigError
from rhoguide.estimators.classical import OracleEstimator
from rhoguide.guidance import fnpeg as fnpeg_module
from rhoguide.guidance._predictor import predict_rotating, predict_rotating_planned
from rhoguide.guidance.fnpeg import FNPEG, GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import Status, simulate
from rhoguide.vehicle import Vehicle

MISSION, VEHICLE = Mission(), Vehicle()
PREDICTIVE = GuidanceConfig(lateral="predictive")


@pytest.fixture(scope="module")
def truth():
    return nominal_truth("paper")


def _fly(truth, config: GuidanceConfig, mission: Mission = MISSION, log: bool = False):
    """One oracle flight; with ``log`` also the FNPEG state after its first guidance call."""
    first: dict = {}
    if log:
        orig = FNPEG.command

        def command(self, nav, density, calls):
            out = orig(self, nav, density, calls)
            if not first and calls.any():
                first.update(hold=self.cross_hold.copy() * R_MARS,
                             reverse=self.cross_reverse.copy() * R_MARS,
                             erev=self.reversal_energy.copy(), sign=self.sign.copy())
            return out

        fnpeg_module.FNPEG.command = command
    try:
        res = simulate(mission, VEHICLE, config, [truth], OracleEstimator())
    finally:
        if log:
            fnpeg_module.FNPEG.command = orig
    return res, first


def test_predicted_crossrange_matches_flown_without_reversals(truth) -> None:
    """Perfect density, nominal atmosphere, no reversal allowed (max_reversals 0): the final
    crossrange predicted at the first guidance call for the held bank sign against the flown
    one. Measured: predicted -4354 m, flown -4349 m (4.6 m apart).

    Tolerance 50 m (about 1 % of the 4.35 km excursion, ten times the measured gap): with
    the density exact the prediction differs from the flight only by (a) the bank magnitude,
    predicted on the line sigma0 -> sigma_f solved at guidance start but re-solved every
    second in flight (the planar longitudinal predictor ignores rotation, so sigma0 drifts
    by a few degrees; near 90 deg |sin sigma| changes by well under 1 %), (b) the energy
    step (docs/design.md s.4: 0.005, under 10 m in range; the crossrange predictions step
    0.005 at low drag up to 0.02 at high drag, 0.3 m from the uniform 0.005 here and under
    25 m on 60 dispersed cases, docs/results.md "Cost"), (c) the 1 Hz
    zero-order hold of the flown bank against the predictor's continuous profile, and
    (d) the frame: the flight's crossrange is measured from the entry-to-target great
    circle, the prediction from the line through the target along the final heading (the
    two differ by the downrange miss times the angle between them: metres here)."""
    # no bank margin: with the limit at 0 reversals the crossrange grows to 4.35 km, and the
    # corrector's end-of-flight swing to its bounds then moves it by 64 m more at a 15 deg
    # margin (it has lateral force there, at 180 deg none), which this prediction cannot know
    cfg = replace(PREDICTIVE, max_reversals=0, lateral_iterations=1, predictive_bank_margin=0.0)
    res, first = _fly(truth, cfg, log=True)
    assert res.status[0] == Status.LANDED and res.reversals[0] == 0
    predicted = float(first["hold"][0])
    assert abs(predicted) > 1e3  # a real lateral excursion, not a trivially small one
    assert abs(predicted - res.crossrange[0]) < 50.0, (predicted, res.crossrange[0])


def test_planned_reversal_nulls_crossrange(truth) -> None:
    """At guidance start the predictor brackets a single reversal (never reversing lands
    4.35 km left, reversing at once 10.6 km right) and the Illinois steps find its energy;
    flown with the predictive channel the oracle lands within 50 m crossrange. Measured:
    -31 m after 3 reversals (the 1 Hz timing of the last one; the deadband lands 29 m off on
    this nominal entry, tests/test_guidance.py)."""
    cfg = replace(PREDICTIVE, lateral_iterations=3)
    res, first = _fly(truth, cfg, log=True)
    hold, rev = float(first["hold"][0]), float(first["reverse"][0])
    assert hold * rev < 0.0
    assert MISSION.entry_energy < first["erev"][0] < MISSION.final_energy
    assert res.status[0] == Status.LANDED
    assert abs(res.crossrange[0]) < 50.0
    assert res.miss[0] < 100.0
    assert 1 <= res.reversals[0] <= cfg.active_max_reversals


def test_off_track_start_is_brought_back(truth) -> None:
    """Entry heading 1 deg left of the target azimuth, held for the ~60 s before guidance
    starts: held to the end at the initial bank sign the oracle would land 12.4 km left
    (predicted at guidance start; flown with max_reversals 0: 12.0 km). The predictive
    channel brings it back within 50 m crossrange (measured 6.5 m, 3 reversals).
    (The authority is lopsided: the initial bank turns left, so a start 1 deg to the right is
    beyond reach: 8 km off whatever the lateral logic does.)"""
    az = MISSION.heading
    mission = replace(MISSION, entry_heading=az - 1.0 * DEG)
    res, _ = _fly(truth, PREDICTIVE, mission)
    assert res.status[0] == Status.LANDED
    assert abs(res.crossrange[0]) < 50.0, res.crossrange[0]
    assert res.miss[0] < 100.0
    held, _ = _fly(truth, replace(PREDICTIVE, max_reversals=0), mission)
    assert held.crossrange[0] < -5e3


@pytest.mark.parametrize("limit", [0, 1, 2, 5])
def test_reversal_limit_is_honoured(truth, limit: int) -> None:
    """max_reversals caps the reversals flown. Without a cut-off the channel keeps taking
    out the residual overshoot of each reversal with a later, finer one, so it uses every
    reversal it is given on this entry (the default limit 3 is reached: measured)."""
    res, _ = _fly(truth, replace(PREDICTIVE, max_reversals=limit))
    assert res.status[0] == Status.LANDED
    assert res.reversals[0] <= limit
    if limit <= 3:
        assert res.reversals[0] == limit


def test_deadband_honours_the_reversal_limit(truth) -> None:
    res, _ = _fly(truth, GuidanceConfig(max_reversals=1))
    assert res.reversals[0] <= 1


def test_planned_predictor_reduces_to_held_and_reversed(truth) -> None:
    """predict_rotating_planned: a reversal at or after ef is the held sign (bit-identical to
    predict_rotating); a reversal at the start energy is the opposite sign throughout."""
    from rhoguide.atmosphere.base import ONBOARD_GRID
    from rhoguide.constants import OMEGA_MARS, TIME_SCALE, VELOCITY_SCALE

    row = np.ascontiguousarray(truth.log_density(ONBOARD_GRID.values))
    nav = MISSION.entry_spherical()
    nav[0] = R_MARS + 60e3
    y0 = np.array([nav[0] / R_MARS, nav[1], nav[2], nav[3] / VELOCITY_SCALE, nav[4], nav[5]])
    e0 = R_MARS / nav[0] - 0.5 * (nav[3] / VELOCITY_SCALE) ** 2
    args = (y0, e0, MISSION.final_energy, 70 * DEG, row, ONBOARD_GRID.start,
            ONBOARD_GRID.step, 1.0, 1.0, VEHICLE.lift_to_drag,
            R_MARS / (2 * VEHICLE.ballistic_coefficient), R_MARS, OMEGA_MARS * TIME_SCALE,
            MISSION.target_longitude, MISSION.target_latitude, 0.005, 200e3)
    held = predict_rotating(80 * DEG, 1.0, *args)
    assert predict_rotating_planned(80 * DEG, 1.0, MISSION.final_energy + 1.0, *args) == held
    assert (predict_rotating_planned(80 * DEG, 1.0, e0, *args)
            == predict_rotating(80 * DEG, -1.0, *args))
    mid = 0.5 * (e0 + MISSION.final_energy)
    planned = predict_rotating_planned(80 * DEG, 1.0, mid, *args)
    assert np.isfinite(planned) and abs(planned - held) * R_MARS < 5e3


def test_drag_scaled_lateral_step(truth) -> None:
    """propagate_lateral: with drag_ref <= 0 it is propagate_rotating at the uniform step
    (bit-identical); with the drag-scaled step (0.005 at low drag up to 0.02) from the
    thin air at 60 km the final crossrange stays within 25 m of the uniform 0.005 step,
    where the uniform 0.02 step alone is off by more (measured: 0.4 m against 128 m, of a
    55 km final crossrange). 25 m: the largest gap measured at guidance start on 60 dispersed cases
    (docs/results.md, "Cost"), well under the ~350 m the crossrange moves per second of
    turn at that time, which sets the reversal timing."""
    from rhoguide.atmosphere.base import ONBOARD_GRID
    from rhoguide.constants import G0_MARS, OMEGA_MARS, TIME_SCALE, VELOCITY_SCALE
    from rhoguide.guidance._predictor import (
        propagate_lateral,
        propagate_rotating,
        target_components,
    )

    row = np.ascontiguousarray(truth.log_density(ONBOARD_GRID.values))
    nav = MISSION.entry_spherical()
    nav[0] = R_MARS + 60e3
    y0 = np.array([nav[0] / R_MARS, nav[1], nav[2], nav[3] / VELOCITY_SCALE, nav[4], nav[5]])
    e0 = R_MARS / nav[0] - 0.5 * (nav[3] / VELOCITY_SCALE) ** 2
    ef = MISSION.final_energy
    common = (80 * DEG, e0, 1.0, ef + 1.0, y0, e0, ef, 90 * DEG, row, ONBOARD_GRID.start,
              ONBOARD_GRID.step, 1.0, 1.0, VEHICLE.lift_to_drag,
              R_MARS / (2 * VEHICLE.ballistic_coefficient), R_MARS, OMEGA_MARS * TIME_SCALE)

    def cross(fn, *steps) -> float:
        y = np.zeros(6)
        assert fn(*common, *steps, 200e3, y) == 0
        return target_components(y, MISSION.target_longitude, MISSION.target_latitude)[1] \
            * R_MARS

    fine = cross(propagate_rotating, 0.005)
    assert cross(propagate_lateral, 0.005, 0.005, 0.0) == fine
    assert cross(propagate_lateral, 0.005, 0.02, 0.0) == cross(propagate_rotating, 0.02)
    scaled = cross(propagate_lateral, 0.005, 0.02, 4.0 / G0_MARS)
    coarse = cross(propagate_rotating, 0.02)
    assert abs(scaled - fine) < 25.0, (scaled, fine)
    assert abs(coarse - fine) > abs(scaled - fine)
    # the defaults (0.04 cap, 2 m/s^2; measured 7 m here, the uniform 0.04 609 m)
    cfg = GuidanceConfig()
    default = cross(propagate_lateral, cfg.energy_step, cfg.lateral_energy_step,
                    cfg.lateral_step_drag / G0_MARS)
    assert abs(default - fine) < 25.0, (default, fine)
    assert abs(cross(propagate_rotating, cfg.lateral_energy_step) - fine) > 10 * abs(
        default - fine)


def test_linear_turn_matches_the_exact_hold_prediction_in_flight() -> None:
    """``lateral_turn = "linear"``: X_hold from the turn states of the X_rev prediction
    against X_hold predicted on its own, at every 10th guidance call before the second
    reversal of 8 dispersed oracle flights (paper dispersions, seed 3): the turn to come,
    |X_rev - X_hold| / 2, is 1.6-8 km there. Measured: 2.7 % median, 7.1 % largest
    relative error (first order in the heading change, which reaches several degrees; the
    Coriolis and geometry terms differ a little between the two flights). Tolerances 5 %
    and 12 %: the turn enters the rule only through the bias margin (0.3 of it), so 12 %
    moves the aimed overshoot by under 4 % of the turn."""
    from rhoguide.campaign.dispersions import DispersionSpec, draw, truth_table
    from rhoguide.campaign.truth import truth_site
    from rhoguide.constants import G0_MARS, OMEGA_MARS, TIME_SCALE, VELOCITY_SCALE
    from rhoguide.guidance._predictor import lateral_batch

    spec = DispersionSpec.paper()
    tabs = [truth_table(draw(spec, 3, i), spec, *truth_site(MISSION)) for i in range(8)]
    cfg = PREDICTIVE
    turns: list[np.ndarray] = []
    orig = FNPEG.command

    def command(self, nav, density, calls):
        out = orig(self, nav, density, calls)
        if not (calls.any() and self.calls.max() % 10 == 1):
            return out
        y0 = np.stack([nav[:, 0] / R_MARS, nav[:, 1], nav[:, 2], nav[:, 3] / VELOCITY_SCALE,
                       nav[:, 4], nav[:, 5]], axis=1)
        e = R_MARS / nav[:, 0] - 0.5 * (nav[:, 3] / VELOCITY_SCALE) ** 2
        idx = np.flatnonzero(calls & (self.reversals < 2) & np.isfinite(self.e0))
        pair = []
        for hold in (1, 2):
            rev, held = np.full(len(e), np.nan), np.full(len(e), np.nan)
            lateral_batch(idx, self.sigma0, self.e0, self.sign, y0, e, self._ef,
                          cfg.active_sigma_final, density.log_density, density.grid.start,
                          density.grid.step, density.lift_scale, density.drag_scale,
                          VEHICLE.lift_to_drag, R_MARS / (2 * VEHICLE.ballistic_coefficient),
                          R_MARS, OMEGA_MARS * TIME_SCALE, MISSION.target_longitude,
                          MISSION.target_latitude, cfg.lateral_energy_step, cfg.ceiling, hold,
                          0, rev, held, np.full(len(e), np.inf), np.zeros(len(e), np.int64),
                          cfg.energy_step, cfg.lateral_step_drag / G0_MARS)
            pair.append(0.5 * np.abs(rev[idx] - held[idx]) * R_MARS)
        turns.append(np.stack(pair, axis=1))
        return out

    fnpeg_module.FNPEG.command = command
    try:
        simulate(MISSION, VEHICLE, cfg, tabs, OracleEstimator())
    finally:
        fnpeg_module.FNPEG.command = orig
    t = np.concatenate(turns)
    assert len(t) >= 30 and t[:, 0].min() > 1e3  # real turns, at many calls
    rel = np.abs(t[:, 1] - t[:, 0]) / t[:, 0]
    assert np.median(rel) < 0.05 and rel.max() < 0.12, (np.median(rel), rel.max())


def test_a_moved_sigma0_cancels_a_prediction_skip(truth) -> None:
    """Prediction skipping (``lateral_skip``): far from its reversal point a case waits
    some calls before its next crossrange prediction, unless the longitudinal solve has
    moved sigma0 by more than ``lateral_skip_sigma`` since (a new density estimate: here
    the onboard density scaled by 1.3 at the third call). With the trigger off the case
    keeps waiting whatever the density does."""
    from rhoguide.estimators.base import EstimatorContext

    rec = simulate(MISSION, VEHICLE, GuidanceConfig(), [truth], OracleEstimator(),
                   record=True)
    k = int(rec.guidance_start[0]) + 20
    nav = [rec.nav[:1, k + j].copy() for j in range(3)]
    est = OracleEstimator()
    est.reset(1, EstimatorContext(VEHICLE, [truth]))
    density = est.density()
    denser = replace(density, log_density=density.log_density + np.log(1.3))
    calls = np.ones(1, dtype=bool)
    outcome = {}
    for trigger in (1.0 * DEG, 0.0):
        g = FNPEG(MISSION, VEHICLE, replace(PREDICTIVE, lateral_skip_sigma=trigger))
        g.reset(1)
        g.command(nav[0], density, calls)
        g.command(nav[1], density, calls)
        assert g._skip[0] > 0  # far from the reversal: the next prediction may wait
        before, sig = g.cross_reverse.copy(), g.sigma0.copy()
        g.command(nav[2], denser, calls)
        assert abs(g.sigma0[0] - sig[0]) > 1.0 * DEG  # the new density moved the solve
        outcome[trigger] = g.cross_reverse[0] != before[0]
    assert outcome == {1.0 * DEG: True, 0.0: False}


@pytest.mark.parametrize(("field", "value", "words"), [
    ("lateral", "sideways", ["guidance.lateral", "'deadband'", "'predictive'"]),
    ("max_reversals", -1, ["guidance.max_reversals"]),
    ("max_reversals", 2.5, ["guidance.max_reversals", "integer"]),
    ("lateral_margin", -5.0, ["guidance.lateral_margin"]),
    ("lateral_bias", 2.0, ["guidance.lateral_bias"]),
    ("lateral_bias_last", -0.1, ["guidance.lateral_bias_last"]),
    ("predictive_sigma_final", 200 * DEG, ["guidance.predictive_sigma_final"]),
    ("lateral_iterations", 50, ["guidance.lateral_iterations"]),
    ("lateral_skip", -1, ["guidance.lateral_skip"]),
    ("predictive_reversal_cutoff", -1.0, ["guidance.predictive_reversal_cutoff"]),
    ("predictive_freeze_fraction", 0.9, ["guidance.predictive_freeze_fraction"]),
    ("lateral_energy_step", 0.0, ["guidance.lateral_energy_step"]),
    ("lateral_step_drag", -1.0, ["guidance.lateral_step_drag", "m/s^2"]),
    ("lateral_skip_sigma", -1.0 * DEG, ["guidance.lateral_skip_sigma", "deg"]),
    ("lateral_turn", "both", ["guidance.lateral_turn", "'linear'", "'exact'"]),
    ("lateral_last_min", -1.0, ["guidance.lateral_last_min", "m"]),
])
def test_bad_lateral_settings_raise_config_error(field: str, value, words) -> None:
    with pytest.raises(ConfigError) as info:
        GuidanceConfig(**{field: value})
    for w in words:
        assert w in str(info.value)


def test_cli_lateral_option_is_validated_and_recorded(tmp_path) -> None:
    """--lateral: a bad value is a one-line error naming the option and the allowed values;
    a campaign records the lateral mode in config.json (so --resume and determinism hold)."""
    import json

    from typer.testing import CliRunner

    from rhoguide.cli import app

    runner = CliRunner()
    bad = runner.invoke(app, ["campaign", "--estimator", "oracle", "--cases", "1",
                              "--lateral", "sideways", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2
    assert "--lateral" in bad.output and "predictive" in bad.output
    out = tmp_path / "c"
    ok = runner.invoke(app, ["campaign", "--estimator", "oracle", "--cases", "2",
                             "--chunk-size", "2", "--backend", "serial", "--lateral",
                             "predictive", "--no-progress", "--json", "--out", str(out)])
    assert ok.exit_code == 0, ok.output
    stored = json.loads((out / "config.json").read_text())
    assert stored["guidance"]["lateral"] == "predictive"
    again = runner.invoke(app, ["campaign", "--estimator", "oracle", "--cases", "2",
                                "--chunk-size", "2", "--backend", "serial", "--resume",
                                "--no-progress", "--json", "--out", str(out)])
    assert again.exit_code == 2 and "lateral" in again.output


def test_bank_margin_bounds_the_flown_bank_and_keeps_lateral_authority() -> None:
    """Paper-dispersion case 347 of seed 7 with the shipped LSTM: its density estimate
    drives the corrector to 180 deg after the first reversal, where no reversal can act on
    the crossrange. Measured: 1.01 km crossrange (one reversal) without the margin, 0.57 km
    with the default 15 deg. The thresholds sit halfway between (flights are
    deterministic; they guard the mechanism, not the digits), and with the margin the flown
    bank stays inside [15, 165] deg from guidance start on."""
    import rhoguide

    free = rhoguide.fly(estimator="lstm", seed=7, case=347, lateral="predictive",
                        guidance=GuidanceConfig(lateral="predictive",
                                                predictive_bank_margin=0.0))
    bounded = rhoguide.fly(estimator="lstm", seed=7, case=347, lateral="predictive")
    assert abs(free.summary()["crossrange_km"]) > 0.8
    assert abs(bounded.summary()["crossrange_km"]) < 0.8
    m = GuidanceConfig().predictive_bank_margin
    bank = np.abs(bounded.trajectory["bank_rad"].values)
    guided = bank[np.flatnonzero(np.abs(bank - np.pi / 2) > 1e-9)[0]:]
    assert guided.min() >= m - 1e-9 and guided.max() <= np.pi - m + 1e-9
    assert np.abs(free.trajectory["bank_rad"].values).max() > np.pi - m  # it did saturate


def test_bad_bank_margin_is_refused_with_the_field_and_range() -> None:
    with pytest.raises(ConfigError, match=r"predictive_bank_margin.*\[0.0, 45.0\] deg"):
        GuidanceConfig(lateral="predictive", predictive_bank_margin=np.radians(50.0))
    with pytest.raises(ConfigError, match="predictive_sigma_final"):
        GuidanceConfig(lateral="predictive", predictive_sigma_final=np.radians(175.0))
    # the deadband mode does not use the margin, so its own sigma_f is not constrained by it
    GuidanceConfig(lateral="deadband", predictive_sigma_final=np.radians(175.0))


@pytest.mark.parametrize(("field", "flown"), [("predictive_bank_margin", 0.0),
                                             ("lateral_turn", "exact"),
                                             ("lateral_skip_sigma", 0.0)])
def test_campaign_stored_before_a_field_resumes_only_as_it_flew(tmp_path, field: str,
                                                                flown) -> None:
    """A predictive campaign stored before ``field`` existed flew ``flown`` (the bank
    margin 0 deg, X_hold by its own prediction, no skip trigger): resuming it reads the
    missing field as that (``ADDED_FIELDS_FLOWN``), so the new default is refused with the
    field named and the old value resumes."""
    import json
    import shutil

    import rhoguide

    assert fnpeg_module.ADDED_FIELDS_FLOWN[field] == flown
    old = GuidanceConfig(lateral="predictive", **{field: flown})
    out = tmp_path / "c"
    rhoguide.campaign(estimator="oracle", cases=2, out=out, lateral="predictive",
                      guidance=old)
    cfg = json.loads((out / "config.json").read_text())
    del cfg["guidance"][field]
    (out / "config.json").write_text(json.dumps(cfg))
    # shards carry the hash of the config they were written under: drop them (and the
    # merged result), so the stored config alone decides
    shutil.rmtree(out / "shards")
    (out / "cases.nc").unlink()
    with pytest.raises(ConfigError, match=field):
        rhoguide.campaign(estimator="oracle", cases=2, out=out, lateral="predictive",
                          resume=True)
    again = rhoguide.campaign(estimator="oracle", cases=2, out=out, lateral="predictive",
                              guidance=old, resume=True)
    assert again.summary()["cases"] == 2


def test_deadband_campaign_resumes_across_a_predictive_default(tmp_path) -> None:
    """The predictive channel's settings do not act on a deadband flight, so a deadband
    campaign stored under other predictive values (or before such a field existed) resumes
    under today's defaults, its stored config kept; a predictive campaign with another
    value of the same field is still refused, and so is a change of ``lateral`` itself."""
    import json

    import rhoguide

    assert "lateral" not in fnpeg_module.PREDICTIVE_ONLY_FIELDS
    assert "max_reversals" not in fnpeg_module.PREDICTIVE_ONLY_FIELDS
    out = tmp_path / "db"
    old = GuidanceConfig(lateral_skip=0, lateral_turn="exact",
                         lateral_energy_step=0.02, lateral_step_drag=4.0)
    first = rhoguide.campaign(estimator="oracle", cases=4, chunk_size=2, out=out,
                              guidance=old)
    cfg = json.loads((out / "config.json").read_text())
    del cfg["guidance"]["lateral_skip_sigma"]  # stored before the field existed
    (out / "config.json").write_text(json.dumps(cfg))
    (out / "shards" / "chunk-00001.npz").unlink()  # one chunk left to fly
    (out / "cases.nc").unlink()
    from rhoguide.campaign import storage

    # the shards carry the hash of the stored config: re-sign the one kept under the edit
    kept = storage.read_shard(out / "shards" / "chunk-00000.npz").load()
    (out / "shards" / "chunk-00000.npz").unlink()
    storage.write_shard(out, 0, kept, config_sha256=storage.config_hash(cfg))
    again = rhoguide.campaign(estimator="oracle", cases=4, chunk_size=2, out=out, resume=True)
    np.testing.assert_array_equal(again.cases["miss_m"].values, first.cases["miss_m"].values)
    assert json.loads((out / "config.json").read_text()) == cfg

    pout = tmp_path / "pred"
    rhoguide.campaign(estimator="oracle", cases=2, out=pout, lateral="predictive",
                      guidance=replace(PREDICTIVE, lateral_skip=0))
    with pytest.raises(ConfigError, match="lateral_skip"):
        rhoguide.campaign(estimator="oracle", cases=2, out=pout, lateral="predictive",
                          resume=True)
    with pytest.raises(ConfigError, match="lateral"):
        rhoguide.campaign(estimator="oracle", cases=2, out=pout, resume=True)


def test_last_reversal_is_made_only_where_it_pays(truth) -> None:
    """``lateral_last_min``: the last allowed reversal (here the third) is flown only where it
    takes more than that much off the predicted final crossrange. On the nominal entry the
    oracle's third reversal is worth far more than the default 25 m (it flies all three);
    asking 50 km of it leaves the limit unreached and more crossrange."""
    res, _ = _fly(truth, PREDICTIVE)
    assert res.reversals[0] == PREDICTIVE.active_max_reversals
    strict, _ = _fly(truth, replace(PREDICTIVE, lateral_last_min=50e3))
    assert strict.status[0] == Status.LANDED
    assert strict.reversals[0] == PREDICTIVE.active_max_reversals - 1
    assert abs(strict.crossrange[0]) > abs(res.crossrange[0])
