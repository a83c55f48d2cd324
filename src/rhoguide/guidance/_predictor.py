"""FNPEG predictor and corrector kernels (numba).

The predictor integrates the trajectory with the FNPEG energy-like variable
e = 1/r~ - V~^2/2 as the independent variable (Lu 2014), fixed RK4 steps of at most
``de_max`` (docs/design.md s.4: 0.005 keeps the predicted range within 10 m of a fine reference),
from
the current energy e0 to the final energy ef, with the bank profile linear in energy
(paper eq. 13): |sigma(e)| = sigma0 + (e - e0)/(ef - e0) (sigma_f - sigma0).

Two models:
  * ``predict_planar``: the paper's longitudinal equations (no rotation, eq. 12),
    state (r~, gamma, s) with ds/dt = -V~ cos(gamma)/r~; z = s(ef) [rad of range].
  * ``predict_rotating``: the full spherical equations with rotation (paper eq. 10), state
    (r~, lon, lat, V~, gamma, psi); z = along-track great-circle range to the target at ef.
    The heading equation uses -L sin(sigma)/cos(gamma): with the paper's Cartesian lift vector
    a positive bank tilts lift toward r x V, to the left, so heading decreases (docs/design.md s.4).
All quantities non-dimensional: lengths / R, speeds / sqrt(g0 R), accelerations / g0.
Density comes from an onboard log-density row on a uniform altitude grid (h0, dh) [m].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rhoguide.dynamics.eom import interp_log

#: Return value of a prediction that left the atmosphere (skip-out): a huge overshoot.
SKIP_Z = -1.0
#: A prediction that hits the ground before reaching ef returns the range still to go at the
#: ground (an undershoot) plus this offset. Zero keeps z(sigma0) continuous across the
#: transition between trajectories that reach ef just above the ground and those that hit it,
#: so the corrector keeps a useful slope (a constant would give dz/dsigma0 = 0).
GROUND_Z = 0.0


@njit(cache=True, nogil=True)
def _bank_cos(e, sig0, e0, ef, sigf):
    """cos of the FNPEG bank magnitude at energy e (paper eq. 13)."""
    return math.cos(sig0 + (e - e0) / (ef - e0) * (sigf - sig0))


@njit(cache=True, nogil=True)
def _planar_rates(e, r, gam, cos_sig, row, h0, dh, kl, kd, ld, k_drag, rp, out):
    """Energy rates of (r, gamma, s) and the drag (out[3]) at energy e, with the bank's
    cosine ``cos_sig`` there (``_bank_cos``; the two mid-step stages of RK4 share it)."""
    v2 = 2.0 * (1.0 / r - e)
    if v2 <= 1e-12:
        return False
    rho = math.exp(interp_log(row, h0, dh, (r - 1.0) * rp))
    d = kd * rho * v2 * k_drag
    lift = kl * ld * rho * v2 * k_drag
    if d <= 1e-12:
        return False
    cg = math.cos(gam)
    out[0] = math.sin(gam) / d
    out[1] = (lift * cos_sig + (v2 - 1.0 / r) * cg / r) / (v2 * d)
    out[2] = -cg / (r * d)
    out[3] = d
    return True


@njit(cache=True, nogil=True)
def _planar_rk4(e, y, de, sig0, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp, k1, k2, k3,
                k4):
    """One RK4 step of de from (e, y = [r, gamma, s]) given k1, the rates at its start; y is
    advanced in place. False if a stage left the model (no speed or no drag)."""
    r, gam = y[0], y[1]
    c_mid = _bank_cos(e + 0.5 * de, sig0, e0, ef, sigf)
    ok = _planar_rates(e + 0.5 * de, r + 0.5 * de * k1[0], gam + 0.5 * de * k1[1], c_mid, row,
                       h0, dh, kl, kd, ld, k_drag, rp, k2)
    ok &= _planar_rates(e + 0.5 * de, r + 0.5 * de * k2[0], gam + 0.5 * de * k2[1], c_mid, row,
                        h0, dh, kl, kd, ld, k_drag, rp, k3)
    ok &= _planar_rates(e + de, r + de * k3[0], gam + de * k3[1],
                        _bank_cos(e + de, sig0, e0, ef, sigf), row, h0, dh, kl, kd, ld, k_drag,
                        rp, k4)
    if not ok:
        return False
    y[0] += de / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    y[1] += de / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    y[2] += de / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    return True


@njit(cache=True, nogil=True)
def predict_planar(sig0, r0, gam0, s0, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp,
                   de_max, h_max):
    """Predicted range-to-go z [rad] at ef for initial bank magnitude sig0 [rad]."""
    return predict_planar_drag(sig0, r0, gam0, s0, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                               k_drag, rp, de_max, de_max, 0.0, h_max)


@njit(cache=True, nogil=True)
def predict_planar_drag(sig0, r0, gam0, s0, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp,
                        de_fine, de_max, drag_ref, h_max):
    """``predict_planar`` with the drag-scaled step of ``_rot_segment_drag``: each RK4 step is
    de = de_fine D / drag_ref within [de_fine, de_max], D the drag at the step's start (the
    energy rates scale as 1/D), the last step ending at ef (two equal steps instead of a
    sliver). ``drag_ref <= 0``: the uniform step, ceil((ef - e0) / de_fine) (at least 2)
    equal steps."""
    y = [r0, gam0, s0]
    k1 = [0.0, 0.0, 0.0, 0.0]
    k2 = [0.0, 0.0, 0.0, 0.0]
    k3 = [0.0, 0.0, 0.0, 0.0]
    k4 = [0.0, 0.0, 0.0, 0.0]
    rmax = 1.0 + h_max / rp
    uniform = drag_ref <= 0.0
    n = max(2, int(math.ceil((ef - e0) / de_fine)))
    de_u = (ef - e0) / n
    e = e0
    k = 0
    while (k < n) if uniform else (e < ef):
        if not _planar_rates(e, y[0], y[1], _bank_cos(e, sig0, e0, ef, sigf), row, h0, dh, kl,
                             kd, ld, k_drag, rp, k1):
            return SKIP_Z
        last = False
        if uniform:
            de = de_u
        else:
            de = min(de_max, max(de_fine, de_fine * k1[3] / drag_ref))
            left = ef - e
            if de >= left:
                de = left
                last = True
            elif 1.5 * de >= left:
                de = 0.5 * left
        if not _planar_rk4(e, y, de, sig0, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp,
                           k1, k2, k3, k4):
            return SKIP_Z
        e = ef if last else e + de
        k += 1
        if y[0] > rmax and y[1] > 0.0:
            return SKIP_Z
        if y[0] < 1.0:
            return GROUND_Z + y[2]
    return y[2]


@njit(cache=True, nogil=True)
def _rot_rates(e, y, sig0, sgn, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp, w, out):
    r, lat, v, gam, psi = y[0], y[2], y[3], y[4], y[5]
    sig = sgn * (sig0 + (e - e0) / (ef - e0) * (sigf - sig0))
    rho = math.exp(interp_log(row, h0, dh, (r - 1.0) * rp))
    v2 = v * v
    d = kd * rho * v2 * k_drag
    lift = kl * ld * rho * v2 * k_drag
    cg, sg = math.cos(gam), math.sin(gam)
    cp, sp = math.cos(lat), math.sin(lat)
    cs, ss = math.cos(psi), math.sin(psi)
    rdot = v * sg
    londot = v * cg * ss / (r * cp)
    latdot = v * cg * cs / r
    vdot = -d - sg / (r * r) + w * w * r * cp * (sg * cp - cg * sp * cs)
    gdot = (lift * math.cos(sig) - cg / (r * r) + v2 * cg / r + 2.0 * w * v * cp * ss
            + w * w * r * cp * (cg * cp + sg * cs * sp)) / v
    pdot = (-lift * math.sin(sig) / cg + v2 * cg * ss * sp / (cp * r)
            - 2.0 * w * v * (sg / cg * cs * cp - sp) + w * w * r * ss * sp * cp / cg) / v
    edot = -rdot / (r * r) - v * vdot
    if edot <= 1e-12:
        return False
    out[0] = rdot / edot
    out[1] = londot / edot
    out[2] = latdot / edot
    out[3] = vdot / edot
    out[4] = gdot / edot
    out[5] = pdot / edot
    if len(out) > 6:
        # turn states (``lateral_batch``, hold 2): the heading change that the lateral lift
        # has made since the prediction's start, and the crossrange it has made of it
        out[6] = -lift * math.sin(sig) / (cg * v) / edot
        out[7] = v * cg / r * y[6] / edot
    return True


@njit(cache=True, nogil=True)
def _rot_segment(y, e, e_end, n, sig0, sgn, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp,
                 w, rmax, t, k1, k2, k3, k4):
    """RK4 of the rotating equations from e to e_end in n steps, bank sign sgn, magnitude
    profile anchored at (e0, sig0). Updates y in place; returns 0 ok, 1 skip-out/no descent,
    2 ground."""
    de = (e_end - e) / n
    for _ in range(n):
        ok = _rot_rates(e, y, sig0, sgn, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp, w, k1)
        for j in range(len(y)):
            t[j] = y[j] + 0.5 * de * k1[j]
        ok &= _rot_rates(e + 0.5 * de, t, sig0, sgn, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                         k_drag, rp, w, k2)
        for j in range(len(y)):
            t[j] = y[j] + 0.5 * de * k2[j]
        ok &= _rot_rates(e + 0.5 * de, t, sig0, sgn, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                         k_drag, rp, w, k3)
        for j in range(len(y)):
            t[j] = y[j] + de * k3[j]
        ok &= _rot_rates(e + de, t, sig0, sgn, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                         k_drag, rp, w, k4)
        if not ok:
            return 1
        for j in range(len(y)):
            y[j] += de / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        e += de
        if y[0] > rmax and y[4] > 0.0:
            return 1
        if y[0] < 1.0:
            return 2
    return 0


@njit(cache=True, nogil=True)
def _start(y, y0):
    """Copy the state y0 (6,) into y, whose turn states (``_rot_rates``), if it has them,
    start at 0; returns the RK4 scratch lists (t, k1..k4) of y's length."""
    m = len(y)
    for j in range(m):
        y[j] = y0[j] if j < 6 else 0.0
    return [0.0] * m, [0.0] * m, [0.0] * m, [0.0] * m, [0.0] * m


