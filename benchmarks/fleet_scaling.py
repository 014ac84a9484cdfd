"""Fleet replay scaling: 1 vs 2 Dask workers on the same recordings, and the scheduler's cost per file.

Run from the repository root::

    python benchmarks/fleet_scaling.py                # 20 recordings of 30 min, results in benchmarks/results/
    python benchmarks/fleet_scaling.py --quick        # smoke run: 4 short recordings, nothing written

What is measured (wall clock, median of ``--repeat`` runs, clusters started and warmed up beforehand so
start-up and compilation are not counted):

- ``sequential_s``: ``replay_file`` on each recording in turn in this process, writing the same output
  MCAPs (what a loop of ``svfdi replay -o`` costs without the interpreter start-ups);
- ``fleet_s[n]``: ``replay_many`` of the same recordings, with outputs, on a local cluster of n workers
  (each run connects a client to the warm cluster: that is counted);
- ``speedup``: ``fleet_s[1] / fleet_s[2]``;
- ``overhead_per_file_ms``: the scheduler's round trip per task, from ``replay_many`` of a replay function
  that does nothing (submit, signature dependency, result back, bookkeeping), on 2 workers; and
  ``(fleet_s[1] - sequential_s) / files``, the same cost seen beside real replays;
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
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

RESULTS = Path(__file__).resolve().parent / "results"


def noop_replay(path, signature, *, topic=None, output=None):
    """A replay that does nothing: what is left of a fleet run is the scheduler's cost."""
    return SimpleNamespace(summary={"recording": path}, error=None, interrupted=False)


def make_recordings(folder: Path, *, files: int, duration_s: float, nominal_s: float) -> tuple[list[str], str]:
    """``files`` chain4 recordings (every other one with a 5 % drop of k2 half-way) and a signature learned
    at the default configuration on a separate nominal run."""
    from svfdi_stream.io.writer import write_recording
    from svfdi_stream.plants import get_plant
    from svfdi_stream.signature import Signature
    from svfdi_stream.simulate import Fault, simulate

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


def time_sequential(paths: list[str], signature_path: str, outdir: Path) -> tuple[float, list[float], list[dict]]:
    """``replay_file`` on each recording in turn, in this process, writing the same outputs as the fleet."""
    from svfdi_stream import fleet
    from svfdi_stream.replay import replay_file
    from svfdi_stream.signature import Signature

    signature = Signature.load(signature_path)
    outputs = fleet.output_names(paths, outdir.resolve())
    outdir.mkdir(parents=True, exist_ok=True)
    replay_file(paths[0], signature)  # warm-up
    per_file, summaries = [], []
    t0 = time.perf_counter()
    for p, out in zip(paths, outputs, strict=True):
        t1 = time.perf_counter()
        summaries.append({**replay_file(p, signature, output=out).summary, "output": out})
        per_file.append(time.perf_counter() - t1)
    return time.perf_counter() - t0, per_file, summaries


def time_fleet(paths: list[str], signature_path: str, workers: int, repeat: int, outdir: Path) -> dict:
    from svfdi_stream import fleet

    with fleet.connect(workers=workers) as client:
        client.run(_warm, paths[0], signature_path)
        address = client.scheduler.address
        runs = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            report = fleet.replay_many(paths, signature_path, scheduler=address, outdir=outdir)
            runs.append(time.perf_counter() - t0)
            if fleet.failed(report):
                raise SystemExit(f"fleet run failed: {fleet.failed(report)[0]['error']}")
        return {"runs_s": runs, "median_s": statistics.median(runs), "report": report}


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
    from svfdi_stream import fleet
    from svfdi_stream.signature import Signature

    signature = Signature.load(signature_path)
    paths = [f"unit{i:04d}.mcap" for i in range(files)]
    with fleet.connect(workers=2) as client:
        address = client.scheduler.address
        fleet.replay_many(paths[:4], signature, scheduler=address, replay=noop_replay)  # warm-up
        runs = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fleet.replay_many(paths, signature, scheduler=address, replay=noop_replay)
            runs.append(time.perf_counter() - t0)
    return {"tasks": files, "runs_s": runs, "per_file_ms": 1e3 * statistics.median(runs) / files,
            "signature_pickled_bytes": len(pickle.dumps(signature))}


