"""FNPEG bank-angle guidance (Lu 2014; paper section III.B), batched over cases.

Longitudinal channel: solve for sigma0 so that the predicted range-to-go at the final energy
is zero (``_predictor.solve_batch``). Lateral channel: bank reversals when the heading error
leaves a velocity-dependent deadband. Guidance sees only the navigation state and an
``OnboardDensity`` from an estimator; it never sees the truth atmosphere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rhoguide.constants import DEG, G_EARTH, OMEGA_MARS, R_MARS, TIME_SCALE, VELOCITY_SCALE
from rhoguide.errors import ConfigError, check_range
from rhoguide.estimators.base import OnboardDensity
from rhoguide.frames import great_circle, wrap_angle
from rhoguide.guidance._predictor import solve_batch
from rhoguide.mission import Mission
from rhoguide.vehicle import Vehicle


@dataclass(frozen=True)
class GuidanceConfig:
    """FNPEG parameters (paper Table 6 and DESIGN s.1, s.4). Angles in radians.

    Attributes:
        sigma_final: bank magnitude at the final energy (paper: 70 deg).
        stop_rule: "miss" stops when |z| <= tolerance with z the predicted range-to-go in
            radians of central angle (default 1e-6 rad = 3.4 m); "paper" uses the paper's
            |z dz/dsigma0| <= tolerance with z and sigma0 in radians (the paper's 1e-6 accepts
            a 1.2 km predicted miss at guidance start: DESIGN s.1).
        tolerance: see ``stop_rule``.
        max_iterations: corrector iterations per call.
        energy_step: largest predictor step in FNPEG energy (DESIGN s.4: 0.005 -> ~120 steps,
            predicted range within 10 m of a fine reference).
        fd_step: finite-difference step for the first derivative dz/dsigma0.
        deadband_initial, deadband_final: heading-error deadband at entry and final speed,
            linear in speed (paper Table 6: 2.0 and 1.5 deg).
        reversal_cutoff: no reversals within this range of the target [m] (DESIGN s.4).
        freeze_fraction: freeze the bank profile for the last fraction of the entry-to-final
            energy span, where dz/dsigma0 -> 0 (DESIGN s.4).
        activation_load: guidance runs once the sensed aerodynamic load reaches this [m/s^2]
            (0.15 g, DESIGN s.1).
        initial_bank: bank held before guidance starts.
        rotation: use the rotation-aware predictor instead of the paper's planar one.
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
    activation_load: float = 0.15 * G_EARTH
    initial_bank: float = 90.0 * DEG
    rotation: bool = False
    ceiling: float = 200e3

    def __post_init__(self) -> None:
        check_range("guidance.sigma_final", self.sigma_final / DEG, 0.0, 180.0, "deg")
        check_range("guidance.initial_bank", self.initial_bank / DEG, -180.0, 180.0, "deg")
        check_range("guidance.tolerance", self.tolerance, 1e-15, 1e-1)
        check_range("guidance.max_iterations", self.max_iterations, 1, 100)
        check_range("guidance.energy_step", self.energy_step, 1e-5, 0.1)
        check_range("guidance.freeze_fraction", self.freeze_fraction, 0.0, 0.5)
        if self.stop_rule not in ("miss", "paper"):
            raise ConfigError(f"guidance.stop_rule = {self.stop_rule!r}: allowed 'miss', 'paper'")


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
        frozen = (self._ef - e) < c.freeze_fraction * (self._ef - self._e_entry)
        frozen &= np.isfinite(self.e0)
        solve = calls & ~frozen
        sidx = np.flatnonzero(solve)
        if sidx.size:
            y0 = np.stack([r / R_MARS, lon, lat, v / VELOCITY_SCALE, gam, psi], axis=1)
            out_sig = self.sigma0.copy()
            out_z = np.full(len(r), np.nan)
            npred = np.zeros(len(r), dtype=np.int64)
            flag = np.zeros(len(r), dtype=np.int64)
            solve_batch(
                sidx.astype(np.int64), self.sigma0, self.sign, y0, s_togo, e, self._ef,
                c.sigma_final, density.log_density, density.grid.start, density.grid.step,
                density.lift_scale, density.drag_scale, self.vehicle.lift_to_drag,
                R_MARS / (2.0 * self.vehicle.ballistic_coefficient), R_MARS,
                OMEGA_MARS * TIME_SCALE, m.target_longitude, m.target_latitude,
                c.energy_step, c.ceiling, 1 if c.rotation else 0,
                0 if c.stop_rule == "miss" else 1, c.tolerance, c.max_iterations, c.fd_step,
                out_sig, out_z, npred, flag,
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
        mag = self.sigma0 + frac * (c.sigma_final - self.sigma0)
        # lateral channel: reversal when the heading error leaves the deadband
        dpsi = wrap_angle(psi - az_t)
        outside = np.abs(dpsi) >= self.deadband(v)
        allowed = s_togo * R_MARS > c.reversal_cutoff
        want = np.where(dpsi >= 0.0, 1.0, -1.0)
        flip = calls & outside & allowed & (want != self.sign)
        self.reversals[flip] += 1
        self.sign[flip] = want[flip]
        self.calls[idx] += 1
        self.bank[idx] = (self.sign * mag)[idx]
        return self.bank