@njit(cache=True, nogil=True)
def propagate_rotating(sig0, e0, sgn, e_rev, y0, e_start, ef, sigf, row, h0, dh, kl, kd, ld,
                       k_drag, rp, w, de_max, h_max, y):
    """Rotation-aware prediction with a bank-sign schedule: sign ``sgn`` from ``e_start`` to
    ``e_rev``, then ``-sgn`` to ``ef`` (``e_rev >= ef``: no reversal; ``e_rev <= e_start``:
    the opposite sign throughout). The magnitude profile is the FNPEG line through
    (e0, sig0) and (ef, sigf), so a frozen profile (e0 < e_start) is predicted as flown.
    The reversal energy is a step boundary (the sign switch is exact). The final state is
    written to ``y`` (6,), or (8,) with the turn states of ``_rot_rates``; returns 0 (reached
    ef), 1 (skip-out / no descent) or 2 (ground)."""
    t, k1, k2, k3, k4 = _start(y, y0)
    rmax = 1.0 + h_max / rp
    span = ef - e_start
    if e_rev <= e_start or e_rev >= ef:
        n = max(2, int(math.ceil(span / de_max)))
        s = sgn if e_rev >= ef else -sgn
        return _rot_segment(y, e_start, ef, n, sig0, s, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                            k_drag, rp, w, rmax, t, k1, k2, k3, k4)
    n1 = max(1, int(math.ceil((e_rev - e_start) / de_max)))
    n2 = max(1, int(math.ceil((ef - e_rev) / de_max)))
    code = _rot_segment(y, e_start, e_rev, n1, sig0, sgn, e0, ef, sigf, row, h0, dh, kl, kd,
                        ld, k_drag, rp, w, rmax, t, k1, k2, k3, k4)
    if code != 0:
        return code
    return _rot_segment(y, e_rev, ef, n2, sig0, -sgn, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                        k_drag, rp, w, rmax, t, k1, k2, k3, k4)


