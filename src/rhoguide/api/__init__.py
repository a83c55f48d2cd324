"""The public Python API of rhoguide (re-exported from ``rhoguide``).

::

    import rhoguide

    flight = rhoguide.fly(estimator="oracle")          # one entry, the paper's mission
    flight.summary()["miss_km"], flight.trajectory, flight.plot()

    result = rhoguide.campaign(estimator="fading-memory", cases=20, workers=2)
    result.summary()["mean_km"], result.cases, result.table(), result.plot()

    rhoguide.load_campaign("campaigns/oracle-paper-seed0")

The command line (``rhoguide fly``, ``rhoguide campaign``) is a thin layer over these: the
same inputs give the same numbers, and ``summary()`` is what ``--json`` prints. A custom
estimator is an :class:`Estimator` subclass, passed by instance or class, or registered by
name with :func:`register_estimator` (docs/api.md).
"""

from __future__ import annotations

from rhoguide.api._campaigns import RUN_KEYS, CampaignResult, campaign, load_campaign
from rhoguide.api._common import (
    dispersed_atmosphere,
    nominal_atmosphere,
    register_estimator,
    resolve_atmosphere,
)
from rhoguide.api._flight import Flight, fly

__all__ = [
    "RUN_KEYS",
    "CampaignResult",
    "Flight",
    "campaign",
    "dispersed_atmosphere",
    "fly",
    "load_campaign",
    "nominal_atmosphere",
    "register_estimator",
    "resolve_atmosphere",
]
