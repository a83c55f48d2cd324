"""Where and what the campaigns' truth atmosphere is: the site each case's column is realised
at and the nominal truth of a dispersion spec (what ``--gamma0 auto`` trims against)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from rhoguide.campaign.dispersions import parse_dispersions, scale_column

if TYPE_CHECKING:
    from rhoguide.atmosphere.base import AtmosphereTable

__all__ = [
    "nominal_truth",
    "truth_site",
]


def truth_site(mission: Any) -> tuple[float, float]:
    """Latitude, longitude [rad] at which each case's truth atmosphere is realised: the
    middle of the entry-to-target track (mean of the two end points; 46.1 N, 95.5 E for the
    reference mission). Along the track the horizontal term of GRAM's correlation is small
    (docs/design.md s.3), so one column per case suffices."""
    lat = 0.5 * (float(mission.entry_latitude) + float(mission.target_latitude))
    lon = 0.5 * (float(mission.entry_longitude) + float(mission.target_longitude))
    return lat, lon


def nominal_truth(dispersions: str = "paper", mission: Any = None) -> AtmosphereTable:
    """The nominal truth atmosphere of a dispersion spec, realised where the campaigns realise
    theirs (:func:`truth_site`): the centre of each uniform range (dust, wave offset, thermal
    offset; the geometric centre of the log-uniform density factor) with no random
    perturbation and no random thermal structure;
    for ``gram:PATH`` the mean profile (DENSAV/Denkgm3) of profile 0, times the centre of
    a ``scale=`` factor. What ``--gamma0 auto``
    trims against."""
    from rhoguide.atmosphere import MarsAtmosphere, load_marsgram
    from rhoguide.atmosphere.base import AtmosphereTable as Table
    from rhoguide.mission import Mission

    spec = parse_dispersions(dispersions)
    if spec.kind == "mix":  # a mixture trims against its first component's nominal
        spec = spec.components[0]
    if spec.kind == "gram":
        t = load_marsgram(spec.gram_path)[0]
        mean = t.mean_density if t.mean_density is not None else t.density
        table = Table(t.grid, np.asarray(mean), t.pressure, t.temperature, t.sound_speed)
        f = float(np.sqrt(spec.scale[0] * spec.scale[1]))  # the log-uniform factor's centre
        return table if f == 1.0 else scale_column(table, f)
    lat, lon = truth_site(mission if mission is not None else Mission())
    table = MarsAtmosphere(
        dust=float(np.mean(spec.dust)), wave_offset=float(np.mean(spec.wave_offset)),
        seed=1, rpscale=0.0, latitude=lat, longitude=lon,
        thermal_offset=float(np.mean(spec.thermal)),
    ).table()
    # the density factor is drawn log-uniform: its centre is the geometric mean of the range
    f = float(np.sqrt(spec.scale[0] * spec.scale[1]))
    return table if f == 1.0 else scale_column(table, f)
