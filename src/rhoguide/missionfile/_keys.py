"""The keys of a mission file: their names, units and the fields they set (no values:
those come from the dataclasses)."""

from __future__ import annotations

import dataclasses

from rhoguide.campaign.entry import ENTRY_FIELDS
from rhoguide.constants import DEG, KM
from rhoguide.guidance.fnpeg import GuidanceConfig

#: user unit suffix -> (factor to SI, unit as printed)
_UNITS: dict[str, tuple[float, str]] = {"deg": (DEG, "deg"), "km": (KM, "km"), "m": (1.0, "m"),
                                        "mps": (1.0, "m/s"), "mps2": (1.0, "m/s^2"),
                                        "kg": (1.0, "kg"), "kg_m2": (1.0, "kg/m^2"),
                                        "": (1.0, "")}
#: [mission]: key stem -> (Mission field, unit suffix, comment)
_MISSION: dict[str, tuple[str, str, str]] = {
    "entry_altitude": ("entry_altitude", "km", "entry interface altitude above the sphere"),
    "entry_latitude": ("entry_latitude", "deg", "entry latitude, + north"),
    "entry_longitude": ("entry_longitude", "deg", "entry longitude, + east"),
    "entry_speed": ("entry_speed", "mps", "Mars-relative entry speed"),
    "entry_flight_path_angle": ("entry_flight_path_angle", "deg",
                                "entry flight-path angle (< 0: descending), or \"auto\": trim "
                                "at run time\n`rhoguide trim --config FILE` writes the trimmed "
                                "value here"),
    "entry_heading": ("entry_heading", "deg", "entry heading clockwise from north, or "
                      "\"auto\":\nthe great-circle azimuth from the entry point to the "
                      "target"),
    "target_latitude": ("target_latitude", "deg", "target latitude"),
    "target_longitude": ("target_longitude", "deg", "target longitude"),
    "target_altitude": ("target_altitude", "km", "altitude of the end condition"),
    "target_speed": ("target_speed", "mps", "speed of the end condition"),
}
_VEHICLE: dict[str, tuple[str, str, str]] = {
    "mass": ("mass", "kg", "entry mass (does not enter the dynamics: beta does)"),
    "ballistic_coefficient": ("ballistic_coefficient", "kg_m2", "m / (C_D A_ref)"),
    "lift_to_drag": ("lift_to_drag", "", "trim lift-to-drag ratio"),
    "nose_radius": ("nose_radius", "m", "nose radius of the Sutton-Graves heat rate"),
}
#: GuidanceConfig fields with a unit (the others are dimensionless, flags or names)
_GUIDANCE_UNITS: dict[str, str] = {
    "sigma_final": "deg", "fd_step": "deg", "deadband_initial": "deg", "deadband_final": "deg",
    "reversal_cutoff": "km", "activation_load": "mps2", "initial_bank": "deg",
    "ceiling": "km", "lateral_margin": "km", "predictive_reversal_cutoff": "km",
    "predictive_sigma_final": "deg", "predictive_bank_margin": "deg",
    "lateral_skip_sigma": "deg", "lateral_last_min": "km"}
_ATMOSPHERE = {"flight": "truth atmosphere of `fly`: exponential | mars | gram:PATH; mars is "
                         "the nominal\natmosphere of `dispersions` below, with --seed S --case "
                         "I campaign case I of seed S",
               "dispersions": "truth atmosphere dispersions of `campaign`, and the nominal "
                              "atmosphere that `trim` trims on:\npaper | clear | gram:PATH | "
                              "uniform:... | mix:A|B (as --dispersions takes them)"}
#: [dispersions]: key -> (EntryDispersions field, unit suffix)
_DISPERSIONS: dict[str, tuple[str, str]] = {
    "flight_path_angle_deg": ("flight_path_angle", "deg"), "speed_mps": ("speed", "mps"),
    "heading_deg": ("heading", "deg"), "latitude_deg": ("latitude", "deg"),
    "longitude_deg": ("longitude", "deg"),
    "ballistic_coefficient_kg_m2": ("ballistic_coefficient", "kg_m2"),
    "lift_to_drag": ("lift_to_drag", "")}
assert sorted(f for f, _ in _DISPERSIONS.values()) == sorted(ENTRY_FIELDS)
_SECTIONS = ("mission", "vehicle", "guidance", "atmosphere", "dispersions")


def _key(stem: str, unit: str) -> str:
    return f"{stem}_{unit}" if unit else stem


def _guidance_keys() -> dict[str, tuple[str, str]]:
    """[guidance]: key -> (GuidanceConfig field, unit suffix), from the dataclass's fields."""
    return {_key(f.name, _GUIDANCE_UNITS.get(f.name, "")): (f.name,
                                                          _GUIDANCE_UNITS.get(f.name, ""))
            for f in dataclasses.fields(GuidanceConfig)}

