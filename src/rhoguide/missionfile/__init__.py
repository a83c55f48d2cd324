"""Mission files: the mission, vehicle, guidance, truth atmosphere and dispersions in one TOML
file (read with the standard library's ``tomllib``), in user units with the unit in the key.

Sections and keys (``rhoguide config`` prints the defaults, the paper's mission, as a commented
file): ``[mission]`` (entry state and target), ``[vehicle]``, ``[guidance]`` (every
``GuidanceConfig`` field: angles ``_deg``, distances ``_km``/``_m``), ``[atmosphere]``
(``flight``: what ``fly`` flies, ``dispersions``: what ``campaign`` draws and ``trim`` trims
on) and ``[dispersions]`` (entry-state and vehicle offsets: ``campaign.entry``). An unknown
section or key is an error naming the allowed ones; a bad value is an error naming the file,
the key, the value, the allowed range and its unit.

Every default comes from the dataclasses (``Mission``, ``Vehicle``, ``GuidanceConfig``): this
module holds the names and units of the keys, never a second copy of the numbers.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rhoguide.campaign.entry import ENTRY_FIELDS, Distribution, EntryDispersions
from rhoguide.constants import DEG
from rhoguide.errors import ConfigError
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.missionfile._keys import (
    _ATMOSPHERE,
    _DISPERSIONS,
    _MISSION,
    _SECTIONS,
    _UNITS,
    _VEHICLE,
    _guidance_keys,
    _key,
)
from rhoguide.missionfile._render import _render
from rhoguide.vehicle import Vehicle

__all__ = ["MissionConfig", "default_toml", "load_config", "parse_config", "resolve_config",
           "write_gamma0"]


@dataclass(frozen=True)
class MissionConfig:
    """What a mission file holds, resolved to objects (SI inside).

    Attributes:
        mission, vehicle, guidance: the nominal mission, vehicle and guidance settings.
        atmosphere: the truth atmosphere of a single flight (``fly --atmosphere``).
        dispersions: the truth atmosphere dispersions of a campaign (``--dispersions``).
        entry_dispersions: entry-state and vehicle dispersions (``campaign.entry``).
        gamma0_auto: the file asks for the entry flight-path angle to be trimmed at run time.
        source: the file it was read from, if any.
    """

    mission: Mission = field(default_factory=Mission)
    vehicle: Vehicle = field(default_factory=Vehicle)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    atmosphere: str = "mars"
    dispersions: str = "paper"
    entry_dispersions: EntryDispersions = field(default_factory=EntryDispersions)
    gamma0_auto: bool = False
    source: Path | None = None

    def to_toml(self) -> str:
        """The resolved configuration as a mission file (what is saved beside results)."""
        return _render(self, comments=False)

    def write(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_toml` to ``path`` atomically (umask-following mode)."""
        from rhoguide._io import write_text_atomic

        return write_text_atomic(path, self.to_toml())


def default_toml() -> str:
    """The paper's mission as a commented mission file (``rhoguide config``)."""
    return _render(MissionConfig(), comments=True)


