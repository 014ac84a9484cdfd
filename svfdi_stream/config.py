"""Numba options in one place: every kernel is compiled with these.

``cache=True`` keeps compiled kernels on disk so the test suite and the CLI do not recompile them on every
start; no ``fastmath``, since the kernels see NaN and feed thresholds.
"""

from __future__ import annotations

NUMBA_OPTIONS: dict[str, bool] = {"cache": True, "nogil": True}
