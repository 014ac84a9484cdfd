"""The per-window latency benchmark of :class:`svfdi_stream.engine.window_svd.WindowSVD` (``svfdi bench``).

Workloads (DESIGN: p channels, L block rows, K columns, r rank) W1-W3 run at hop 1 and hop 16, on one
process and as two independent streams on two processes. Per run:

- ``median_us``, ``p99_us``: wall time of one ``update`` call that completes one window (a block of
  ``hop`` samples), i.e. the streaming latency including the Python wrapper;
- ``batch_us``: the same engine fed large blocks, time per window (throughput view);
- ``samples_per_s``: samples consumed per second in large blocks (summed over the processes), and
  ``throughput_ratio``: its 2-process value over the 1-process one, to be read against the machine's
  ``parallel_capacity_*`` (the same ratio for plain spinning processes, measured before and after);
- ``baseline_median_us``: rebuilding the window's Hankel and ``numpy.linalg.svd(compute_uv=False)``,
  ``svds_median_us``: the same with ``scipy.sparse.linalg.svds(k=r)``, both in the same processes;
- ``speedup`` = baseline_median_us / median_us (``speedup_cpu``: the same from thread CPU time, less
  disturbed by other load on shared cores); ``max_rel_err``: max |σ̂_i - σ_i| / σ_1 over the checked
  windows (``checked``), against that exact baseline; ``peak_rss_mb``: peak resident memory of a
  measuring process;
- ``gram_median_us``: the plain alternative measured in the same process, a sliding Gram G = H Hᵀ kept by
  its rank-2 change per sample and ``eigvalsh`` of it per window (the faster of numba's and numpy's
  ``eigvalsh`` counts), and ``vs_gram`` = gram_median_us / median_us (>= 1: the engine is not slower;
  ``vs_gram_cpu`` the same from thread CPU time). The latency windows run in 10 chunks, each followed by
  its share of the baseline's and the Gram's windows, so that all three are timed under the same load;
- ``fallback_share``: windows the tracked subspace did not certify, of them ``dense_share`` from the
  eigen-solve of the maintained Gram and ``svd_share`` from the SVD of H; ``steps_per_window``: subspace
  improvement steps per window;
- ``state_bytes``: the engine's arrays (``state_model``: n² = (pL)² and N p, what they scale with).

Signals (``SIGNALS``): ``modes`` is a plant-like output, r/2 + 1 lightly damped modes (damping ratios
0.2-0.7 %, the last mode weaker, so σ_{r+1}, σ_{r+2} are signal too) with random mode shapes over the p
channels, under white-noise forcing, plus white measurement noise at 40 dB SNR; it runs on one and two
processes. The hard cases run on one process: ``noise_tone`` (white noise and one tone: σ_2 ... in a noise
cluster), ``rank_gt_modes`` (two tones and 5 % noise: r above the four signal values) and ``dead_channel``
(channel 0 gone to white noise).

BLAS runs single-threaded (``OPENBLAS_NUM_THREADS=1``): on a few shared cores threaded BLAS is slower at
these sizes, and two streams on two processes is the multi-core story.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import time
from dataclasses import dataclass, field

import numpy as np

from numba import njit

from svfdi_stream.config import JIT
from svfdi_stream.errors import ConfigError

__all__ = ["SIGNALS", "WORKLOADS", "Run", "machine_info", "run_suite", "workload_signal", "write_results"]

#: name -> (channels p, block rows L, columns K, rank r)
WORKLOADS: dict[str, tuple[int, int, int, int]] = {
    "W1": (3, 10, 100, 6),
    "W2": (3, 32, 512, 8),
    "W3": (16, 16, 1024, 10),
}
HOPS = (1, 16)
#: the monitor's own use of the engine (``hankel_sigma`` of every window, ``detect.windowing``): the default
#: configuration on chain4 (4 channels, L = 21, a window of 2L + K - 1 = 683 decimated samples, so the data
#: Hankel has 683 - 21 + 1 = 663 columns; rank 8; a window every 10 decimated samples). Its data (ambient
#: chain4 at 40 dB, decimated and standardised as the monitor does) come from the models layer, which the
#: engine may not import: ``benchmarks/latency.py`` simulates them and passes them in (``Run.data``).
MONITOR: tuple[int, int, int, int] = (4, 21, 663, 8)
MONITOR_HOP = 10
SHAPES: dict[str, tuple[int, int, int, int]] = {**WORKLOADS, "monitor": MONITOR}
#: signal kind -> what it is (the hard ones put σ_r inside a cluster of noise singular values)
SIGNALS: dict[str, str] = {
    "modes": "r/2 + 1 lightly damped modes under white-noise forcing, 40 dB noise (well separated σ_r)",
    "noise_tone": "white noise plus one tone (σ_2, σ_3, ... a noise cluster)",
    "rank_gt_modes": "two tones plus 5 % white noise: rank r above the 4 signal singular values",
    "dead_channel": "the modes of 'modes' with channel 0 gone to white noise of the same RMS",
}
#: signals supplied by the caller (``Run.data``), not drawn here
EXTERNAL_SIGNALS: dict[str, str] = {
    "chain4": "ambient chain4 response at 40 dB, anti-alias filtered, decimated by 10 and standardised, as "
    "the monitor feeds it to WindowSVD (benchmarks/latency.py)",
}
KEYS = (
    "workload", "signal", "p", "rows", "cols", "rank", "hop", "processes", "median_us", "p99_us", "baseline_median_us",
    "speedup", "max_rel_err", "samples_per_s", "peak_rss_mb", "gram_median_us", "vs_gram", "fallback_share",
    "dense_share", "svd_share", "steps_per_window", "state_bytes",
)  # fmt: skip


@dataclass(frozen=True)
class Run:
    """One measurement: a workload at a hop on some processes, with how many windows to use."""

    workload: str
    hop: int
    processes: int
    windows: int  # latency windows (one update call each)
    batch_windows: int  # windows of the throughput run
    checked: int  # windows timed with the baseline and compared against it
    svds: int  # windows timed with scipy.sparse.linalg.svds
    seed: int = 0
    signal: str = "modes"
    data: np.ndarray | None = field(default=None, compare=False, repr=False)  # the samples, if not drawn here


def workload_signal(
    n: int,
    p: int,
    r: int,
    *,
    seed: int = 0,
    excitation_seed: int | None = None,
    snr_db: float = 40.0,
    kind: str = "modes",
) -> np.ndarray:
    """n samples (n × p) of one of the benchmark's signals (``SIGNALS``).

    ``"modes"``: r/2 + 1 lightly damped modes under white-noise (ambient) forcing, plus noise at ``snr_db``;
    ``seed`` draws the plant (frequencies, damping ratios, mode shapes), ``excitation_seed`` (default: the
    same) the impulses and the noise, so several blocks of one plant can be drawn. The other kinds are the
    hard cases of the engine: see ``SIGNALS``.

    Examples
    --------
    >>> workload_signal(500, 3, 6).shape
    (500, 3)
    >>> workload_signal(500, 3, 6, kind="noise_tone").shape
    (500, 3)
    """
    if kind not in SIGNALS:
        raise ConfigError(f"unknown signal {kind!r} (known: {', '.join(SIGNALS)})", field="signal")
    rng = np.random.default_rng([seed, 7] if kind != "modes" else seed)
    t = np.arange(n)
    if kind == "noise_tone":
        f = rng.uniform(0.05, 0.3)
        return rng.standard_normal((n, p)) + 2.0 * np.outer(np.sin(2 * np.pi * f * t), rng.standard_normal(p))
    if kind == "rank_gt_modes":
        y = np.zeros((n, p))
        for f in rng.uniform(0.03, 0.3, 2):
            y += np.outer(np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)), rng.standard_normal(p))
        return y + 0.05 * np.sqrt(np.mean(y * y)) * rng.standard_normal((n, p))
    y = _modes_signal(n, p, r, seed=seed, excitation_seed=excitation_seed, snr_db=snr_db)
    if kind == "dead_channel":
        y[:, 0] = np.sqrt(np.mean(y * y)) * rng.standard_normal(n)
    return y


def _modes_signal(n: int, p: int, r: int, *, seed: int, excitation_seed: int | None, snr_db: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n_modes = r // 2 + 1
    freqs = np.sort(rng.uniform(0.02, 0.35, n_modes))  # cycles per sample
    zetas = rng.uniform(0.002, 0.007, n_modes)  # structures: a few tenths of a percent
    amps = np.ones(n_modes)
    amps[-1] = 0.3
    shapes = rng.standard_normal((n_modes, p))
    if excitation_seed is not None:
        rng = np.random.default_rng([seed, excitation_seed])
    y = np.zeros((n, p))
    for f, z, a, shape in zip(freqs, zetas, amps, shapes, strict=True):
        w = 2.0 * np.pi * f
        a1, a2 = 2.0 * np.exp(-z * w) * np.cos(w * np.sqrt(1.0 - z * z)), -np.exp(-2.0 * z * w)
        x = _resonate(rng.standard_normal(n + 4000), a1, a2)[4000:]  # ambient forcing, past its transient
        x *= a / max(float(np.std(x)), 1e-300)
        y += np.outer(x, shape)
    noise = np.sqrt(np.mean(y * y)) * 10.0 ** (-snr_db / 20.0)
    return y + noise * rng.standard_normal((n, p))


def _resonate(u: np.ndarray, a1: float, a2: float) -> np.ndarray:
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -a1, -a2], u)


def _hankel(win: np.ndarray, L: int, K: int) -> np.ndarray:
    """Rebuild of the pL × K block Hankel of one window (the baseline's first step)."""
    p = win.shape[1]
    v = np.lib.stride_tricks.sliding_window_view(win, K, axis=0)  # (L, p, K) views
    return np.ascontiguousarray(v[:L]).reshape(p * L, K)


@njit(**JIT)
def gram_window(y, L, K, h, G, end, skip):
    """The plain alternative: slide G = H Hᵀ by its rank-2 change per sample (h samples from the window
    ending at ``end``), then ``eigvalsh`` of it; returns λ_max (``skip`` = 1: the update only)."""
    p = y.shape[1]
    n = p * L
    N = L + K - 1
    a = np.empty(n)
    b = np.empty(n)
    for t in range(end + 1, end + h + 1):
        s = t - N + 1
        for i in range(L):
            for c in range(p):
                a[i * p + c] = y[s + K - 1 + i, c]  # the column that enters
                b[i * p + c] = y[s - 1 + i, c]  # the column that leaves
        for i in range(n):
            ai = a[i]
            bi = b[i]
            gi = G[i]
            for j in range(n):
                gi[j] += ai * a[j] - bi * b[j]
    if skip:
        return 0.0
    return np.linalg.eigvalsh(G)[n - 1]


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(run: Run, barrier: object | None = None) -> dict:
    """Measure one process's share of a run (called in a worker process; see :func:`run_suite`)."""
    from scipy.sparse.linalg import svds

    from svfdi_stream.engine.window_svd import WindowSVD

    p, L, K, r = SHAPES[run.workload]
    h = run.hop
    N = L + K - 1
    warm = 20
    n_lat = run.windows
    n = N - 1 + (warm + n_lat + run.batch_windows) * h
    if run.data is not None:
        if run.data.shape[0] < n or run.data.shape[1] != p:
            raise ConfigError(f"{run.signal} data of shape {run.data.shape} for {n} × {p} samples", field="data")
        y = np.ascontiguousarray(run.data[:n], dtype=np.float64)
    else:
        y = workload_signal(n, p, r, seed=run.seed, kind=run.signal)
    eng = WindowSVD(channels=p, rows=L, cols=K, rank=r, hop=h)
    pos = N - 1 + warm * h
    eng.update(y[:pos])  # compile (or load the cache) and fill the first windows
    if barrier is not None:
        barrier.wait()
    # ---- latency (one update call per window), with the baseline and the sliding Gram side by side: the
    # latency windows run in 10 chunks, each followed by its share of baseline and Gram windows, so that the
    # three see the same load on shared cores (their ratios are what the suite reports) ----
    lat = np.empty(n_lat)
    lat_cpu = np.empty(n_lat)
    sig = np.empty((n_lat, r))
    clock = time.perf_counter_ns
    cpu = time.thread_time_ns  # CPU time of this thread: less sensitive to other load on shared cores
    idx = np.unique(np.linspace(0, n_lat - 1, max(1, run.checked)).astype(int))
    base = np.empty(idx.size)
    base_cpu = np.empty(idx.size)
    err = 0.0
    # the sliding Gram (rank-2 update per sample) + eigvalsh per window, one call per window
    n_g = max(1, min(run.checked, n_lat))
    e0 = N - 1 + warm * h  # the first latency window's end
    Hg = _hankel(y[e0 - N + 1 : e0 + 1], L, K)
    G = Hg @ Hg.T
    gram_window(y, L, K, h, G, e0, 1)  # compile / load, then restart from the exact Gram
    G = Hg @ Hg.T
    half = (n_g + 1) // 2
    gram = np.empty(half)  # eigvalsh inside the numba kernel
    gram_np = np.empty(half)  # the kernel's update, then numpy's eigvalsh (whichever is faster counts)
    gram_c = np.empty(half)
    gram_np_c = np.empty(half)
    g_end = e0
    n_chunks = min(10, n_lat)
    bounds = np.linspace(0, n_lat, n_chunks + 1).astype(int)
    b_done = 0
    g_done = 0
    for c in range(n_chunks):
        for w in range(bounds[c], bounds[c + 1]):
            blk = y[pos : pos + h]
            c0 = cpu()
            t0 = clock()
            out = eng.update(blk)
            lat[w] = clock() - t0
            lat_cpu[w] = cpu() - c0
            sig[w] = out[0]
            pos += h
        while b_done < idx.size and idx[b_done] < bounds[c + 1]:  # rebuild + SVD, also the reference values
            w = int(idx[b_done])
            end = N - 1 + (warm + w) * h
            c1 = cpu()
            t1 = clock()
            s = np.linalg.svd(_hankel(y[end - N + 1 : end + 1], L, K), compute_uv=False)
            base[b_done] = clock() - t1
            base_cpu[b_done] = cpu() - c1
            err = max(err, float(np.max(np.abs(sig[w] - s[:r])) / s[0]))
            b_done += 1
        while g_done < (n_g * (c + 1)) // n_chunks:
            j = g_done
            c1 = cpu()
            t1 = clock()
            if j % 2 == 0:
                gram_window(y, L, K, h, G, g_end, 0)
                gram[j // 2] = clock() - t1
                gram_c[j // 2] = cpu() - c1
            else:
                gram_window(y, L, K, h, G, g_end, 1)
                np.linalg.eigvalsh(G)
                gram_np[j // 2] = clock() - t1
                gram_np_c[j // 2] = cpu() - c1
            g_end += h
            g_done += 1
    n_np = max(1, n_g // 2) if n_g > 1 else 0
    gram, gram_c = gram[:half], gram_c[:half]
    gram_np, gram_np_c = (gram_np[:n_np], gram_np_c[:n_np]) if n_np else (gram, gram_c)
    # ---- throughput: large blocks ----
    n_b = run.batch_windows * h
    step = max(h, 4096 - 4096 % h)
    t0 = clock()
    k = pos
    while k < pos + n_b:
        eng.update(y[k : min(k + step, pos + n_b)])
        k += step
    t_batch = (clock() - t0) * 1e-9
    sv = np.empty(max(1, run.svds))
    for j in range(sv.size):
        end = N - 1 + (warm + int(idx[j % idx.size])) * h
        t1 = clock()
        svds(_hankel(y[end - N + 1 : end + 1], L, K), k=r, return_singular_vectors=False, random_state=0)
        sv[j] = clock() - t1
    st = eng.state
    return {
        "lat_ns": lat,
        "lat_cpu_ns": lat_cpu,
        "base_cpu_ns": base_cpu,
        "batch_s": t_batch,
        "batch_samples": n_b,
        "base_ns": base,
        "svds_ns": sv,
        "max_rel_err": err,
        "checked": int(idx.size),
        "peak_rss_mb": _peak_rss_mb(),
        "gram_ns": gram,
        "gram_np_ns": gram_np,
        "gram_cpu_ns": gram_c,
        "gram_np_cpu_ns": gram_np_c,
        "state_bytes": eng.nbytes,
        "dense": st.dense,
        "svd": st.svd,
        "fallbacks": st.fallbacks,
        "iterations": st.iterations,
        "windows_total": st.windows,
    }


def _combine(run: Run, parts: list[dict]) -> dict:
    p, L, K, r = SHAPES[run.workload]
    lat = np.concatenate([d["lat_ns"] for d in parts]) / 1e3
    base = np.concatenate([d["base_ns"] for d in parts]) / 1e3
    sv = np.concatenate([d["svds_ns"] for d in parts]) / 1e3
    gram = min(  # the faster of the two plain sliding-Gram variants
        float(np.median(np.concatenate([d[k] for d in parts]))) / 1e3 for k in ("gram_ns", "gram_np_ns")
    )
    gram_cpu = min(
        float(np.median(np.concatenate([d[k] for d in parts]))) / 1e3 for k in ("gram_cpu_ns", "gram_np_cpu_ns")
    )
    lat_cpu = float(np.median(np.concatenate([d["lat_cpu_ns"] for d in parts]))) / 1e3
    base_cpu = float(np.median(np.concatenate([d["base_cpu_ns"] for d in parts]))) / 1e3
    med = float(np.median(lat))
    base_med = float(np.median(base))
    batch_us = float(np.mean([d["batch_s"] / (d["batch_samples"] / run.hop) for d in parts])) * 1e6
    windows = sum(d["windows_total"] for d in parts)
    return {
        "workload": run.workload, "signal": run.signal, "p": p, "rows": L, "cols": K, "rank": r, "hop": run.hop,
        "processes": run.processes,
        "median_us": round(med, 2), "p99_us": round(float(np.percentile(lat, 99)), 2),
        "baseline_median_us": round(base_med, 1), "speedup": round(base_med / med, 2),
        "max_rel_err": float(max(d["max_rel_err"] for d in parts)),
        "samples_per_s": round(sum(d["batch_samples"] / d["batch_s"] for d in parts), 1),
        "peak_rss_mb": round(max(d["peak_rss_mb"] for d in parts), 1),
        "batch_us": round(batch_us, 2), "batch_speedup": round(base_med / batch_us, 2),
        "svds_median_us": round(float(np.median(sv)), 1),
        "median_cpu_us": round(lat_cpu, 2), "baseline_median_cpu_us": round(base_cpu, 1),
        "speedup_cpu": round(base_cpu / max(lat_cpu, 1e-3), 2),
        "checked": sum(d["checked"] for d in parts), "hankel_rows": p * L,
        "fallback_share": round(sum(d["fallbacks"] for d in parts) / max(windows, 1), 4),
        "steps_per_window": round(sum(d["iterations"] for d in parts) / max(windows, 1), 3),
        "dense_share": round(sum(d["dense"] for d in parts) / max(windows, 1), 4),
        "svd_share": round(sum(d["svd"] for d in parts) / max(windows, 1), 4),
        "gram_median_us": round(gram, 2),
        "vs_gram": round(gram / med, 2),
        "gram_median_cpu_us": round(gram_cpu, 2),
        "vs_gram_cpu": round(gram_cpu / max(lat_cpu, 1e-3), 2),
        "state_bytes": max(d["state_bytes"] for d in parts),
        "state_model": {"n2": (p * L) ** 2, "Np": (L + K - 1) * p},
    }  # fmt: skip


def plan(*, quick: bool, workloads: list[str] | None = None, signals: list[str] | None = None) -> list[Run]:
    """The runs of the suite (``quick``: a few-second smoke run with the same shape).

    The ``"modes"`` signal runs on 1 and 2 processes; the hard signals on one process, fewer windows.
    """
    names = list(WORKLOADS) if workloads is None else workloads
    for name in names:
        if name not in WORKLOADS:
            raise ConfigError(f"unknown workload {name!r} (known: {', '.join(WORKLOADS)})", field="workload")
    kinds = list(SIGNALS) if signals is None else signals
    for kind in kinds:
        if kind not in SIGNALS:
            raise ConfigError(f"unknown signal {kind!r} (known: {', '.join(SIGNALS)})", field="signal")
    # latency windows, batch windows, checked windows, svds windows
    sizes = {
        "W1": (30, 200, 10, 3) if quick else (3000, 20000, 1000, 50),
        "W2": (20, 100, 4, 2) if quick else (2000, 5000, 200, 20),
        "W3": (6, 20, 2, 1) if quick else (1000, 2000, 40, 8),
    }
    hard = {
        "W1": (20, 60, 5, 1) if quick else (1000, 3000, 200, 1),
        "W2": (10, 20, 3, 1) if quick else (400, 600, 40, 1),
        "W3": (4, 6, 2, 1) if quick else (120, 120, 10, 1),
    }
    runs = []
    for kind in kinds:
        for name in names:
            nl, nb, nc, ns = (sizes if kind == "modes" else hard)[name]
            for hop in HOPS:
                for procs in (1, 2) if kind == "modes" else (1,):
                    runs.append(Run(name, hop, procs, nl, nb, nc, ns, signal=kind))
    return runs


def monitor_run(data: np.ndarray, *, quick: bool, signal: str = "chain4") -> Run:
    """The monitor's workload (``MONITOR`` at ``MONITOR_HOP``, one process) on the caller's samples.

    ``data`` needs ``monitor_samples(quick)`` rows of 4 channels (what the monitor feeds ``WindowSVD``).
    """
    nl, nb, nc, ns = (20, 40, 4, 1) if quick else (1000, 2000, 100, 5)
    return Run("monitor", MONITOR_HOP, 1, nl, nb, nc, ns, signal=signal, data=data)


def monitor_samples(quick: bool) -> int:
    """Samples the monitor run needs: a first window, 20 warm-up windows, the latency and batch windows."""
    p, L, K, r = MONITOR
    nl, nb = (20, 40) if quick else (1000, 2000)
    return L + K - 2 + (20 + nl + nb) * MONITOR_HOP


def write_results(stem: str | os.PathLike, result: dict, text: str, *, indent: int = 1) -> None:
    """Write a benchmark's committed results: ``stem.json`` (the numbers) and ``stem.md`` (the report)."""
    from pathlib import Path

    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    stem.with_suffix(".json").write_text(json.dumps(result, indent=indent) + "\n", encoding="utf-8")
    stem.with_suffix(".md").write_text(text, encoding="utf-8")


def machine_info() -> dict:
    """Where the numbers were taken: CPU, cores, load, library versions, BLAS threading."""
    import numba
    import scipy

    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
        "loadavg": [round(x, 2) for x in os.getloadavg()],
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def run_suite(runs: list[Run], *, quick: bool = False, progress: object | None = None) -> dict:
    """Run the measurements in spawned worker processes (fresh ones per run unless ``quick``).

    Returns ``{"machine": {...}, "results": [...]}`` with one result per run, in order.
    """
    import multiprocessing as mp

    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # inherited by the spawned workers before numpy loads
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    ctx = mp.get_context("spawn")
    machine = machine_info()
    machine["parallel_capacity_start"] = parallel_capacity(ctx, 0.2 if quick else 1.0)
    results = []
    pool = ctx.Pool(2) if quick else None
    manager = ctx.Manager()
    try:
        for run in runs:
            own = pool is None
            workers = ctx.Pool(run.processes, maxtasksperchild=1) if own else pool
            try:
                barrier = manager.Barrier(run.processes) if run.processes > 1 else None
                jobs = [workers.apply_async(measure, (run, barrier)) for _ in range(run.processes)]
                parts = [j.get() for j in jobs]
            finally:
                if own:
                    workers.close()
                    workers.join()
            res = _combine(run, parts)
            results.append(res)
            if progress is not None:
                progress(res)
    finally:
        manager.shutdown()
        if pool is not None:
            pool.close()
            pool.join()
    _add_ratios(results)
    machine["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    machine["parallel_capacity_end"] = parallel_capacity(ctx, 0.2 if quick else 1.0)
    return {"machine": machine, "results": results}


def _spin(seconds: float) -> float:
    """Pure-Python work for about ``seconds`` on one core; returns the work done per second."""
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < seconds:
        for _ in range(10_000):
            n += 1
    return n / (time.perf_counter() - t0)


def parallel_capacity(ctx: object, seconds: float = 0.5) -> float:
    """How many cores two processes really get now: work/s of 2 spinning processes over 1 (ideal 2.0).

    The control for ``throughput_ratio``: on shared cores the two streams cannot scale beyond it.
    """
    with ctx.Pool(2) as pool:
        one = pool.apply(_spin, (seconds,))
        two = sum(pool.map(_spin, [seconds, seconds]))
    return round(two / one, 3)


def _add_ratios(results: list[dict]) -> None:
    """``throughput_ratio``: samples/s of the 2-process run over the 1-process run of the same workload/hop."""
    one = {(d["signal"], d["workload"], d["hop"]): d["samples_per_s"] for d in results if d["processes"] == 1}
    for d in results:
        ref = one.get((d["signal"], d["workload"], d["hop"]))
        d["throughput_ratio"] = round(d["samples_per_s"] / ref, 3) if ref else None


def format_table(report: dict) -> str:
    """The results as a fixed-width text table."""
    head = (
        f"{'signal':13} {'wl':3} {'hop':>3} {'proc':>4} {'median_us':>10} {'p99_us':>9} {'base_us':>9} {'speedup':>8} "
        f"{'batch_x':>8} {'gram_us':>9} {'vs_gram':>7} {'dense%':>6} {'max_rel_err':>11} {'samples/s':>11} "
        f"{'x1proc':>6} {'state_kB':>8}"
    )
    lines = [head]
    for d in report["results"]:
        ratio = d.get("throughput_ratio")
        lines.append(
            f"{d['signal']:13} {d['workload']:3} {d['hop']:>3} {d['processes']:>4} {d['median_us']:>10.1f} "
            f"{d['p99_us']:>9.1f} {d['baseline_median_us']:>9.0f} {d['speedup']:>8.1f} {d['batch_speedup']:>8.1f} "
            f"{d['gram_median_us']:>9.0f} {d['vs_gram']:>7.2f} {100 * d['fallback_share']:>6.1f} "
            f"{d['max_rel_err']:>11.1e} {d['samples_per_s']:>11.0f} "
            f"{(ratio if ratio is not None else float('nan')):>6.2f} {d['state_bytes'] / 1024:>8.0f}"
        )
    return "\n".join(lines)
