"""The pool of the windows since an onset, from the monitor's history of cumulative pool sums (compiled).

The monitor keeps, per good window, the running sum of its pool vectors in a mirrored ring (one row per
window, stamped with the window's end time, int ns; the oldest row may be the sum before the windows kept,
``off`` = 1). For an onset the pool holds the windows that start at or after it (end >= onset + window),
else the first that ends after it, else the last one; their mean pool vector is a difference of two rows.
Windows that began before the onset hold the change over part of their span only, so the isolation also
needs the mean covered fraction clip((end - onset) / window, 0, 1) over those windows (at least 0.25).

The isolation re-pools on every window while an alarm is raised: one call here replaces two searches,
a few views and slices and five numpy reductions.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from svfdi_stream.config import JIT

__all__ = ["pool_since"]


@njit(**JIT)
def pool_since(cum, t_ns, lo, off, held, onset_ns, has_onset, window_ns, row):
    """Mean row of the windows since the onset into ``row``; returns (first, last, count, covered).

    cum : (2 cap, d) the ring's rows, t_ns (2 cap,) its stamps; the ``held`` rows from row ``lo`` are the
    history, oldest first, the first ``off`` of them only a sum before the kept windows. ``first``, ``last``
    index the window times t_ns[lo + off:lo + held]; covered is 1 without an onset.
    """
    base = lo + off
    n_t = held - off
    last = n_t - 1
    first = last
    covered = 1.0
    if has_onset:
        # window end times increase: the first that starts at or after the onset (end >= onset + window),
        # else the first that ends after it, else the last
        times = t_ns[base:base + n_t]
        full = np.searchsorted(times, onset_ns + window_ns, side="left")
        after = np.searchsorted(times, onset_ns, side="right")
        first = full if full <= last else (after if after <= last else last)
        w = float(max(window_ns, 1))
        acc = 0.0
        for j in range(first, n_t):
            f = (t_ns[base + j] - onset_ns) / w
            acc += min(max(f, 0.0), 1.0)
        covered = max(acc / (n_t - first), 0.25)
    count = last - first + 1
    hi = base + last
    if first + off > 0:
        for c in range(row.shape[0]):
            row[c] = (cum[hi, c] - cum[base + first - 1, c]) / count
    else:
        for c in range(row.shape[0]):
            row[c] = cum[hi, c] / count
    return first, last, count, covered
