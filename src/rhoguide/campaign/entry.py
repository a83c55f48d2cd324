"""Entry-state and vehicle dispersions: what varies between cases besides the atmosphere.

An :class:`EntryDispersions` holds one optional :class:`Distribution` per dispersed quantity
(:data:`ENTRY_FIELDS`): the entry flight-path angle, speed, heading, latitude and longitude,
and the vehicle's ballistic coefficient and lift-to-drag ratio. Each distribution gives an
*offset* added to the nominal value (the mission's or the vehicle's), in SI units (radians,
m/s, kg/m^2, -).

Each case draws one uniform variate per field, in the order of :data:`ENTRY_FIELDS`, from the
case's own stream ``default_rng([seed, case_index])`` *after* every atmosphere and noise variate
(``campaign.dispersions.draw``), whether or not the field is dispersed. So adding an entry
dispersion never changes a case's atmosphere or noise, dispersing one field never changes
another field's draw, and a case stays reproducible from ``(seed, index)`` alone. The uniform
``u`` becomes the offset by inverse transform: ``low + (high - low) u`` (uniform) or
``sd * Phi^-1(Phi(-k) + (Phi(k) - Phi(-k)) u)`` (normal truncated at ``k = truncate_sd``
standard deviations; one variate per field, no rejection loop).

The dispersed quantities are *truth*: the vehicle flies them, guidance and the estimators keep
the nominal mission and vehicle (what the flight software was loaded with).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import TYPE_CHECKING, Any, Literal

from rhoguide.errors import ConfigError, check_range

if TYPE_CHECKING:
    import xarray as xr

__all__ = ["ENTRY_FIELDS", "ENTRY_UNITS", "ENTRY_VARIABLES", "Distribution", "EntryDispersions",
           "entry_dataset"]

#: The dispersed quantities, in the order their variates are drawn.
ENTRY_FIELDS: tuple[str, ...] = ("flight_path_angle", "speed", "heading", "latitude",
                                 "longitude", "ballistic_coefficient", "lift_to_drag")
#: SI unit of each field's offset (UDUNITS spelling).
ENTRY_UNITS: dict[str, str] = {"flight_path_angle": "rad", "speed": "m s-1", "heading": "rad",
                               "latitude": "rad", "longitude": "rad",
                               "ballistic_coefficient": "kg m-2", "lift_to_drag": "1"}
_NORMAL = NormalDist()


@dataclass(frozen=True)
class Distribution:
    """The distribution of one offset (SI units of its quantity).

    Attributes:
        kind: ``"normal"`` (mean 0, standard deviation ``sd``, truncated at ``truncate_sd``
            standard deviations) or ``"uniform"`` (between ``low`` and ``high``).
        sd: standard deviation of a normal offset (> 0).
        low, high: bounds of a uniform offset (low <= high).
        truncate_sd: truncation of a normal offset, in standard deviations (0.5 .. 10;
            default 3: a finite range that the mission and vehicle checks can verify before a
            campaign starts, at the cost of the 0.27 % of an untruncated normal beyond 3 sd).
    """

    kind: Literal["normal", "uniform"]
    sd: float = 0.0
    low: float = 0.0
    high: float = 0.0
    truncate_sd: float = 3.0

    def __post_init__(self) -> None:
        if self.kind == "normal":
            if not (math.isfinite(self.sd) and self.sd > 0.0):
                raise ConfigError(f"normal distribution sd = {self.sd!r} must be > 0")
            check_range("normal distribution truncate_sd", self.truncate_sd, 0.5, 10.0, "sd")
        elif self.kind == "uniform":
            for name in ("low", "high"):
                if not math.isfinite(getattr(self, name)):
                    raise ConfigError(f"uniform distribution {name} = {getattr(self, name)!r} "
                                      "must be a finite number")
            if self.low > self.high:
                raise ConfigError(f"uniform distribution low = {self.low!r} is above high = "
                                  f"{self.high!r}")
        else:
            raise ConfigError(f"distribution = {self.kind!r}: allowed normal, uniform")

    def offset(self, u: float) -> float:
        """The offset of the uniform variate ``u`` in [0, 1) (inverse transform)."""
        if self.kind == "uniform":
            return self.low + (self.high - self.low) * float(u)
        k = self.truncate_sd
        p_lo, p_hi = _NORMAL.cdf(-k), _NORMAL.cdf(k)
        return self.sd * _NORMAL.inv_cdf(p_lo + (p_hi - p_lo) * float(u))

    @property
    def bounds(self) -> tuple[float, float]:
        """The smallest and largest offset this distribution can give."""
        if self.kind == "uniform":
            return (self.low, self.high)
        return (-self.truncate_sd * self.sd, self.truncate_sd * self.sd)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (only the parameters of its kind)."""
        if self.kind == "uniform":
            return {"kind": "uniform", "low": self.low, "high": self.high}
        return {"kind": "normal", "sd": self.sd, "truncate_sd": self.truncate_sd}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Distribution:
        """Inverse of :meth:`to_dict`."""
        allowed = {"kind", "sd", "low", "high", "truncate_sd"}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise ConfigError(f"distribution: unknown keys {unknown}; allowed {sorted(allowed)}")
        return cls(**{k: (str(v) if k == "kind" else float(v)) for k, v in d.items()})


