"""The streaming Hankel engine: samples in, windows' singular values out.

- ``ring``: the mirrored ring buffer every window is read from (one contiguous view per window).
- ``window_svd``: ``WindowSVD``, the sliding-Gram, warm-started, certified truncated SVD per window;
  ``_kernels`` holds its numba kernels (arrays and scalars only).
- ``lag_products``: numba kernels under the windowed features: the anti-alias decimator and the sliding
  lag products Σ x(u) x(u-ℓ)ᵀ from which a window's correlation Hankel is assembled in O(L² p²)
  (independent of K), with periodic exact rebuilds; also the batched tilt of the subspace feature.
- ``hankel``: the plain reference (explicit block Hankel + LAPACK) every fast path is tested against.
- ``bench``: the per-window latency suite behind ``svfdi bench``.

Layer rule (enforced by tests/test_layers.py): the engine imports only ``config``, ``errors`` and
``results`` from the package, never ``io``, ``detect``, ``models``, ``sinks``, ``replay`` or ``commands``.
"""
