"""numba's on-disk cache is reused across processes (kernels compiled once per machine, not per run).

The kernels live in svfdi_stream/engine/; a move of their module, a kernel without cache=True or a
signature that changes from run to run would make every CLI call compile again (seconds each). When the
engine does compile, it says so once on stderr (numba's compile event, which follows a cache miss)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import svfdi_stream
from svfdi_stream.engine.window_svd import COMPILE_NOTICE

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


def run_probe(code: str = PROBE, **env_extra: str) -> tuple[dict, str]:
    root = os.path.dirname(os.path.dirname(svfdi_stream.__file__))
    env = {**os.environ, "PYTHONPATH": root, "OPENBLAS_NUM_THREADS": "1", **env_extra}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


def test_engine_kernels_load_from_the_cache_in_a_second_process():
    first, err1 = run_probe()  # compiles (or loads) and writes the cache
    second, err2 = run_probe()
    assert second, "no engine kernel ran"
    misses = {name: miss for name, (hit, miss) in second.items() if miss}
    assert misses == {}, f"kernels compiled again instead of loaded from the cache: {misses}"
    # the notice appears exactly when the entry kernel was compiled, not when it was loaded
    assert (COMPILE_NOTICE in err1) == (first["update_packed"][1] > 0), err1
    assert err1.count(COMPILE_NOTICE) <= 1
    assert COMPILE_NOTICE not in err2, err2


TINY = """
import json, sys
import tiny_kernel
from svfdi_stream.engine.window_svd import _compile_notice
for x in (2.0, 3.0):  # the second call finds it compiled in this process
    with _compile_notice(tiny_kernel.twice, "compiling twice"):
        tiny_kernel.twice(x)
s = tiny_kernel.twice.stats
print(json.dumps({"twice": (sum(s.cache_hits.values()), sum(s.cache_misses.values()))}))
"""


def test_compile_notice_follows_the_cache_lookup(tmp_path):
    """With an empty cache the notice is printed once, with the cache written by that run never."""
    (tmp_path / "tiny_kernel.py").write_text("from numba import njit\n\n@njit(cache=True)\ndef twice(x):\n"
                                             "    return 2.0 * x\n")
    root = os.path.dirname(os.path.dirname(svfdi_stream.__file__))
    env = {"PYTHONPATH": f"{tmp_path}{os.pathsep}{root}", "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    first, err1 = run_probe(TINY, **env)
    second, err2 = run_probe(TINY, **env)
    assert first["twice"] == [0, 1] and err1.count("compiling twice") == 1, (first, err1)
    assert second["twice"] == [1, 0] and "compiling twice" not in err2, (second, err2)
