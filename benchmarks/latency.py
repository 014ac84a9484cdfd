"""Per-window latency suite of the streaming engine; writes ``benchmarks/results/latency.json`` and ``.md``.

The same measurement as ``svfdi bench`` (see :mod:`svfdi_stream.engine.bench`): workloads W1-W3 at hop 1 and 16,
one process and two independent streams on two processes, against the exact baseline (rebuild + LAPACK)
and ``scipy.sparse.linalg.svds`` measured in the same run.

Usage: ``python benchmarks/latency.py [--quick] [--workload W1 ...] [--out-dir DIR]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from svfdi_stream.engine import bench

TARGETS = {"W1": 14.0, "W2": 120.0, "W3": 150.0}  # wanted speedup at hop 1; 2 streams: >= 1.8x throughput


def markdown(report: dict, command: str) -> str:
    m = report["machine"]
    lines = [
        "# Streaming engine latency (W1-W3)",
        "",
        f"Measured {m['date_utc']} with `{command}`.",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores ({m['platform']}); Python {m['python']}, numpy {m['numpy']}, "
        f"scipy {m['scipy']}, numba {m['numba']}; BLAS threads {m['blas_threads']}; load average "
        f"{m['loadavg']} at start, {m.get('loadavg_end')} at end (the machine is shared: absolute numbers are "
        "noisy, ratios taken side by side in one run are what count). Parallel capacity (work/s of two "
        f"spinning processes over one; 2.0 = two free cores): {m.get('parallel_capacity_start')} before, "
        f"{m.get('parallel_capacity_end')} after; the 2-stream throughput ratio cannot exceed it.",
        "",
        "median/p99: one `update` call completing one window (streaming latency incl. the Python wrapper); "
        "baseline: rebuild the Hankel + `numpy.linalg.svd(compute_uv=False)`; batch x: baseline over the "
        "per-window time when fed large blocks; samples/s: large blocks, summed over processes; x1proc: "
        "2-process throughput over 1-process; CPU speedup: the same ratio from thread CPU times (less "
        "disturbed by other load); max_rel_err: max |σ̂-σ|/σ_1 against the baseline on the "
        "checked windows.",
        "",
        "| workload | hop | proc | median µs | p99 µs | baseline µs | speedup | target | CPU speedup | batch x "
        "| svds µs | max_rel_err | checked | samples/s | x1proc | steps/win | fallbacks | RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in report["results"]:
        tgt = f"{TARGETS[d['workload']]:g}x" if d["hop"] == 1 and d["processes"] == 1 else ""
        ratio = d.get("throughput_ratio")
        lines.append(
            f"| {d['workload']} | {d['hop']} | {d['processes']} | {d['median_us']:.1f} | {d['p99_us']:.1f} "
            f"| {d['baseline_median_us']:.0f} | {d['speedup']:.1f} | {tgt} | {d['speedup_cpu']:.1f} "
            f"| {d['batch_speedup']:.1f} "
            f"| {d['svds_median_us']:.0f} | {d['max_rel_err']:.1e} | {d['checked']} | {d['samples_per_s']:.0f} "
            f"| {'' if ratio is None else f'{ratio:.2f}'} | {d['steps_per_window']:.2f} "
            f"| {d['fallback_share']:.2%} | {d['peak_rss_mb']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workload", action="append")
    ap.add_argument("--out-dir", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    command = (
        "python benchmarks/latency.py"
        + (" --quick" if args.quick else "")
        + "".join(f" --workload {w}" for w in args.workload or [])
    )
    runs = bench.plan(quick=args.quick, workloads=args.workload)
    report = bench.run_suite(
        runs,
        quick=args.quick,
        progress=lambda d: print(
            f"  {d['workload']} hop {d['hop']} x{d['processes']}: {d['median_us']:.1f} us (speedup "
            f"{d['speedup']:.1f}, err {d['max_rel_err']:.1e})",
            file=sys.stderr,
            flush=True,
        ),
    )
    report["command"] = command
    bench.write_results(Path(args.out_dir) / "latency", report, markdown(report, command))
    print(bench.format_table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
