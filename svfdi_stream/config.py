"""Numba options and numerical defaults, in one place.

``JIT`` is what every kernel in the package is compiled with: ``cache=True`` so compilation happens once
per machine, ``nogil=True`` so kernels can run beside other threads, and no ``fastmath`` because the
kernels see NaN and their outputs feed alarm thresholds.
"""

from __future__ import annotations

JIT: dict = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}

#: Certified error target of the fast engine, relative to σ_1 (10x inside the 1e-6 accuracy contract, the
#: margin absorbs the round-off of the certificate itself).
ENGINE_TOL = 1e-7

#: Subspace iterations tried on one window before the engine falls back to the exact SVD of that window.
ENGINE_MAX_ITER = 6

#: Samples between exact rebuilds of the sliding Gram (bounds round-off accumulation); 0 means "default",
#: which is max(4 K, 4096).
ENGINE_REFRESH = 0
