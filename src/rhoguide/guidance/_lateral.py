"""Predictive lateral channel kernel (numba): one guidance call's reversal decisions.

``lateral_flips`` is the per-case rule of ``FNPEG`` with ``lateral="predictive"``
(docs/guidance.md): which cases predict their final crossrange at this call, the predictions
themselves (``_predictor.lateral_one``), and which of them reverse. It runs as one compiled
loop so that a call for a single vehicle pays one kernel call rather than some thirty array
operations. The state arrays are ``FNPEG``'s and are updated in place.
"""

from __future__ import annotations

import math

from numba import njit

from rhoguide.guidance._predictor import lateral_one

#: Share of the entry-to-final energy span at the end in which predictions are never skipped
#: (the last reversals are timed there, and the predictions are short and cheap).
NO_SKIP_FRACTION = 0.1


@njit(cache=True, nogil=True)
def lateral_flips(cand, allowed, calls, reversals, max_rev, sig0, e0, sgn, y0, e, ef, sigf,
                  logtab, h0, dh, kl, kd, ld, k_drag, rp, w, lon_t, lat_t, de_max, h_max,
                  hold_mode, iters, margin0, bias, bias_last, last_min, skip_max, skip_sigma,
                  e_entry, de_fine, drag_ref, skip, sig_pred, cross_prev, prev_call, cross_reverse,
                  cross_hold, reversal_energy, first_cross_hold, predictions, flip):
    """Reversal decisions of one guidance call; ``flip`` (N, bool) is set True where a case
    reverses now (and left untouched elsewhere).

    cand: cases with a guidance call now; allowed: those that may reverse (outside the
    cut-off, below the limit ``max_rev``). A case predicts unless it is waiting out a skip
    (``skip``, counted down here) that the longitudinal solve has not cancelled by moving
    sigma0 more than ``skip_sigma`` since the case's last prediction (a new density estimate
    moves the reversal point), and unless no reversal can follow (``allowed`` False and no
    planned reversal asked for, ``iters`` 0).

    The rule: reversing later moves the final crossrange monotonically toward the current
    turn direction, so the null of a single reversal is crossed once. A case reverses at the
    last call before its null: when X_rev at the next call, extrapolated linearly from this
    call's and the last prediction's, has passed the margin; the last allowed reversal goes
    to the nearest call instead. The margin is ``margin0`` [rad] plus ``bias`` times the turn
    still to come (half of |X_rev - X_hold|), scaled by ``bias_last`` for the last allowed
    reversal; X_hold is predicted (``hold_mode`` 1) or taken from X_rev's turn states (2)
    only where the margin needs it, or ``last_min`` [rad] > 0: then the last allowed
    reversal is made only where |X_hold| - |X_rev| exceeds it. After a prediction the next
    one may be skipped for up to ``skip_max`` calls while the reversal point, at the current
    rate, is more than twice as far away, never in the last ``NO_SKIP_FRACTION`` of the
    energy span.
    """
    y = [0.0] * 6
    y8 = [0.0] * 8
    late_span = NO_SKIP_FRACTION * (ef - e_entry)
    for i in range(cand.shape[0]):
        if not cand[i]:
            continue
        if skip[i] > 0 and not (skip_sigma > 0.0 and abs(sig0[i] - sig_pred[i]) > skip_sigma):
            skip[i] -= 1
            continue
        if not (allowed[i] or iters > 0):
            continue
        last = reversals[i] >= max_rev - 1
        # X_hold feeds the planned reversal, the bias margin and the last-reversal test
        need_hold = (iters > 0 or (bias > 0.0 and (not last or bias_last > 0.0))
                     or (last and last_min > 0.0))
        hold = hold_mode if need_hold else 0
        predictions[i] += lateral_one(i, sig0, e0, sgn, y0, e, ef, sigf, logtab, h0, dh, kl,
                                      kd, ld, k_drag, rp, w, lon_t, lat_t, de_max, h_max, hold,
                                      iters, cross_reverse, cross_hold, reversal_energy,
                                      de_fine, drag_ref, y, y8)
        if calls[i] == 0:
            first_cross_hold[i] = cross_hold[i]
        x = cross_reverse[i]
        prev = cross_prev[i]
        dk = max(calls[i] - prev_call[i], 1)
        s = sgn[i]
        prev_ok = math.isfinite(prev)
        step = (x - prev) / dk if prev_ok else 0.0  # change per guidance call
        nxt = x + step
        margin = margin0
        if bias > 0.0:
            turn = 0.5 * abs(x - cross_hold[i])
            margin = margin + bias * (turn if math.isfinite(turn) else 0.0)
        if last:
            margin = bias_last * margin
        # s * x: the predicted final crossrange of reversing now, positive when it lies
        # beyond the target in the direction the new sign turns to (an overshoot)
        early = s * nxt <= margin
        nearest = (s * x <= margin) or (
            (s * nxt <= margin) and abs(s * x - margin) <= abs(s * nxt - margin))
        ok = math.isfinite(x)
        f = ok and allowed[i] and (nearest if last else early)
        if f and last and last_min > 0.0:
            # the last reversal only where it takes out more than ``last_min`` of crossrange
            f = abs(cross_hold[i]) - abs(x) > last_min
        flip[i] = f
        cross_prev[i] = math.nan if f else x
        sig_pred[i] = sig0[i]
        prev_call[i] = calls[i]
        # calls until the reversal point at the current rate; predict again at half of it
        n_skip = 0
        if prev_ok and ok and not f and not (ef - e[i]) < late_span:
            rate = -s * step  # > 0: approaching the reversal point
            if rate > 0.0:
                half = 0.5 * ((s * x - margin) / rate)
                n_skip = skip_max if half >= skip_max + 1 else max(0, int(math.floor(half)) - 1)
            else:
                n_skip = skip_max
        skip[i] = n_skip
        if f:
            # after the reversal the old reverse-now prediction is the new hold prediction
            cross_hold[i] = x
            reversal_energy[i] = math.inf
