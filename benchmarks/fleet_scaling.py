"""Fleet replay scaling: 1 vs 2 Dask workers on the same recordings, and the scheduler's cost per file.

Run from the repository root::

    python benchmarks/fleet_scaling.py                # 20 recordings of 1 h, results in benchmarks/results/
    python benchmarks/fleet_scaling.py --quick        # smoke run: 4 short recordings, one round, nothing written

What is measured (wall clock, ``--repeat`` rounds of the four runs side by side, clusters started and warmed up
beforehand so start-up and compilation are not counted):

- ``sequential``: ``replay_file`` on each recording in turn in this process, writing the same output
  MCAPs (what a loop of ``svfdi replay -o`` costs without the interpreter start-ups);
- ``1``, ``2``: ``replay_many`` of the same recordings, with outputs, on a local cluster of n workers
  (each run connects a client to the warm cluster: that is counted);
- ``pool2``, the control: the same replays on a ``multiprocessing`` pool of 2 plain processes, no Dask,
  for what the shared machine gives two processes at that moment;
- ``speedup``: the median over the rounds of time(1 worker) / time(2 workers);
- ``overhead_per_file_ms``: the scheduler's round trip per task, from ``replay_many`` of a replay function
  that does nothing (submit, signature dependency, result back, bookkeeping), on 2 workers; and
  (time(1 worker) - time(sequential)) / files, the same cost seen beside real replays;
- ``identical_to_sequential``: every fleet summary equals the sequential one, and every output MCAP holds
  the same windows (bit for bit), alarms and events; the script exits 1 when they differ.

The recordings are chain4 under ambient excitation (every other one with a 5 % drop of k2 half-way),
the signature is learned at the default (automatic) configuration on a separate nominal run.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

RESULTS = Path(__file__).resolve().parent / "results"
QUIET_CORES = 1.8  # a round counts as quiet when two spinning processes got this many cores around it


def noop_replay(path, signature, *, topic=None, output=None):
    """A replay that does nothing: what is left of a fleet run is the scheduler's cost."""
    return SimpleNamespace(summary={"recording": path}, error=None, interrupted=False)


def make_recordings(folder: Path, *, files: int, duration_s: float, nominal_s: float) -> tuple[list[str], str]:
    """``files`` chain4 recordings (every other one with a 5 % drop of k2 half-way) and a signature learned
    at the default configuration on a separate nominal run."""
    from svfdi_stream.io.writer import write_recording
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import Fault, simulate

    plant = get_plant("chain4")
    sim = simulate(plant, duration_s=nominal_s, seed=1000)
    signature = folder / "chain4.signature.json"
    Signature.learn(sim.y, rate_hz=sim.rate_hz, channels=sim.channels,
                    command="benchmarks/fleet_scaling.py").save(signature)
    paths = []
    for i in range(files):
        fault = Fault("k2", -0.05, duration_s / 2) if i % 2 else None
        sim = simulate(plant, duration_s=duration_s, seed=i, fault=fault)
        path = folder / f"unit{i:02d}.mcap"
        write_recording(path, sim.t_ns, sim.y, sim.channels)
        paths.append(str(path))
    return paths, str(signature)


def _warm(path: str, signature: str) -> float:
    """Run in each worker before timing: imports, numba caches, page cache."""
    from svfdi_stream.replay import replay_file

    t0 = time.perf_counter()
    replay_file(path, signature)
    return time.perf_counter() - t0


def run_sequential(paths: list[str], signature, outputs: list[str]) -> tuple[float, list[float], list[dict]]:
    """``replay_file`` on each recording in turn, in this process, writing the same outputs as the fleet."""
    from svfdi_stream.replay import replay_file

    per_file, summaries = [], []
    t0 = time.perf_counter()
    for p, out in zip(paths, outputs, strict=True):
        t1 = time.perf_counter()
        summaries.append({**replay_file(p, signature, output=out).summary, "output": out})
        per_file.append(time.perf_counter() - t1)
    return time.perf_counter() - t0, per_file, summaries


def _cpu_s() -> float:
    """CPU seconds (user + system) this process has used so far."""
    t = os.times()
    return t.user + t.system


