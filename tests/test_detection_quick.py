"""The detection benchmark in its quick smoke mode (no timing assertions): it runs and scores sensibly."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "detection.py"


def _load():
    spec = importlib.util.spec_from_file_location("detection_bench", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["detection_bench"] = mod  # the worker processes find its functions by module name
    spec.loader.exec_module(mod)
    return mod


def test_quick_grid_runs_and_scores(tmp_path):
    bench = _load()
    assert bench.main(["--quick", "--no-targets", "--workers", "2", "-o", str(tmp_path)]) == 0
    rep = json.loads((tmp_path / "detection.json").read_text())
    md = (tmp_path / "detection.md").read_text()
    assert rep["quick"] and "chain4/ambient/40dB" in rep["cells"]
    cell = rep["cells"]["chain4/ambient/40dB"]
    big = cell["by_drift"]["20%/abrupt"]
    assert big["runs"] == 2 and big["detection"] == 1.0 and big["top1"] == 1.0
    assert big["mean_delay_s"] > 0
    assert cell["false_alarms"]["nominal_alarms"] == 0
    assert all(r["seed"] for r in rep["runs"])
    assert "| 20%/abrupt |" in md
