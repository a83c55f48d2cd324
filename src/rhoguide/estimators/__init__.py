"""Onboard density estimators behind one streaming interface."""

from rhoguide.estimators.base import Estimator, EstimatorContext, OnboardDensity
from rhoguide.estimators.classical import (
    ExponentialEstimator,
    FadingMemoryEstimator,
    IdealEstimator,
    OracleEstimator,
)
from rhoguide.estimators.registry import available, make_estimator, register

__all__ = [
    "Estimator",
    "EstimatorContext",
    "ExponentialEstimator",
    "FadingMemoryEstimator",
    "IdealEstimator",
    "OnboardDensity",
    "OracleEstimator",
    "available",
    "make_estimator",
    "register",
]
