"""The runaway guard's per-step check, compiled (numba): ``DensityGuard.update`` after the
sensed density and the drag-scale logarithms (computed with NumPy) for the cases checked.

One loop over the checked cases in place of some seventy array operations a step, with the
same arithmetic operation for operation as the array version it replaced, so the decisions
are the same bit for bit (docs/benchmarks.md).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _interp(y, i_row, x0, dx, nx, h):
    """Linear interpolation of row ``i_row`` of y (uniform grid x0 + dx k, nx nodes) at h."""
    u = min(max((h - x0) / dx, 0.0), nx - 1.0)
    k = min(int(u), nx - 2)
    w = u - k
    return (1.0 - w) * y[i_row, k] + w * y[i_row, k + 1]


@njit(cache=True, nogil=True)
def guard_check(on, h, ln_meas, scale_p, scale_f, primary, fallback_ld, g_start, g_step,
                g_count, snap_every, s_x0, s_dx, lag, bias_weight, skill_weight, skill_margin,
                consistency, forecast, recover, min_scored, ring, age, bias, max_bias, skill,
                scored, fallback, agree, trips, fallback_steps, checked_steps,
                max_consistency, max_forecast):
    """``DensityGuard.update``'s checks and decisions for the cases ``on`` (their altitudes
    h, sensed ln rho ``ln_meas``, ln drag scales of the primary and the fallback, one per
    checked case); ``primary`` and ``fallback_ld``: the two ln rho rows (N, g_count) on the
    onboard grid; the snapshots keep every ``snap_every``-th node (a grid from ``s_x0`` by
    ``s_dx``). The state arrays are the guard's, updated in place."""
    size = 2 * lag
    n_snap = ring.shape[3]
    for jj in range(on.shape[0]):
        i = on[jj]
        hh = h[jj]
        lm = ln_meas[jj]
        sp = scale_p[jj]
        # the primary at the current altitude (its row shifted by its ln drag scale)
        u = min(max((hh - g_start) / g_step, 0.0), g_count - 1.0)
        k = min(int(u), g_count - 2)
        w = u - k
        r_c = abs((1.0 - w) * (primary[i, k] + sp) + w * (primary[i, k + 1] + sp) - lm)
        a_i = age[i]
        # r_f[k, j]: forecast residual of estimator j (primary, fallback) at lead (k + 1) lag
        r00 = 0.0
        r01 = 0.0
        r10 = 0.0
        r11 = 0.0
        signed = 0.0
        due0 = a_i >= lag
        due1 = a_i >= size
        if due0:
            slot = (a_i - lag) % size
            v = _interp(ring[slot, 0], i, s_x0, s_dx, n_snap, hh) - lm
            signed = v
            r00 = abs(v)
            r01 = abs(_interp(ring[slot, 1], i, s_x0, s_dx, n_snap, hh) - lm)
        if due1:
            slot = (a_i - 2 * lag) % size
            r10 = abs(_interp(ring[slot, 0], i, s_x0, s_dx, n_snap, hh) - lm)
            r11 = abs(_interp(ring[slot, 1], i, s_x0, s_dx, n_snap, hh) - lm)
        # this step's snapshots (every ``snap_every``-th node), after the reads
        slot = a_i % size
        sf = scale_f[jj]
        for q in range(n_snap):
            ring[slot, 0, i, q] = np.float32(primary[i, q * snap_every] + sp)
            ring[slot, 1, i, q] = np.float32(fallback_ld[i, q * snap_every] + sf)
        age[i] = a_i + 1
        finite = (math.isfinite(r_c) and math.isfinite(r00) and math.isfinite(r01)
                  and math.isfinite(r10) and math.isfinite(r11))
        if not finite:
            r_c = 0.0
            r00 = 0.0
            r01 = 0.0
            r10 = 0.0
            r11 = 0.0
        if finite and due0:
            bias[i] += bias_weight * (signed - bias[i])
        max_bias[i] = max(max_bias[i], abs(bias[i]))
        if finite and due1:
            skill[0, 0, i] += skill_weight * (r00 - skill[0, 0, i])
            skill[0, 1, i] += skill_weight * (r01 - skill[0, 1, i])
            skill[1, 0, i] += skill_weight * (r10 - skill[1, 0, i])
            skill[1, 1, i] += skill_weight * (r11 - skill[1, 1, i])
            scored[i] += 1
        ready = scored[i] >= min_scored
        # the primary yields only where the fallback forecasts better at both leads
        worse = ready and (skill[0, 0, i] > skill[0, 1, i] + skill_margin) and (
            skill[1, 0, i] > skill[1, 1, i] + skill_margin)
        bad = finite and (r_c > consistency or r00 > forecast or worse)
        good = (finite and r_c <= 0.5 * consistency and r00 <= 0.5 * forecast
                and not (ready and skill[0, 0, i] > skill[0, 1, i]
                         and skill[1, 0, i] > skill[1, 1, i]))
        if bad and not fallback[i]:
            trips[i] += 1
        agree[i] = agree[i] + 1 if good else 0
        if bad:
            fallback[i] = True
        if fallback[i] and agree[i] >= recover:
            fallback[i] = False
        if fallback[i]:
            fallback_steps[i] += 1
        checked_steps[i] += 1
        max_consistency[i] = max(max_consistency[i], r_c)
        max_forecast[i] = max(max_forecast[i], r00)
