"""Input validation with messages that name the field and the allowed range."""

from __future__ import annotations

import math
from numbers import Integral


class ConfigError(ValueError):
    """A configuration value is outside its allowed range or of the wrong kind."""


def check_range(field: str, value: float, low: float, high: float, unit: str = "") -> float:
    """Return ``value`` if ``low <= value <= high`` and finite, else raise ConfigError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{field} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < low or v > high:
        u = f" {unit}" if unit else ""
        raise ConfigError(f"{field} = {value!r}{u} is outside the allowed range [{low}, {high}]{u}")
    return v


def check_seed(seed: object, field: str = "seed") -> int:
    """Return ``seed`` as an int if it is an integer >= 0 (not a bool), else raise ConfigError."""
    if isinstance(seed, bool) or not isinstance(seed, Integral) or int(seed) < 0:
        raise ConfigError(f"{field} must be an integer >= 0, got {seed!r}")
    return int(seed)