def run_fleet(client, paths: list[str], signature_path: str, outdir: Path) -> tuple[float, float, dict]:
    """Wall seconds, CPU seconds (workers and this client together) and the report of one fleet run."""
    from svfdi_stream import fleet

    before = sum(client.run(_cpu_s).values()) + _cpu_s()
    t0 = time.perf_counter()
    report = fleet.replay_many(paths, signature_path, scheduler=client.scheduler.address, outdir=outdir)
    seconds = time.perf_counter() - t0
    cpu = sum(client.run(_cpu_s).values()) + _cpu_s() - before
    if fleet.failed(report):
        raise SystemExit(f"fleet run failed: {fleet.failed(report)[0]['error']}")
    return seconds, cpu, report


_POOL_SIGNATURE: dict = {}


def _pool_replay(job: tuple[str, str, str]) -> float:
    """In a plain worker process: replay one recording with its output; the CPU seconds it took."""
    from svfdi_stream.replay import replay_file
    from svfdi_stream.detect.signature import Signature

    path, signature_path, output = job
    c0 = _cpu_s()
    if signature_path not in _POOL_SIGNATURE:
        _POOL_SIGNATURE[signature_path] = Signature.load(signature_path)
    replay_file(path, _POOL_SIGNATURE[signature_path], output=output)
    return _cpu_s() - c0


def _spin(_: int) -> tuple[float, float]:
    """A fixed pure-Python loop: wall and CPU seconds it took in this process."""
    t0, c0 = time.perf_counter(), time.process_time()
    x = 0
    for i in range(2_000_000):
        x += i
    return time.perf_counter() - t0, time.process_time() - c0


def cores_available(pool) -> float:
    """CPU seconds per wall second that two spinning processes of ``pool`` get now (2.0 on a free machine)."""
    two = pool.map(_spin, range(2), chunksize=1)
    return sum(c for _, c in two) / max(w for w, _ in two)


