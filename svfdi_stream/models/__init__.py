"""Plant models and what is computed from them offline.

- ``plants``: mass-spring-damper plants (the paper's two examples, ``chain4``, user TOML files).
- ``simulate``: seeded simulation of a plant under ambient or impulse excitation, with faults.
- ``process``: a seeded pump loop (8 mixed-unit sensors at 1 Hz, anomalies, a logger that drops samples).
- ``era``: the Eigensystem Realization Algorithm (paper eqs. 7-15), NExT correlations for output-only data.
- ``paper``: the paper's Tables 2-6 recomputed beside the printed values.

Layer rule (enforced by tests/test_layers.py): models import only ``config``, ``errors`` and ``results``
from the package, never ``io``, ``detect``, ``engine``, ``sinks``, ``replay`` or ``commands``.
"""
