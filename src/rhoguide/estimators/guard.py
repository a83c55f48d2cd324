"""A runaway guard for onboard density estimators.

A learned estimator can be grossly wrong on an atmosphere unlike its training data, and a
grossly wrong density saturates the bank for the whole flight. The vehicle measures density
every second, independently of any estimator: the sensed drag gives
rho_D = 2 beta D / V^2 (beta, the onboard ballistic coefficient; no pressure or temperature
model involved). :class:`DensityGuard` compares a primary estimator with it twice per step:

* **consistency**: r_c = ln rho_hat(h_t) - ln rho_D(t), the primary's density at the current
  altitude against the measurement now;
* **forecast**: r_f = ln rho_hat_{t-lag}(h_t) - ln rho_D(t), what the primary predicted ``lag``
  steps ago for the altitude reached now, i.e. its skill below the vehicle, which is what
  guidance uses.

A persistent *signed* forecast residual is tracked as well (``bias``): an atmosphere whose
deviation from the training columns persists toward the ground, as a whole-column density
factor (another surface pressure) does, makes the network forecast too dense or too thin by
the same sign step after step while every residual stays inside its tolerance. The
primary's profile is shifted by a quarter of that bias (``GuardConfig.bias_gain`` = 0.25,
chosen on the built-in model's stress sets: it cuts the cases lost to the filter under a
whole-column offset by half and keeps the mean on the paper's dispersions; a cold column whose
deviation vanishes toward the ground pays for it, ``docs/robustness.md`` s.7), and by up to
three quarters (``bias_gain_significant`` = 0.75) where the bias stands out against its
spread on the training distribution at the current altitude (``BIAS_SD``, which shrinks
toward the ground) *and* the fallback forecasts about as well as the primary
(``bias_skill``): the fading-memory fallback holds the measured deviation below the vehicle,
right under a whole-column offset and wrong where the deviation shrinks toward the ground.
Where the network forecasts too dense and the fallback forecasts much worse, nothing is
corrected (``bias_skill_dense``).

A third check compares forecast skill: the exponentially weighted mean |r_f| of the primary and
of the fallback at leads of ``lag`` and ``2 lag`` steps; the primary yields where the fallback
is better by more than ``skill_margin`` at both leads.

When any check fails (:class:`GuardConfig`; the defaults are set from the residuals
of the shipped network on the built-in model's paper dispersions, noisy and noiseless, with a
margin, see ``docs/robustness.md``), the case switches to a fallback estimator that cannot run
away (the fading-memory filter on the sensed drag and lift ratios, running all along) until
``recover`` consecutive steps agree within half the tolerances again. Cases switch
independently; the primary keeps running and keeps being checked while the fallback flies.

:class:`GuardedEstimator` wraps any primary estimator this way; the ``lstm`` estimator is
guarded by default.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rhoguide.atmosphere.base import ONBOARD_GRID
from rhoguide.constants import ACTIVATION_LOAD, R_MARS
from rhoguide.errors import ConfigError, check_range
from rhoguide.estimators._guard_kernel import guard_check
from rhoguide.estimators.base import Estimator, EstimatorContext, OnboardDensity
from rhoguide.frames import cartesian_velocity


@dataclass(frozen=True)
class GuardConfig:
    """Tolerances of :class:`DensityGuard` (natural-log residuals, dimensionless).

    Attributes:
        consistency: largest |ln rho_hat(h) - ln rho_D| at the current altitude, [0.01, 5].
        forecast: largest |ln rho_hat_{t-lag}(h_t) - ln rho_D(t)|, [0.01, 5].
        lag: forecast lead in 1 Hz steps (the skill check also uses twice it), [1, 60].
        recover: consecutive steps within half of both tolerances (and with the primary's
            forecast skill at least the fallback's) before the primary flies again, [1, 1000].
        skill_weight: weight of each new forecast residual in the exponentially weighted
            forecast skill (mean |r_f|) of primary and fallback, [0.001, 1].
        skill_margin: the primary yields once its skill is worse than the fallback's by more
            than this (natural log), [0, 5].
        activation_load: sensed load from which the residuals are evaluated [m/s^2]
            (below it drag is too small to measure density well), [0, 100].
        bias_gain: bias correction, [0, 2]: the primary's profile is shifted by
            ``-bias_gain * sign(b) * max(|b| - bias_deadzone, 0)``, where b is the
            exponentially weighted mean of its *signed* forecast residual at lead ``lag``
            (ln; + = it forecast the air too dense). 0 leaves the primary as it is (the
            significant gain below included); b is tracked and reported
            (``guard_max_bias``) either way. Default 0.25
            (``docs/robustness.md`` s.7: chosen on the built-in stress sets as the gain
            with the fewest cases lost to the filter under whole-column offsets whose
            paper-dispersion mean is no worse than uncorrected; held out on every shared
            MarsGRAM source afterwards).
        bias_weight: weight of each new signed residual in b, [0.001, 1].
        bias_deadzone: |b| below which nothing is corrected (ln), [0, 5].
        bias_gain_significant: the gain once b is significant for the altitude, [0, 2]: with
            z = |b| / ``BIAS_SD``(h) (h the altitude of the last check), the gain is
            ``bias_gain`` for z <= ``bias_z[0]``, this for z >= ``bias_z[1]`` and linear in
            between, weighted by the skill gate ``bias_skill``. 0: ``bias_gain`` whatever z.
            On the training distribution b shrinks with altitude (sd 0.10 at 40-45 km,
            0.034 at 5-10 km) while under a whole-column offset it stays at 0.15-0.2, so low
            down an offset stands out. Default 0.75 with the skill gate (-0.05, 0.05),
            chosen on the built-in stress sets and held out on every shared source
            afterwards (``docs/robustness.md`` s.7, "A skill gate").
        bias_z: (z0, z1) of ``bias_gain_significant``, 0 <= z0 < z1 <= 50.
        bias_skill: (s0, s1), -5 <= s0 < s1 <= 5, or None: a second gate on
            ``bias_gain_significant``. With d = skill(primary) - skill(fallback) at lead
            ``lag`` (the exponentially weighted mean |r_f| of each; d > 0: the fallback
            forecasts better), the significant gain is weighted by clip((d - s0) / (s1 - s0),
            0, 1), and by 0 before the skill comparison is ready. The fading-memory fallback
            holds the measured deviation at every altitude below, which is right under a
            whole-column offset and wrong where the deviation shrinks toward the ground
            (a cold or warm column), so its forecasts tell the two apart
            (``docs/robustness.md`` s.7, "A skill gate"). None: no gate. Default
            (-0.05, 0.05).
        bias_skill_dense: (s0, s1), -5 <= s0 < s1 <= 5, or None: the same skill gate on the
            whole correction, base gain included, where the primary forecasts the air too
            dense (b > 0): a column colder than training, whose deviation shrinks toward the
            ground, makes the network forecast too dense while the fallback forecasts far
            worse, and there the correction costs. Where it forecasts too thin (b < 0, as
            under a denser column, where the fallback forecasts worse aloft too) the gate does
            not apply. Default (-0.25, -0.1), chosen on the built-in stress sets and held out
            afterwards (``docs/robustness.md`` s.7, "The skill gate where the network
            forecasts too dense"). None: no gate.
    """

    consistency: float = 0.35
    forecast: float = 1.0
    lag: int = 15
    recover: int = 5
    skill_weight: float = 0.2
    skill_margin: float = 0.1
    activation_load: float = ACTIVATION_LOAD
    bias_gain: float = 0.25
    bias_weight: float = 0.2
    bias_deadzone: float = 0.0
    bias_gain_significant: float = 0.75
    bias_z: tuple[float, float] = (2.5, 4.0)
    bias_skill: tuple[float, float] | None = (-0.05, 0.05)
    bias_skill_dense: tuple[float, float] | None = (-0.25, -0.1)

    def __post_init__(self) -> None:
        for name, low, high in (("bias_z", 0.0, 50.0), ("bias_skill", -5.0, 5.0),
                                ("bias_skill_dense", -5.0, 5.0)):
            value = getattr(self, name)
            if value is None and name != "bias_z":
                continue
            try:
                a, b = (float(v) for v in value)
            except (TypeError, ValueError):
                raise ConfigError(f"guard.{name} = {value!r}: expected two numbers (lo, hi)"
                                  + ("" if name == "bias_z" else " or null")) from None
            if not low <= a < b <= high:
                raise ConfigError(f"guard.{name} = {value!r}: needs {low:g} <= lo < hi <= "
                                  f"{high:g}")
            object.__setattr__(self, name, (a, b))  # a JSON list -> the tuple
        check_range("guard.bias_gain_significant", self.bias_gain_significant, 0.0, 2.0)
        check_range("guard.bias_gain", self.bias_gain, 0.0, 2.0)
        check_range("guard.bias_weight", self.bias_weight, 1e-3, 1.0)
        check_range("guard.bias_deadzone", self.bias_deadzone, 0.0, 5.0)
        check_range("guard.consistency", self.consistency, 0.01, 5.0)
        check_range("guard.forecast", self.forecast, 0.01, 5.0)
        check_range("guard.lag", self.lag, 1, 60, "steps")
        check_range("guard.recover", self.recover, 1, 1000, "steps")
        check_range("guard.skill_weight", self.skill_weight, 1e-3, 1.0)
        check_range("guard.skill_margin", self.skill_margin, 0.0, 5.0)
        check_range("guard.activation_load", self.activation_load, 0.0, 100.0, "m/s^2")


def sensed_drag_lift(measurements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drag and lift magnitudes [m/s^2] from measurement rows (N, 10): the sensed
    aerodynamic acceleration split along and across the Mars-relative velocity."""
    m = np.asarray(measurements, dtype=np.float64)
    v = cartesian_velocity(m[:, :6])
    vhat = v / np.linalg.norm(v, axis=1, keepdims=True)
    a = m[:, 6:9]
    drag = -np.sum(a * vhat, axis=1)
    lift = np.linalg.norm(a + drag[:, None] * vhat, axis=1)
    return drag, lift


class DensityGuard:
    """Per-case switch between a primary and a fallback ``OnboardDensity`` (module doc)."""

    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self.reset(0, None)

    def reset(self, n: int, context: EstimatorContext | None) -> None:
        self.n = int(n)
        self.k_drag = (None if context is None or context.vehicle is None
                       else 2.0 * context.vehicle.ballistic_coefficient)
        self.fallback = np.zeros(n, dtype=bool)
        self.agree = np.zeros(n, dtype=np.int64)
        self.trips = np.zeros(n, dtype=np.int64)
        self.fallback_steps = np.zeros(n, dtype=np.int64)
        self.checked_steps = np.zeros(n, dtype=np.int64)
        self.max_consistency = np.zeros(n)
        self.max_forecast = np.zeros(n)
        # forecast skill: EWMA of |forecast residual| of (primary, fallback) x (lag, 2 lag)
        self.skill = np.zeros((2, 2, n))
        self.scored = np.zeros(n, dtype=np.int64)
        # EWMA of the primary's signed forecast residual at lead ``lag`` (ln, + = too dense)
        self.bias = np.zeros(n)
        self.max_bias = np.zeros(n)
        self.altitude = np.full(n, np.nan)  # at the last check [m]
        # ring buffer of the last 2 lag effective profiles (primary, fallback) on a 2 km grid
        self._ring = np.zeros((2 * self.config.lag, 2, n, _SNAP_ALT.size), dtype=np.float32)
        self._age = np.zeros(n, dtype=np.int64)  # steps recorded per case

    def update(self, measurements: np.ndarray, active: np.ndarray,
               primary: OnboardDensity | Callable[[], OnboardDensity],
               fallback: OnboardDensity | Callable[[], OnboardDensity]) -> None:
        """Check ``primary`` and ``fallback`` (already updated with ``measurements``) against
        the density sensed through drag, and decide which one each case flies. Either may be
        given as a function returning it, called only when some case is checked (guidance
        has started), so that a step before guidance builds neither profile."""
        if self.k_drag is None:
            return  # no vehicle model (unit tests of the bare network): nothing to check
        c = self.config
        m = np.asarray(measurements, dtype=np.float64)
        load = np.linalg.norm(m[:, 6:9], axis=1)
        on = np.flatnonzero(np.asarray(active, bool) & (load >= c.activation_load))
        if on.size == 0:
            return
        mo = m[on]
        drag, _ = sensed_drag_lift(mo)
        h = mo[:, 0] - R_MARS
        self.altitude[on] = h
        with np.errstate(divide="ignore", invalid="ignore"):
            ln_meas = np.log(self.k_drag * drag / mo[:, 3] ** 2)
        # ln of the density each estimator's drag sees, ln rho + ln(drag_scale): the primary at
        # the current altitude, both on the snapshot grid (only what the checks read)
        if callable(primary):
            primary = primary()
        if callable(fallback):
            fallback = fallback()
        scale_p = np.log(primary.drag_scale[on])
        scale_f = np.log(fallback.drag_scale[on])
        g = ONBOARD_GRID
        guard_check(on.astype(np.int64), h, ln_meas, scale_p, scale_f,
                    np.asarray(primary.log_density, dtype=np.float64),
                    np.asarray(fallback.log_density, dtype=np.float64), float(g.start),
                    float(g.step), int(g.count), _SNAP_EVERY, float(_SNAP_ALT[0]),
                    float(_SNAP_ALT[1] - _SNAP_ALT[0]), int(c.lag), float(c.bias_weight),
                    float(c.skill_weight), float(c.skill_margin), float(c.consistency),
                    float(c.forecast), int(c.recover), _MIN_SCORED, self._ring, self._age,
                    self.bias, self.max_bias, self.skill, self.scored, self.fallback,
                    self.agree, self.trips, self.fallback_steps, self.checked_steps,
                    self.max_consistency, self.max_forecast)

    def select(self, primary: OnboardDensity, fallback: OnboardDensity) -> OnboardDensity:
        """The primary's density for the cases that pass, the fallback's for the others."""
        c = self.config
        g: float | np.ndarray = c.bias_gain
        gs = c.bias_gain_significant
        if g > 0.0 and self.bias.size == primary.log_density.shape[0]:
            if gs > 0.0:
                z0, z1 = c.bias_z
                # no check yet (NaN altitude): the top band's sd, and b is 0 there anyway
                sd = np.interp(np.nan_to_num(self.altitude, nan=np.inf), BIAS_SD_ALTITUDE_M,
                               BIAS_SD)
                w = np.clip((np.abs(self.bias) / sd - z0) / (z1 - z0), 0.0, 1.0)
                if c.bias_skill is not None:
                    w = w * self._skill_weight(c.bias_skill)
                g = c.bias_gain + (gs - c.bias_gain) * w
            if c.bias_skill_dense is not None:
                # where the primary forecasts too dense, no correction while the fallback
                # forecasts much worse (a column whose deviation shrinks toward the ground)
                g = g * np.where(self.bias > 0.0, self._skill_weight(c.bias_skill_dense), 1.0)
            shift = g * np.sign(self.bias) * np.maximum(np.abs(self.bias) - c.bias_deadzone,
                                                        0.0)
            primary = OnboardDensity(primary.log_density - shift[:, None],
                                     primary.lift_scale, primary.drag_scale, grid=primary.grid)
        if not self.fallback.any():
            return primary
        f = self.fallback
        return OnboardDensity(
            log_density=np.where(f[:, None], fallback.log_density, primary.log_density),
            lift_scale=np.where(f, fallback.lift_scale, primary.lift_scale),
            drag_scale=np.where(f, fallback.drag_scale, primary.drag_scale),
            grid=primary.grid,
        )

    def _skill_weight(self, gate: tuple[float, float]) -> np.ndarray:
        """Per case, clip((d - s0) / (s1 - s0), 0, 1) with d = skill(primary) -
        skill(fallback) at lead ``lag`` and (s0, s1) = ``gate``; 0 before the skill comparison
        has scored ``_MIN_SCORED`` checks."""
        s0, s1 = gate
        d = self.skill[0, 0] - self.skill[0, 1]
        return np.where(self.scored >= _MIN_SCORED, np.clip((d - s0) / (s1 - s0), 0.0, 1.0),
                        0.0)

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Per-case counters: trips, steps flown on the fallback, steps checked, largest
        residuals of the primary seen."""
        return {
            "guard_trips": self.trips.copy(),
            "guard_fallback_steps": self.fallback_steps.copy(),
            "guard_checked_steps": self.checked_steps.copy(),
            "guard_max_consistency": self.max_consistency.copy(),
            "guard_max_forecast": self.max_forecast.copy(),
            "guard_max_bias": self.max_bias.copy(),
        }


#: Standard deviation of the bias state b (bias_weight 0.2) over the checked steps of the
#: training distribution, per 5 km altitude band (``BIAS_SD_ALTITUDE_M``, the band centres;
#: linear in between, held beyond the ends): the shipped lstm on 400 paper-dispersion cases,
#: seed 11 (no comparison uses it), noiseless and with Table 4 noise alike to the digits
#: given (``scripts/calibrate_guard.py --bias-profile``). Above 45 km b has barely started
#: (the first forecasts fall due there); the 40-45 km value is held.
BIAS_SD_ALTITUDE_M = np.array([7.5, 12.5, 17.5, 22.5, 27.5, 32.5, 37.5, 42.5]) * 1e3
BIAS_SD = np.array([0.034, 0.041, 0.050, 0.058, 0.067, 0.075, 0.092, 0.104])
#: Forecast checks at both leads before the skill comparison may switch a case.
_MIN_SCORED = 3
#: Forecast snapshots keep every 4th node of ``ONBOARD_GRID`` (2 km): 0..160 km.
_SNAP_EVERY = 4
_SNAP_ALT = ONBOARD_GRID.values[::_SNAP_EVERY]


class GuardedEstimator(Estimator):
    """Any primary estimator behind a :class:`DensityGuard`, with the fading-memory filter as
    the fallback (``fallback`` to choose another estimator that needs no truth)."""

    name = "guarded"

    def __init__(self, primary: Estimator, fallback: Estimator | None = None,
                 config: GuardConfig | None = None) -> None:
        from rhoguide.estimators.classical import FadingMemoryEstimator

        if primary.needs_truth:
            raise ValueError(f"the guard checks onboard estimators; {primary.name!r} reads "
                             "the truth")
        self.primary = primary
        self.fallback = fallback if fallback is not None else FadingMemoryEstimator()
        self.guard = DensityGuard(config)
        self._primary_od: OnboardDensity | None = None

    def reset(self, n: int, context: EstimatorContext) -> None:
        self.primary.reset(n, context)
        self.fallback.reset(n, context)
        self.guard.reset(n, context)
        self._primary_od = None

    def update(self, measurements: np.ndarray, active: np.ndarray) -> None:
        self.primary.update(measurements, active)
        self.fallback.update(measurements, active)
        self._primary_od = self.primary.density()
        self.guard.update(measurements, active, self._primary_od, self.fallback.density())

    def density(self) -> OnboardDensity:
        od = self._primary_od if self._primary_od is not None else self.primary.density()
        return self.guard.select(od, self.fallback.density())

    def diagnostics(self) -> dict[str, np.ndarray]:
        return self.guard.diagnostics()
