"""rhoguide: planetary entry guidance with learned atmospheric density estimation.

The public API (loaded on first use, so that ``import rhoguide`` stays light):

- :func:`fly` -> :class:`Flight`: one guided entry (``.summary()``, ``.trajectory``,
  ``.plot()``);
- :func:`campaign` -> :class:`CampaignResult`, :func:`load_campaign`: Monte Carlo campaigns
  (``.summary()``, ``.cases``, ``.table()``, ``.plot()``); ``rhoguide.campaign`` is also the
  subpackage of that name, whose module is callable as the function;
- :func:`nominal_atmosphere`, :func:`dispersed_atmosphere`: the truth atmospheres the CLI
  and the campaigns fly;
- :class:`Estimator`, :class:`EstimatorContext`, :class:`OnboardDensity`,
  :func:`register_estimator`, :func:`make_estimator`: bring one's own density estimator;
- :class:`Mission`, :class:`Vehicle`, :class:`GuidanceConfig`, :class:`DeployBox`,
  :class:`ConfigError`.

See docs/api.md.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> module that defines it
_EXPORTS: dict[str, str] = {
    "fly": "rhoguide.api",
    "Flight": "rhoguide.api",
    "campaign": "rhoguide.api",
    "CampaignResult": "rhoguide.api",
    "load_campaign": "rhoguide.api",
    "nominal_atmosphere": "rhoguide.api",
    "dispersed_atmosphere": "rhoguide.api",
    "register_estimator": "rhoguide.api",
    "Estimator": "rhoguide.estimators.base",
    "EstimatorContext": "rhoguide.estimators.base",
    "OnboardDensity": "rhoguide.estimators.base",
    "make_estimator": "rhoguide.estimators.registry",
    "Mission": "rhoguide.mission",
    "Vehicle": "rhoguide.vehicle",
    "GuidanceConfig": "rhoguide.guidance.fnpeg",
    "DeployBox": "rhoguide.campaign.summary",
    "ConfigError": "rhoguide.errors",
}

__all__ = [
    "CampaignResult",
    "ConfigError",
    "DeployBox",
    "Estimator",
    "EstimatorContext",
    "Flight",
    "GuidanceConfig",
    "Mission",
    "OnboardDensity",
    "Vehicle",
    "__version__",
    "campaign",
    "dispersed_atmosphere",
    "fly",
    "load_campaign",
    "make_estimator",
    "nominal_atmosphere",
    "register_estimator",
]

if TYPE_CHECKING:
    from rhoguide.api import (
        CampaignResult,
        Flight,
        campaign,
        dispersed_atmosphere,
        fly,
        load_campaign,
        nominal_atmosphere,
        register_estimator,
    )
    from rhoguide.campaign.summary import DeployBox
    from rhoguide.errors import ConfigError
    from rhoguide.estimators.base import Estimator, EstimatorContext, OnboardDensity
    from rhoguide.estimators.registry import make_estimator
    from rhoguide.guidance.fnpeg import GuidanceConfig
    from rhoguide.mission import Mission
    from rhoguide.vehicle import Vehicle


def __getattr__(name: str) -> Any:
    """Load a public name on first use (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rhoguide' has no attribute {name!r}")
    if name == "campaign":
        # the subpackage rhoguide.campaign owns the attribute once imported; it is callable
        # as rhoguide.api.campaign (rhoguide/campaign/__init__.py), so hand out the package
        value = importlib.import_module("rhoguide.campaign")
    else:
        value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
