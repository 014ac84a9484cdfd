"""The streaming Hankel engine: samples in, windows' singular values out.

- ``ring``: the mirrored ring buffer every window is read from (one contiguous view per window).
- ``window_svd``: ``WindowSVD``, the sliding-Gram, warm-started, certified truncated SVD per window;
  ``_kernels`` holds its numba kernels (arrays and scalars only).
- ``stream_kernels``: numba kernels under the windowed features: the anti-alias decimator, the subspace
  feature's projected correlation Hankel Z = Lf H Rp slid per sample (each new Hankel column projected on
  both sides, O(pL r) per sample, independent of K, with periodic exact re-sums), its tilts, and one
  compiled call for a live block.
- ``hankel``: the plain reference (explicit block Hankel + LAPACK) every fast path is tested against.
- ``bench``: the per-window latency suite behind ``svfdi bench``.

Layer rule (enforced by tests/test_layers.py): the engine imports only ``config``, ``errors`` and
``results`` from the package, never ``io``, ``detect``, ``models``, ``sinks``, ``replay`` or ``commands``.
"""