@njit(cache=True, nogil=True)
def target_components(y, lon_t, lat_t):
    """(along, cross) [rad] of the target relative to the state y, in the frame of the
    heading y[5]: along > 0 target ahead; cross > 0 vehicle right of the target's line."""
    lon, lat, psi = y[1], y[2], y[5]
    dlon = lon_t - lon
    hv = (math.sin(0.5 * (lat_t - lat)) ** 2
          + math.cos(lat) * math.cos(lat_t) * math.sin(0.5 * dlon) ** 2)
    ang = 2.0 * math.asin(math.sqrt(min(1.0, max(0.0, hv))))
    az = math.atan2(math.sin(dlon) * math.cos(lat_t),
                    math.cos(lat) * math.sin(lat_t) - math.sin(lat) * math.cos(lat_t)
                    * math.cos(dlon))
    return ang * math.cos(az - psi), ang * math.sin(psi - az)


@njit(cache=True, nogil=True)
def predict_rotating_planned(sig0, sgn, e_rev, y0, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                             k_drag, rp, w, lon_t, lat_t, de_max, h_max):
    """``predict_rotating`` with a planned reversal at ``e_rev`` (see propagate_rotating)."""
    y = [0.0] * 6
    code = propagate_rotating(sig0, e0, sgn, e_rev, y0, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                              k_drag, rp, w, de_max, h_max, y)
    if code == 1:
        return SKIP_Z
    z, _ = target_components(y, lon_t, lat_t)
    return GROUND_Z + z if code == 2 else z


