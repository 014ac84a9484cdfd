"""The monitor's windows while an alarm is raised, in one compiled call (private).

While an alarm is raised every window re-ranks the parameters on the pool of the windows since the onset
(:meth:`svfdi_stream.detect.monitor.Monitor._isolate`: the pool, the pooled feature, its energy under P and
the parameter scores) and reports the scores; its Python costs several times its arithmetic at a 1 s hop.
``raised_block`` runs those steps for the windows of a block while the alarm stays raised and stops before
the first window that clears it (or whose pooled tilt cannot be solved); the monitor's Python loop, the
oracle of this kernel in the tests, takes that window and the events. Only the last window's ranking is
kept (the monitor reports the last ranking of an alarm; its modes are fitted when read).

Symbols as in :mod:`svfdi_stream.detect.clear_windows`: per window a ratio (statistic / threshold), a pool
row (d_r,) appended to the history of cumulative sums (a mirrored ring of ``cap`` rows stamped with the
windows' end times); the pooled feature x̄ (d,) of the windows since the onset is the row mean's tilt
X Y⁻¹ (``tilt_r`` = r, the subspace feature) or the row mean itself (``tilt_r`` = 0), minus the nominal
pooled feature, per unit covered fraction; with P (d × d) and PJ = P J (d × q), info_j = J_jᵀ P J_j, the
scores are a_j² / (info_j x̄ᵀ P x̄) and the drifts a_j / info_j, a = x̄ᵀ PJ.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from svfdi_stream.config import JIT
from svfdi_stream.detect.clear_windows import S_ACTIVE, S_BELOW, S_COUNT, window_ratio
from svfdi_stream.detect.pooling import pool_since
from svfdi_stream.engine.ring import ring_end, ring_store
from svfdi_stream.engine.stream_kernels import lu_tilt

__all__ = ["raised_block"]


@njit(**JIT)
def raised_block(i0, good, ratio, acc, rows, t_end, cum, hist, hist_t, hist_total, history, window_ns, onset_ns,
                 has_onset, state, clear_windows, clear_ratio, tilt_r, dp, pooled0, P, PJ, info, score_cols,
                 scores, alarm, pooled, score, drift, out):  # pragma: no cover - compiled
    """Windows i0, i0 + 1, ... of a block while the alarm is raised (``state[S_ACTIVE]`` = 1).

    Per window: a bad one keeps the alarm and repeats the last scores (NaN for the block's first); a good
    one takes ratio = max(ratio, acc), adds its pool row to ``cum`` and the history, steps the alarm state,
    pools the windows since the onset (``pooling.pool_since``) and writes its parameter scores into
    ``scores[i]`` (column j from score ``score_cols[j]``, 0 where that is -1). Stops before a window that
    would clear the alarm or whose pooled Y is singular. The last good window's pooled feature, scores and
    drifts are left in ``pooled``, ``score``, ``drift``, and ``out[0]`` is the peak ratio of the windows
    done (the alarm's peak on entry). Returns (windows done, rows appended).
    """
    n = good.shape[0]
    dr = rows.shape[1]
    d = pooled.shape[0]
    q = info.shape[0]
    cap = hist.shape[0] // 2
    row = np.empty(dr)
    prev = np.empty(dr)
    m = dp // tilt_r - tilt_r if tilt_r > 0 else 0
    Zt = np.empty((tilt_r + m, tilt_r)) if tilt_r > 0 else np.empty((0, 0))
    T = np.empty((m, tilt_r)) if tilt_r > 0 else np.empty((0, 0))
    tot = hist_total
    i = i0
    while i < n:
        if state[S_ACTIVE] == 0:
            break
        if not good[i]:
            alarm[i] = True
            for j in range(scores.shape[1]):
                scores[i, j] = scores[i - 1, j] if i > 0 else np.nan
            i += 1
            continue
        r, _ = window_ratio(ratio, acc, i)
        below = state[S_BELOW] + 1 if r < clear_ratio else 0
        if below >= clear_windows:
            break  # this window clears: the caller's loop takes it (the event)
        for j in range(dr):
            prev[j] = cum[j]
            cum[j] += rows[i, j]
        ring_store(hist, hist_t, tot, cum, t_end[i])
        total = tot + 1
        # the pool since the onset (as Monitor._pool) and the pooled feature
        off = 1 if total > history else 0
        held = min(total, cap)
        lo = ring_end(total, cap) - held
        _f, _l, _c, covered = pool_since(hist, hist_t, lo, off, held, onset_ns, has_onset, window_ns, row)
        if tilt_r > 0:
            for a_ in range(tilt_r + m):
                for b_ in range(tilt_r):
                    Zt[a_, b_] = row[a_ * tilt_r + b_]
            if not lu_tilt(Zt, tilt_r, T):
                for j in range(dr):  # undo this window's history row: the caller's loop takes it
                    cum[j] = prev[j]
                break
            for a_ in range(m):
                for b_ in range(tilt_r):
                    pooled[a_ * tilt_r + b_] = (T[a_, b_] - pooled0[a_ * tilt_r + b_]) / covered
        else:
            for j in range(d):
                pooled[j] = (row[j] - pooled0[j]) / covered
        tot = total
        ratio[i] = r
        state[S_BELOW] = below
        state[S_COUNT] += 1
        if r > out[0]:
            out[0] = r
        # x̄ᵀ P x̄ and the parameter scores
        # (BLAS products: scalar loops over d = 128 cost several times more)
        den = max(np.dot(pooled, np.dot(P, pooled)), 1e-300)
        pj = np.dot(pooled, PJ) if q > 0 else np.zeros(0)
        for j in range(q):
            s = pj[j]
            score[j] = s * s / (info[j] * den)
            drift[j] = s / info[j]
        for j in range(scores.shape[1]):
            c = score_cols[j]
            scores[i, j] = score[c] if c >= 0 else 0.0
        alarm[i] = True
        i += 1
    return i - i0, tot - hist_total
