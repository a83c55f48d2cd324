"""The 1 Hz measurement rows of a batch of cases in one numba pass (the closed loop's sensor).

``measure_rows`` is ``rhoguide.simulation.measure`` without the ~40 NumPy calls per step that
it took for a chunk (spherical state, three row-wise table interpolations, the sensed
aerodynamic acceleration, the normal-shock stagnation pressure): one loop over the running
cases, each reading its own truth tables, with the same formulas as
``frames.cartesian_to_spherical``, ``eom.sensed_acceleration`` and
``shock.stagnation_pressure`` (tests/test_speed_loop.py checks it against them).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rhoguide.constants import GAMMA_MARS, R_MARS
from rhoguide.dynamics.eom import interp_log


@njit(cache=True, nogil=True)
def _clip1(v):
    return -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)


@njit(cache=True, nogil=True)
def measure_kernel(x, sigma, rows, logrho, logp, sound, h0, dh, twobeta, lds, rp, gamma, out):
    """Fill ``out[i]`` (10 features) for every case index ``i`` in ``rows`` from the
    Mars-fixed state ``x[i]``, bank ``sigma[i]``, case i's tables (natural log of density
    and pressure, and sound speed, on the uniform grid ``h0 + k dh``), twice its ballistic
    coefficient ``twobeta[i]`` and its L/D ``lds[i]``."""
    gm1 = gamma - 1.0
    e1 = gamma / gm1
    e2 = 1.0 / gm1
    for k in range(rows.shape[0]):
        i = rows[k]
        ld = lds[i]
        px, py, pz, vx, vy, vz = x[i, 0], x[i, 1], x[i, 2], x[i, 3], x[i, 4], x[i, 5]
        r = math.sqrt(px * px + py * py + pz * pz)
        lon = math.atan2(py, px)
        lat = math.asin(_clip1(pz / r))
        v = math.sqrt(vx * vx + vy * vy + vz * vz)
        cl, sl, cp, sp = math.cos(lon), math.sin(lon), math.cos(lat), math.sin(lat)
        vu = (vx * px + vy * py + vz * pz) / r
        ve = -sl * vx + cl * vy
        vn = -sp * cl * vx - sp * sl * vy + cp * vz
        gam = math.asin(_clip1(vu / max(v, 1e-300)))
        psi = math.atan2(ve, vn)
        h = r - rp
        rho = math.exp(interp_log(logrho[i], h0, dh, h))
        p = math.exp(interp_log(logp[i], h0, dh, h))
        a = interp_log(sound[i], h0, dh, h)
        # sensed acceleration L + D (eom.sensed_acceleration)
        hx = py * vz - pz * vy
        hy = pz * vx - px * vz
        hz = px * vy - py * vx
        hn = math.sqrt(hx * hx + hy * hy + hz * hz)
        ux = (vy * hz - vz * hy) / (v * hn)
        uy = (vz * hx - vx * hz) / (v * hn)
        uz = (vx * hy - vy * hx) / (v * hn)
        d = rho * (v * v) / twobeta[i]
        cs, sn = math.cos(sigma[i]), math.sin(sigma[i])
        # post-shock stagnation pressure (shock.stagnation_pressure)
        m2 = (v / a) * (v / a)
        p02 = p * (1.0 + 0.5 * gm1 * m2) ** e1
        if m2 >= 1.0:
            p02 *= ((gamma + 1.0) * m2 / (gm1 * m2 + 2.0)) ** e1 * (
                (gamma + 1.0) / (2.0 * gamma * m2 - gm1)) ** e2
        out[i, 0] = r
        out[i, 1] = lon
        out[i, 2] = lat
        out[i, 3] = v
        out[i, 4] = gam
        out[i, 5] = psi
        out[i, 6] = ld * d * (cs * ux + sn * (hx / hn)) - d * vx / v
        out[i, 7] = ld * d * (cs * uy + sn * (hy / hn)) - d * vy / v
        out[i, 8] = ld * d * (cs * uz + sn * (hz / hn)) - d * vz / v
        out[i, 9] = math.log10(p02)


def measure_rows(x: np.ndarray, sigma: np.ndarray, rows: np.ndarray, logrho: np.ndarray,
                 logp: np.ndarray, sound: np.ndarray, h0: float, dh: float,
                 beta: float | np.ndarray, lift_to_drag: float | np.ndarray,
                 out: np.ndarray) -> None:
    """Write the noiseless measurement rows (``sensors.FEATURES``) of the cases ``rows``
    (int64 indices) into ``out`` (N, 10), in place; other rows are left as they are.

    x (N, 6) Mars-fixed states [m, m/s]; sigma (N,) bank [rad]; logrho, logp (N, M) natural
    log of density [kg/m^3] and pressure [Pa], sound (N, M) [m/s], on the uniform altitude
    grid h0 + k dh [m]; beta ballistic coefficient [kg/m^2] and lift_to_drag, one for all
    cases or one per case (N,)."""
    n = x.shape[0]
    twobeta = np.broadcast_to(2.0 * np.asarray(beta, dtype=float), (n,))
    lds = np.broadcast_to(np.asarray(lift_to_drag, dtype=float), (n,))
    measure_kernel(x, sigma, rows, logrho, logp, sound, float(h0), float(dh), twobeta, lds,
                   R_MARS, GAMMA_MARS, out)
