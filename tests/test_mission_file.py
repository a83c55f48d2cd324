"""Mission files (rhoguide.missionfile) and the --config option: defaults, validation errors
with key/value/range/unit, the issue-13 acceptance (edit, trim, fly within 1 km), and the
example script."""

from __future__ import annotations

import json
import re
import runpy
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rhoguide.cli import app
from rhoguide.constants import DEG
from rhoguide.errors import ConfigError
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.missionfile import (
    MissionConfig,
    default_toml,
    load_config,
    parse_config,
    write_gamma0,
)
from rhoguide.vehicle import Vehicle

runner = CliRunner()
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def edit(text: str, **values: object) -> str:
    """Set ``key = value`` lines of a mission file (first match of each key, commented out
    or not); a string starting with ``{`` is written as it is (an inline table)."""
    for key, value in values.items():
        v = (value if isinstance(value, str) and value.startswith("{") else
             json.dumps(value) if isinstance(value, str) else str(value))
        text, n = re.subn(rf"^#? ?{key} = .*$", f"{key} = {v}", text, count=1, flags=re.M)
        assert n == 1, key
    return text


def test_config_prints_the_dataclass_defaults_and_round_trips() -> None:
    res = runner.invoke(app, ["config"])
    assert res.exit_code == 0 and res.stdout == default_toml()
    cfg = parse_config(res.stdout)
    assert (cfg.mission, cfg.vehicle, cfg.guidance) == (Mission(), Vehicle(), GuidanceConfig())
    assert (cfg.atmosphere, cfg.dispersions, cfg.entry_dispersions.active) == (
        "mars", "paper", False)
    assert "entry_speed_mps = 4000.0" in res.stdout  # Mission().entry_speed, in its key's unit
    assert "entry_altitude_km = 130.0" in res.stdout
    # the resolved form (saved beside results) reads back to the same objects
    assert parse_config(cfg.to_toml()) == cfg


def test_values_in_user_units_become_si_objects() -> None:
    text = edit(default_toml(), entry_speed_mps=4100.0, entry_altitude_km=125.0,
                target_latitude_deg=47.4, entry_heading_deg=71.5,
                ballistic_coefficient_kg_m2=165.0, reversal_cutoff_km=5.0, lateral="predictive",
                speed_mps='{ distribution = "uniform", low = -4.0, high = 6.0 }',
                flight_path_angle_deg='{ distribution = "normal", sd = 0.1, '
                                      'truncate_sd = 2.0 }')
    cfg = parse_config(text)
    m = cfg.mission
    assert (m.entry_speed, m.entry_altitude) == (4100.0, 125e3)
    # rel 1e-15 on the angles: the file layer converts with one multiplication by DEG (a few
    # ulp at most), the same product as the reference
    assert m.target_latitude == pytest.approx(47.4 * DEG, rel=1e-15)
    assert m.entry_heading == pytest.approx(71.5 * DEG, rel=1e-15)
    assert cfg.vehicle.ballistic_coefficient == 165.0
    assert (cfg.guidance.reversal_cutoff, cfg.guidance.lateral) == (5e3, "predictive")
    e = cfg.entry_dispersions
    assert (e.speed.kind, e.speed.low, e.speed.high) == ("uniform", -4.0, 6.0)
    assert e.flight_path_angle.sd == pytest.approx(0.1 * DEG, rel=1e-15)  # as above
    assert e.flight_path_angle.bounds[1] == pytest.approx(0.2 * DEG, rel=1e-15)  # sd * 2.0


