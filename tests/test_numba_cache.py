"""numba's on-disk cache is reused across processes (kernels compiled once per machine, not per run).

The kernels live in svfdi_stream/engine/; a move of their module, a kernel without cache=True or a
signature that changes from run to run would make every CLI call compile again (seconds each)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import svfdi_stream

PROBE = """
import json, numpy as np, numba
from svfdi_stream import WindowSVD
from svfdi_stream.engine import _kernels
svd = WindowSVD(channels=3, rows=10, cols=100, rank=6, hop=1)
svd.update(np.random.default_rng(0).standard_normal((400, 3)))
stats = {name: (sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values()))
         for name, f in vars(_kernels).items() if isinstance(f, numba.core.registry.CPUDispatcher)}
used = {name: s for name, s in stats.items() if sum(s)}
print(json.dumps(used))
"""


def run_probe() -> dict:
    root = os.path.dirname(os.path.dirname(svfdi_stream.__file__))
    env = {**os.environ, "PYTHONPATH": root, "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=600,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_engine_kernels_load_from_the_cache_in_a_second_process():
    run_probe()  # compiles (or loads) and writes the cache
    second = run_probe()
    assert second, "no engine kernel ran"
    misses = {name: miss for name, (hit, miss) in second.items() if miss}
    assert misses == {}, f"kernels compiled again instead of loaded from the cache: {misses}"
