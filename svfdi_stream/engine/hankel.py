"""Block-Hankel matrices of plant outputs and their singular values, written plainly from the definition.

Symbols (the paper's): ``y`` is the output sequence, shape (L + K - 1, p) for p channels; ``L`` block rows,
``K`` columns; the block Hankel matrix ``H`` has shape (pL, K) with

    H[i*p:(i+1)*p, j] = y[i + j]        for 0 <= i < L, 0 <= j < K,

and ``σ_1 >= σ_2 >= ...`` are its singular values. This module is the reference (the oracle the streaming
engine in :mod:`svfdi_stream.engine.window_svd` is tested against) and the builder other modules (ERA) reuse.
"""

from __future__ import annotations

import numpy as np

from svfdi_stream.errors import ConfigError, DataError

__all__ = ["block_hankel", "hankel_singular_values"]


def _as_samples(y: np.ndarray) -> np.ndarray:
    arr = np.asarray(y, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise DataError(f"y must have shape (n, p), got {np.shape(y)}", field="y")
    return arr


def _check_dims(rows: int, cols: int) -> tuple[int, int]:
    for name, v in (("rows", rows), ("cols", cols)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise ConfigError(f"{name} must be a positive integer, got {v!r}", field=name)
    return int(rows), int(cols)


def block_hankel(y: np.ndarray, *, rows: int, cols: int) -> np.ndarray:
    """The pL × K block Hankel matrix of ``y``.

    Parameters
    ----------
    y : array_like, shape (L + K - 1, p) (or (L + K - 1,) for one channel)
        Output samples, oldest first. Longer inputs use their first L + K - 1 samples.
    rows : int
        Block rows L.
    cols : int
        Columns K.

    Returns
    -------
    H : ndarray, shape (p*L, K)
        ``H[i*p:(i+1)*p, j] = y[i + j]``.

    Examples
    --------
    >>> block_hankel(np.arange(4.0), rows=2, cols=3)
    array([[0., 1., 2.],
           [1., 2., 3.]])
    """
    L, K = _check_dims(rows, cols)
    arr = _as_samples(y)
    n, p = arr.shape
    if n < L + K - 1:
        raise DataError(f"need at least rows + cols - 1 = {L + K - 1} samples, got {n}", field="y")
    H = np.empty((p * L, K))
    for i in range(L):  # block row i holds y[i], y[i+1], ..., y[i+K-1] as its columns
        H[i * p : (i + 1) * p, :] = arr[i : i + K].T
    return H


def hankel_singular_values(
    y: np.ndarray, *, rows: int, cols: int, rank: int | None = None
) -> np.ndarray:
    """Singular values of ``block_hankel(y, rows=rows, cols=cols)``, largest first (exact, LAPACK).

    Parameters
    ----------
    rank : int, optional
        Keep only the ``rank`` largest (all min(pL, K) when omitted).

    Returns
    -------
    sigma : ndarray, shape (rank,)
    """
    H = block_hankel(y, rows=rows, cols=cols)
    s = np.linalg.svd(H, compute_uv=False)
    if rank is None:
        return s
    if isinstance(rank, bool) or not isinstance(rank, int | np.integer) or not 1 <= rank <= s.size:
        raise ConfigError(f"rank must be an integer in [1, {s.size}], got {rank!r}", field="rank")
    return s[: int(rank)]
