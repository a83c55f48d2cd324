"""A plain SciPy reference implementation of one guided entry, for speed comparisons.

Same physics and guidance logic as the package (Mars-fixed Cartesian truth with rotation,
FNPEG planar predictor in energy, Newton/secant corrector with step halving, deadband lateral
channel, 1 Hz), written the way a single-run script would be: scipy.integrate.solve_ivp for
the truth between guidance calls and for every prediction, numpy.interp for density, Python
loops. It is not used by the package; ``bench_campaign.py`` times it against the numba path.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from rhoguide.constants import G0_MARS, G_EARTH, MU_MARS, OMEGA_MARS, R_MARS, VELOCITY_SCALE
from rhoguide.frames import cartesian_to_spherical, great_circle, wrap_angle
from rhoguide.guidance.fnpeg import GuidanceConfig
from rhoguide.mission import Mission
from rhoguide.simulation import target_plane
from rhoguide.vehicle import Vehicle


def fly_reference(truth_table, mission: Mission | None = None, vehicle: Vehicle | None = None,
                  cfg: GuidanceConfig | None = None) -> dict:
    """Fly one entry with perfect density knowledge (oracle); returns miss and call counts."""
    mission = mission or Mission()
    vehicle = vehicle or Vehicle()
    cfg = cfg or GuidanceConfig()
    alt = truth_table.grid.values
    logrho = np.log(truth_table.density)
    beta, ld = vehicle.ballistic_coefficient, vehicle.lift_to_drag

    def rho(h):
        return math.exp(np.interp(h, alt, logrho))

    def truth_rhs(_t, x, sigma):
        r, v = x[:3], x[3:]
        rn, vn = np.linalg.norm(r), np.linalg.norm(v)
        d = rho(rn - R_MARS) * vn * vn / (2 * beta)
        hv = np.cross(r, v)
        up = np.cross(v, hv) / (vn * np.linalg.norm(hv))
        side = hv / np.linalg.norm(hv)
        aero = ld * d * (math.cos(sigma) * up + math.sin(sigma) * side) - d * v / vn
        w = np.array([0.0, 0.0, OMEGA_MARS])
        acc = -MU_MARS * r / rn**3 + aero - 2 * np.cross(w, v) - np.cross(w, np.cross(w, r))
        return np.concatenate([v, acc])

    ef = mission.final_energy

    def energy(x):
        return R_MARS / np.linalg.norm(x[:3]) - 0.5 * np.dot(x[3:], x[3:]) / (G0_MARS * R_MARS)

    def predict(sig0, r0, gam0, s0, e0):
        k = R_MARS / (2 * beta)

        def rhs(e, y):
            r, gam, _s = y
            sig = sig0 + (e - e0) / (ef - e0) * (cfg.sigma_final - sig0)
            v2 = max(2 * (1 / r - e), 1e-9)
            dens = rho((r - 1) * R_MARS)
            d = dens * v2 * k
            return [math.sin(gam) / d,
                    (ld * d * math.cos(sig) + (v2 - 1 / r) * math.cos(gam) / r) / (v2 * d),
                    -math.cos(gam) / (r * d)]

        sol = solve_ivp(rhs, (e0, ef), [r0, gam0, s0], rtol=1e-8, atol=1e-10)
        return sol.y[2, -1]

    x = mission.entry_cartesian()
    sign, sigma0, bank = 1.0, cfg.initial_bank, cfg.initial_bank
    guiding, calls, t = False, 0, 0.0
    db_slope = (cfg.deadband_initial - cfg.deadband_final) / (mission.entry_speed
                                                              - mission.target_speed)
    while t < 600:
        sph = cartesian_to_spherical(x)
        r, lon, lat, v, gam, psi = sph
        d = rho(r - R_MARS) * v * v / (2 * beta)
        if d * math.sqrt(1 + ld * ld) >= cfg.activation_load:
            guiding = True
        if guiding:
            calls += 1
            e = R_MARS / r - 0.5 * (v / VELOCITY_SCALE) ** 2
            s0, az = great_circle(lon, lat, mission.target_longitude, mission.target_latitude)
            args = (r / R_MARS, gam, float(s0), e)
            z = predict(sigma0, *args)
            h = cfg.fd_step if sigma0 + cfg.fd_step <= math.pi else -cfg.fd_step
            dz = (predict(sigma0 + h, *args) - z) / h
            for _ in range(cfg.max_iterations):
                if abs(z) <= cfg.tolerance or dz == 0:
                    break
                step, lam = -z / dz, 1.0
                if (sigma0 <= 0 and step < 0) or (sigma0 >= math.pi and step > 0):
                    break
                for _h in range(10):
                    cand = min(math.pi, max(0.0, sigma0 + lam * step))
                    zc = predict(cand, *args)
                    if abs(zc) < abs(z):
                        break
                    lam /= 2
                else:
                    break
                if cand != sigma0:
                    dz = (zc - z) / (cand - sigma0)
                sigma0, z = cand, zc
            dpsi = float(wrap_angle(psi - az))
            if abs(dpsi) >= db_slope * (v - mission.target_speed) + cfg.deadband_final and \
                    float(s0) * R_MARS > cfg.reversal_cutoff:
                sign = 1.0 if dpsi >= 0 else -1.0
            bank = sign * sigma0

        def reached(_t, y, _s):
            return energy(y) - ef

        reached.terminal = True
        sol = solve_ivp(truth_rhs, (t, t + 1.0), x, args=(bank,), rtol=1e-9, atol=1e-6,
                        events=reached)
        x = sol.y[:, -1]
        t = sol.t[-1]
        if sol.status == 1:
            break
    sph = cartesian_to_spherical(x)
    rtg, xr, miss = target_plane(mission, sph[1], sph[2])
    return {"miss": float(miss), "calls": calls, "time": t,
            "g": float(np.linalg.norm(x[3:])) / G_EARTH}
