"""Truth and onboard atmosphere models; everything ends up as an AtmosphereTable."""

from rhoguide.atmosphere.base import (
    CORRELATION_LENGTH,
    ONBOARD_GRID,
    TRUTH_GRID,
    AltitudeGrid,
    Atmosphere,
    AtmosphereState,
    AtmosphereTable,
    gravity,
    hydrostatic_pressure,
    stack_density,
)
from rhoguide.atmosphere.exponential import ExponentialAtmosphere
from rhoguide.atmosphere.mars import (
    MarsAtmosphere,
    conditional_density,
    dust_factor,
    ideal_relative_error,
    relative_sigma,
    split_deviation,
    wave_factor,
)
from rhoguide.atmosphere.marsgram import MarsGramProfiles, load_marsgram

__all__ = [
    "CORRELATION_LENGTH",
    "ONBOARD_GRID",
    "TRUTH_GRID",
    "AltitudeGrid",
    "Atmosphere",
    "AtmosphereState",
    "AtmosphereTable",
    "ExponentialAtmosphere",
    "MarsAtmosphere",
    "MarsGramProfiles",
    "conditional_density",
    "dust_factor",
    "gravity",
    "hydrostatic_pressure",
    "ideal_relative_error",
    "load_marsgram",
    "relative_sigma",
    "split_deviation",
    "stack_density",
    "wave_factor",
]