def run_pool(pool, paths: list[str], signature_path: str, outputs: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds of the recordings replayed by a pool of plain processes (no Dask)."""
    t0 = time.perf_counter()
    cpu = pool.map(_pool_replay, [(p, signature_path, o) for p, o in zip(paths, outputs, strict=True)], chunksize=1)
    return time.perf_counter() - t0, float(sum(cpu))


def measure(paths: list[str], signature_path: str, folder: Path, repeat: int) -> dict:
    """Rounds of (sequential, 1 worker, 2 workers, 2 plain processes), the order rotated each round.

    Both clusters and the process pool are started and warmed up first. The machine is shared, so its
    load moves between runs: the runs of one round are side by side, and a speed-up is the median of the
    per-round ratios. The pool of two plain processes (``multiprocessing``, no Dask) is the control: what
    two processes get out of the machine at that moment.
    """
    import multiprocessing

    from svfdi_stream import fleet
    from svfdi_stream.detect.signature import Signature

    signature = Signature.load(signature_path)
    outs = {}
    for name in ("sequential", "pool"):
        (folder / name).mkdir(parents=True, exist_ok=True)
        outs[name] = fleet.output_names(paths, (folder / name).resolve())
    run_sequential(paths[:1], signature, outs["sequential"][:1])  # warm-up
    names = ["sequential", "1", "2", "pool2"]
    times: dict[str, list[float]] = {k: [] for k in names}
    cpu_s: dict[str, list[float]] = {k: [] for k in names}
    per_file: list[list[float]] = []
    cores: list[list[float]] = []  # per round: cores available before and after it
    pool = multiprocessing.get_context("spawn").Pool(2)
    try:
        pool.map(_pool_replay, [(paths[0], signature_path, outs["pool"][0])] * 2, chunksize=1)  # warm-up
        with fleet.connect(workers=1) as one, fleet.connect(workers=2) as two:
            clusters = {"1": one, "2": two}
            for c in clusters.values():
                c.run(_warm, paths[0], signature_path)
            reports: dict[str, dict] = {}
            for r in range(repeat):
                cores.append([cores_available(pool)])
                order = names[r % len(names):] + names[:r % len(names)]
                for name in order:
                    if name == "sequential":
                        c0 = _cpu_s()
                        seconds, files, summaries = run_sequential(paths, signature, outs["sequential"])
                        cpu = _cpu_s() - c0
                        per_file.append(files)
                    elif name == "pool2":
                        seconds, cpu = run_pool(pool, paths, signature_path, outs["pool"])
                    else:
                        seconds, cpu, reports[name] = run_fleet(clusters[name], paths, signature_path,
                                                                folder / f"out{name}")
                    times[name].append(seconds)
                    cpu_s[name].append(cpu)
                cores[-1].append(cores_available(pool))
                print(f"round {r + 1}/{repeat}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in times.items())
                      + f"; load {os.getloadavg()[0]:.1f}, cores available before/after "
                      + "/".join(f"{c:.2f}" for c in cores[-1]), file=sys.stderr)
    finally:
        pool.terminate()
    return {"times": times, "cpu_s": cpu_s, "cores_available": cores, "per_file": per_file,
            "summaries": summaries, "reports": reports}


def _output_content(path: str) -> tuple:
    """What an output MCAP holds, for comparison: the per-window arrays, the alarms and the stream events."""
    from svfdi_stream.io.output import read_output

    out = read_output(path)
    w = out.windows
    arrays = {k: getattr(w, k) for k in ("t_ns", "index", "sigma", "statistic", "threshold", "alarm", "scores")
              if getattr(w, k) is not None}
    return arrays, [repr(a) for a in out.alarms], [repr(e) for e in out.events]


def compare(sequential: list[dict], report: dict) -> dict:
    """Fleet entries against the sequential summaries (outputs aside) and their output MCAPs, file by file."""
    import numpy as np

    entries = report["recordings"]
    mismatches = []
    for seq, entry in zip(sequential, entries, strict=True):
        a = {k: v for k, v in seq.items() if k != "output"}
        b = {k: v for k, v in entry.items() if k != "output"}
        if json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
            mismatches.append(f"{seq['recording']}: summary differs")
            continue
        (wa, aa, ea), (wb, ab, eb) = _output_content(seq["output"]), _output_content(entry["output"])
        same = wa.keys() == wb.keys() and all(np.array_equal(wa[k], wb[k], equal_nan=True) for k in wa)
        if not (same and aa == ab and ea == eb):
            mismatches.append(f"{seq['recording']}: output MCAP differs")
    return {"recordings": len(entries), "identical": not mismatches and len(entries) == len(sequential),
            "alarms": sum(len(e["alarms"]) for e in entries),
            "windows": sum(e["windows"] for e in entries), "mismatches": mismatches}


def time_overhead(signature_path: str, files: int, repeat: int) -> dict:
    """Fleet runs of a replay that does nothing: the fixed cost of a run (connecting a client to the
    cluster, registering the worker plugin, the signature task) from runs of 1 task, and the cost per
    task from the difference to runs of ``files`` tasks."""
    from svfdi_stream import fleet
    from svfdi_stream.detect.signature import Signature

    signature = Signature.load(signature_path)
    paths = [f"unit{i:04d}.mcap" for i in range(files)]
    with fleet.connect(workers=2) as client:
        address = client.scheduler.address
        for n in (4, 1):  # warm-up
            fleet.replay_many(paths[:n], signature, scheduler=address, replay=noop_replay)
        runs: dict[int, list[float]] = {1: [], files: []}
        for _ in range(repeat):
            for n in runs:
                t0 = time.perf_counter()
                fleet.replay_many(paths[:n], signature, scheduler=address, replay=noop_replay)
                runs[n].append(time.perf_counter() - t0)
    one, many = statistics.median(runs[1]), statistics.median(runs[files])
    return {"tasks": files, "runs_s": runs[files], "one_task_runs_s": runs[1],
            "per_file_ms": 1e3 * many / files, "fixed_per_run_ms": 1e3 * one,
            "marginal_per_file_ms": 1e3 * (many - one) / (files - 1),
            "signature_pickled_bytes": len(pickle.dumps(signature))}


def _machine() -> dict:
    """The shared machine description (svfdi_stream.engine.bench.machine_info) under this report's key names."""
    import dask

    from svfdi_stream.engine.bench import machine_info
    info = machine_info()
    return {**info, "cpus": info["cores"], "cpu_model": info["cpu"], "dask": dask.__version__}


def markdown(result: dict) -> str:
    med, files = result["median_s"], result["files"]
    o = result["overhead"]
    c = result["identical_to_sequential"]["2"]
    rows = [("sequential `replay_file`, one process", "sequential"), ("`replay_many`, 1 worker", "1"),
            ("`replay_many`, 2 workers", "2"), ("control: 2 plain processes (`multiprocessing`, no Dask)", "pool2")]
    lines = [
        "# Fleet replay scaling",
        "",
        f"`{result['command']}` on {result['machine']['cpus']} CPUs ({result['machine']['cpu_model']}), "
        f"dask {result['machine']['dask']}, a machine shared with other work.",
        f"{files} chain4 recordings of {result['duration_s']:g} s at 100 Hz, "
        f"{result['samples'] / 1e6:.1f} M samples in all (every other one with a k2 drop), outputs written; "
        f"{result['repeat']} rounds of the four runs side by side (order rotated), warm clusters and pool.",
        "",
        "| run | median wall time (s) | per file (s) | CPU time (s) | cores busy | all runs, wall (s) |",
        "|---|---:|---:|---:|---:|---|",
        *(f"| {label} | {med[k]:.2f} | {med[k] / files:.3f} | {result['median_cpu_s'][k]:.2f} | "
          f"{result['cores_busy'][k]:.2f} | " + ", ".join(f"{t:.2f}" for t in result["runs_s"][k]) + " |"
          for label, k in rows),
        "",
        "CPU time: user + system of the worker processes and the client together (of this process for the "
        "sequential loop; of the replays for the plain processes); cores busy: CPU time / wall time. On a "
        "machine with other work running, 2 workers get fewer than 2 cores and the wall-time speed-up shows "
        "it; the CPU time shows what the fleet costs.",
        "",
        f"**Speed-up 2 vs 1 workers: {result['speedup']:.2f}x** over all rounds, "
        + (f"**{result['speedup_quiet_rounds']:.2f}x in the {len(result['quiet_rounds'])} quiet rounds** "
           if result["quiet_rounds"] else "no quiet round ")
        + f"(rounds {', '.join(str(r + 1) for r in result['quiet_rounds']) or '-'}: two spinning processes got "
        f">= {QUIET_CORES} cores before and after them); median of the per-round ratios; target >= 1.7x; "
        f"2 workers vs the sequential loop: {result['speedup_vs_sequential']:.2f}x. Control, what the machine "
        f"gave two processes in the same rounds: 2 plain processes vs the sequential loop "
        f"{result['control_speedup']:.2f}x; 2 workers took {1 / result['fleet_vs_control']:.2f}x the control's "
        "time (median of the per-round ratios).",
        "",
        f"What the CPU time allows: 2 workers used {result['median_cpu_s']['2']:.2f} CPU-s where 1 worker used "
        f"{result['median_cpu_s']['1']:.2f}, so with two free cores 2 workers would be "
        f"{result['speedup_cpu_bound']:.2f}x faster than 1 (2 x CPU(1) / CPU(2); an estimate, not a wall-clock "
        "measurement).",
        "",
        f"Scheduler overhead, from fleet runs of a replay that does nothing on 2 workers: "
        f"**{o['marginal_per_file_ms']:.1f} ms per file** (runs of {o['tasks']} tasks against runs of 1) and "
        f"{o['fixed_per_run_ms']:.0f} ms per run (connecting to the cluster, the worker plugin, the signature "
        f"task; the signature is {o['signature_pickled_bytes'] / 1e6:.1f} MB pickled, shipped once to each "
        f"worker). Beside real replays: {result['overhead_vs_sequential_ms']:.1f} ms per file between 1 worker "
        "and the in-process loop, fixed cost included (median of the rounds).",
        "",
        "Results identical to the sequential replay (every summary, and every output MCAP's windows, alarms "
        "and events): " + ", ".join(f"{n} worker(s) {'yes' if c['identical'] else 'NO'}"
                                    for n, c in result["identical_to_sequential"].items())
        + f" ({c['windows']} windows, {c['alarms']} alarms in all).",
        f"Load average at the end: {', '.join(f'{x:.2f}' for x in result['load_average_at_end'])}.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=20)
    parser.add_argument("--duration", type=float, default=3600.0, help="seconds per recording")
    parser.add_argument("--nominal", type=float, default=1200.0, help="seconds of nominal data for the signature")
    parser.add_argument("--repeat", type=int, default=7, help="rounds of the four runs")
    parser.add_argument("--quick", action="store_true", help="smoke run: 4 short recordings, one round, nothing written")
    parser.add_argument("-o", "--output", default=str(RESULTS / "fleet_scaling"),
                        help="results path without suffix (.json and .md are written)")
    args = parser.parse_args(argv)
    if args.quick:
        args.files, args.duration, args.nominal, args.repeat = 4, 60.0, 300.0, 1
    command = "python benchmarks/fleet_scaling.py" + (" --quick" if args.quick else "")
    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        paths, signature = make_recordings(folder, files=args.files, duration_s=args.duration,
                                           nominal_s=args.nominal)
        print(f"{args.files} recordings and a signature made in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        m = measure(paths, signature, folder, args.repeat)
        summaries = m["summaries"]
        checks = {n: compare(summaries, report) for n, report in m["reports"].items()}
        overhead = time_overhead(signature, 50 if args.quick else 400, args.repeat)
        samples = sum(s["samples"] for s in summaries)
    times = m["times"]
    # a round is quiet when two spinning processes got >= 1.8 cores both before and after it
    quiet = [r for r, c in enumerate(m["cores_available"]) if min(c) >= QUIET_CORES]
    med = {k: statistics.median(v) for k, v in times.items()}
    result = {
        "command": command,
        "machine": _machine(),
        "load_average_at_end": list(os.getloadavg()),
        "files": args.files,
        "duration_s": args.duration,
        "samples": samples,
        "repeat": args.repeat,
        "runs_s": times,
        "median_s": med,
        "cpu_s": m["cpu_s"],
        "median_cpu_s": {k: statistics.median(v) for k, v in m["cpu_s"].items()},
        "cores_busy": {k: statistics.median(c / t for c, t in zip(m["cpu_s"][k], v, strict=True))
                       for k, v in times.items()},
        "sequential_per_file_s": m["per_file"],
        "speedup": statistics.median(a / b for a, b in zip(times["1"], times["2"], strict=True)),
        "cores_available_per_round": m["cores_available"],
        "quiet_rounds": quiet,
        "speedup_quiet_rounds": statistics.median(times["1"][r] / times["2"][r] for r in quiet) if quiet else None,
        # with two free cores, 2 workers would take their CPU time / 2: the speed-up the CPU time allows
        "speedup_cpu_bound": 2 * statistics.median(m["cpu_s"]["1"]) / statistics.median(m["cpu_s"]["2"]),
        "fleet_vs_control": statistics.median(a / b for a, b in zip(times["pool2"], times["2"], strict=True)),
        "control_speedup": statistics.median(a / b for a, b in zip(times["sequential"], times["pool2"],
                                                                   strict=True)),
        "speedup_vs_sequential": statistics.median(a / b for a, b in zip(times["sequential"], times["2"],
                                                                         strict=True)),
        "overhead": overhead,
        "overhead_vs_sequential_ms": 1e3 * statistics.median(
            a - b for a, b in zip(times["1"], times["sequential"], strict=True)) / args.files,
        "identical_to_sequential": checks,
    }
    text = markdown(result)
    print(text)
    if not all(c["identical"] for c in checks.values()):
        print("fleet results differ from sequential replay: " + "; ".join(
            m for c in checks.values() for m in c["mismatches"]), file=sys.stderr)
        return 1
    if not args.quick:
        from svfdi_stream.engine.bench import write_results  # not at the top: numpy must load after BLAS is pinned

        write_results(args.output, result, text, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
