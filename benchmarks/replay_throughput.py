"""Replay throughput against decode-only time, per input encoding, on one core.

Run from the repository root::

    python benchmarks/replay_throughput.py            # 1 h recordings, results in benchmarks/results/
    python benchmarks/replay_throughput.py --quick    # smoke run: 5 min recordings, nothing written

One chain4 recording (ambient excitation, a 5 % drop of k2 half-way) of ``--duration`` seconds at 100 Hz
is written in every input encoding; the signature is learned at the default (automatic) configuration,
as ``svfdi learn NOMINAL.mcap`` does, on a separate hour of nominal data. Per encoding, in rounds whose
order is rotated (the machine is shared, so its load moves between runs; the runs of a round are side
by side):

- ``decode``: ``Recording(path)`` and iterating ``Recording.blocks()`` without monitoring;
- ``replay``: ``replay_file(path, signature)``, what ``svfdi replay REC --signature SIG`` runs;
- ``replay_output``: the same with an output MCAP (``-o``);
- ``monitor``: ``Monitor.update`` over the decoded blocks held in memory (no file, no decode): the
  monitor's own share of a replay.

Times are wall clock (``perf_counter``) and CPU time of this process (``process_time``); BLAS is
single-threaded, so both are one core's. Ratios (``replay / decode``) are the median of the per-round
ratios; rates are samples (time steps of p channels) per second of the median time. Targets: batch
replay >= 1 M samples/s and <= 2x its decode time; ROS 2 JointState (one message per sample) <= 1.5x.
``--profile`` adds a cProfile of one replay per target encoding, summed by module.

Beside these, ``svfdi replay REC --signature SIG --json`` is run as a command (``python -m svfdi_stream``)
on the batch recording, with BLAS as a shell leaves it (no ``OPENBLAS_NUM_THREADS``) and single-threaded:
what a user sees, start-up and imports included.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

RESULTS = Path(__file__).resolve().parent / "results"
ENCODINGS = ("batch", "ros2-jointstate", "ros2-array", "json")
TARGETS = {"batch": {"min_samples_per_s": 1e6, "max_ratio": 2.0}, "ros2-jointstate": {"max_ratio": 1.5}}
RUNS = ("decode", "replay", "replay_output", "monitor")


def make_inputs(folder: Path, *, duration_s: float, nominal_s: float, encodings) -> tuple[dict[str, str], str]:
    from svfdi_stream.io.writer import write_recording
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import Fault, simulate

    plant = get_plant("chain4")
    nominal = simulate(plant, duration_s=nominal_s, seed=1000)
    signature = folder / "chain4.signature.json"
    Signature.learn(nominal.y, rate_hz=nominal.rate_hz, channels=nominal.channels,
                    command="benchmarks/replay_throughput.py").save(signature)
    sim = simulate(plant, duration_s=duration_s, seed=1, fault=Fault("k2", -0.05, duration_s / 2))
    paths = {}
    for enc in encodings:
        paths[enc] = str(folder / f"chain4.{enc}.mcap")
        write_recording(paths[enc], sim.t_ns, sim.y, sim.channels, encoding=enc)
    return paths, str(signature)


def decode_only(path: str) -> int:
    from svfdi_stream.io.source import Recording, SampleBlock

    n = 0
    for item in Recording(path).blocks():
        if isinstance(item, SampleBlock):
            n += len(item)
    return n


def held_blocks(path: str) -> list:
    from svfdi_stream.io.source import Recording, SampleBlock

    return [b for b in Recording(path).blocks() if isinstance(b, SampleBlock)]


def monitor_only(signature, blocks: list) -> int:
    from svfdi_stream.detect.monitor import Monitor

    monitor = Monitor(signature)
    for b in blocks:
        monitor.update(b.y, b.t_ns)
    monitor.finish()
    return sum(len(b) for b in blocks)


def monitor_split(signature, blocks: list, rounds: int) -> dict:
    """CPU seconds of the monitor's stages over the held blocks, side by side in rotated rounds: the
    decimation filter alone, the feature (decimation + windows), and the whole monitor (feature + tests,
    alarm state, isolation)."""
    from svfdi_stream.detect.features import Decimator

    def decimation():
        d = Decimator(channels=len(signature.channels), factor=signature.config.decimate)
        for b in blocks:
            d.update(b.y)

    def feature():
        f = signature.make_feature()
        for b in blocks:
            f.update(b.y)

    fns = {"decimation": decimation, "feature": feature, "monitor": lambda: monitor_only(signature, blocks)}
    for fn in fns.values():
        fn()
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    names = list(fns)
    for r in range(rounds):
        for name in names[r % 3:] + names[:r % 3]:
            c0 = time.process_time()
            fns[name]()
            cpu[name].append(time.process_time() - c0)
    med = {k: statistics.median(v) for k, v in cpu.items()}
    return {"cpu_s": cpu, "median_cpu_s": med,
            "stages_cpu_s": {"decimation": med["decimation"], "windows": med["feature"] - med["decimation"],
                             "tests_alarms_isolation": med["monitor"] - med["feature"]}}


def _timed(fn, *args) -> tuple[float, float, object]:
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t0, time.process_time() - c0, out


def measure(path: str, signature, rounds: int, outdir: Path) -> dict:
    from svfdi_stream.replay import replay_file

    out = str(outdir / (Path(path).stem + ".replay.mcap"))
    blocks = held_blocks(path)
    fns = {
        "decode": lambda: decode_only(path),
        "replay": lambda: replay_file(path, signature).summary["samples"],
        "replay_output": lambda: replay_file(path, signature, output=out).summary["samples"],
        "monitor": lambda: monitor_only(signature, blocks),
    }
    for fn in fns.values():  # warm-up: page cache, numba, imports
        fn()
    wall: dict[str, list[float]] = {k: [] for k in RUNS}
    cpu: dict[str, list[float]] = {k: [] for k in RUNS}
    samples = {}
    for r in range(rounds):
        order = list(RUNS[r % len(RUNS):] + RUNS[:r % len(RUNS)])
        for name in order:
            w, c, n = _timed(fns[name])
            wall[name].append(w)
            cpu[name].append(c)
            samples[name] = n
    if len(set(samples.values())) != 1:
        raise SystemExit(f"{path}: runs saw different sample counts {samples}")
    n = samples["decode"]

    def ratio(times: dict[str, list[float]], a: str, b: str = "decode") -> float:
        return statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))

    med_w = {k: statistics.median(v) for k, v in wall.items()}
    med_c = {k: statistics.median(v) for k, v in cpu.items()}
    return {
        "samples": n,
        "wall_s": wall,
        "cpu_s": cpu,
        "median_wall_s": med_w,
        "median_cpu_s": med_c,
        "samples_per_s_wall": {k: n / v for k, v in med_w.items()},
        "samples_per_s_cpu": {k: n / v for k, v in med_c.items()},
        "ratio_wall": {k: ratio(wall, k) for k in ("replay", "replay_output", "monitor")},
        "ratio_cpu": {k: ratio(cpu, k) for k in ("replay", "replay_output", "monitor")},
        "monitor_share_of_replay_cpu": ratio(cpu, "monitor", "replay"),
    }


def replay_windows(path: str, signature) -> int:
    from svfdi_stream.replay import replay_file

    return int(replay_file(path, signature).summary["windows"])


def cli_runs(path: str, signature_path: str, runs: int) -> dict:
    """Wall seconds of ``svfdi replay PATH --signature SIG --json`` as a command, default and single BLAS."""
    base = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    cmd = [sys.executable, "-m", "svfdi_stream", "replay", path, "--signature", signature_path, "--json"]
    out: dict[str, list[float]] = {"default_blas": [], "single_thread_blas": []}
    for _ in range(runs):
        for name, env in (("default_blas", base), ("single_thread_blas", {**base, "OPENBLAS_NUM_THREADS": "1"})):
            t0 = time.perf_counter()
            subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
            out[name].append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import svfdi_stream.replay, svfdi_stream.detect.monitor, svfdi_stream.detect.signature"],
                   check=True)
    imports = time.perf_counter() - t0
    return {"wall_s": out, "median_wall_s": {k: statistics.median(v) for k, v in out.items()},
            "import_replay_monitor_signature_s": imports}


def _group(filename: str) -> str:
    f = filename.replace(os.sep, "/")
    if "/svfdi_stream/" in f:
        rel = f.split("/svfdi_stream/", 1)[1]
        return "svfdi_stream/" + rel
    if "scipy" in f:
        return "scipy (decimation filter)"
    if "numpy" in f:
        return "numpy (Python side)"
    if f.startswith("~") or f.startswith("<"):
        return "builtins and C extensions (zstd, crc32, numpy C, numba kernels)"
    return "other"


def profile(path: str, signature, top: int = 12) -> dict:
    from svfdi_stream.replay import replay_file

    pr = cProfile.Profile()
    pr.enable()
    replay_file(path, signature)
    pr.disable()
    st = pstats.Stats(pr)
    total = sum(v[2] for v in st.stats.values())
    modules: dict[str, float] = {}
    for (filename, _, _), (_, _, tt, _, _) in st.stats.items():
        modules[_group(filename)] = modules.get(_group(filename), 0.0) + tt
    funcs = sorted(((tt, f"{Path(fn).name}:{line}({name})") for (fn, line, name), (_, _, tt, _, _)
                    in st.stats.items()), reverse=True)[:top]
    return {"total_s": total,
            "by_module": dict(sorted(((k, v / total) for k, v in modules.items()), key=lambda kv: -kv[1])),
            "top_functions": [{"function": f, "share": tt / total} for tt, f in funcs]}


def _machine() -> dict:
    """The shared machine description (svfdi_stream.engine.bench.machine_info) under this report's key names."""
    from svfdi_stream.engine.bench import machine_info

    info = machine_info()
    return {**info, "cpus": info["cores"], "cpu_model": info["cpu"]}