@pytest.mark.parametrize(("change", "expected"), [
    ({"entry_speed_mps": 100.0},
     "[mission] entry_speed_mps = 100.0 is outside the allowed range [500, 12000] m/s"),
    ({"entry_altitude_km": 10.0},
     "[mission] entry_altitude_km = 10.0 is outside the allowed range [20, 400] km"),
    ({"entry_flight_path_angle_deg": 5.0},
     "[mission] entry_flight_path_angle_deg = 5.0 is outside the allowed range [-60, 0] deg"),
    ({"ballistic_coefficient_kg_m2": 0.5},
     "[vehicle] ballistic_coefficient_kg_m2 = 0.5 is outside the allowed range [1, 100000] "
     "kg/m^2"),
    ({"reversal_cutoff_km": -1.0},
     "[guidance] reversal_cutoff_km = -1.0 is outside the allowed range [0, 1000] km"),
    ({"sigma_final_deg": 200.0},
     "[guidance] sigma_final_deg = 200.0 is outside the allowed range [0, 180] deg"),
    ({"entry_speed_mps": "fast"},
     "[mission] entry_speed_mps = 'fast' must be a finite number in m/s"),
    ({"rotation": 1}, "[guidance] rotation = 1 must be a boolean"),
    ({"dispersions": "uniform:dust=9"}, "[atmosphere] dispersions dust low = 9.0"),
    ({"flight": "venus"}, "[atmosphere] flight = 'venus': allowed exponential, mars"),
])
def test_bad_values_name_the_key_value_range_and_unit(change: dict, expected: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_config(edit(default_toml(), **change), source="m.toml")
    assert str(exc.value).startswith("m.toml: ") and expected in str(exc.value), exc.value


def test_unknown_keys_and_sections_name_the_allowed_ones() -> None:
    with pytest.raises(ConfigError, match=r"\[mission\] unknown key 'entry_sped_mps'; allowed "
                                          r"keys: entry_altitude_km, .*entry_speed_mps"):
        parse_config(default_toml().replace("entry_speed_mps", "entry_sped_mps"))
    with pytest.raises(ConfigError, match=r"unknown section \[missions\]; allowed sections: "
                                          r"\[mission\], \[vehicle\]"):
        parse_config("[missions]\nentry_speed_mps = 4000.0\n")
    with pytest.raises(ConfigError, match=r"\[dispersions\] unknown key 'speed'; allowed keys: "
                                          r"flight_path_angle_deg, speed_mps"):
        parse_config('[dispersions]\nspeed = { distribution = "normal", sd = 1.0 }\n')
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_config("[mission\n")


@pytest.mark.parametrize(("line", "expected"), [
    ('speed_mps = { distribution = "gauss", sd = 1.0 }',
     "speed_mps.distribution = 'gauss': allowed normal, uniform"),
    ('speed_mps = { distribution = "normal" }', "a normal distribution needs sd [m/s]"),
    ('speed_mps = { distribution = "normal", sd = -1.0 }',
     "speed_mps.sd = -1.0 is outside the allowed range (0, inf) m/s"),
    ('speed_mps = { distribution = "normal", sd = 1.0, low = 0.0 }',
     "unknown key 'low' for a normal distribution; allowed keys: distribution, sd, "
     "truncate_sd"),
    ('heading_deg = { distribution = "uniform", low = 1.0, high = -1.0 }',
     "low = 1.0 is above high = -1.0 deg"),
    ('lift_to_drag = { distribution = "uniform", low = -0.2, high = 0.0 }',
     "lift_to_drag: the offset -0.2 at the end of its range leaves the allowed range"),
    ('flight_path_angle_deg = { distribution = "normal", sd = 6.0 }',
     "the offset 18 deg at the end of its range leaves the allowed range: m.toml: [mission] "
     "entry_flight_path_angle_deg = 'the dispersed value' is outside the allowed range "
     "[-60, 0] deg"),
    ('speed_mps = 5.0', "speed_mps = 5.0 must be a table"),
])
def test_bad_dispersions_are_refused_before_any_case(line: str, expected: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_config(f"[dispersions]\n{line}\n", source="m.toml")
    assert expected in str(exc.value), exc.value


def test_cli_reports_a_bad_file_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "m.toml"
    bad.write_text(edit(default_toml(), target_speed_mps=20.0))
    for argv in (["fly", "--config", str(bad)], ["trim", "--config", str(bad)],
                 ["campaign", "--estimator", "oracle", "--cases", "1", "--config", str(bad)],
                 ["fly", "--config", str(tmp_path / "missing.toml")]):
        res = runner.invoke(app, argv)
        assert res.exit_code == 2, (argv, res.output)
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.output
    res = runner.invoke(app, ["fly", "--config", str(bad)])
    assert "target_speed_mps = 20.0 is outside the allowed range [50, 4000] m/s" in res.stderr


def test_studies_refuse_a_mission_they_cannot_fly(tmp_path: Path) -> None:
    """curriculum and reproduce run the paper's presets (no mission input yet): a file that
    changes the mission is refused naming what changed; one that changes only the lateral
    channel is accepted (checked up to that point: nothing is trained here)."""
    f = tmp_path / "m.toml"
    f.write_text(edit(default_toml(), entry_speed_mps=4100.0))
    for cmd in ("curriculum", "reproduce"):
        res = runner.invoke(app, [cmd, "--config", str(f), "--out", str(tmp_path / cmd)])
        assert res.exit_code == 2 and "[mission] entry_speed_mps" in res.stderr, res.output
        assert "only [guidance] lateral may differ" in res.stderr


def test_write_gamma0_changes_only_that_line(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    original = edit(default_toml(), entry_speed_mps=4100.0)
    f.write_text(original)
    write_gamma0(f, -15.5 * DEG)  # read back below to rel 1e-15: /DEG, round(6), *DEG
    new = f.read_text()
    changed = [(a, b) for a, b in zip(original.splitlines(), new.splitlines(), strict=True)
               if a != b]
    assert changed == [("entry_flight_path_angle_deg = -15.65",
                        "entry_flight_path_angle_deg = -15.5")]
    assert load_config(f).mission.entry_flight_path_angle == pytest.approx(-15.5 * DEG,
                                                                           rel=1e-15)
    g = tmp_path / "short.toml"  # a file without the key gets it under [mission]
    g.write_text("[vehicle]\nlift_to_drag = 0.2\n")
    write_gamma0(g, -15.0 * DEG)
    assert load_config(g).mission.entry_flight_path_angle == pytest.approx(-15.0 * DEG,
                                                                           rel=1e-15)


def test_auto_entry_angle_and_heading(tmp_path: Path) -> None:
    cfg = parse_config(edit(default_toml(), entry_flight_path_angle_deg="auto"))
    assert cfg.gamma0_auto and cfg.mission.entry_heading is None
    assert 'entry_flight_path_angle_deg = "auto"' in cfg.to_toml()


def test_acceptance_edit_trim_fly_lands_within_1_km_of_the_new_target(tmp_path: Path) -> None:
    """Issue 13: `rhoguide config > m.toml`, edit the entry speed, the target and the
    ballistic coefficient, `rhoguide trim --config m.toml`, then `rhoguide fly --config m.toml
    --estimator oracle --json` lands within 1 km of the new target (measured 0.131 km)."""
    res = runner.invoke(app, ["config"])
    f = tmp_path / "m.toml"
    f.write_text(edit(res.stdout, entry_speed_mps=4100.0, target_latitude_deg=47.4,
                      target_longitude_deg=101.3, ballistic_coefficient_kg_m2=165.0))
    res = runner.invoke(app, ["trim", "--config", str(f), "--json"])
    assert res.exit_code == 0, res.output
    trimmed = json.loads(res.stdout.strip().splitlines()[-1])
    assert trimmed["written_to"] == str(f)
    assert load_config(f).mission.entry_flight_path_angle == pytest.approx(
        trimmed["gamma0_deg"] * DEG, abs=1e-6 * DEG)  # written with 6 decimals
    res = runner.invoke(app, ["fly", "--config", str(f), "--estimator", "oracle", "--json",
                              "--out", str(tmp_path / "flight")])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["status"] == "landed" and out["miss_km"] < 1.0
    assert out["gamma0_deg"] == pytest.approx(trimmed["gamma0_deg"], abs=1e-6)
    # what was flown is saved beside the flight, and it is the edited mission
    saved = load_config(tmp_path / "flight" / "config.toml")
    assert saved.mission == load_config(f).mission and saved.vehicle.ballistic_coefficient == 165


def test_cli_options_override_the_file(tmp_path: Path) -> None:
    import rhoguide

    f = tmp_path / "m.toml"
    f.write_text(edit(default_toml(), lateral="predictive", flight="exponential"))
    flight = rhoguide.fly(estimator="oracle", config=f, atmosphere="mars", lateral="deadband")
    assert flight.guidance.lateral == "deadband" and flight.described["atmosphere"] == "mars"
    flight = rhoguide.fly(estimator="oracle", config=load_config(f))
    assert flight.guidance.lateral == "predictive"
    assert flight.described["atmosphere"] == "exponential"
    with pytest.raises(ConfigError, match="give a mission file path or a MissionConfig"):
        rhoguide.fly(config=42)
    assert isinstance(load_config(f), MissionConfig)


def test_mission_file_example(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                              capsys: pytest.CaptureFixture[str]) -> None:
    """examples/mission_file.py: the acceptance steps through the Python API."""
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / "mission_file.py"), str(tmp_path)])
    runpy.run_path(str(EXAMPLES / "mission_file.py"), run_name="__main__")
    out = capsys.readouterr().out
    miss = float(re.search(r"landed: miss ([0-9.]+) km", out).group(1))
    assert miss < 1.0, out


