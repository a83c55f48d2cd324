"""FNPEG bank-angle guidance (Lu 2014; paper section III.B), batched over cases.

Longitudinal channel: solve for sigma0 so that the predicted range-to-go at the final energy
is zero (``_predictor.solve_batch``). Lateral channel, two choices (``GuidanceConfig.lateral``):
``deadband`` (the paper's): bank reversals when the heading error leaves a velocity-dependent
deadband; ``predictive``: the rotation-aware predictor predicts the final crossrange for a
reversal now and the bank sign is reversed at the last guidance call before the reversal
that nulls it (``_predictor.lateral_batch``; docs/guidance.md). Guidance sees only the
navigation state and an ``OnboardDensity`` from an estimator; it never sees the truth
atmosphere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rhoguide.constants import (
    ACTIVATION_LOAD,
    DEG,
    G0_MARS,
    OMEGA_MARS,
    R_MARS,
    TIME_SCALE,
    VELOCITY_SCALE,
)
from rhoguide.errors import ConfigError, check_range
from rhoguide.estimators.base import OnboardDensity
from rhoguide.frames import great_circle, wrap_angle
from rhoguide.guidance._lateral import lateral_flips
from rhoguide.guidance._predictor import solve_batch_planned
from rhoguide.mission import Mission
from rhoguide.vehicle import Vehicle

#: ``GuidanceConfig.lateral`` values.
LATERAL_MODES = ("deadband", "predictive")
#: Default reversal limit of the predictive mode (docs/results.md: 3 against 2 and 4).
PREDICTIVE_MAX_REVERSALS = 3
#: Fields added with the predictive lateral channel (campaigns stored before them flew the
#: defaults; ``rhoguide.campaign.storage.check_resume`` backfills them on resume).
ADDED_FIELDS = ("lateral", "max_reversals", "lateral_margin", "lateral_bias",
                "lateral_bias_last", "lateral_iterations", "lateral_skip",
                "predictive_reversal_cutoff",
                "predictive_freeze_fraction", "predictive_sigma_final",
                "lateral_energy_step", "lateral_step_drag", "predictive_bank_margin",
                "lateral_skip_sigma", "lateral_turn", "lateral_last_min")
#: Added fields whose default is not what campaigns stored before them flew: the value they
#: flew, which resuming such a campaign reads (so it cannot resume under the new default).
#: Before the drag-scaled crossrange step the predictions stepped a uniform 0.005; before
#: the sigma0 trigger no prediction was skipped; before the turn states X_hold was its own
#: prediction.
ADDED_FIELDS_FLOWN: dict[str, float | int | str] = {
    "predictive_bank_margin": 0.0, "lateral_energy_step": 0.005, "lateral_step_drag": 0.0,
    "lateral_skip": 0, "lateral_skip_sigma": 0.0, "lateral_turn": "exact",
    "lateral_last_min": 0.0}
#: Fields that act only in the predictive mode (the deadband flies the same without them).
PREDICTIVE_ONLY_FIELDS = tuple(f for f in ADDED_FIELDS if f not in ("lateral", "max_reversals"))
#: ``GuidanceConfig.lateral_turn`` values.
LATERAL_TURNS = ("linear", "exact")


@dataclass(frozen=True)
class GuidanceConfig:
    """FNPEG parameters (paper Table 6 and docs/design.md s.1, s.4). Angles in radians.

    Attributes:
        sigma_final: bank magnitude at the final energy (paper: 70 deg).
        stop_rule: "miss" stops when |z| <= tolerance with z the predicted range-to-go in
            radians of central angle (default 1e-6 rad = 3.4 m); "paper" uses the paper's
            |z dz/dsigma0| <= tolerance in the paper's units, z and sigma0 in degrees
            (``kernel_tolerance``: 180/pi = 57x tighter in z than the same product in
            radians, which accepted a 1.2 km predicted miss at guidance start: docs/design.md s.1).
        tolerance: see ``stop_rule``.
        max_iterations: corrector iterations per call.
        energy_step: largest predictor step in FNPEG energy (docs/design.md s.4: 0.005 -> ~120
        steps,
            predicted range within 10 m of a fine reference).
        fd_step: finite-difference step for the first derivative dz/dsigma0.
        deadband_initial, deadband_final: heading-error deadband at entry and final speed,
            linear in speed (paper Table 6: 2.0 and 1.5 deg).
        reversal_cutoff: no reversals within this range of the target [m] (docs/design.md s.4).
        freeze_fraction: freeze the bank profile for the last fraction of the entry-to-final
            energy span, where dz/dsigma0 -> 0 (docs/design.md s.4).
        activation_load: guidance runs once the sensed aerodynamic load reaches this [m/s^2]
            (0.15 g, docs/design.md s.1).
        initial_bank: bank held before guidance starts.
        rotation: use the rotation-aware predictor instead of the paper's planar one.
        ceiling: a prediction climbing above this altitude [m] is a skip-out.
        lateral: "deadband" (the paper's heading-error deadband) or "predictive" (reversals
            scheduled on the predicted final crossrange; docs/guidance.md).
        max_reversals: most bank reversals per entry; None: the mode's default (deadband: no
            limit, as in the paper; predictive: 3). In predictive mode the last allowed
            reversal is timed to the nearest guidance call instead of the call before the
            null.
        lateral_margin: predictive mode: every reversal but the last allowed one is made once
            reversing leaves a predicted overshoot of at most this [m] in the new turn
            direction, so that drift either way stays correctable by a later reversal.
        lateral_bias: predictive mode: every reversal but the last allowed one aims for a
            predicted overshoot of this fraction of the turn still to come after it (half
            the difference between the predicted final crossrange of reversing now and of
            never reversing), since the flown turn falls short of the predicted one with
            imperfect density knowledge: the bank magnitude that the longitudinal channel
            flies later strays from the predicted profile (to 0 or 180 deg where it
            saturates near the end), and |sin(sigma)| is largest near 90 deg
            (docs/guidance.md).
        lateral_bias_last: the fraction of ``lateral_margin`` and ``lateral_bias`` kept for the
            last allowed reversal (0: it aims at the null; measured in docs/results.md).
        lateral_last_min: predictive mode: the last allowed reversal is made only where it
            takes more than this [m] off the predicted final crossrange (|X_hold| - |X_rev|;
            X_hold from the turn states at no extra cost), since a reversal that gains a few
            metres against a downrange error of some 200 m is not worth flying. Default
            25 m: on 1000 paper cases of seed 11 the LSTM's reversals 2.68 -> 2.57 at +0.1 m
            of mean miss (50 m: 2.50, +0.7 m; 100 m: 2.39, +3.1 m); the oracle's last
            reversals all gain more (docs/results.md). 0: always.
        lateral_iterations: predictive mode: Illinois steps for the energy of the planned
            reversal (0: none); the rotating longitudinal predictor flies the planned
            reversal (``rotation=True``; the planar predictor does not see the bank sign).
        lateral_skip: predictive mode: at most this many guidance calls pass between
            crossrange predictions while the reversal point, extrapolated at the current
            rate, is more than twice as many calls away (never in the last 10 % of the
            energy span), unless ``lateral_skip_sigma`` cancels the skip; 0: predict at
            every call. Default 8 (docs/results.md, "Cost": with the trigger the misses of
            2000 paper cases are those of predicting at every call to 0.1 m in mean).
        lateral_skip_sigma: predictive mode: a skipped case predicts anyway once the
            longitudinal solve has moved sigma0 by more than this [rad] since its last
            crossrange prediction (a new density estimate moves the reversal point: without
            the trigger, skipping cost the LSTM 0.214 -> 0.254 km mean on 2000 cases);
            0: no trigger. Default 1 deg.
        lateral_turn: predictive mode: how X_hold (the final crossrange of never reversing,
            which enters only the bias margin) is had: "linear" (default) from turn states
            carried by the X_rev prediction, X_rev minus twice the crossrange that the
            lateral lift makes along it (first order in the heading change: 2.7 % mean,
            7 % p99 error in the turn on dispersed oracle flights), so one integration per
            prediction instead of two; "exact": its own prediction. The planned reversal
            (``lateral_iterations`` > 0) always predicts X_hold.
        predictive_reversal_cutoff, predictive_freeze_fraction, predictive_sigma_final:
            ``reversal_cutoff``, ``freeze_fraction`` and ``sigma_final`` of the predictive
            mode (measured in docs/results.md: no cut-off, the same 2 % freeze, 90 deg final
            bank).
        predictive_bank_margin: predictive mode: the corrector's sigma0 is kept within
            [m, 180 deg - m] [rad], [0, 45] deg, so that a longitudinal solve that saturates
            (full lift up or down, no lateral force) still leaves sin(m) of the lift for the
            crossrange; the deadband mode keeps the paper's [0, 180] deg. Default 15 deg
            (docs/guidance.md, "Bank margin").
        lateral_energy_step: predictive mode: largest RK4 step in FNPEG energy of the
            crossrange predictions (X_rev, X_hold), coarser than ``energy_step`` to keep the
            channel's cost down.
        lateral_step_drag: predictive mode: the crossrange predictions step
            ``energy_step * D / lateral_step_drag`` with D the predicted drag [m/s^2], within
            [``energy_step``, ``lateral_energy_step``] (in energy the rates scale as 1/D);
            0: the uniform ``lateral_energy_step``. The defaults (0.04, 2 m/s^2) keep the
            predicted crossrange within 16 m mean, 66 m max of the uniform 0.005 step over
            the guided flight (60 dispersed cases), where the uniform 0.02 is off by up to
            1.4 km at guidance start; the crossrange moves some 350 m per second of turn,
            so that shifts a reversal by under a fifth of a call (docs/results.md, "Cost").
        predictor_energy_step, predictor_step_drag: the longitudinal (planar) predictor's
            drag-scaled step: ``energy_step * D / predictor_step_drag`` within
            [``energy_step``, ``predictor_energy_step``], D the drag at the step's start
            [m/s^2]; 0: the uniform ``energy_step``. The defaults (0.02, 4 m/s^2) take
            1.5-1.6x less CPU per case and move the miss by under 0.5 m mean (300 LSTM cases)
            and the oracle's downrange by 0.3 m (docs/results.md, "Second round"). The
            rotating predictor (``rotation=True``) keeps the uniform step.
    """

    sigma_final: float = 70.0 * DEG
    stop_rule: str = "miss"
    tolerance: float = 1e-6
    max_iterations: int = 15
    energy_step: float = 0.005
    fd_step: float = 0.5 * DEG
    deadband_initial: float = 2.0 * DEG
    deadband_final: float = 1.5 * DEG
    reversal_cutoff: float = 10e3
    freeze_fraction: float = 0.02
    activation_load: float = ACTIVATION_LOAD
    initial_bank: float = 90.0 * DEG
    rotation: bool = False
    ceiling: float = 200e3
    lateral: str = "deadband"
    max_reversals: int | None = None
    lateral_margin: float = 0.0
    lateral_bias: float = 0.3
    lateral_bias_last: float = 0.0
    lateral_iterations: int = 0
    lateral_skip: int = 8
    lateral_skip_sigma: float = 1.0 * DEG
    lateral_turn: str = "linear"
    lateral_last_min: float = 25.0
    predictive_reversal_cutoff: float = 0.0
    predictive_freeze_fraction: float = 0.02
    predictive_sigma_final: float = 90.0 * DEG
    predictive_bank_margin: float = 15.0 * DEG
    lateral_energy_step: float = 0.04
    lateral_step_drag: float = 2.0
    predictor_energy_step: float = 0.02
    predictor_step_drag: float = 4.0

    @property
    def kernel_tolerance(self) -> float:
        """``tolerance`` in the corrector's units (z and sigma0 in radians). For the paper's
        rule the product |z dz/dsigma0| in degrees is (180/pi) times the product in radians
        (dz/dsigma0 is a ratio of two angles: the same in both units), so its tolerance is
        ``tolerance * pi / 180`` in radians."""
        return self.tolerance if self.stop_rule == "miss" else self.tolerance * DEG

    def __post_init__(self) -> None:
        check_range("guidance.sigma_final", self.sigma_final / DEG, 0.0, 180.0, "deg")
        check_range("guidance.initial_bank", self.initial_bank / DEG, -180.0, 180.0, "deg")
        check_range("guidance.tolerance", self.tolerance, 1e-15, 1e-1)
        check_range("guidance.max_iterations", self.max_iterations, 1, 100)
        check_range("guidance.energy_step", self.energy_step, 1e-5, 0.1)
        check_range("guidance.lateral_energy_step", self.lateral_energy_step, 1e-5, 0.1)
        check_range("guidance.lateral_step_drag", self.lateral_step_drag, 0.0, 1000.0, "m/s^2")
        check_range("guidance.predictor_energy_step", self.predictor_energy_step, 1e-5, 0.1)
        check_range("guidance.predictor_step_drag", self.predictor_step_drag, 0.0, 1000.0,
                    "m/s^2")
        check_range("guidance.freeze_fraction", self.freeze_fraction, 0.0, 0.5)
        if self.stop_rule not in ("miss", "paper"):
            raise ConfigError(f"guidance.stop_rule = {self.stop_rule!r}: allowed 'miss', 'paper'")
        if self.lateral not in LATERAL_MODES:
            raise ConfigError(f"guidance.lateral = {self.lateral!r}: allowed "
                              + ", ".join(repr(m) for m in LATERAL_MODES))
        for name in ("max_reversals", "lateral_iterations", "lateral_skip"):
            v = getattr(self, name)
            if name == "max_reversals" and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ConfigError(f"guidance.{name} must be an integer, got {v!r}")
        if self.max_reversals is not None:
            check_range("guidance.max_reversals", self.max_reversals, 0, 1000)
        check_range("guidance.lateral_iterations", self.lateral_iterations, 0, 20)
        check_range("guidance.lateral_skip", self.lateral_skip, 0, 100)
        check_range("guidance.lateral_skip_sigma", self.lateral_skip_sigma / DEG, 0.0, 180.0,
                    "deg")
        if self.lateral_turn not in LATERAL_TURNS:
            raise ConfigError(f"guidance.lateral_turn = {self.lateral_turn!r}: allowed "
                              + ", ".join(repr(m) for m in LATERAL_TURNS))
        check_range("guidance.lateral_margin", self.lateral_margin, 0.0, 100e3, "m")
        check_range("guidance.lateral_last_min", self.lateral_last_min, 0.0, 100e3, "m")
        check_range("guidance.lateral_bias", self.lateral_bias, 0.0, 1.0)
        check_range("guidance.lateral_bias_last", self.lateral_bias_last, 0.0, 1.0)
        check_range("guidance.reversal_cutoff", self.reversal_cutoff, 0.0, 1e6, "m")
        check_range("guidance.predictive_reversal_cutoff", self.predictive_reversal_cutoff,
                    0.0, 1e6, "m")
        check_range("guidance.predictive_freeze_fraction", self.predictive_freeze_fraction,
                    0.0, 0.5)
        check_range("guidance.predictive_sigma_final", self.predictive_sigma_final / DEG,
                    0.0, 180.0, "deg")
        check_range("guidance.predictive_bank_margin", self.predictive_bank_margin / DEG,
                    0.0, 45.0, "deg")
        if self.lateral == "predictive":
            m = self.predictive_bank_margin
            if not m <= self.predictive_sigma_final <= np.pi - m:
                raise ConfigError(
                    f"guidance.predictive_sigma_final = {self.predictive_sigma_final / DEG:g} "
                    f"deg: must lie inside the bank range that predictive_bank_margin = "
                    f"{m / DEG:g} deg leaves, [{m / DEG:g}, {180.0 - m / DEG:g}] deg")

    @property
    def active_max_reversals(self) -> int:
        """The reversal limit of the selected lateral mode (deadband default: none)."""
        if self.max_reversals is not None:
            return int(self.max_reversals)
        return PREDICTIVE_MAX_REVERSALS if self.lateral == "predictive" else 1_000_000

    @property
    def active_sigma_final(self) -> float:
        """The final bank magnitude [rad] of the selected lateral mode."""
        return (self.predictive_sigma_final if self.lateral == "predictive"
                else self.sigma_final)

    @property
    def active_reversal_cutoff(self) -> float:
        """The reversal cut-off [m] of the selected lateral mode."""
        return (self.predictive_reversal_cutoff if self.lateral == "predictive"
                else self.reversal_cutoff)

    @property
    def active_bank_bounds(self) -> tuple[float, float]:
        """The range [rad] of the corrector's sigma0 in the selected lateral mode: [0, pi]
        for the deadband (the paper's), [m, pi - m] with ``predictive_bank_margin`` m for the
        predictive channel, so that a saturated longitudinal solve leaves the lateral
        channel sin(m) of the lift to null the crossrange with."""
        if self.lateral == "predictive":
            return self.predictive_bank_margin, float(np.pi) - self.predictive_bank_margin
        return 0.0, float(np.pi)

    @property
    def active_freeze_fraction(self) -> float:
        """The terminal freeze fraction of the selected lateral mode."""
        return (self.predictive_freeze_fraction if self.lateral == "predictive"
                else self.freeze_fraction)


class FNPEG:
    """Stateful batched FNPEG: ``reset(n)``, then ``command(nav, density, calls)`` at 1 Hz."""

    def __init__(self, mission: Mission, vehicle: Vehicle, config: GuidanceConfig | None = None):
        self.mission = mission
        self.vehicle = vehicle
        self.config = config or GuidanceConfig()
        c = self.config
        self._ef = mission.final_energy
        self._e_entry = mission.entry_energy
        v0, vf = mission.entry_speed, mission.target_speed
        self._db_slope = (c.deadband_initial - c.deadband_final) / (v0 - vf)
        self._db_offset = c.deadband_final - self._db_slope * vf
        self.reset(0)

    def reset(self, n: int) -> None:
        c = self.config
        self.sigma0 = np.full(n, abs(c.initial_bank))  # last solved sigma0 magnitude
        self.e0 = np.full(n, np.nan)  # energy at the last solve
        self.sign = np.where(c.initial_bank < 0, -1.0, 1.0) * np.ones(n)
        self.bank = self.sign * abs(c.initial_bank)
        self.calls = np.zeros(n, dtype=np.int64)
        self.reversals = np.zeros(n, dtype=np.int64)
        self.predictions = np.zeros(n, dtype=np.int64)
        self.first_sigma0 = np.full(n, np.nan)
        self.failed = np.zeros(n, dtype=bool)
        self.last_z = np.full(n, np.nan)
        self.slope = np.full(n, np.nan)  # last dz/dsigma0 of the corrector (warm start)
        # predictive lateral channel [rad of central angle, + right of the target's line]:
        self.cross_reverse = np.full(n, np.nan)  # final crossrange if reversing at this call
        self.cross_hold = np.full(n, np.nan)  # ... holding the current sign (iterations > 0)
        self.reversal_energy = np.full(n, np.inf)  # planned reversal energy (inf: none)
        self.first_cross_hold = np.full(n, np.nan)  # cross_hold at the first guidance call
        self._cross_prev = np.full(n, np.nan)  # cross_reverse at the last prediction, same sign
        self._prev_call = np.zeros(n, dtype=np.int64)  # guidance call of that prediction
        self._skip = np.zeros(n, dtype=np.int64)  # calls left before the next prediction
        self._sig_pred = np.full(n, np.nan)  # sigma0 at the last crossrange prediction

    @property
    def activation_load(self) -> float:
        """Sensed load [m/s^2] from which guidance runs (``GuidanceConfig.activation_load``)."""
        return self.config.activation_load

    def deadband(self, speed: np.ndarray) -> np.ndarray:
        return self._db_slope * speed + self._db_offset

    def command(self, nav: np.ndarray, density: OnboardDensity, calls: np.ndarray) -> np.ndarray:
        """Update and return the bank command (N,) [rad] for cases with ``calls`` True.

        nav: (N, 6) spherical navigation state (r, lon, lat, V, gamma, psi).
        """
        c = self.config
        m = self.mission
        idx = np.flatnonzero(calls)
        if idx.size == 0:
            return self.bank
        r, lon, lat, v, gam, psi = (nav[:, k] for k in range(6))
        e = R_MARS / r - 0.5 * (v / VELOCITY_SCALE) ** 2
        s_togo, az_t = great_circle(lon, lat, m.target_longitude, m.target_latitude)
        frozen = (self._ef - e) < c.active_freeze_fraction * (self._ef - self._e_entry)
        frozen &= np.isfinite(self.e0)
        solve = calls & ~frozen
        sidx = np.flatnonzero(solve)
        y0 = np.stack([r / R_MARS, lon, lat, v / VELOCITY_SCALE, gam, psi], axis=1)
        kd_args = (density.log_density, density.grid.start, density.grid.step,
                   density.lift_scale, density.drag_scale, self.vehicle.lift_to_drag,
                   R_MARS / (2.0 * self.vehicle.ballistic_coefficient), R_MARS,
                   OMEGA_MARS * TIME_SCALE, m.target_longitude, m.target_latitude,
                   c.energy_step, c.ceiling)
        if sidx.size:
            out_sig = self.sigma0.copy()
            out_z = np.full(len(r), np.nan)
            npred = np.zeros(len(r), dtype=np.int64)
            flag = np.zeros(len(r), dtype=np.int64)
            # the planned reversal (predictive mode) enters the rotating predictor only
            erev = np.where(np.isfinite(self.reversal_energy), self.reversal_energy,
                            self._ef + 1.0)
            solve_batch_planned(
                sidx.astype(np.int64), self.sigma0, self.sign, erev, y0, s_togo, e, self._ef,
                c.active_sigma_final, *kd_args, 1 if c.rotation else 0,
                0 if c.stop_rule == "miss" else 1, c.kernel_tolerance, c.max_iterations,
                c.fd_step,
                out_sig, out_z, npred, flag, self.slope, c.predictor_energy_step,
                c.predictor_step_drag / G0_MARS, *c.active_bank_bounds,
            )
            bad = flag[sidx] == 3
            self.failed[sidx[bad]] = True
            good = sidx[~bad]
            self.sigma0[good] = out_sig[good]
            self.e0[good] = e[good]
            self.last_z[sidx] = out_z[sidx]
            self.predictions[sidx] += npred[sidx]
            first = good[np.isnan(self.first_sigma0[good])]
            self.first_sigma0[first] = out_sig[first]
        # bank magnitude from the (possibly frozen) linear-in-energy profile
        e0 = np.where(np.isfinite(self.e0), self.e0, e)
        frac = np.clip((e - e0) / (self._ef - e0), 0.0, 1.0)
        mag = self.sigma0 + frac * (c.active_sigma_final - self.sigma0)
        allowed = (s_togo * R_MARS > c.active_reversal_cutoff) & (
            self.reversals < c.active_max_reversals)
        if c.lateral == "predictive":
            flip = self._predictive_flips(calls & ~self.failed, allowed, y0, e, e0, kd_args)
        else:
            # lateral channel: reversal when the heading error leaves the deadband
            dpsi = wrap_angle(psi - az_t)
            outside = np.abs(dpsi) >= self.deadband(v)
            want = np.where(dpsi >= 0.0, 1.0, -1.0)
            flip = calls & outside & allowed & (want != self.sign)
        self.reversals[flip] += 1
        self.sign[flip] = -self.sign[flip]
        self.calls[idx] += 1
        self.bank[idx] = (self.sign * mag)[idx]
        return self.bank

    def _predictive_flips(self, cand: np.ndarray, allowed: np.ndarray, y0: np.ndarray,
                          e: np.ndarray, e0: np.ndarray, kd_args: tuple) -> np.ndarray:
        """Predictive lateral channel: which of the ``cand`` cases (those ``allowed`` a
        reversal: outside the cut-off, below the limit) reverse at this call; the rule, the
        prediction skipping and the X_hold choice are ``_lateral.lateral_flips``'s."""
        c = self.config
        flip = np.zeros(len(e), dtype=bool)
        # X_hold: its own prediction ("exact", and always for the planned reversal), or from
        # the turn states that the X_rev prediction carries ("linear", docs/guidance.md)
        hold_mode = 1 if (c.lateral_turn == "exact" or c.lateral_iterations > 0) else 2
        lat_args = kd_args[:11] + (c.lateral_energy_step,) + kd_args[12:]
        lateral_flips(cand, allowed, self.calls, self.reversals, c.active_max_reversals,
                      self.sigma0, e0, self.sign, y0, e, self._ef, c.active_sigma_final,
                      *lat_args, hold_mode, c.lateral_iterations, c.lateral_margin / R_MARS,
                      c.lateral_bias, c.lateral_bias_last, c.lateral_last_min / R_MARS,
                      c.lateral_skip,
                      c.lateral_skip_sigma, self._e_entry, c.energy_step,
                      c.lateral_step_drag / G0_MARS, self._skip, self._sig_pred,
                      self._cross_prev, self._prev_call, self.cross_reverse, self.cross_hold,
                      self.reversal_energy, self.first_cross_hold, self.predictions, flip)
        return flip
