"""Mars-fixed Cartesian equations of motion (paper eqs. 7-9, with docs/design.md s.1 corrections).

    r' = V
    V' = -mu r / |r|^3 + L + D - 2 Omega x V - Omega x (Omega x r)

with drag D = rho V^2 / (2 beta) antiparallel to V and lift L = (L/D) D normal to V, rotated by
the bank angle sigma about V: sigma > 0 tilts lift toward r x V (left of the velocity).

The hot loops are numba kernels over batches of cases, each case interpolating its own
truth-density table (natural log of density on a uniform altitude grid, linear in log).
Integrator: classical RK4 with fixed step; the bank angle is held constant between guidance
calls (zero-order hold), so each 1 s guidance interval is integrated exactly by RK4 steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rhoguide.constants import G0_MARS, MU_MARS, OMEGA_MARS, R_MARS, SUTTON_GRAVES_K_MARS

#: Status codes written by ``propagate`` (mirrored by ``rhoguide.simulation.Status``).
RUNNING = -1
LANDED = 0
SKIP_OUT = 1
CRASHED = 2
TIMEOUT = 3
GUIDANCE_FAILURE = 4
NUMERICAL_FAILURE = 5


@njit(cache=True, nogil=True)
def interp_log(row, h0, dh, h):
    """Linear interpolation of one table row at h, linear extrapolation off the ends (the
    same as ``simulation._row_interp``: the last interval beyond the top, the first below);
    a NaN altitude gives NaN."""
    m = row.shape[0]
    u = (h - h0) / dh
    if not u == u:  # NaN state: index 0, NaN result (as NumPy's clip of the cast)
        return row[0] + u * (row[1] - row[0])
    if u <= 0.0:
        i = 0
    elif u >= m - 1:
        i = m - 2
    else:
        i = int(u)
    f = u - i
    return row[i] + f * (row[i + 1] - row[i])


@njit(cache=True, nogil=True)
def _derivative(x, cos_sigma, sin_sigma, row, h0, dh, inv2beta, ld, mu, rp, omega, out, aero):
    """Rates of one state at the bank angle whose cosine and sine are given (the bank is held
    over an RK4 step, so its step computes them once)."""
    px, py, pz, vx, vy, vz = x[0], x[1], x[2], x[3], x[4], x[5]
    rn = math.sqrt(px * px + py * py + pz * pz)
    vn = math.sqrt(vx * vx + vy * vy + vz * vz)
    rho = math.exp(interp_log(row, h0, dh, rn - rp))
    d = rho * vn * vn * inv2beta
    lift = ld * d
    # angular momentum direction r x V and the in-plane "up" normal V x (r x V)
    hx = py * vz - pz * vy
    hy = pz * vx - px * vz
    hz = px * vy - py * vx
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    ux = vy * hz - vz * hy
    uy = vz * hx - vx * hz
    uz = vx * hy - vy * hx
    cs = cos_sigma / (vn * hn)
    sn = sin_sigma / hn
    aero[0] = lift * (cs * ux + sn * hx) - d * vx / vn
    aero[1] = lift * (cs * uy + sn * hy) - d * vy / vn
    aero[2] = lift * (cs * uz + sn * hz) - d * vz / vn
    g = -mu / (rn * rn * rn)
    w2 = omega * omega
    out[0] = vx
    out[1] = vy
    out[2] = vz
    out[3] = g * px + aero[0] + 2.0 * omega * vy + w2 * px
    out[4] = g * py + aero[1] - 2.0 * omega * vx + w2 * py
    out[5] = g * pz + aero[2]


@njit(cache=True, nogil=True)
def _rk4(x, sigma, row, h0, dh, inv2beta, ld, mu, rp, omega, dt, xn, k1, k2, k3, k4, tmp, aero):
    c, sn = math.cos(sigma), math.sin(sigma)
    _derivative(x, c, sn, row, h0, dh, inv2beta, ld, mu, rp, omega, k1, aero)
    for j in range(6):
        tmp[j] = x[j] + 0.5 * dt * k1[j]
    _derivative(tmp, c, sn, row, h0, dh, inv2beta, ld, mu, rp, omega, k2, aero)
    for j in range(6):
        tmp[j] = x[j] + 0.5 * dt * k2[j]
    _derivative(tmp, c, sn, row, h0, dh, inv2beta, ld, mu, rp, omega, k3, aero)
    for j in range(6):
        tmp[j] = x[j] + dt * k3[j]
    _derivative(tmp, c, sn, row, h0, dh, inv2beta, ld, mu, rp, omega, k4, aero)
    for j in range(6):
        xn[j] = x[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True, nogil=True)
def _energy(x, rp, vscale2):
    rn = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    v2 = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
    return rp / rn - 0.5 * v2 / vscale2


@njit(cache=True, nogil=True)
def _step_samples(x, row, h0, dh, inv2beta, load_factor, rp, kq):
    """Of one state, from one density lookup: the sensed aerodynamic load [m/s^2] (drag and
    lift together: drag times ``load_factor`` = sqrt(1 + (L/D)^2)), the Sutton-Graves
    stagnation-point heat rate kq sqrt(rho) V^3 [W/m^2] (kq = k / sqrt(r_n)), the dynamic
    pressure rho V^2 / 2 [Pa] and the height above the reference sphere [m]."""
    rn = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    v2 = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
    rho = math.exp(interp_log(row, h0, dh, rn - rp))
    load = rho * v2 * inv2beta * load_factor
    return load, kq * math.sqrt(rho) * v2 * math.sqrt(v2), 0.5 * rho * v2, rn - rp


@njit(cache=True, nogil=True)
def propagate_kernel(
    x, sigma, status, logtab, h0, dh, inv2betas, lds, dt, nsub, e_final, h_floor, h_ceiling,
    peak_load, t, t_final, t_max, mu, rp, omega, vscale2, kq, peak_heat, heat_load, peak_q,
):
    """Advance every running case (status == RUNNING) by ``nsub`` RK4 steps of ``dt``; case
    i flies 1 / (2 beta) = ``inv2betas[i]`` and L/D = ``lds[i]`` (per-case truth vehicles).

    Terminates a case when its energy reaches ``e_final`` (the crossing is located within the
    step by two secant refinements of the step length), below ``h_floor`` (crash), above
    ``h_ceiling`` climbing (skip-out) or past ``t_max``. Updates x, status, peak_load, t_final,
    and the heating record: peak_heat (Sutton-Graves heat rate [W/m^2], coefficient kq =
    k / sqrt(r_n)), heat_load (its time integral [J/m^2], trapezoidal over each RK4 step) and
    peak_q (dynamic pressure [Pa]), sampled at every RK4 step end (the final partial step
    included).
    """
    n = x.shape[0]
    xn = np.empty(6)
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    tmp = np.empty(6)
    aero = np.empty(6)
    xc = np.empty(6)
    for i in range(n):
        if status[i] != RUNNING:
            continue
        row = logtab[i]
        inv2beta = inv2betas[i]
        ld = lds[i]
        load_factor = math.sqrt(1.0 + ld * ld)
        for j in range(6):
            xc[j] = x[i, j]
        tc = t
        _load, q_prev, _q, _h = _step_samples(xc, row, h0, dh, inv2beta, load_factor, rp, kq)
        e1 = _energy(xc, rp, vscale2)
        for _ in range(nsub):
            e0 = e1  # the energy of xc: the last step's end (xc is a copy of its xn)
            _rk4(xc, sigma[i], row, h0, dh, inv2beta, ld, mu, rp, omega, dt,
                 xn, k1, k2, k3, k4, tmp, aero)
            e1 = _energy(xn, rp, vscale2)
            if not (e1 == e1):
                status[i] = NUMERICAL_FAILURE
                break
            if e1 >= e_final:
                # locate the crossing: secant on the step length
                lo, elo, hi, ehi = 0.0, e0, dt, e1
                frac = dt
                for _it in range(3):
                    frac = lo + (hi - lo) * (e_final - elo) / (ehi - elo)
                    _rk4(xc, sigma[i], row, h0, dh, inv2beta, ld, mu, rp, omega, frac,
                         xn, k1, k2, k3, k4, tmp, aero)
                    ef = _energy(xn, rp, vscale2)
                    if ef >= e_final:
                        hi, ehi = frac, ef
                    else:
                        lo, elo = frac, ef
                for j in range(6):
                    xc[j] = xn[j]
                tc += frac
                _load, q_new, q_dyn, _h = _step_samples(xc, row, h0, dh, inv2beta,
                                                        load_factor, rp, kq)
                heat_load[i] += 0.5 * (q_prev + q_new) * frac
                peak_heat[i] = max(peak_heat[i], q_new)
                peak_q[i] = max(peak_q[i], q_dyn)
                status[i] = LANDED
                break
            for j in range(6):
                xc[j] = xn[j]
            tc += dt
            load, q_new, q_dyn, hgt = _step_samples(xc, row, h0, dh, inv2beta, load_factor, rp, kq)
            if load > peak_load[i]:
                peak_load[i] = load
            heat_load[i] += 0.5 * (q_prev + q_new) * dt
            q_prev = q_new
            peak_heat[i] = max(peak_heat[i], q_new)
            peak_q[i] = max(peak_q[i], q_dyn)
            if hgt < h_floor:
                status[i] = CRASHED
                break
            if hgt > h_ceiling and (xc[0] * xc[3] + xc[1] * xc[4] + xc[2] * xc[5]) > 0.0:
                status[i] = SKIP_OUT
                break
            if tc >= t_max:
                status[i] = TIMEOUT
                break
        for j in range(6):
            x[i, j] = xc[j]
        t_final[i] = tc


def propagate(
    x: np.ndarray, sigma: np.ndarray, status: np.ndarray, logtab: np.ndarray,
    h0: float, dh: float, beta: float | np.ndarray, lift_to_drag: float | np.ndarray,
    dt: float, nsub: int,
    e_final: float, h_floor: float, h_ceiling: float, peak_load: np.ndarray, t: float,
    t_final: np.ndarray, t_max: float, heating: HeatingRecord | None = None,
) -> None:
    """Python front of :func:`propagate_kernel` with Mars constants filled in (in place).

    ``beta`` [kg/m^2] and ``lift_to_drag``: one for all cases or one per case (N,), so that
    per-case truth vehicles fly in one call. ``heating``: accumulators of the heat rate, heat
    load and dynamic pressure (updated in place; a throw-away record when None)."""
    n = x.shape[0]
    if heating is None:
        heating = HeatingRecord.zeros(n, 1.0)
    inv2betas = np.broadcast_to(0.5 / np.asarray(beta, dtype=float), (n,))
    lds = np.broadcast_to(np.asarray(lift_to_drag, dtype=float), (n,))
    propagate_kernel(
        x, sigma, status, logtab, h0, dh, inv2betas, lds, dt, nsub, e_final,
        h_floor, h_ceiling, peak_load, t, t_final, t_max, MU_MARS, R_MARS, OMEGA_MARS,
        G0_MARS * R_MARS, SUTTON_GRAVES_K_MARS / math.sqrt(heating.nose_radius),
        heating.peak_heat_rate, heating.heat_load, heating.peak_dynamic_pressure,
    )


@dataclass
class HeatingRecord:
    """Per-case accumulators that :func:`propagate` updates: peak convective stagnation-point
    heat rate [W/m^2] (Sutton-Graves, Mars constant), heat load [J/m^2], peak dynamic
    pressure [Pa], for a vehicle of nose radius ``nose_radius`` [m]."""

    nose_radius: float
    peak_heat_rate: np.ndarray
    heat_load: np.ndarray
    peak_dynamic_pressure: np.ndarray

    @classmethod
    def zeros(cls, n: int, nose_radius: float) -> HeatingRecord:
        return cls(float(nose_radius), np.zeros(n), np.zeros(n), np.zeros(n))


def stagnation_heat_rate(density: np.ndarray, speed: np.ndarray, nose_radius: float
                         ) -> np.ndarray:
    """Sutton-Graves convective stagnation-point heat rate q = k sqrt(rho / r_n) V^3 [W/m^2]
    with the Mars constant ``constants.SUTTON_GRAVES_K_MARS`` (vectorised; SI in)."""
    rho = np.asarray(density, dtype=float)
    v = np.asarray(speed, dtype=float)
    return SUTTON_GRAVES_K_MARS * np.sqrt(rho / float(nose_radius)) * v**3


def state_derivative(x: np.ndarray, sigma: float, logtab_row: np.ndarray, h0: float, dh: float,
                     beta: float, lift_to_drag: float) -> tuple[np.ndarray, np.ndarray]:
    """Time derivative of one Mars-fixed state and its aerodynamic acceleration (for tests)."""
    out = np.empty(6)
    aero = np.empty(6)
    _derivative(np.asarray(x, float), math.cos(sigma), math.sin(sigma), logtab_row, h0, dh,
                0.5 / beta, lift_to_drag, MU_MARS, R_MARS, OMEGA_MARS, out, aero)
    return out, aero[:3].copy()


def rk4_step(x: np.ndarray, sigma: float, logtab_row: np.ndarray, h0: float, dh: float,
             beta: float, lift_to_drag: float, dt: float, mu: float = MU_MARS,
             omega: float = OMEGA_MARS) -> np.ndarray:
    """One RK4 step of one state (tests and reference use)."""
    bufs = [np.empty(6) for _ in range(7)]
    _rk4(np.asarray(x, float), sigma, logtab_row, h0, dh, 0.5 / beta, lift_to_drag, mu, R_MARS,
         omega, dt, *bufs)
    return bufs[0]


def energy(x: np.ndarray) -> np.ndarray:
    """FNPEG energy-like variable e = 1/r~ - V~^2/2 (Lu 2014) of Mars-fixed states (..., 6)."""
    x = np.asarray(x, float)
    r = np.linalg.norm(x[..., :3], axis=-1)
    v2 = np.sum(x[..., 3:] ** 2, axis=-1)
    return R_MARS / r - 0.5 * v2 / (G0_MARS * R_MARS)


def sensed_acceleration(x: np.ndarray, sigma: np.ndarray, density: np.ndarray, beta: float,
                        lift_to_drag: float) -> np.ndarray:
    """Aerodynamic acceleration L + D [m/s^2] in Mars-fixed axes: what the IMU senses.

    Vectorised: x (N,6), sigma (N,), density (N,) -> (N,3).
    """
    x = np.atleast_2d(np.asarray(x, float))
    r, v = x[:, :3], x[:, 3:]
    vn = np.linalg.norm(v, axis=1, keepdims=True)
    hvec = np.cross(r, v)
    hn = np.linalg.norm(hvec, axis=1, keepdims=True)
    up = np.cross(v, hvec) / (vn * hn)
    side = hvec / hn
    d = (np.asarray(density) * vn[:, 0] ** 2 / (2.0 * beta))[:, None]
    s = np.asarray(sigma)[:, None]
    return lift_to_drag * d * (np.cos(s) * up + np.sin(s) * side) - d * v / vn