def load_config(path: str | os.PathLike[str]) -> MissionConfig:
    """Read and validate a mission file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"--config {p}: cannot read it ({exc.strerror or exc})") from None
    return parse_config(text, source=p)


def resolve_config(config: MissionConfig | str | os.PathLike[str] | None) -> MissionConfig:
    """A MissionConfig from a MissionConfig (unchanged), a path, or None (the defaults)."""
    if config is None:
        return MissionConfig()
    if isinstance(config, MissionConfig):
        return config
    if isinstance(config, (str, os.PathLike)):
        return load_config(config)
    raise ConfigError(f"config = {config!r}: give a mission file path or a MissionConfig")


def parse_config(text: str, source: str | os.PathLike[str] | None = None) -> MissionConfig:
    """Parse and validate the text of a mission file (``source`` names it in errors)."""
    where = str(source) if source is not None else "mission file"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ConfigError(f"{where}: unknown section [{unknown[0]}]; allowed sections: "
                          + ", ".join(f"[{s}]" for s in _SECTIONS))
    for s in _SECTIONS:
        if not isinstance(data.get(s, {}), dict):
            raise ConfigError(f"{where}: {s} must be a section [{s}], got a value")
    mission_keys = {_key(s, u): (n, u) for s, (n, u, _) in _MISSION.items()}
    vehicle_keys = {_key(s, u): (n, u) for s, (n, u, _) in _VEHICLE.items()}
    m_kw, auto = _section(where, "mission", data.get("mission", {}), mission_keys)
    gamma0_auto = "entry_flight_path_angle" in auto
    if "entry_heading" in auto:
        m_kw["entry_heading"] = None
    v_kw, _ = _section(where, "vehicle", data.get("vehicle", {}), vehicle_keys)
    g_kw, g_auto = _section(where, "guidance", data.get("guidance", {}), _guidance_keys())
    for name in g_auto:
        g_kw[name] = None
    keys_of = {"mission": mission_keys, "vehicle": vehicle_keys, "guidance": _guidance_keys()}
    built = {}
    for sec, cls, kw in (("mission", Mission, m_kw), ("vehicle", Vehicle, v_kw),
                         ("guidance", GuidanceConfig, g_kw)):
        try:
            built[sec] = cls(**kw)
        except ConfigError as exc:
            raise _in_user_units(where, sec, keys_of[sec], data.get(sec, {}), exc) from None
    atm = data.get("atmosphere", {})
    _no_unknown(where, "atmosphere", atm, list(_ATMOSPHERE))
    flight = _string(where, "atmosphere", "flight", atm.get("flight", "mars"))
    disp = _string(where, "atmosphere", "dispersions", atm.get("dispersions", "paper"))
    _check_atmospheres(where, flight, disp)
    entry = _entry_dispersions(where, data.get("dispersions", {}))
    _check_ends(where, entry, built["mission"], built["vehicle"], keys_of)
    return MissionConfig(built["mission"], built["vehicle"], built["guidance"], flight, disp,
                         entry, gamma0_auto, Path(source) if source is not None else None)


def _check_ends(where: str, entry: EntryDispersions, mission: Mission, vehicle: Vehicle,
                keys_of: Mapping[str, Mapping[str, tuple[str, str]]]) -> None:
    """Refuse a dispersion whose extreme offset takes the mission or vehicle out of range."""
    for key, (name, unit) in _DISPERSIONS.items():
        dist = getattr(entry, name)
        if dist is None:
            continue
        for end in dist.bounds:
            offsets = dict.fromkeys(ENTRY_FIELDS, 0.0)
            offsets[name] = end
            sec = "vehicle" if name in ("ballistic_coefficient", "lift_to_drag") else "mission"
            try:
                entry.case_vehicle(vehicle, offsets) if sec == "vehicle" else \
                    entry.case_mission(mission, offsets)
            except ConfigError as exc:
                factor, label = _UNITS[unit]
                why = _in_user_units(where, sec, keys_of[sec], {}, exc)
                raise ConfigError(f"{where}: [dispersions] {key}: the offset {end / factor:g}"
                                  f"{' ' + label if label else ''} at the end of its range "
                                  f"leaves the allowed range: {why}") from None


def _no_unknown(where: str, section: str, values: Mapping[str, Any], allowed: list[str]
                ) -> None:
    unknown = sorted(set(values) - set(allowed))
    if unknown:
        raise ConfigError(f"{where}: [{section}] unknown key {unknown[0]!r}; allowed keys: "
                          + ", ".join(allowed))


def _string(where: str, section: str, key: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"{where}: [{section}] {key} = {value!r} must be a non-empty string")
    return value.strip()


def _section(where: str, section: str, values: Mapping[str, Any],
             keys: Mapping[str, tuple[str, str]]) -> tuple[dict[str, Any], set[str]]:
    """SI keyword arguments of one section and the fields given as "auto"."""
    _no_unknown(where, section, values, list(keys))
    defaults = {"mission": Mission(), "vehicle": Vehicle(), "guidance": GuidanceConfig()}
    kw: dict[str, Any] = {}
    auto: set[str] = set()
    for key, value in values.items():
        name, unit = keys[key]
        default = getattr(defaults[section], name)
        autoable = name in ("entry_flight_path_angle", "entry_heading", "max_reversals")
        if autoable and value == "auto":
            auto.add(name)
            continue
        if isinstance(default, bool) or isinstance(default, str):
            if type(value) is not type(default):
                raise ConfigError(f"{where}: [{section}] {key} = {value!r} must be a "
                                  f"{'boolean' if isinstance(default, bool) else 'string'}")
            kw[name] = value
        elif isinstance(default, int) or name == "max_reversals":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{where}: [{section}] {key} = {value!r} must be an integer"
                                  + (" or \"auto\"" if autoable else ""))
            kw[name] = value
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ConfigError(f"{where}: [{section}] {key} = {value!r} must be a finite "
                                  f"number in {_UNITS[unit][1] or 'units of 1'}"
                                  + (" or \"auto\"" if autoable else ""))
            kw[name] = float(value) * _UNITS[unit][0]
    return kw, auto


_RANGE = re.compile(r"^\w+\.(\w+) = .*? is outside the allowed range \[([^,]+), ([^\]]+)\]"
                    r"(?: (\S+))?$")


def _in_user_units(where: str, section: str, keys: Mapping[str, tuple[str, str]],
                   values: Mapping[str, Any], exc: ConfigError) -> ConfigError:
    """The dataclass's range error restated with the file's key, value, range and unit."""
    m = _RANGE.match(str(exc))
    by_field = {name: (key, unit) for key, (name, unit) in keys.items()}
    if m is None or m.group(1) not in by_field:
        return ConfigError(f"{where}: [{section}] {exc}")
    key, unit = by_field[m.group(1)]
    factor, label = _UNITS[unit]
    si_unit = m.group(4) or ""
    # the dataclass checks angles in degrees already and everything else in SI
    scale = 1.0 if si_unit == "deg" else factor
    lo, hi = float(m.group(2)) / scale, float(m.group(3)) / scale
    shown = values.get(key, "the dispersed value")
    return ConfigError(f"{where}: [{section}] {key} = {shown!r} is outside the allowed range "
                       f"[{lo:g}, {hi:g}]" + (f" {label}" if label else ""))


def _check_atmospheres(where: str, flight: str, dispersions: str) -> None:
    from rhoguide.campaign.dispersions import parse_dispersions

    if flight not in ("exponential", "mars") and not (flight.startswith("gram:")
                                                        and len(flight) > 5):
        raise ConfigError(f"{where}: [atmosphere] flight = {flight!r}: allowed exponential, "
                          "mars, gram:PATH")
    try:
        parse_dispersions(dispersions)
    except ConfigError as exc:
        raise ConfigError(f"{where}: [atmosphere] {exc}") from None


def _entry_dispersions(where: str, values: Mapping[str, Any]) -> EntryDispersions:
    _no_unknown(where, "dispersions", values, list(_DISPERSIONS))
    out: dict[str, Distribution] = {}
    for key, spec in values.items():
        name, unit = _DISPERSIONS[key]
        factor, label = _UNITS[unit]
        label = label or "units of 1"
        if not isinstance(spec, dict):
            raise ConfigError(f"{where}: [dispersions] {key} = {spec!r} must be a table, e.g. "
                              "{ distribution = \"normal\", sd = 0.1 }")
        kind = spec.get("distribution")
        allowed = {"normal": ("sd", "truncate_sd"), "uniform": ("low", "high")}
        if kind not in allowed:
            raise ConfigError(f"{where}: [dispersions] {key}.distribution = {kind!r}: allowed "
                              "normal, uniform")
        extra = sorted(set(spec) - {"distribution", *allowed[kind]})
        if extra:
            raise ConfigError(f"{where}: [dispersions] {key}: unknown key {extra[0]!r} for a "
                              f"{kind} distribution; allowed keys: distribution, "
                              + ", ".join(allowed[kind]))
        params: dict[str, float] = {}
        for p in allowed[kind]:
            if p not in spec:
                if p == "truncate_sd":
                    continue
                raise ConfigError(f"{where}: [dispersions] {key}: a {kind} distribution needs "
                                  f"{p} [{label}]")
            v = spec[p]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{where}: [dispersions] {key}.{p} = {v!r} must be a finite "
                                  f"number [{label if p != 'truncate_sd' else 'sd'}]")
            params[p] = float(v) * (1.0 if p == "truncate_sd" else factor)
        if kind == "normal" and params["sd"] <= 0.0:
            raise ConfigError(f"{where}: [dispersions] {key}.sd = {spec['sd']!r} is outside "
                              f"the allowed range (0, inf) {label}")
        if kind == "normal" and not 0.5 <= params.get("truncate_sd", 3.0) <= 10.0:
            raise ConfigError(f"{where}: [dispersions] {key}.truncate_sd = "
                              f"{spec['truncate_sd']!r} is outside the allowed range [0.5, 10] "
                              "sd")
        if kind == "uniform" and params["low"] > params["high"]:
            raise ConfigError(f"{where}: [dispersions] {key}: low = {spec['low']!r} is above "
                              f"high = {spec['high']!r} {label}")
        out[name] = Distribution(kind, **params)
    return EntryDispersions(**out)


def write_gamma0(path: str | os.PathLike[str], gamma0: float) -> Path:
    """Set ``[mission] entry_flight_path_angle_deg`` of the mission file at ``path`` to
    ``gamma0`` [rad] (what ``rhoguide trim --config`` does); every other line is kept as it
    is. The new file is validated before it replaces the old one (atomically)."""
    from rhoguide._io import write_text_atomic

    p = Path(path)
    lines = p.read_text().splitlines()
    new = f"entry_flight_path_angle_deg = {round(gamma0 / DEG, 6)!r}"
    section, header, done = None, None, False
    for i, line in enumerate(lines):
        m = re.match(r"\s*\[([^\]]+)\]", line)
        if m:
            section = m.group(1).strip()
            header = i if section == "mission" else header
        elif section == "mission" and re.match(r"\s*entry_flight_path_angle_deg\s*=", line):
            lines[i] = new
            done = True
    if not done:
        if header is None:
            lines += ["", "[mission]", new]
        else:
            lines.insert(header + 1, new)
    text = "\n".join(lines) + "\n"
    parse_config(text, source=p)
    return write_text_atomic(p, text)


def file_key(dotted: str) -> str | None:
    """The mission-file key of a stored config field (``"mission.entry_speed"`` ->
    ``"[mission] entry_speed_mps"``), or None if no key sets it."""
    section, _, name = dotted.partition(".")
    tables = {"mission": {n: _key(s, u) for s, (n, u, _) in _MISSION.items()},
              "vehicle": {n: _key(s, u) for s, (n, u, _) in _VEHICLE.items()},
              "guidance": {n: k for k, (n, _) in _guidance_keys().items()},
              "entry_dispersions": {n: k for k, (n, _) in _DISPERSIONS.items()}}
    if section == "dispersions" and not name:
        return "[atmosphere] dispersions"
    key = tables.get(section, {}).get(name.split(".")[0])
    if key is None:
        return None
    return f"[{'dispersions' if section == 'entry_dispersions' else section}] {key}"
