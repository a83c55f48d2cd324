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
from rhoguide.atmosphere.conditional import (
    conditional_density,
    ideal_relative_error,
    relative_error_given_variance,
    sampled_conditional_variance,
    sampled_ideal_relative_error,
)
from rhoguide.atmosphere.exponential import ExponentialAtmosphere
from rhoguide.atmosphere.mars import (
    MarsAtmosphere,
    dust_factor,
    relative_sigma,
    split_deviation,
    wave_factor,
)
from rhoguide.atmosphere.marsgram import MarsGramProfiles, load_marsgram
from rhoguide.atmosphere.posterior import (
    DispersionPrior,
    PosteriorBound,
    posterior_predictive_error,
)

__all__ = [
    "CORRELATION_LENGTH",
    "ONBOARD_GRID",
    "TRUTH_GRID",
    "AltitudeGrid",
    "Atmosphere",
    "AtmosphereState",
    "AtmosphereTable",
    "DispersionPrior",
    "ExponentialAtmosphere",
    "MarsAtmosphere",
    "MarsGramProfiles",
    "PosteriorBound",
    "conditional_density",
    "dust_factor",
    "gravity",
    "hydrostatic_pressure",
    "ideal_relative_error",
    "load_marsgram",
    "posterior_predictive_error",
    "relative_error_given_variance",
    "relative_sigma",
    "sampled_conditional_variance",
    "sampled_ideal_relative_error",
    "split_deviation",
    "stack_density",
    "wave_factor",
]
