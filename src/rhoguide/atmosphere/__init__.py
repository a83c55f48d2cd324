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
    relative_error_given_variance,
    relative_sigma,
    sampled_conditional_variance,
    sampled_ideal_relative_error,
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
    "relative_error_given_variance",
    "relative_sigma",
    "sampled_conditional_variance",
    "sampled_ideal_relative_error",
    "split_deviation",
    "stack_density",
    "wave_factor",
]
