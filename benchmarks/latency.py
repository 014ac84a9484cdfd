"""Per-window latency suite of the streaming engine; writes ``benchmarks/results/latency.json`` and ``.md``.

The same measurement as ``svfdi bench`` (see :mod:`svfdi_stream.engine.bench`): workloads W1-W3 at hop 1 and 16
on the plant-like signal (one process and two independent streams on two processes) and on the hard signals
(noise cluster at σ_r, rank above the modes, a dead channel; one process), against the exact baseline
(rebuild + LAPACK), a sliding Gram + eigvalsh and ``scipy.sparse.linalg.svds`` measured in the same run.
Beside them the monitor's own workload (``bench.MONITOR``: what ``hankel_sigma`` costs per window of a
replay): p = 4, L = 21, K = 663, r = 8, a window every 10 decimated samples, on ambient chain4 data at
40 dB simulated here (``svfdi_stream.models``), anti-alias filtered and decimated by 10 and standardised
as the monitor does (``svfdi_stream.detect.windowing.Decimator``).

Usage: ``python benchmarks/latency.py [--quick] [--workload W1 ...] [--signal modes ...] [--out-dir DIR]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from svfdi_stream.engine import bench

TARGETS = {"W1": 14.0, "W2": 120.0, "W3": 150.0}  # wanted speedup at hop 1; 2 streams: >= 1.8x throughput


def chain4_samples(n: int, seed: int = 21) -> "np.ndarray":
    """n decimated, standardised samples (n × 4) of chain4's ambient response at 40 dB (the monitor's input)."""
    import numpy as np

    from svfdi_stream.detect.windowing import Decimator
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.models.simulate import simulate

    q = 10
    sim = simulate(get_plant("chain4"), duration_s=(n + 200) * q / 100.0, rate_hz=100.0, snr_db=40.0, seed=seed)
    z, _ = Decimator(channels=4, factor=q).update(sim.y)
    z = z[200:]  # past the anti-alias filter's start
    return np.ascontiguousarray((z - z.mean(axis=0)) / z.std(axis=0))[:n]


def markdown(report: dict, command: str) -> str:
    m = report["machine"]
    lines = [
        "# Streaming engine latency (W1-W3, easy and hard signals)",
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
        "baseline: rebuild the Hankel + `numpy.linalg.svd(compute_uv=False)`; gram: a sliding Gram kept by "
        "its rank-2 change per sample + `eigvalsh` per window (the faster of numba's and numpy's), and vs "
        "gram = gram / median (>= 1: the engine is not slower; gram cpu: the same from thread CPU time); "
        "the latency windows run in 10 chunks, each followed by its share of baseline and Gram windows (all "
        "three under the same load); batch x: baseline over the per-window time "
        "when fed large blocks; cpu x: the speedup from thread CPU time (less disturbed by other load); samples/s: large blocks, summed over processes; x1proc: 2-process "
        "throughput over 1-process; dense: windows the tracker did not certify (the Gram eigen-solve; svd: "
        "of those, by the SVD of H); max_rel_err: max |σ̂-σ|/σ_1 against the baseline on the checked "
        "windows; state: the engine's arrays.",
        "",
        "| signal | workload | hop | proc | median µs | p99 µs | baseline µs | speedup | cpu x | target | gram µs "
        "| vs gram | gram cpu | batch x | max_rel_err | checked | samples/s | x1proc | steps/win | dense | svd "
        "| state kB | RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in report["results"]:
        easy = d["signal"] == "modes"
        tgt = f"{TARGETS[d['workload']]:g}x" if easy and d["hop"] == 1 and d["processes"] == 1 else (
            "" if easy or d["workload"] == "monitor" else ">= 3x"
        )
        ratio = d.get("throughput_ratio")
        lines.append(
            f"| {d['signal']} | {d['workload']} | {d['hop']} | {d['processes']} | {d['median_us']:.1f} "
            f"| {d['p99_us']:.1f} | {d['baseline_median_us']:.0f} | {d['speedup']:.1f} | {d['speedup_cpu']:.1f} | {tgt} "
            f"| {d['gram_median_us']:.1f} | {d['vs_gram']:.2f} | {d.get('vs_gram_cpu', float('nan')):.2f} "
            f"| {d['batch_speedup']:.1f} "
            f"| {d['max_rel_err']:.1e} | {d['checked']} | {d['samples_per_s']:.0f} "
            f"| {'' if ratio is None else f'{ratio:.2f}'} | {d['steps_per_window']:.2f} "
            f"| {d['fallback_share']:.1%} | {d['svd_share']:.1%} | {d['state_bytes'] / 1024:.0f} "
            f"| {d['peak_rss_mb']:.0f} |"
        )
    lines += ["", *summary(report)]
    return "\n".join(lines) + "\n"


def summary(report: dict) -> list[str]:
    """The two questions of the suite: no cliff on hard signals, and the hop-1 targets."""
    one = [d for d in report["results"] if d["processes"] == 1]
    hard = [d for d in one if d["signal"] != "modes" and d["workload"] != "monitor"]
    out = []
    if hard:
        worst_gram = min(hard, key=lambda d: d["vs_gram"])
        worst_cpu = min(hard, key=lambda d: d.get("vs_gram_cpu", d["vs_gram"]))
        worst_base = min(hard, key=lambda d: d["speedup_cpu"])
        out += [
            "## No cliff (hard signals, 1 process)",
            "",
            f"Lowest engine / sliding-Gram ratio in CPU time: {worst_cpu.get('vs_gram_cpu', worst_cpu['vs_gram']):.2f} "
            f"({worst_cpu['signal']} {worst_cpu['workload']} hop {worst_cpu['hop']}), runs below 1.0: "
            f"{sum(d.get('vs_gram_cpu', d['vs_gram']) < 1.0 for d in hard)} of {len(hard)}; in wall time: "
            f"{worst_gram['vs_gram']:.2f} ({worst_gram['signal']} {worst_gram['workload']} hop {worst_gram['hop']}), "
            f"below 1.0: {sum(d['vs_gram'] < 1.0 for d in hard)} of {len(hard)}. Lowest speedup over the rebuild "
            f"in CPU time: {worst_base['speedup_cpu']:.1f}x ({worst_base['signal']} {worst_base['workload']} hop "
            f"{worst_base['hop']}); below 3x: {sum(d['speedup_cpu'] < 3.0 for d in hard)} of {len(hard)} "
            f"(wall time: {sum(d['speedup'] < 3.0 for d in hard)} of {len(hard)}).",
            "",
        ]
    for d in (d for d in one if d["workload"] == "monitor"):
        out += [
            "## The monitor's workload (hankel_sigma: p 4, L 21, K 663, r 8, hop 10, chain4 at 40 dB)",
            "",
            f"Per window: {d['median_us']:.1f} µs median one `update` call of 10 samples, {d['batch_us']:.1f} µs "
            f"in large blocks (the monitor feeds 512-sample pieces); rebuild + SVD {d['baseline_median_us']:.0f} "
            f"µs (speed-up {d['speedup']:.1f}x wall-clock, {d['speedup_cpu']:.1f}x CPU time, {d['batch_speedup']:.1f}x "
            f"in blocks); sliding Gram + eigvalsh {d['gram_median_us']:.0f} µs ({d['vs_gram']:.2f}x); "
            f"max |σ̂-σ|/σ_1 {d['max_rel_err']:.1e} on {d['checked']} checked windows; dense windows "
            f"{d['fallback_share']:.1%}, subspace steps per window {d['steps_per_window']:.2f}; state "
            f"{d['state_bytes'] / 1024:.0f} kB.",
            "",
        ]
    easy = [d for d in one if d["signal"] == "modes" and d["hop"] == 1]
    if easy:
        out += ["## Hop-1 targets (modes signal, 1 process)", "", "| workload | target | wall time | CPU time |",
                "|---|---|---|---|"]
        for d in easy:
            out.append(
                f"| {d['workload']} | {TARGETS[d['workload']]:g}x | {d['speedup']:.1f}x "
                f"({d['median_us']:.1f} µs vs {d['baseline_median_us']:.0f} µs) | {d['speedup_cpu']:.1f}x "
                f"({d['median_cpu_us']:.1f} µs vs {d['baseline_median_cpu_us']:.0f} µs) |"
            )
        out.append("")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workload", action="append")
    ap.add_argument("--signal", action="append")
    ap.add_argument("--out-dir", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    command = (
        "python benchmarks/latency.py"
        + (" --quick" if args.quick else "")
        + "".join(f" --workload {w}" for w in args.workload or [])
        + "".join(f" --signal {k}" for k in args.signal or [])
    )
    runs = bench.plan(quick=args.quick, workloads=[w for w in args.workload or bench.WORKLOADS if w != "monitor"],
                      signals=args.signal)
    if not args.workload or "monitor" in args.workload:
        runs.append(bench.monitor_run(chain4_samples(bench.monitor_samples(args.quick)), quick=args.quick))
    report = bench.run_suite(
        runs,
        quick=args.quick,
        progress=lambda d: print(
            f"  {d['signal']} {d['workload']} hop {d['hop']} x{d['processes']}: {d['median_us']:.1f} us (speedup "
            f"{d['speedup']:.1f}, cpu {d['speedup_cpu']:.1f}, vs gram {d['vs_gram']:.2f}, dense {d['fallback_share']:.0%}, "
            f"err {d['max_rel_err']:.1e})",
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
