"""The closed loop flies any guidance law of the ``guidance.base.Guidance`` protocol."""

from __future__ import annotations

import numpy as np
import pytest

from rhoguide.campaign.truth import nominal_truth
from rhoguide.constants import ACTIVATION_LOAD, DEG
from rhoguide.errors import ConfigError
from rhoguide.estimators import make_estimator
from rhoguide.guidance.base import Guidance
from rhoguide.guidance.fnpeg import FNPEG, GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import simulate
from rhoguide.vehicle import Vehicle


class ConstantBank:
    """Open loop: the same bank at every call (no predictor, never fails)."""

    def __init__(self, bank: float) -> None:
        self.value = bank
        self.reset(0)

    @property
    def activation_load(self) -> float:
        return ACTIVATION_LOAD

    def reset(self, n: int) -> None:
        self.bank = np.full(n, self.value)
        self.calls = np.zeros(n, dtype=np.int64)
        self.reversals = np.zeros(n, dtype=np.int64)
        self.predictions = np.zeros(n, dtype=np.int64)
        self.first_sigma0 = np.full(n, np.nan)
        self.failed = np.zeros(n, dtype=bool)

    def command(self, nav, density, calls):
        self.calls[calls] += 1
        return self.bank


def test_fnpeg_and_a_user_law_both_fit_the_protocol() -> None:
    assert isinstance(FNPEG(Mission(), Vehicle()), Guidance)
    assert isinstance(ConstantBank(0.0), Guidance)


def test_a_user_guidance_law_is_flown_and_differs_from_fnpeg() -> None:
    truth = [nominal_truth("paper")] * 2
    law = ConstantBank(60.0 * DEG)
    res = simulate(Mission(), Vehicle(), law, truth, make_estimator("oracle"))
    ref = simulate(Mission(), Vehicle(), GuidanceConfig(), truth, make_estimator("oracle"))
    assert (res.guidance_calls > 0).all() and (res.guidance_calls == law.calls).all()
    assert (res.reversals == 0).all()
    # FNPEG lands the nominal entry within 0.2 km (docs/results.md); a fixed 60 deg bank has no
    # range control at all, so it misses by far more (kilometres): the law really was flown
    assert ref.miss.max() < 200.0 and res.miss.min() > 5 * ref.miss.max()


def test_something_else_is_refused_with_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="guidance must be a GuidanceConfig"):
        simulate(Mission(), Vehicle(), object(), [nominal_truth("paper")],  # type: ignore[arg-type]
                 make_estimator("oracle"))