def test_trim_bracket_option(tmp_path: Path) -> None:
    """--bracket: validated; a bracket that misses the trim says so (two trial flights) and
    leaves the file alone."""
    f = tmp_path / "m.toml"
    f.write_text(default_toml())
    for bad, expected in (("x", "give LO..HI in deg"), ("-13..-18", "LO must be below HI"),
                          ("-70..-13", "--bracket low = -70.0 deg is outside")):
        res = runner.invoke(app, ["trim", "--bracket", bad])
        assert res.exit_code == 2 and expected in res.stderr, res.output
    res = runner.invoke(app, ["trim", "--config", str(f), "--bracket", "-14..-13"])
    assert res.exit_code == 2 and "widen the bracket" in res.stderr, res.output
    assert f.read_text() == default_toml()


def test_file_key_maps_stored_fields_to_keys() -> None:
    from rhoguide.missionfile import file_key

    assert file_key("mission.entry_speed") == "[mission] entry_speed_mps"
    assert file_key("vehicle.ballistic_coefficient") == "[vehicle] ballistic_coefficient_kg_m2"
    assert file_key("guidance.reversal_cutoff") == "[guidance] reversal_cutoff_km"
    assert file_key("entry_dispersions.speed.sd") == "[dispersions] speed_mps"
    assert file_key("dispersions") == "[atmosphere] dispersions"
    assert file_key("seed") is None and file_key("mission.nothing") is None