@njit(cache=True, nogil=True)
def predict_rotating(sig0, sgn, y0, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp, w,
                     lon_t, lat_t, de_max, h_max):
    """Rotation-aware prediction; y0 = (r~, lon, lat, V~, gamma, psi). Returns the along-track
    range-to-go [rad] at ef (positive: target still ahead)."""
    return predict_rotating_planned(sig0, sgn, ef + 1.0, y0, e0, ef, sigf, row, h0, dh, kl, kd,
                                    ld, k_drag, rp, w, lon_t, lat_t, de_max, h_max)


@njit(cache=True, nogil=True)
def _predict(model, sig0, sgn, e_rev, y0, s0, e0, ef, sigf, row, h0, dh, kl, kd, ld, k_drag,
             rp, w, lon_t, lat_t, de_max, h_max, de_coarse, drag_ref):
    if model == 0:
        return predict_planar_drag(sig0, y0[0], y0[4], s0, e0, ef, sigf, row, h0, dh, kl, kd,
                                   ld, k_drag, rp, de_max, de_coarse, drag_ref, h_max)
    return predict_rotating_planned(sig0, sgn, e_rev, y0, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                                    k_drag, rp, w, lon_t, lat_t, de_max, h_max)


@njit(cache=True, nogil=True)
def solve_batch(idx, sig_guess, sgn, y0, s0, e0, ef, sigf, logtab, h0, dh, kl, kd, ld, k_drag,
                rp, w, lon_t, lat_t, de_max, h_max, model, stop_rule, tol, max_iter, fd_step,
                out_sig, out_z, out_npred, out_flag):
    """``solve_batch_planned`` with no planned reversal (the bank sign held to ef) and no
    derivative memory (every case starts from a finite difference)."""
    erev = np.full(sgn.shape[0], ef + 1.0)
    dz_mem = np.full(sgn.shape[0], np.nan)
    solve_batch_planned(idx, sig_guess, sgn, erev, y0, s0, e0, ef, sigf, logtab, h0, dh, kl, kd,
                        ld, k_drag, rp, w, lon_t, lat_t, de_max, h_max, model, stop_rule, tol,
                        max_iter, fd_step, out_sig, out_z, out_npred, out_flag, dz_mem, 0.0,
                        0.0, 0.0, math.pi)


