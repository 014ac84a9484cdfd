"""Detection and isolation: from windows of samples to alarms that name a parameter.

- ``windowing``: the one streaming path under every feature: numba decimator → ``RingBuffer`` → a
  window every ``hop`` decimated samples, each with ``hankel_sigma`` (the data Hankel's normalised σ from
  ``WindowSVD``); NaN/inf make NaN windows, not errors.
- ``features``: per-window features (the paper's normalised singular values from ``WindowSVD``; the
  subspace tilt of a CVA-weighted correlation Hankel, projected and slid per sample by the engine).
- ``process``: the process-plant feature (T² and SPE of Hankel-stacked standardised samples against a
  nominal PCA model) and the channels an alarm names.
- ``autoconfig``: the Hankel configuration chosen from nominal data, with its reason.
- ``signature``: the learned nominal signature (statistics, calibrated thresholds, fault directions) and
  its versioned JSON file.
- ``comparator``: omnibus, directional and CUSUM tests against the signature; alarm state with hysteresis.
- ``isolation``: ranked fault hypotheses with drift estimates.
- ``monitor``: ``Monitor``, the streaming pipeline of the above (``update(block, t_ns)``).

Layer rule (enforced by tests/test_layers.py): detect may import ``engine``, ``models``, ``config``,
``errors`` and ``results``, never ``io``, ``sinks``, ``replay``, ``fleet`` or ``commands``.
"""
