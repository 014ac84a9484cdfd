"""The monitor's windows while the alarm is clear, in one compiled call per block (private).

At a 1 s hop a live block ends one window, and the monitor's per-window steps (T², the accumulated GLR's
input and scan, the history of pool sums, the alarm state) cost some thirty numpy and Python calls, more
than the feature's own kernels. While the alarm is clear none of those steps needs Python: ``clear_block``
runs them for a whole block and stops before the first window that raises (or at once when the alarm is
already raised); the monitor's Python loop (:meth:`svfdi_stream.detect.monitor.Monitor.update`, the
oracle of this kernel in the tests) takes the windows from there on, with the isolation and the events.

Symbols as in :mod:`svfdi_stream.detect.monitor` and :mod:`svfdi_stream.detect.accumulate`: n windows of
the block, x (n, d) their features, μ (d,) the nominal mean, PW = [P W] (d × (d + c)) so that e = x - μ
gives T² = eᵀ P e and the accumulated test's input w = eᵀ W (c,) from one product; a pool row (n, d_r)
per window enters the history of cumulative sums (a mirrored ring of ``cap`` rows, stamped with the
window's end time in int ns).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from svfdi_stream.config import JIT
from svfdi_stream.detect.accumulate import _scan
from svfdi_stream.engine.ring import ring_store

__all__ = ["clear_block"]

# alarm state, one int64 array: raised (0/1), consecutive windows at or above 1, below the clear ratio,
# windows stepped (as ``comparator.AlarmState``)
S_ACTIVE, S_ABOVE, S_BELOW, S_COUNT = range(4)


@njit(inline="always", **JIT)
def window_ratio(ratio, acc, i):
    """The window's alarm ratio (the largest of its tests' ratios, the accumulated test's included) and the
    accumulated test's own."""
    r = ratio[i]
    a = acc[i]
    if a > r:
        r = a
    return r, a


@njit(**JIT)
def clear_block(x, rows, t_end, mean, PW, h_omni, h_acc, clip, buf, pos, lengths, var, gstart, gcols, dims,
                count, cum, hist, hist_t, hist_total, state, raise_windows, good, stat_o, acc, blen, ratio,
                best, bl, bg):  # pragma: no cover - compiled
    """Tests of every window of the block; history and alarm steps of the windows before the first raise.

    Per window i: ``good[i]`` (a finite feature), ``stat_o[i]`` = T² / h_omni, ``acc[i]`` the accumulated
    GLR's evidence / h_acc and ``blen[i]`` its winning length (NaN for bad windows), from the scan of the
    good windows' clipped w into ``buf`` from row ``pos`` (``accumulate._scan``, whose state the caller
    advances by the returned count of good windows; ``best``, ``bl``, ``bg`` (>= n) receive the scan's
    per good window evidence, length and hypothesis). Then, in order, while the alarm stays clear and no
    window raises: a good window's pool row is added to ``cum`` and appended to the history ring
    (``hist``, ``hist_t``: 2 cap rows, ``hist_total`` rows before), ``ratio[i]`` = max(stat_o, acc) and
    the alarm state steps. Stops before a window that would raise. (The onset candidate of these windows
    is not kept: the monitor's loop derives it afresh at every window, and only a raise reads it.)
    Returns (windows done, good windows scanned, rows appended to the history).
    """
    n, d = x.shape
    c = clip.shape[0]
    ng = 0
    for i in range(n):
        ok = True
        for j in range(d):
            v = x[i, j]
            if not (v - v == 0.0):
                ok = False
                break
        good[i] = ok
        ng += ok
    E = np.empty((ng, d))
    k = 0
    for i in range(n):
        if good[i]:
            for j in range(d):
                E[k, j] = x[i, j] - mean[j]
            k += 1
    EPW = np.dot(E, PW) if ng else np.empty((0, PW.shape[1]))
    w = np.empty((ng, c))
    so = np.empty(ng)
    for k in range(ng):
        s = 0.0
        for j in range(d):
            s += EPW[k, j] * E[k, j]
        so[k] = s / h_omni
        for j in range(c):
            v = EPW[k, d + j]
            w[k, j] = min(max(v, -clip[j]), clip[j])
    if ng:
        _scan(buf, pos, w, lengths, var, gstart, gcols, dims, count, best, bl, bg)
    k = 0
    for i in range(n):
        if good[i]:
            stat_o[i] = so[k]
            acc[i] = best[k] / h_acc
            blen[i] = bl[k]
            k += 1
        else:
            stat_o[i] = np.nan
            acc[i] = np.nan
            blen[i] = np.nan
        ratio[i] = stat_o[i]
    # the history and the alarm state, while clear
    dr = rows.shape[1]
    tot = hist_total
    done = 0
    for i in range(n):
        if state[S_ACTIVE] != 0:
            break
        if not good[i]:
            done += 1
            continue
        r, a = window_ratio(ratio, acc, i)
        above = state[S_ABOVE] + 1 if r >= 1.0 else 0
        if above >= raise_windows or (a >= 1.0 and r >= 1.0):
            break  # this window raises: the caller's loop takes it (isolation, event)
        ratio[i] = r
        for j in range(dr):
            cum[j] += rows[i, j]
        ring_store(hist, hist_t, tot, cum, t_end[i])
        tot += 1
        state[S_ABOVE] = above
        state[S_COUNT] += 1
        done += 1
    return done, ng, tot - hist_total
