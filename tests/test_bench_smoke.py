"""`svfdi bench --quick --json`: the report's shape and the accuracy contract (no timing assertions)."""

import json

from svfdi_stream.engine.bench import KEYS, SIGNALS, WORKLOADS
from svfdi_stream.cli import main


def test_quick_bench_json_shape_and_accuracy(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--json", "-o", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert json.loads(out.read_text()) == report
    assert set(report) >= {"machine", "results"}
    assert {"cpu", "cores", "numpy", "numba"} <= set(report["machine"])
    rows = report["results"]
    seen = {(d["signal"], d["workload"], d["hop"], d["processes"]) for d in rows}
    want = {("modes", w, h, n) for w in WORKLOADS for h in (1, 16) for n in (1, 2)}
    want |= {(k, w, h, 1) for k in SIGNALS if k != "modes" for w in WORKLOADS for h in (1, 16)}
    assert seen == want
    for d in rows:
        assert set(KEYS) <= set(d)
        p, L, K, r = WORKLOADS[d["workload"]]
        assert (d["p"], d["rows"], d["cols"], d["rank"]) == (p, L, K, r)
        for key in ("median_us", "p99_us", "baseline_median_us", "speedup", "samples_per_s", "peak_rss_mb"):
            assert isinstance(d[key], int | float) and d[key] > 0, key
        assert 0.0 <= d["max_rel_err"] <= 1e-6
        assert d["checked"] >= 1
        assert d["gram_median_us"] > 0 and d["state_bytes"] > 0
        assert 0.0 <= d["svd_share"] <= d["fallback_share"] <= 1.0
    two = [d for d in rows if d["processes"] == 2]
    assert all(d["throughput_ratio"] > 0 for d in two)


def test_bench_bad_options_exit_2(tmp_path, capsys):
    assert main(["bench", "--quick", "--workload", "W9"]) == 2
    assert "W9" in capsys.readouterr().err
    assert main(["bench", "--quick", "--signal", "chirp"]) == 2
    assert "chirp" in capsys.readouterr().err
    assert main(["bench", "--quick", "-o", str(tmp_path / "missing" / "x.json")]) == 2
    assert "--output" in capsys.readouterr().err
