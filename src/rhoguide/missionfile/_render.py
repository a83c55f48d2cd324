"""Writing mission files: the commented defaults (``rhoguide config``) and the resolved form
saved beside results. The module that reads them is ``rhoguide.missionfile``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from rhoguide.missionfile._keys import (
    _ATMOSPHERE,
    _DISPERSIONS,
    _MISSION,
    _UNITS,
    _VEHICLE,
    _guidance_keys,
    _key,
)

if TYPE_CHECKING:
    from rhoguide.missionfile import MissionConfig

def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(round(v, 12))
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{k} = {_fmt(x)}" for k, x in v.items()) + " }"
    return str(v)


def _render(cfg: MissionConfig, comments: bool) -> str:
    lines = ["# rhoguide mission file: user units, the unit in each key's name."
             if comments else f"# rhoguide mission file (resolved){_source_note(cfg)}"]
    if comments:
        lines += ["# Any key left out keeps its default; an unknown key is an error.",
                  "# `rhoguide fly|campaign|trim|curriculum|reproduce --config FILE` read it;",
                  "# options given on the command line override the file."]

    def emit(key: str, value: Any, note: str, unit: str) -> None:
        u = _UNITS[unit][1]
        if comments:
            lines.extend(f"# {part}" for part in (note + (f" [{u}]" if u else "")).split("\n"))
        lines.append(f"{key} = {_fmt(value)}")

    lines += ["", "[mission]"]
    for stem, (name, unit, note) in _MISSION.items():
        raw = getattr(cfg.mission, name)
        if name == "entry_flight_path_angle" and cfg.gamma0_auto:
            value: Any = "auto"
        elif name == "entry_heading" and raw is None:
            value = "auto"
        else:
            value = float(raw) / _UNITS[unit][0]
        emit(_key(stem, unit), value, note, unit)
    lines += ["", "[vehicle]"]
    for stem, (name, unit, note) in _VEHICLE.items():
        emit(_key(stem, unit), float(getattr(cfg.vehicle, name)) / _UNITS[unit][0], note, unit)
    lines += ["", "[guidance]"]
    if comments:
        lines.append("# FNPEG settings (GuidanceConfig; docs/guidance.md, docs/design.md)")
    for key, (name, unit) in _guidance_keys().items():
        raw = getattr(cfg.guidance, name)
        if raw is None:
            value = "auto"
        elif isinstance(raw, (bool, str, int)):
            value = raw
        else:
            value = float(raw) / _UNITS[unit][0]
        u = _UNITS[unit][1]
        lines.append(f"{key} = {_fmt(value)}" + (f"  # [{u}]" if comments and u else "")
                     + ("  # \"auto\": the mode's default" if comments and raw is None else ""))
    lines += ["", "[atmosphere]"]
    emit("flight", cfg.atmosphere, _ATMOSPHERE["flight"], "")
    emit("dispersions", cfg.dispersions, _ATMOSPHERE["dispersions"], "")
    lines += ["", "[dispersions]"]
    if comments:
        lines += ["# Entry-state and vehicle dispersions of `campaign`: an offset added to the",
                  "# nominal value above, in the key's unit, drawn per case from (seed, case).",
                  "# { distribution = \"normal\", sd = SD, truncate_sd = 3.0 } or",
                  "# { distribution = \"uniform\", low = LO, high = HI }. The dispersed",
                  "# ballistic coefficient and L/D are truth: guidance keeps the nominal ones.",
                  "# Examples (uncomment to use):"]
    examples = {"flight_path_angle_deg": {"distribution": "normal", "sd": 0.05},
                "speed_mps": {"distribution": "normal", "sd": 5.0},
                "heading_deg": {"distribution": "normal", "sd": 0.05},
                "latitude_deg": {"distribution": "uniform", "low": -0.05, "high": 0.05},
                "longitude_deg": {"distribution": "uniform", "low": -0.05, "high": 0.05},
                "ballistic_coefficient_kg_m2": {"distribution": "normal", "sd": 3.0},
                "lift_to_drag": {"distribution": "normal", "sd": 0.005}}
    for key, (name, unit) in _DISPERSIONS.items():
        dist = getattr(cfg.entry_dispersions, name)
        if dist is not None:
            f = _UNITS[unit][0]
            d: dict[str, Any] = ({"distribution": "uniform", "low": dist.low / f,
                                  "high": dist.high / f} if dist.kind == "uniform" else
                                 {"distribution": "normal", "sd": dist.sd / f,
                                  "truncate_sd": dist.truncate_sd})
            lines.append(f"{key} = {_fmt(d)}")
        elif comments:
            lines.append(f"# {key} = {_fmt(examples[key])}")
    return "\n".join(lines) + "\n"


def _source_note(cfg: MissionConfig) -> str:
    return f" from {cfg.source}" if cfg.source is not None else ""


