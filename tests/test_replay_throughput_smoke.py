"""benchmarks/replay_throughput.py in its quick mode (no timing asserted; results are committed separately)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_replay_throughput_benchmark_smoke(capsys):
    spec = importlib.util.spec_from_file_location("replay_throughput", ROOT / "benchmarks" / "replay_throughput.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--quick", "--no-cli", "--encodings", "batch,ros2-jointstate"]) == 0
    out = capsys.readouterr().out
    assert "| batch |" in out and "| ros2-jointstate |" in out and "replay / decode" in out
