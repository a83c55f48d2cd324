"""Closed-loop, batched, lock-step entry simulation.

All cases of a chunk advance together between 1 Hz guidance calls: truth propagation (numba
RK4 through each case's truth table), then one measurement row per case for the estimator
(batched: a neural estimator steps every case in one call), then one batched FNPEG call for
the cases whose sensed load has reached the activation threshold. Every case carries a status
code, so one bad case never stops a chunk.

The truth atmosphere is used here and only here (plus the declared-exception estimators,
which get it through ``EstimatorContext.truth``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from rhoguide.atmosphere.base import AtmosphereTable
from rhoguide.constants import G_EARTH, R_MARS
from rhoguide.dynamics import eom
from rhoguide.dynamics.eom import propagate
from rhoguide.dynamics.measure import measure_rows
from rhoguide.dynamics.threads import single_blas_thread
from rhoguide.errors import ConfigError, check_range
from rhoguide.estimators.base import Estimator, EstimatorContext
from rhoguide.frames import cartesian_to_spherical, great_circle
from rhoguide.guidance.base import Guidance
from rhoguide.guidance.fnpeg import FNPEG, GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.sensors import N_FEATURES, NoiseModel
from rhoguide.vehicle import Vehicle


class Status(IntEnum):
    """Per-case outcome. LANDED: reached the target energy (the paper's end condition)."""

    LANDED = eom.LANDED
    SKIP_OUT = eom.SKIP_OUT
    CRASHED = eom.CRASHED
    TIMEOUT = eom.TIMEOUT
    GUIDANCE_FAILURE = eom.GUIDANCE_FAILURE
    NUMERICAL_FAILURE = eom.NUMERICAL_FAILURE

    @classmethod
    def names(cls) -> dict[int, str]:
        """Code -> name, the one spelling used in JSON, files and figures: the member name in
        lower case (``landed``, ``skip_out``, ``crashed``, ``timeout``, ``guidance_failure``,
        ``numerical_failure``), as in the CF ``flag_meanings`` of ``cases.nc``."""
        return {int(s): s.name.lower() for s in cls}


@dataclass(frozen=True)
class SimulationSettings:
    """Integration settings.

    dt: truth RK4 step [s]. Measured (tests/test_dynamics.py): RK4 is 4th order here; at
        0.1 s the final position differs from a 0.0125 s reference by well under 1 m.
    guidance_period: guidance and measurement period [s] (paper: 1 Hz).
    max_time: abort a case after this flight time [s].
    floor: crash altitude [m]; ceiling: skip-out altitude when climbing [m].
    """

    dt: float = 0.1
    guidance_period: float = 1.0
    max_time: float = 600.0
    floor: float = 0.0
    ceiling: float = 200e3

    def __post_init__(self) -> None:
        check_range("simulation.dt", self.dt, 1e-4, 1.0, "s")
        check_range("simulation.guidance_period", self.guidance_period, self.dt, 10.0, "s")
        check_range("simulation.max_time", self.max_time, 1.0, 1e5, "s")
        n = self.guidance_period / self.dt
        if abs(n - round(n)) > 1e-9:
            raise ConfigError("simulation.guidance_period must be a multiple of simulation.dt")


@dataclass
class SimulationResult:
    """Per-case outcomes (SI). range_to_go > 0: undershoot (short of the target);
    crossrange > 0: right of the entry-to-target great circle.

    EDL quantities: ``peak_heat_rate`` [W/m^2] and ``heat_load`` [J/m^2] (convective
    stagnation point, Sutton-Graves with ``constants.SUTTON_GRAVES_K_MARS`` and
    ``Vehicle.nose_radius``), ``peak_dynamic_pressure`` [Pa] (all sampled at every RK4 step),
    ``final_mach`` and ``final_dynamic_pressure`` [Pa] at termination."""

    status: np.ndarray
    final_state: np.ndarray
    range_to_go: np.ndarray
    crossrange: np.ndarray
    miss: np.ndarray
    final_altitude: np.ndarray
    final_speed: np.ndarray
    peak_load_g: np.ndarray
    guidance_calls: np.ndarray
    reversals: np.ndarray
    time_of_flight: np.ndarray
    first_sigma0: np.ndarray
    predictions: np.ndarray
    peak_heat_rate: np.ndarray | None = None
    heat_load: np.ndarray | None = None
    peak_dynamic_pressure: np.ndarray | None = None
    final_mach: np.ndarray | None = None
    final_dynamic_pressure: np.ndarray | None = None
    # recorded at 1 Hz when record=True (NaN beyond each case's length)
    time: np.ndarray | None = None
    features: np.ndarray | None = None
    features_measured: np.ndarray | None = None
    nav: np.ndarray | None = None
    bank: np.ndarray | None = None
    density_truth: np.ndarray | None = None
    density_onboard: np.ndarray | None = None
    heat_load_history: np.ndarray | None = None
    mach: np.ndarray | None = None
    length: np.ndarray | None = None
    guidance_start: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def _row_interp(table: np.ndarray, h0: float, dh: float, h: np.ndarray) -> np.ndarray:
    """Row-wise linear interpolation of table (N, M) at h (N,), linear extrapolation."""
    m = table.shape[1]
    u = (h - h0) / dh
    i = np.clip(np.floor(u).astype(np.int64), 0, m - 2)
    f = u - i
    rows = np.arange(table.shape[0])
    return table[rows, i] + f * (table[rows, i + 1] - table[rows, i])


def measure(x: np.ndarray, bank: np.ndarray, logrho: np.ndarray, logp: np.ndarray,
            sound: np.ndarray, h0: float, dh: float, vehicle: Vehicle,
            aero: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The noiseless measurement rows (N, 10) of Mars-fixed states x (N, 6); ``aero``: the
    per-row truth (ballistic coefficient [kg/m^2], L/D) where they differ from ``vehicle``.
    One numba pass (``dynamics.measure.measure_rows``, what the closed loop calls)."""
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty((x.shape[0], N_FEATURES))
    beta, ld = ((vehicle.ballistic_coefficient, vehicle.lift_to_drag) if aero is None
                else aero)
    measure_rows(x, np.ascontiguousarray(bank, dtype=float), np.arange(x.shape[0]),
                 np.ascontiguousarray(logrho), np.ascontiguousarray(logp),
                 np.ascontiguousarray(sound), h0, dh, beta, ld, out)
    return out


def _truth_aero(vehicles: Sequence[Vehicle] | None, n: int
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-case (ballistic coefficient [kg/m^2], L/D) arrays, or None without per-case
    vehicles (the numba kernels take one value per case, so every case flies in one call)."""
    if vehicles is None:
        return None
    if len(vehicles) != n:
        raise ConfigError(f"vehicles holds {len(vehicles)} vehicles for {n} cases")
    beta = np.array([float(v.ballistic_coefficient) for v in vehicles])
    ld = np.array([float(v.lift_to_drag) for v in vehicles])
    return beta, ld


def target_plane(mission: Mission, lon: np.ndarray, lat: np.ndarray):
    """Signed range-to-go (+ undershoot), crossrange (+ right of track) and miss [m] of
    positions relative to the target, in the frame of the entry-to-target great circle."""
    _, az_back = great_circle(mission.target_longitude, mission.target_latitude,
                              mission.entry_longitude, mission.entry_latitude)
    track = az_back + np.pi  # direction of travel at the target
    s, beta = great_circle(mission.target_longitude, mission.target_latitude, lon, lat)
    return (-s * np.cos(beta - track) * R_MARS, s * np.sin(beta - track) * R_MARS, s * R_MARS)


def _one_blas_thread(fn: Callable[..., SimulationResult]) -> Callable[..., SimulationResult]:
    """Fly ``fn`` with one OpenBLAS thread (``dynamics.threads``: a second one only
    spin-waits on the loop's small products)."""

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> SimulationResult:
        with single_blas_thread():
            return fn(*args, **kwargs)

    return run


@_one_blas_thread
def simulate(
    mission: Mission,
    vehicle: Vehicle,
    guidance: GuidanceConfig | Guidance,
    truth: Sequence[AtmosphereTable],
    estimator: Estimator,
    noise: NoiseModel | None = None,
    noise_seeds: Sequence[int] | None = None,
    settings: SimulationSettings | None = None,
    record: bool = False,
    entry_states: np.ndarray | None = None,
    vehicles: Sequence[Vehicle] | None = None,
) -> SimulationResult:
    """Fly ``len(truth)`` guided entries in lock step; case i flies truth[i].

    ``guidance``: a ``GuidanceConfig`` (FNPEG with those settings, the default law) or any
    object of the ``guidance.base.Guidance`` protocol, which is reset to the N cases.

    ``entry_states`` (N, 6), Mars-fixed Cartesian: each case's entry state (default: the
    mission's for all). ``vehicles``: each case's truth vehicle (its ballistic coefficient and
    L/D enter the dynamics and the sensed acceleration; default ``vehicle`` for all). Guidance
    and the estimator always get the nominal ``mission`` and ``vehicle``: dispersed entry
    states and vehicles are truth quantities the flight software does not know."""
    settings = settings or SimulationSettings()
    n = len(truth)
    if n == 0:
        raise ConfigError("simulate needs at least one truth atmosphere")
    grid = truth[0].grid
    if any(t.grid != grid for t in truth):
        raise ConfigError("all truth tables of a chunk must share one altitude grid")
    logrho = np.log(np.stack([t.density for t in truth]))
    logp = np.log(np.stack([t.pressure for t in truth]))
    sound = np.stack([t.sound_speed for t in truth])
    h0, dh = grid.start, grid.step

    nsub = int(round(settings.guidance_period / settings.dt))
    steps = int(np.ceil(settings.max_time / settings.guidance_period)) + 1
    draws = None
    if noise is not None:
        # case i's noise stream drawn in one block: row k is what the k-th per-step
        # ``noise.apply`` draw of 10 gave (the same values: tests/test_speed_loop.py)
        seeds = noise_seeds if noise_seeds is not None else range(n)
        draws = np.stack([np.random.default_rng(int(s)).standard_normal((steps, N_FEATURES))
                          for s in seeds], axis=1)  # (steps, N, 10)
        sigmas = noise.sigmas()

    law = FNPEG(mission, vehicle, guidance) if isinstance(guidance, GuidanceConfig) \
        else guidance
    if not isinstance(law, Guidance):
        raise ConfigError(f"guidance must be a GuidanceConfig or a guidance.base.Guidance, got "
                          f"{type(guidance).__name__}")
    law.reset(n)
    activation = law.activation_load
    estimator.reset(n, EstimatorContext(vehicle, truth if estimator.needs_truth else None,
                                        activation))

    if entry_states is None:
        x = np.tile(mission.entry_cartesian(), (n, 1))
    else:
        x = np.array(entry_states, dtype=float)
        if x.shape != (n, 6):
            raise ConfigError(f"entry_states has shape {x.shape}; expected ({n}, 6)")
    aero = _truth_aero(vehicles, n)
    beta, ld = ((vehicle.ballistic_coefficient, vehicle.lift_to_drag) if aero is None
                else aero)
    status = np.full(n, eom.RUNNING, dtype=np.int64)
    peak = np.zeros(n)
    heating = eom.HeatingRecord.zeros(n, vehicle.nose_radius)
    t_final = np.zeros(n)
    guiding = np.zeros(n, dtype=bool)
    guidance_start = np.full(n, -1, dtype=np.int64)
    length = np.zeros(n, dtype=np.int64)
    ef = mission.final_energy

    rec = {}
    if record:
        for key, width in (("features", N_FEATURES), ("features_measured", N_FEATURES),
                           ("nav", 6)):
            rec[key] = np.full((n, steps, width), np.nan)
        for key in ("bank", "density_truth", "density_onboard", "heat_load_history", "mach"):
            rec[key] = np.full((n, steps), np.nan)

    t = 0.0
    for k in range(steps):
        running = status == eom.RUNNING
        if not running.any():
            break
        ridx = np.flatnonzero(running)
        meas = np.full((n, N_FEATURES), np.nan)
        measure_rows(x, law.bank, ridx, logrho, logp, sound, h0, dh, beta, ld, meas)
        seen = meas
        if draws is not None:  # NoiseModel.apply (x + z sigmas) with the block's z
            seen = meas.copy()
            seen[ridx] = meas[ridx] + draws[k, ridx] * sigmas
        estimator.update(seen, running)
        load = np.linalg.norm(seen[:, 6:9], axis=1)  # the sensed load, as the estimators see it
        newly = running & ~guiding & (load >= activation)
        guidance_start[newly] = k
        guiding |= newly
        calls = running & guiding
        if calls.any():
            od = estimator.density()
            law.command(meas[:, :6], od, calls)
            bad = calls & law.failed
            status[bad] = eom.GUIDANCE_FAILURE
        if record:
            rec["features"][ridx, k] = meas[ridx]
            rec["features_measured"][ridx, k] = seen[ridx]
            rec["nav"][ridx, k] = meas[ridx, :6]
            rec["bank"][ridx, k] = law.bank[ridx]
            rec["heat_load_history"][ridx, k] = heating.heat_load[ridx]
            h = meas[ridx, 0] - R_MARS
            rec["density_truth"][ridx, k] = np.exp(_row_interp(logrho[ridx], h0, dh, h))
            rec["mach"][ridx, k] = meas[ridx, 3] / _row_interp(sound[ridx], h0, dh, h)
            if calls.any():
                cidx = np.flatnonzero(calls)
                g = od.grid
                rec["density_onboard"][cidx, k] = np.exp(_row_interp(
                    np.asarray(od.log_density)[cidx], g.start, g.step, meas[cidx, 0] - R_MARS))
        length[ridx] = k + 1
        propagate(x, law.bank, status, logrho, h0, dh, beta, ld, settings.dt, nsub, ef,
                  settings.floor, settings.ceiling, peak, t, t_final, settings.max_time, heating)
        t += settings.guidance_period

    status[status == eom.RUNNING] = eom.TIMEOUT
    sph = cartesian_to_spherical(x)
    rtg, xr, miss = target_plane(mission, sph[:, 1], sph[:, 2])
    h_final = sph[:, 0] - R_MARS
    rho_final = np.exp(_row_interp(logrho, h0, dh, h_final))
    result = SimulationResult(
        status=status.astype(np.int8),
        final_state=x,
        range_to_go=rtg,
        crossrange=xr,
        miss=miss,
        final_altitude=sph[:, 0] - R_MARS,
        final_speed=sph[:, 3],
        peak_load_g=peak / G_EARTH,
        guidance_calls=law.calls.copy(),
        reversals=law.reversals.copy(),
        time_of_flight=t_final,
        first_sigma0=law.first_sigma0.copy(),
        predictions=law.predictions.copy(),
        peak_heat_rate=heating.peak_heat_rate,
        heat_load=heating.heat_load,
        peak_dynamic_pressure=heating.peak_dynamic_pressure,
        final_mach=sph[:, 3] / _row_interp(sound, h0, dh, h_final),
        final_dynamic_pressure=0.5 * rho_final * sph[:, 3] ** 2,
    )
    diagnostics = estimator.diagnostics()
    if diagnostics:
        result.extra["estimator"] = diagnostics
    if record:
        used = int(length.max())
        result.time = np.arange(used) * settings.guidance_period
        for key, arr in rec.items():
            setattr(result, key, arr[:, :used].copy())
        result.length = length
        result.guidance_start = guidance_start
    return result


def trajectory_dataset(result: SimulationResult, mission: Mission, case: int = 0,
                       vehicle: Vehicle | None = None):
    """The recorded 1 Hz trajectory of one case as a self-describing xarray Dataset (SI, units
    in UDUNITS form in each variable's ``units`` attribute), with the EDL quantities: dynamic
    pressure, Mach number, Sutton-Graves stagnation-point heat rate (nose radius of
    ``vehicle``, default ``Vehicle()``) and the heat load accumulated so far."""
    import xarray as xr

    from rhoguide.dynamics.eom import stagnation_heat_rate

    if result.nav is None or result.length is None or result.time is None:
        raise ValueError("trajectory_dataset needs a result simulated with record=True")
    vehicle = vehicle or Vehicle()
    n = int(result.length[case])
    nav = result.nav[case, :n]
    t = result.time[:n]
    rho = result.density_truth[case, :n]
    speed = nav[:, 3]

    def var(values: np.ndarray, units: str, long_name: str) -> xr.DataArray:
        return xr.DataArray(values, dims=("time",), attrs={"units": units, "long_name": long_name})

    ds = xr.Dataset(
        {
            "altitude_m": var(nav[:, 0] - R_MARS, "m", "altitude above the reference sphere"),
            "longitude_rad": var(nav[:, 1], "rad", "longitude"),
            "latitude_rad": var(nav[:, 2], "rad", "latitude"),
            "speed_mps": var(speed, "m s-1", "Mars-relative speed"),
            "flight_path_angle_rad": var(nav[:, 4], "rad", "flight-path angle"),
            "heading_rad": var(nav[:, 5], "rad", "heading, clockwise from north"),
            "bank_rad": var(result.bank[case, :n], "rad", "bank angle command"),
            "density_truth": var(rho, "kg m-3", "truth density"),
            "density_onboard": var(result.density_onboard[case, :n], "kg m-3",
                                   "onboard model density at the vehicle (guidance calls)"),
            "dynamic_pressure_pa": var(0.5 * rho * speed**2, "Pa", "dynamic pressure"),
            "mach": var(result.mach[case, :n], "1", "Mach number"),
            "heat_rate_w_m2": var(stagnation_heat_rate(rho, speed, vehicle.nose_radius),
                                  "W m-2", "convective stagnation-point heat rate "
                                  "(Sutton-Graves, Mars)"),
            "heat_load_j_m2": var(result.heat_load_history[case, :n], "J m-2",
                                  "stagnation-point heat load accumulated since entry"),
            "sensed_acceleration": xr.DataArray(
                result.features[case, :n, 6:9], dims=("time", "axis"),
                attrs={"units": "m s-2", "long_name": "sensed aerodynamic acceleration, "
                       "Mars-fixed axes"}),
            "log10_p02": var(result.features[case, :n, 9], "lg(re 1 Pa)",
                             "post-shock stagnation pressure, log10 of Pa"),
        },
        coords={"time": ("time", t, {"units": "s"}), "axis": ["x", "y", "z"]},
        attrs={
            "target_longitude_rad": mission.target_longitude,
            "target_latitude_rad": mission.target_latitude,
            "nose_radius_m": float(vehicle.nose_radius),
            "status": Status.names()[int(result.status[case])],
            "guidance_start_s": float(result.guidance_start[case]),
        },
    )
    return ds