@njit(cache=True, nogil=True)
def solve_batch_planned(idx, sig_guess, sgn, erev, y0, s0, e0, ef, sigf, logtab, h0, dh, kl, kd,
                        ld, k_drag, rp, w, lon_t, lat_t, de_max, h_max, model, stop_rule, tol,
                        max_iter, fd_step, out_sig, out_z, out_npred, out_flag, dz_mem,
                        de_coarse, drag_ref, sig_lo, sig_hi):
    """Newton, then secant, on sigma0 in [sig_lo, sig_hi] for each case listed in ``idx``
    (the full range is [0, pi]; a narrower one keeps lateral authority, sin(sig_lo) of the
    lift, at saturation).

    Warm start: ``sig_guess`` (the last call's sigma0) and ``dz_mem``, each case's last
    dz/dsigma0 (in and out; NaN: none). With a remembered slope the first Newton step costs
    one prediction instead of two; a step that does not reduce |z| is retried once with a
    fresh finite-difference slope (``fd_step``), which is also where a case without memory
    starts; with a fresh slope the step is halved up to 10 times. The slope changes slowly
    from one 1 Hz call to the next (docs/results.md, "Second round": 1.98 instead of 2.92
    predictions per solve on 200 oracle cases).

    Stopping rule 0: |z| <= tol (z in rad of range: 1e-6 rad = 3.4 m on Mars);
    rule 1 (paper eq. 16): |z dz/dsigma0| <= tol with z and sigma0 in radians.
    Saturation: when sigma0 sits on a bound and the Newton step points outside, the bound is
    accepted at once (flag 2) instead of halving steps that cannot help (docs/design.md s.4).
    flag: 0 converged, 1 iteration limit / no descent, 2 saturated, 3 non-finite prediction.
    erev: per case, the energy of the planned bank reversal (>= ef: none); only the rotating
    model (model 1) sees it: in the planar model the bank sign does not enter.
    """
    for jj in range(idx.shape[0]):
        i = idx[jj]
        row = logtab[i]
        y = y0[i]
        npred = 0
        sig = min(sig_hi, max(sig_lo, sig_guess[i]))
        z = _predict(model, sig, sgn[i], erev[i], y, s0[i], e0[i], ef, sigf, row, h0, dh, kl[i],
                     kd[i], ld, k_drag, rp, w, lon_t, lat_t, de_max, h_max, de_coarse, drag_ref)
        npred += 1
        flag = 1
        if not (z == z):
            out_sig[i] = sig
            out_z[i] = z
            out_npred[i] = npred
            out_flag[i] = 3
            continue
        # fresh: dz is a slope of this call; a remembered one (miss rule only: the paper's
        # rule stops on z dz) is tried first, a missing one is a finite difference below
        dz = dz_mem[i] if stop_rule == 0 else math.nan
        fresh = False
        it = 0
        while it < max_iter:
            crit = abs(z) if stop_rule == 0 else abs(z * dz)
            if crit <= tol:
                flag = 0
                break
            if dz == 0.0 or not (dz == dz):
                if fresh:
                    break
                fresh = True
                h = fd_step if sig + fd_step <= sig_hi else -fd_step
                z2 = _predict(model, sig + h, sgn[i], erev[i], y, s0[i], e0[i], ef, sigf, row,
                              h0, dh, kl[i], kd[i], ld, k_drag, rp, w, lon_t, lat_t, de_max,
                              h_max, de_coarse, drag_ref)
                npred += 1
                dz = (z2 - z) / h
                continue
            it += 1
            step = -z / dz
            if (sig <= sig_lo and step < 0.0) or (sig >= sig_hi and step > 0.0):
                flag = 2
                break
            lam = 1.0
            improved = False
            for _h in range(10 if fresh else 1):
                cand = min(sig_hi, max(sig_lo, sig + lam * step))
                zc = _predict(model, cand, sgn[i], erev[i], y, s0[i], e0[i], ef, sigf, row, h0,
                              dh, kl[i], kd[i], ld, k_drag, rp, w, lon_t, lat_t, de_max, h_max,
                              de_coarse, drag_ref)
                npred += 1
                if abs(zc) < abs(z):
                    improved = True
                    break
                lam *= 0.5
            if not improved:
                if fresh:
                    break
                dz = 0.0  # the remembered slope failed: a finite difference at sig next
                continue
            if cand != sig:
                dz = (zc - z) / (cand - sig)
                fresh = True
            sig, z = cand, zc
        out_sig[i] = sig
        out_z[i] = z
        out_npred[i] = npred
        out_flag[i] = flag
        dz_mem[i] = dz