def _machine() -> dict:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import dask

    return {"cpus": os.cpu_count(), "cpu_model": model, "python": platform.python_version(),
            "dask": dask.__version__}


def markdown(result: dict) -> str:
    f1, f2 = result["fleet"]["1"], result["fleet"]["2"]
    o = result["overhead"]
    c = result["identical_to_sequential"]["2"]
    lines = [
        "# Fleet replay scaling",
        "",
        f"`{result['command']}` on {result['machine']['cpus']} CPUs ({result['machine']['cpu_model']}), "
        f"dask {result['machine']['dask']}.",
        f"{result['files']} chain4 recordings of {result['duration_s']:g} s at 100 Hz, "
        f"{result['samples'] / 1e6:.1f} M samples in all "
        f"(half with a k2 drop), outputs written; median of {result['repeat']} runs, warm clusters.",
        "",
        "| run | wall time (s) | per file (s) |",
        "|---|---:|---:|",
        f"| sequential `replay_file`, one process | {result['sequential_s']:.2f} | "
        f"{result['sequential_s'] / result['files']:.3f} |",
        f"| `replay_many`, 1 worker | {f1['median_s']:.2f} | {f1['median_s'] / result['files']:.3f} |",
        f"| `replay_many`, 2 workers | {f2['median_s']:.2f} | {f2['median_s'] / result['files']:.3f} |",
        "",
        f"**Speed-up 2 vs 1 workers: {result['speedup']:.2f}x** (target >= 1.7x).",
        "",
        f"Scheduler overhead per file: {o['per_file_ms']:.1f} ms per task with a replay that does nothing "
        f"({o['tasks']} tasks, 2 workers, signature of {o['signature_pickled_bytes']} bytes shipped with each); "
        f"{result['overhead_vs_sequential_ms']:.1f} ms per file between 1 worker and the in-process loop.",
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
    parser.add_argument("--duration", type=float, default=1800.0, help="seconds per recording")
    parser.add_argument("--nominal", type=float, default=1200.0, help="seconds of nominal data for the signature")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="smoke run: 4 short recordings, nothing written")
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
        sequential_s, per_file, summaries = time_sequential(paths, signature, folder / "sequential")
        fleet_runs = {str(n): time_fleet(paths, signature, n, args.repeat, folder / f"out{n}") for n in (1, 2)}
        checks = {n: compare(summaries, run.pop("report")) for n, run in fleet_runs.items()}
        overhead = time_overhead(signature, 50 if args.quick else 400, args.repeat)
        samples = sum(s["samples"] for s in summaries)
    result = {
        "command": command,
        "machine": _machine(),
        "load_average_at_end": list(os.getloadavg()),
        "files": args.files,
        "duration_s": args.duration,
        "samples": samples,
        "repeat": args.repeat,
        "sequential_s": sequential_s,
        "sequential_per_file_s": per_file,
        "fleet": fleet_runs,
        "speedup": fleet_runs["1"]["median_s"] / fleet_runs["2"]["median_s"],
        "speedup_vs_sequential": sequential_s / fleet_runs["2"]["median_s"],
        "overhead": overhead,
        "overhead_vs_sequential_ms": 1e3 * (fleet_runs["1"]["median_s"] - sequential_s) / args.files,
        "identical_to_sequential": {n: c for n, c in checks.items()},
    }
    print(markdown(result))
    if not all(c["identical"] for c in checks.values()):
        print("fleet results differ from sequential replay: " + "; ".join(
            m for c in checks.values() for m in c["mismatches"]), file=sys.stderr)
        return 1
    if not args.quick:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
        out.with_suffix(".md").write_text(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