@dataclass(frozen=True)
class EntryDispersions:
    """Per-field offset distributions (None: that field is not dispersed). SI units: radians
    for the angles, m/s for the speed, kg/m^2 for the ballistic coefficient."""

    flight_path_angle: Distribution | None = None
    speed: Distribution | None = None
    heading: Distribution | None = None
    latitude: Distribution | None = None
    longitude: Distribution | None = None
    ballistic_coefficient: Distribution | None = None
    lift_to_drag: Distribution | None = None

    @property
    def active(self) -> bool:
        """Whether any field is dispersed."""
        return any(getattr(self, f) is not None for f in ENTRY_FIELDS)

    @property
    def vehicle_active(self) -> bool:
        """Whether a vehicle field (ballistic coefficient, L/D) is dispersed."""
        return self.ballistic_coefficient is not None or self.lift_to_drag is not None

    def offsets(self, uniforms: Any) -> dict[str, float]:
        """The offset of every field (0 where not dispersed) from one uniform per field."""
        return {f: (0.0 if getattr(self, f) is None else getattr(self, f).offset(u))
                for f, u in zip(ENTRY_FIELDS, uniforms, strict=True)}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: the dispersed fields only."""
        return {f: getattr(self, f).to_dict() for f in ENTRY_FIELDS
                if getattr(self, f) is not None}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | EntryDispersions | None) -> EntryDispersions:
        """Inverse of :meth:`to_dict` (an EntryDispersions passes through; None: none)."""
        if d is None:
            return cls()
        if isinstance(d, EntryDispersions):
            return d
        unknown = sorted(set(d) - set(ENTRY_FIELDS))
        if unknown:
            raise ConfigError(f"entry dispersions: unknown fields {unknown}; allowed "
                              f"{list(ENTRY_FIELDS)}")
        return cls(**{k: (v if isinstance(v, Distribution) else Distribution.from_dict(v))
                      for k, v in d.items()})

    def case_mission(self, mission: Any, offsets: Mapping[str, float]) -> Any:
        """The mission a case flies: the nominal one with the entry offsets added. The heading
        is the nominal heading plus its offset (a dispersed entry position is not re-aimed)."""
        return dataclasses.replace(
            mission,
            entry_flight_path_angle=mission.entry_flight_path_angle
            + offsets["flight_path_angle"],
            entry_speed=mission.entry_speed + offsets["speed"],
            entry_heading=mission.heading + offsets["heading"],
            entry_latitude=mission.entry_latitude + offsets["latitude"],
            entry_longitude=mission.entry_longitude + offsets["longitude"])

    def case_vehicle(self, vehicle: Any, offsets: Mapping[str, float]) -> Any:
        """The vehicle a case flies: the nominal one with the vehicle offsets added."""
        return dataclasses.replace(
            vehicle,
            ballistic_coefficient=vehicle.ballistic_coefficient
            + offsets["ballistic_coefficient"],
            lift_to_drag=vehicle.lift_to_drag + offsets["lift_to_drag"])

    def check(self, mission: Any, vehicle: Any) -> None:
        """Raise ConfigError if an extreme offset takes the mission or the vehicle outside its
        allowed range (checked on both ends of every field's range, before any case flies)."""
        for f in ENTRY_FIELDS:
            dist = getattr(self, f)
            if dist is None:
                continue
            for end in dist.bounds:
                offsets = {g: 0.0 for g in ENTRY_FIELDS}
                offsets[f] = end
                try:
                    self.case_mission(mission, offsets)
                    self.case_vehicle(vehicle, offsets)
                except ConfigError as exc:
                    raise ConfigError(f"dispersions.{f}: the offset {end:g} {ENTRY_UNITS[f]} "
                                      f"at the end of its range gives {exc}") from None


#: cases.nc variables of the flown entry state and truth vehicle (campaigns with entry
#: dispersions): (name, attribute of the case's Mission or Vehicle, units, long name)
ENTRY_VARIABLES: tuple[tuple[str, str, str, str], ...] = (
    ("entry_flight_path_angle_rad", "entry_flight_path_angle", "rad",
     "entry flight-path angle flown (dispersed)"),
    ("entry_speed_mps", "entry_speed", "m s-1", "entry speed flown (dispersed)"),
    ("entry_heading_rad", "heading", "rad", "entry heading flown, clockwise from north"),
    ("entry_latitude_rad", "entry_latitude", "rad", "entry latitude flown (dispersed)"),
    ("entry_longitude_rad", "entry_longitude", "rad", "entry longitude flown (dispersed)"),
    ("ballistic_coefficient_kg_m2", "ballistic_coefficient", "kg m-2",
     "truth ballistic coefficient flown (guidance keeps the nominal one)"),
    ("lift_to_drag", "lift_to_drag", "1", "truth lift-to-drag ratio flown (guidance keeps "
     "the nominal one)"),
)
assert len(ENTRY_VARIABLES) == len(ENTRY_FIELDS)


def entry_dataset(missions: Sequence[Any], vehicles: Sequence[Any]) -> xr.Dataset:
    """The entry state and truth vehicle each case flew (``ENTRY_VARIABLES``), dim
    ``case``."""
    import numpy as np
    import xarray as xr

    ds = xr.Dataset()
    for name, attr, units, desc in ENTRY_VARIABLES:
        src = vehicles if attr in ("ballistic_coefficient", "lift_to_drag") else missions
        ds[name] = ("case", np.array([float(getattr(o, attr)) for o in src]))
        ds[name].attrs.update(units=units, long_name=desc)
    return ds