@njit(cache=True, nogil=True)
def _rot_segment_drag(y, e, e_end, de_fine, de_max, drag_ref, sig0, sgn, e0, ef, sigf, row, h0,
                      dh, kl, kd, ld, k_drag, rp, w, rmax, t, k1, k2, k3, k4):
    """``_rot_segment`` with a step set by the drag: de = de_fine D / drag_ref, within
    [de_fine, de_max] (D non-dimensional, / g0). In energy the rates scale as 1/D
    (de/dt = V D), so a step proportional to D keeps the error per step about even: fine at
    guidance start (D near 0.15 g) and in the thin upper atmosphere, coarse once drag is
    high. The last step ends exactly at e_end. Same return codes."""
    while e < e_end:
        rho = math.exp(interp_log(row, h0, dh, (y[0] - 1.0) * rp))
        d = kd * rho * y[3] * y[3] * k_drag
        de = min(de_max, max(de_fine, de_fine * d / drag_ref))
        left = e_end - e
        last = de >= left
        if last:
            de = left
        elif 1.5 * de >= left:  # no sliver of a last step: two equal ones instead
            de = 0.5 * left
        code = _rot_segment(y, e, e + de, 1, sig0, sgn, e0, ef, sigf, row, h0, dh, kl, kd, ld,
                            k_drag, rp, w, rmax, t, k1, k2, k3, k4)
        if code != 0 or last:
            return code
        e += de
    return 0


@njit(cache=True, nogil=True)
def propagate_lateral(sig0, e0, sgn, e_rev, y0, e_start, ef, sigf, row, h0, dh, kl, kd, ld,
                      k_drag, rp, w, de_fine, de_max, drag_ref, h_max, y):
    """``propagate_rotating`` (the same equations, sign schedule and magnitude profile) with
    the drag-scaled step of ``_rot_segment_drag`` (``drag_ref <= 0``: ``propagate_rotating``
    at the uniform step ``de_max``): the crossrange predictions' integrator."""
    if drag_ref <= 0.0:
        return propagate_rotating(sig0, e0, sgn, e_rev, y0, e_start, ef, sigf, row, h0, dh, kl,
                                  kd, ld, k_drag, rp, w, de_max, h_max, y)
    t, k1, k2, k3, k4 = _start(y, y0)
    rmax = 1.0 + h_max / rp
    if e_rev <= e_start or e_rev >= ef:
        s = sgn if e_rev >= ef else -sgn
        return _rot_segment_drag(y, e_start, ef, de_fine, de_max, drag_ref, sig0, s, e0, ef,
                                 sigf, row, h0, dh, kl, kd, ld, k_drag, rp, w, rmax, t, k1, k2,
                                 k3, k4)
    code = _rot_segment_drag(y, e_start, e_rev, de_fine, de_max, drag_ref, sig0, sgn, e0, ef,
                             sigf, row, h0, dh, kl, kd, ld, k_drag, rp, w, rmax, t, k1, k2, k3,
                             k4)
    if code != 0:
        return code
    return _rot_segment_drag(y, e_rev, ef, de_fine, de_max, drag_ref, sig0, -sgn, e0, ef, sigf,
                             row, h0, dh, kl, kd, ld, k_drag, rp, w, rmax, t, k1, k2, k3, k4)


@njit(cache=True, nogil=True)
def _cross_at(sig0, e0, sgn, e_rev, y0, e, ef, sigf, row, h0, dh, kl, kd, ld, k_drag, rp, w,
              lon_t, lat_t, de_fine, de_max, drag_ref, h_max, y):
    code = propagate_lateral(sig0, e0, sgn, e_rev, y0, e, ef, sigf, row, h0, dh, kl, kd, ld,
                             k_drag, rp, w, de_fine, de_max, drag_ref, h_max, y)
    if code == 1:
        return math.nan
    _, x = target_components(y, lon_t, lat_t)
    return x