def verdicts(result: dict) -> dict:
    out = {}
    for enc, t in TARGETS.items():
        if enc not in result["encodings"]:
            continue
        r = result["encodings"][enc]
        c = r["median_cpu_s"]
        rest = max(0.0, c["replay"] - c["decode"] - c["monitor"])  # the replay loop's own work
        budget = (t["max_ratio"] - 1.0) * c["decode"] - rest  # what the monitor may take to meet the ratio
        v = {"ratio_cpu": r["ratio_cpu"]["replay"], "ratio_wall": r["ratio_wall"]["replay"],
             "max_ratio": t["max_ratio"], "ratio_met": r["ratio_cpu"]["replay"] <= t["max_ratio"],
             "monitor_cpu_s": c["monitor"], "monitor_budget_cpu_s": budget,
             "monitor_speedup_needed": c["monitor"] / budget if budget > 0 else float("inf")}
        if "min_samples_per_s" in t:
            v.update(samples_per_s_cpu=r["samples_per_s_cpu"]["replay"], min_samples_per_s=t["min_samples_per_s"],
                     rate_met=r["samples_per_s_cpu"]["replay"] >= t["min_samples_per_s"])
        out[enc] = v
    return out


def markdown(result: dict) -> str:
    cfg = result["config"]
    lines = [
        "# Replay throughput",
        "",
        f"`{result['command']}` on {result['machine']['cpus']} CPUs ({result['machine']['cpu_model']}), one "
        "core used (BLAS single-threaded), a machine shared with other work "
        f"(load average at the end {', '.join(f'{x:.2f}' for x in result['load_average_at_end'])}).",
        f"One chain4 recording of {result['duration_s']:g} s at 100 Hz ({result['samples']} samples x "
        f"{result['channels']} channels, a k2 drop half-way) in each encoding; signature at the default "
        f"configuration: {cfg}. {result['rounds']} rounds of the four runs side by side, order rotated.",
        "",
        "Rates in M samples/s (a sample = one time step of all channels) from the median CPU time "
        "(wall time in brackets); ratios are the median of the per-round ratios of CPU times (wall in brackets).",
        "",
        "| encoding | decode only | replay | replay -o | monitor only | replay / decode | replay -o / decode "
        "| monitor share of replay |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for enc, r in result["encodings"].items():
        c, w = r["samples_per_s_cpu"], r["samples_per_s_wall"]
        rc, rw = r["ratio_cpu"], r["ratio_wall"]
        lines.append(
            f"| {enc} | " + " | ".join(f"{c[k] / 1e6:.2f} ({w[k] / 1e6:.2f})" for k in RUNS) + " | "
            + " | ".join(f"{rc[k]:.2f}x ({rw[k]:.2f}x)" for k in ("replay", "replay_output"))
            + f" | {r['monitor_share_of_replay_cpu']:.0%} |")
    lines += ["", "Targets:", ""]
    for enc, v in result["verdicts"].items():
        text = f"- {enc}: replay / decode {v['ratio_cpu']:.2f}x CPU ({v['ratio_wall']:.2f}x wall), target <= " \
               f"{v['max_ratio']:g}x: {'met' if v['ratio_met'] else 'NOT met'}"
        if not v["ratio_met"]:
            text += (f" (the monitor takes {v['monitor_cpu_s'] * 1e3:.0f} ms CPU where the ratio leaves it "
                     f"{v['monitor_budget_cpu_s'] * 1e3:.0f} ms: it would have to be "
                     f"{v['monitor_speedup_needed']:.1f}x faster)")
        if "rate_met" in v:
            text += (f"; replay {v['samples_per_s_cpu'] / 1e6:.2f} M samples/s, target >= "
                     f"{v['min_samples_per_s'] / 1e6:g} M: {'met' if v['rate_met'] else 'NOT met'}")
        lines.append(text)
    if result.get("monitor_split"):
        st = result["monitor_split"]["stages_cpu_s"]
        total = sum(st.values())
        nw = result.get("windows")
        lines += ["", f"The monitor's own time on these {result['samples']} samples (CPU, median of the rounds): "
                  + ", ".join(f"{k.replace('_', ' ')} {v * 1e3:.0f} ms ({v / total:.0%})" for k, v in st.items())
                  + (f"; {nw} windows, {st['windows'] / nw * 1e3:.2f} ms each." if nw else ".")]
    if result.get("cli"):
        cli, enc = result["cli"], next(iter(result["encodings"]))
        med = cli["median_wall_s"]
        inproc = result["encodings"][enc]["median_wall_s"]["replay"]
        lines += ["", f"`svfdi replay REC --signature SIG --json` as a command on the {enc} recording (wall, median of "
                  f"{len(cli['wall_s']['default_blas'])}): {med['default_blas']:.2f} s with BLAS threads as the shell "
                  f"leaves them, {med['single_thread_blas']:.2f} s with `OPENBLAS_NUM_THREADS=1`, against "
                  f"{inproc:.2f} s for `replay_file` in a warm process; importing replay, monitor and signature "
                  f"in a fresh interpreter takes {cli['import_replay_monitor_signature_s']:.2f} s."]
    if result.get("profile"):
        lines += ["", "Where a replay's time goes (cProfile, own time summed by module; the profiler inflates "
                  "Python-heavy code):", ""]
        for enc, p in result["profile"].items():
            lines.append(f"- {enc}: " + ", ".join(f"{k} {v:.0%}" for k, v in list(p["by_module"].items())[:8]))
            lines.append("  top functions: " + ", ".join(f"`{f['function']}` {f['share']:.0%}"
                                                         for f in p["top_functions"][:8]))
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3600.0, help="seconds per recording (default 3600)")
    parser.add_argument("--nominal", type=float, default=3600.0, help="seconds of nominal data for the signature")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--encodings", default=",".join(ENCODINGS), help="comma-separated (default all four)")
    parser.add_argument("--profile", action="store_true", help="add a cProfile of one replay per target encoding")
    parser.add_argument("--no-cli", action="store_true", help="skip the runs of svfdi replay as a command")
    parser.add_argument("--quick", action="store_true", help="smoke run: 5 min recordings, 2 rounds, nothing written")
    parser.add_argument("-o", "--output", default=str(RESULTS / "replay_throughput"),
                        help="results path without suffix (.json and .md are written)")
    args = parser.parse_args(argv)
    if args.quick:
        args.duration, args.nominal, args.rounds = 300.0, 1200.0, 2
    encodings = [e for e in args.encodings.split(",") if e]
    command = "python benchmarks/replay_throughput.py" + (" --quick" if args.quick else "") + (
        " --profile" if args.profile else "")
    from svfdi_stream.detect.signature import Signature

    with tempfile.TemporaryDirectory(prefix="replay-bench-") as tmp:
        folder = Path(tmp)
        paths, sig_path = make_inputs(folder, duration_s=args.duration, nominal_s=args.nominal,
                                      encodings=encodings)
        signature = Signature.load(sig_path)
        per_enc = {}
        for enc in encodings:
            per_enc[enc] = measure(paths[enc], signature, args.rounds, folder)
            r = per_enc[enc]
            print(f"{enc}: decode {r['samples_per_s_cpu']['decode'] / 1e6:.2f} M/s, replay "
                  f"{r['samples_per_s_cpu']['replay'] / 1e6:.2f} M/s, ratio {r['ratio_cpu']['replay']:.2f}x; "
                  f"load {os.getloadavg()[0]:.1f}", file=sys.stderr)
        cli = cli_runs(paths[encodings[0]], sig_path, 1 if args.quick else 3) if not args.no_cli else None
        split = monitor_split(signature, held_blocks(paths[encodings[0]]), args.rounds)
        windows = replay_windows(paths[encodings[0]], signature)
        prof = {enc: profile(paths[enc], signature) for enc in TARGETS if enc in paths} if args.profile else {}
    result = {
        "command": command,
        "machine": _machine(),
        "load_average_at_end": list(os.getloadavg()),
        "duration_s": args.duration,
        "nominal_s": args.nominal,
        "samples": per_enc[encodings[0]]["samples"],
        "channels": len(signature.channels),
        "config": signature.config.describe(),
        "rounds": args.rounds,
        "encodings": per_enc,
        "profile": prof,
        "cli": cli,
        "monitor_split": split,
        "windows": windows,
    }
    result["verdicts"] = verdicts(result)
    text = markdown(result)
    print(text)
    if not args.quick:
        from svfdi_stream.engine.bench import write_results  # not at the top: numpy must load after BLAS is pinned

        write_results(args.output, result, text, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
