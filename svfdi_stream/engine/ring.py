"""Mirrored ring buffer of p-channel samples with integer-nanosecond time stamps.

Symbols: ``p`` channels, capacity ``N`` samples. Storage is ``(2N, p)`` float64 plus ``(2N,)`` int64 time
stamps; sample number ``k`` (counting from 0 since construction or :meth:`RingBuffer.clear`) is written
twice, at rows ``k mod N`` and ``k mod N + N``. The last ``n <= N`` samples are then always the rows
``end - n .. end - 1`` with ``end = ((total - 1) mod N) + N + 1``: one contiguous block, so a Hankel window
is a view, never a copy, and nothing is ever shifted.

Pushing costs two slice copies per block (at most four when the block wraps), whatever its size; a block
longer than ``N`` only writes its last ``N`` samples.

Compiled kernels that write or read a ring's storage directly (the live feature block, the monitor's
compiled windows) use :func:`ring_store` and :func:`ring_end`, the same layout in numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from svfdi_stream.config import JIT
from svfdi_stream.errors import ConfigError, DataError

__all__ = ["RingBuffer", "ring_end", "ring_store"]


@njit(inline="always", **JIT)
def ring_store(data, t_ns, k, row, stamp):  # pragma: no cover - compiled
    """Write sample number ``k`` (``row`` (p,), its stamp) into mirrored storage ``data`` (2N, p), ``t_ns``
    (2N,): rows k mod N and k mod N + N, as :meth:`RingBuffer.append`."""
    cap = data.shape[0] // 2
    pos = k % cap
    for a in range(row.shape[0]):
        data[pos, a] = row[a]
        data[pos + cap, a] = row[a]
    t_ns[pos] = stamp
    t_ns[pos + cap] = stamp


@njit(inline="always", **JIT)
def ring_end(total, cap):  # pragma: no cover - compiled
    """One past the newest row in mirrored storage after ``total`` >= 1 samples (``RingBuffer._end``)."""
    return (total - 1) % cap + cap + 1


class RingBuffer:
    """Bounded FIFO of the last ``capacity`` samples of a ``channels``-channel stream.

    Parameters
    ----------
    channels : int
        Number of output channels p (>= 1).
    capacity : int
        Number of most recent samples N kept (>= 1).

    Examples
    --------
    >>> import numpy as np
    >>> ring = RingBuffer(channels=2, capacity=3)
    >>> ring.push(np.arange(10.0).reshape(5, 2), t_ns=np.arange(5) * 10)
    >>> ring.view(2)
    array([[6., 7.],
           [8., 9.]])
    >>> ring.times(3).tolist(), len(ring), ring.total
    ([20, 30, 40], 3, 5)
    """

    def __init__(self, *, channels: int, capacity: int) -> None:
        channels = _positive_int(channels, "channels")
        capacity = _positive_int(capacity, "capacity")
        self.channels = channels
        self.capacity = capacity
        self._data = np.zeros((2 * capacity, channels))
        self._t_ns = np.zeros(2 * capacity, dtype=np.int64)
        self._total = 0

    # -- state -------------------------------------------------------------------------------------------
    @property
    def total(self) -> int:
        """Number of samples ever pushed (since construction or :meth:`clear`)."""
        return self._total

    def __len__(self) -> int:
        return min(self._total, self.capacity)

    def _end(self) -> int:
        return (self._total - 1) % self.capacity + self.capacity + 1

    # -- writing -----------------------------------------------------------------------------------------
    def push(self, block: np.ndarray, t_ns: np.ndarray | None = None) -> None:
        """Append samples.

        Parameters
        ----------
        block : array_like, shape (n, p) (or (n,) when p == 1)
            The new samples, oldest first; any n >= 0, also n > capacity.
        t_ns : array_like of int, shape (n,), optional
            Their time stamps in integer nanoseconds; zeros when omitted.
        """
        y = np.asarray(block, dtype=np.float64)
        if y.ndim == 1 and self.channels == 1:
            y = y[:, None]
        if y.ndim != 2 or y.shape[1] != self.channels:
            raise DataError(f"block must have shape (n, {self.channels}), got {y.shape}", field="block")
        n = y.shape[0]
        if t_ns is None:
            t = np.zeros(n, dtype=np.int64)
        else:
            t = np.asarray(t_ns)
            if t.shape != (n,):
                raise DataError(f"t_ns must have shape ({n},), got {t.shape}", field="t_ns")
            if t.dtype.kind not in "iu":
                raise DataError("t_ns must hold integer nanoseconds", field="t_ns")
            t = t.astype(np.int64, copy=False)
        if n:
            self._write(y, t)

    def append(self, row: np.ndarray, t_ns: int) -> None:
        """Append one sample: ``row`` (p,) float64 and its time stamp, unchecked (for the package's own
        per-window histories, where the checks of :meth:`push` cost more than the copy)."""
        N = self.capacity
        pos = self._total % N
        self._data[pos] = row
        self._data[pos + N] = row
        self._t_ns[pos] = t_ns
        self._t_ns[pos + N] = t_ns
        self._total += 1

    def _write(self, y: np.ndarray, t: np.ndarray) -> None:
        """Copy n >= 1 samples (n, p) float64 with their int64 stamps (n,) into both halves."""
        n = y.shape[0]
        N = self.capacity
        skip = max(0, n - N)  # samples that would be overwritten within this very block
        start = self._total + skip
        m = n - skip
        pos = start % N
        first = min(m, N - pos)  # rows before the wrap
        for off in (0, N):
            self._data[off + pos : off + pos + first] = y[skip : skip + first]
            self._t_ns[off + pos : off + pos + first] = t[skip : skip + first]
            if first < m:
                self._data[off : off + m - first] = y[skip + first :]
                self._t_ns[off : off + m - first] = t[skip + first :]
        self._total += n

    def clear(self) -> None:
        """Forget every sample (a gap in the data); capacity and channels stay."""
        self._total = 0

    # -- reading -----------------------------------------------------------------------------------------
    def _check_n(self, n: int | None) -> int:
        if n is None:
            return len(self)
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 0 <= n <= len(self):
            raise DataError(f"n must be an integer in [0, {len(self)}], got {n!r}", field="n")
        return int(n)

    def view(self, n: int | None = None) -> np.ndarray:
        """The last ``n`` samples (all held samples when omitted), oldest first, shape (n, p).

        A read-only view into the storage (no copy); it stays valid until the next push.
        """
        n = self._check_n(n)
        end = self._end() if self._total else self.capacity
        out = self._data[end - n : end]
        out.flags.writeable = False
        return out

    def times(self, n: int | None = None) -> np.ndarray:
        """Time stamps (int64 ns) of the last ``n`` samples, oldest first (a read-only view)."""
        n = self._check_n(n)
        end = self._end() if self._total else self.capacity
        out = self._t_ns[end - n : end]
        out.flags.writeable = False
        return out

    def stamp(self, back: int = 0) -> int:
        """Time stamp of the sample ``back`` places before the newest (0: the newest; unchecked, as
        :meth:`append`)."""
        return int(self._t_ns[self._end() - 1 - back])

    def __repr__(self) -> str:
        return f"RingBuffer(channels={self.channels}, capacity={self.capacity}, total={self._total})"


def _positive_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}", field=name)
    return int(value)