@njit(cache=True, nogil=True)
def lateral_one(i, sig0, e0, sgn, y0, e, ef, sigf, logtab, h0, dh, kl, kd, ld, k_drag, rp, w,
                lon_t, lat_t, de_max, h_max, hold, iters, out_rev, out_hold, out_erev, de_fine,
                drag_ref, y, y8):
    """``lateral_batch`` for case i; returns the predictions made. ``y`` (6,) and ``y8``
    (8,) are scratch states."""
    row = logtab[i]
    yi = y0[i]
    if hold == 2 and iters == 0:
        # X_hold from the turn states of the X_rev prediction: reversing flips the sign of
        # the lateral lift from now on, so X_rev - X_hold is twice the crossrange that the
        # lift makes along X_rev (to first order in the heading change; docs/guidance.md)
        xr = _cross_at(sig0[i], e0[i], sgn[i], e[i], yi, e[i], ef, sigf, row, h0, dh, kl[i],
                       kd[i], ld, k_drag, rp, w, lon_t, lat_t, de_fine, de_max, drag_ref, h_max,
                       y8)
        out_rev[i] = xr
        out_hold[i] = xr - 2.0 * y8[7]  # NaN with xr where the prediction skipped out
        return 1
    xr = _cross_at(sig0[i], e0[i], sgn[i], e[i], yi, e[i], ef, sigf, row, h0, dh, kl[i], kd[i],
                   ld, k_drag, rp, w, lon_t, lat_t, de_fine, de_max, drag_ref, h_max, y)
    out_rev[i] = xr
    npred = 1
    xh = math.nan
    if hold or iters > 0:
        xh = _cross_at(sig0[i], e0[i], sgn[i], ef + 1.0, yi, e[i], ef, sigf, row, h0, dh, kl[i],
                       kd[i], ld, k_drag, rp, w, lon_t, lat_t, de_fine, de_max, drag_ref, h_max,
                       y)
        npred += 1
        out_hold[i] = xh
    if iters > 0:
        er = math.inf
        if xr * xh < 0.0:
            a, fa, b, fb = e[i], xr, ef, xh
            side = 0
            for _ in range(iters):
                c = (a * fb - b * fa) / (fb - fa)
                fc = _cross_at(sig0[i], e0[i], sgn[i], c, yi, e[i], ef, sigf, row, h0, dh,
                               kl[i], kd[i], ld, k_drag, rp, w, lon_t, lat_t, de_fine, de_max,
                               drag_ref, h_max, y)
                npred += 1
                if not (fc == fc):
                    break
                if fc * fb > 0.0:
                    b, fb = c, fc
                    if side == -1:
                        fa *= 0.5
                    side = -1
                else:
                    a, fa = c, fc
                    if side == 1:
                        fb *= 0.5
                    side = 1
            er = (a * fb - b * fa) / (fb - fa)
        out_erev[i] = er
    return npred


@njit(cache=True, nogil=True)
def lateral_batch(idx, sig0, e0, sgn, y0, e, ef, sigf, logtab, h0, dh, kl, kd, ld, k_drag, rp,
                  w, lon_t, lat_t, de_max, h_max, hold, iters, out_rev, out_hold, out_erev,
                  out_npred, de_fine=0.005, drag_ref=0.0):
    """Predicted final crossrange for the cases in ``idx`` (rotating model, the FNPEG
    magnitude profile through (e0, sig0) and (ef, sigf)), in rad of central angle, + right of
    the target's line at ef (``target_components``).

    out_rev: the bank sign reversed now and held to ef. With ``hold`` (1) or ``iters > 0``
    also out_hold (the current sign held to ef); with ``iters > 0`` also out_erev: the
    reversal energy in (e, ef) that nulls the predicted crossrange, by ``iters`` Illinois
    (modified regula falsi) steps on the bracket [e, ef]; +inf where reversing now and never
    reversing do not bracket zero (no single reversal can null it). ``hold`` 2 (with
    ``iters`` 0): out_hold from the X_rev prediction alone, X_rev minus twice the crossrange
    that the lateral lift makes along it (one integration instead of two). Outputs not
    asked for are left untouched.
    Every prediction integrates the same equations and density row as the longitudinal
    solve (``predict_rotating``); the step is ``de_max`` throughout (``drag_ref <= 0``) or
    the drag-scaled step between ``de_fine`` and ``de_max`` (``propagate_lateral``).
    """
    y = [0.0] * 6
    y8 = [0.0] * 8
    for jj in range(idx.shape[0]):
        i = idx[jj]
        out_npred[i] = lateral_one(i, sig0, e0, sgn, y0, e, ef, sigf, logtab, h0, dh, kl, kd,
                                   ld, k_drag, rp, w, lon_t, lat_t, de_max, h_max, hold, iters,
                                   out_rev, out_hold, out_erev, de_fine, drag_ref, y, y8)
