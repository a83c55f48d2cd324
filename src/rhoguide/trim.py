"""Trim: the entry flight-path angle for a nominal truth atmosphere (docs/design.md s.2).

The reference mission is feasible only in a narrow window of entry flight-path angle. The trim
flies the entry with perfect density knowledge (the oracle estimator) through the nominal truth
atmosphere and bisects on gamma0 until the first bank sigma0 solved at guidance start equals
``target_sigma0`` (default 90 deg: zero vertical lift, the middle of the control range, so
guidance keeps equal authority to fly up or down against dispersions).

The entry angle is the mission's, chosen before the lateral logic: the trim always flies the
paper's deadband channel and its bank profile (``sigma_final``), whatever ``lateral`` the
guidance it is given selects, so that both lateral channels fly the same entry. Trimmed with
the predictive channel's 90 deg final bank the entry came out 0.04-0.06 deg shallower on the
MarsGRAM LAT files, a constant-bank nominal that left the predictive channel no room to
shorten the range (docs/results.md, "MarsGRAM LAT profiles").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from rhoguide.atmosphere.base import AtmosphereTable
from rhoguide.constants import DEG
from rhoguide.errors import ConfigError
from rhoguide.estimators.classical import OracleEstimator
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.vehicle import Vehicle


@dataclass(frozen=True)
class TrimResult:
    gamma0: float  # [rad]
    first_sigma0: float  # [rad]
    miss: float  # [m] terminal miss of the trimmed nominal entry
    history: list[tuple[float, float, float]] = field(default_factory=list)
    # (gamma0 [rad], first sigma0 [rad], miss [m]) of every trial, in order


def trim_gamma0(
    truth: AtmosphereTable,
    mission: Mission | None = None,
    vehicle: Vehicle | None = None,
    guidance: GuidanceConfig | None = None,
    target_sigma0: float = 90.0 * DEG,
    bracket: tuple[float, float] = (-18.0 * DEG, -13.0 * DEG),
    tolerance: float = 0.002 * DEG,
    report: Callable[[float, float, float], None] | None = None,
) -> TrimResult:
    """Bisect gamma0 in ``bracket`` so that the first solved sigma0 equals ``target_sigma0``.

    Shallower entries need more bank (lift down) to reach the target, so the first sigma0 grows
    with gamma0; ``report(gamma0, sigma0, miss)`` is called after each trial.
    """
    from rhoguide.simulation import simulate  # simulation sits above guidance

    mission = mission or Mission()
    vehicle = vehicle or Vehicle()
    guidance = replace(guidance or GuidanceConfig(), lateral="deadband")
    history: list[tuple[float, float, float]] = []

    def first_sigma(g: float) -> float:
        res = simulate(mission.with_gamma0(g), vehicle, guidance, [truth], OracleEstimator())
        s = float(res.first_sigma0[0])
        s = s if np.isfinite(s) else (np.pi if res.range_to_go[0] < 0 else 0.0)
        history.append((g, s, float(res.miss[0])))
        if report:
            report(g, s, float(res.miss[0]))
        return s - target_sigma0

    lo, hi = bracket
    f_lo, f_hi = first_sigma(lo), first_sigma(hi)
    if f_lo > 0 or f_hi < 0:
        raise ConfigError(
            f"trim: first sigma0 does not cross {target_sigma0 / DEG:.1f} deg for gamma0 in "
            f"[{lo / DEG:.2f}, {hi / DEG:.2f}] deg; widen the bracket or check the mission"
        )
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        if first_sigma(mid) < 0:
            lo = mid
        else:
            hi = mid
    g = 0.5 * (lo + hi)
    res = simulate(mission.with_gamma0(g), vehicle, guidance, [truth], OracleEstimator())
    history.append((g, float(res.first_sigma0[0]), float(res.miss[0])))
    return TrimResult(g, float(res.first_sigma0[0]), float(res.miss[0]), history)
