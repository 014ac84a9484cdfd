"""Soak run of the streaming engine: 10^7 samples, every checked window within 1e-6 σ_1, memory flat.

A W1-shaped stream (p 3, L 10, K 100, r 6; hop 16 by default) of the benchmark's plant-like signal, fed in
blocks of varying size, with a non-finite sample injected every 2·10^6 samples. Checked against the exact
singular values (rebuilt Hankel + LAPACK): every ``--check-every``-th window, the last 200 windows, and the
windows right after each injected NaN has left the window (recovery). Resident memory is sampled
after every block.

Usage: ``python benchmarks/soak.py [--samples N] [--hop H] [--check-every C] [--json]``; exits 1 if a checked
window is outside the contract, a NaN window is not NaN, or RSS at the end exceeds RSS after the first 10 %
by more than 5 MB.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from svfdi_stream.engine.bench import WORKLOADS, workload_signal
from svfdi_stream.engine.window_svd import WindowSVD

TOL = 1e-6


def rss_mb() -> float:
    with open("/proc/self/status", encoding="utf-8") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def exact(win: np.ndarray, L: int, K: int, r: int) -> np.ndarray:
    p = win.shape[1]
    H = np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(win, K, axis=0)[:L]).reshape(p * L, K)
    return np.linalg.svd(H, compute_uv=False)[:r]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000_000)
    ap.add_argument("--hop", type=int, default=16)
    ap.add_argument("--workload", default="W1", choices=list(WORKLOADS))
    ap.add_argument("--check-every", type=int, default=50)
    ap.add_argument("--nan-every", type=int, default=2_000_000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    p, L, K, r = WORKLOADS[args.workload]
    h, N = args.hop, L + K - 1
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=h)
    nbytes0 = sum(v.nbytes for v in vars(eng).values() if isinstance(v, np.ndarray))
    rng = np.random.default_rng(1)
    tail = np.zeros((0, p))  # the last N - 1 samples before the block, for the reference windows
    t = 0  # samples fed so far
    w_next = 0  # index of the next window
    worst, checked, nan_ok, nan_windows, rss = 0.0, 0, True, 0, []
    fed_time = 0.0
    nan_at = set(range(args.nan_every // 2, args.samples, args.nan_every))
    seed = 0
    while t < args.samples:
        n = int(min(rng.integers(20_000, 200_000), args.samples - t))
        seed += 1
        y = workload_signal(n, p, r, seed=0, excitation_seed=seed)
        for s in [s for s in nan_at if t <= s < t + n]:
            y[s - t, int(rng.integers(p))] = np.nan
        t0 = time.perf_counter()
        out = eng.update(y)
        fed_time += time.perf_counter() - t0
        ext = np.concatenate([tail, y])
        base = t - tail.shape[0]
        last = t + n >= args.samples
        for j in range(out.shape[0]):
            w = w_next + j
            end = N - 1 + w * h
            win = ext[end - N + 1 - base : end + 1 - base]
            if not np.isfinite(win).all():
                nan_windows += 1
                nan_ok &= bool(np.isnan(out[j]).all())
                continue
            recovering = not np.isfinite(ext[max(0, end - N + 1 - base - 4 * h) : end - N + 1 - base]).all()
            if (last and j >= out.shape[0] - 200) or recovering or w % args.check_every == 0:
                s = exact(win, L, K, r)
                worst = max(worst, float(np.max(np.abs(out[j] - s)) / s[0]))
                checked += 1
        w_next += out.shape[0]
        t += n
        tail = ext[-(N - 1) :]
        rss.append(rss_mb())
    nbytes1 = sum(v.nbytes for v in vars(eng).values() if isinstance(v, np.ndarray))
    warm = rss[max(0, len(rss) // 10)]
    growth = rss[-1] - warm  # the blocks' own arrays come and go: compare like with like
    st = eng.state
    report = {
        "workload": args.workload, "p": p, "rows": L, "cols": K, "rank": r, "hop": h,
        "samples": t, "windows": w_next, "checked": checked, "max_rel_err": worst,
        "nan_windows": nan_windows, "nan_windows_all_nan": nan_ok,
        "engine_bytes_start": nbytes0, "engine_bytes_end": nbytes1,
        "rss_mb_first": round(rss[0], 1), "rss_mb_after_10pct": round(warm, 1), "rss_mb_max": round(max(rss), 1),
        "rss_mb_end": round(rss[-1], 1), "rss_growth_mb": round(growth, 2),
        "engine_seconds": round(fed_time, 2), "samples_per_s": round(t / fed_time, 1),
        "refreshes": st.refreshes, "steps": st.iterations, "fallbacks": st.fallbacks,
    }  # fmt: skip
    ok = worst <= TOL and nan_ok and nbytes0 == nbytes1 and growth <= 5.0
    report["ok"] = ok
    if args.json:
        print(json.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k:>22}: {v}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
