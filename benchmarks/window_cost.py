"""CPU cost of the monitor per window and per hour of data, at the default configuration, side by side.

Run from the repository root::

    python benchmarks/window_cost.py --before /path/to/older/checkout    # results in benchmarks/results/
    python benchmarks/window_cost.py --quick                               # smoke run, nothing written

Workload: chain4 (4 channels, 100 Hz, ambient excitation), a signature learned at the default (automatic)
configuration, as ``svfdi learn NOMINAL.mcap --model chain4`` does, on ``--nominal`` seconds of nominal
data (seed 1000), then ``Monitor.update`` over ``--duration`` seconds of fresh data (seed 1, a 5 % drop of
k2 half-way) in blocks of 1 s (100 samples, as a live source delivers them). Measured with
``time.process_time`` (CPU of this process; BLAS single-threaded):

- ``monitor``: the whole ``Monitor.update`` (windowing, feature, Hankel σ, tests, isolation);
- ``feature``: the signature's feature extractor alone over the same blocks (decimation, ring, windows,
  the feature and ``hankel_sigma``); where the tree has ``hankel_sigma``, also the extractor without it.

Each code tree (``--before`` an older checkout, and this one) runs in its own subprocess with that tree
first on ``PYTHONPATH``, learning its own signature (so each uses its own default hop); the trees
alternate over ``--rounds`` rounds and the median per tree is reported. Reported per tree: the
configuration (hop in seconds), windows per hour, µs per window and CPU seconds per hour of data.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def worker(nominal_s: float, duration_s: float, block: int) -> dict:

    from svfdi_stream.detect.monitor import Monitor
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.models.simulate import Fault, simulate

    plant = get_plant("chain4")
    nominal = simulate(plant, duration_s=nominal_s, seed=1000)
    sig = Signature.learn(nominal.y, rate_hz=nominal.rate_hz, channels=nominal.channels, model=plant)
    run = simulate(plant, duration_s=duration_s, seed=1, fault=Fault("k2", -0.05, duration_s / 2))
    y, t = run.y, run.t_ns
    starts = range(0, len(y), block)

    # numba compilation / cache loading outside the timing: a warm-up run long enough to end windows
    warm = int(round((float(sig.config.window_s) + 5.0) * nominal.rate_hz))
    mon = Monitor(sig)
    for s in range(0, warm, block):
        mon.update(y[s:s + block], t[s:s + block])
    feat = Monitor(sig)._feature
    for s in range(0, warm, block):
        feat.update(y[s:s + block])
    mon = Monitor(sig)
    c0 = time.process_time()
    windows = 0
    # per call, split by the alarm state after it: while an alarm is raised every window also re-runs the
    # isolation (parameters, modes) on the pool since the onset
    split = {False: [0.0, 0], True: [0.0, 0]}
    for s in starts:
        c1 = time.process_time()
        nw = len(mon.update(y[s:s + block], t[s:s + block]).windows)
        part = split[bool(mon.alarm)]
        part[0] += time.process_time() - c1
        part[1] += nw
        windows += nw
    cpu_monitor = time.process_time() - c0

    feat = Monitor(sig)._feature
    c0 = time.process_time()
    n_feat = 0
    for s in starts:
        n_feat += feat.update(y[s:s + block]).shape[0]
    cpu_feature = time.process_time() - c0
    # the same without the data Hankel's σ (hankel_sigma, WindowSVD on every window), where the tree has it
    cpu_bare = None
    bare = Monitor(sig)._feature
    if getattr(bare, "_hsig", None) is not None:
        bare._hsig = None
        c0 = time.process_time()
        for s in starts:
            bare.update(y[s:s + block])
        cpu_bare = time.process_time() - c0
    hours = duration_s / 3600.0
    cfg = sig.config
    return {"config": {"feature": cfg.feature, "decimate": cfg.decimate, "rows": cfg.rows, "cols": cfg.cols,
                       "rank": cfg.rank, "hop": cfg.hop, "hop_s": cfg.hop_s, "window_s": cfg.window_s},
            "windows": windows, "windows_per_hour": windows / hours,
            "monitor_us_per_window": cpu_monitor / max(windows, 1) * 1e6,
            "feature_us_per_window": cpu_feature / max(n_feat, 1) * 1e6,
            "monitor_cpu_s_per_hour": cpu_monitor / hours, "feature_cpu_s_per_hour": cpu_feature / hours,
            "monitor_us_per_window_alarm_clear": split[False][0] / max(split[False][1], 1) * 1e6,
            "monitor_us_per_window_alarm_raised": split[True][0] / max(split[True][1], 1) * 1e6,
            "windows_alarm_raised": split[True][1],
            "feature_without_hankel_sigma_cpu_s_per_hour": None if cpu_bare is None else cpu_bare / hours}


def run_tree(tree: Path, args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, __file__, "--worker", "--nominal", str(args.nominal),
                          "--duration", str(args.duration), "--block", str(args.block)],
                         env=env, capture_output=True, text=True, check=True, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, help="an older checkout to measure beside this one")
    ap.add_argument("--before-label", default="before")
    ap.add_argument("--nominal", type=float, default=3600.0, help="seconds of nominal data to learn from")
    ap.add_argument("--duration", type=float, default=3600.0, help="seconds of data monitored per run")
    ap.add_argument("--block", type=int, default=100, help="samples per update call")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="10 min nominal, 5 min monitored, one round, no files")
    ap.add_argument("-o", "--out", type=Path, default=HERE / "results")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.nominal, args.duration, args.block)))
        return 0
    if args.quick:
        args.nominal, args.duration, args.rounds = 600.0, 300.0, 1
    trees = ([(args.before_label, args.before.resolve())] if args.before else []) + [("after", ROOT)]
    runs: dict[str, list[dict]] = {label: [] for label, _ in trees}
    for k in range(args.rounds):
        order = trees if k % 2 == 0 else trees[::-1]
        for label, tree in order:
            runs[label].append(run_tree(tree, args))
            r = runs[label][-1]
            print(f"round {k + 1} {label}: hop {r['config']['hop_s']:g} s, {r['monitor_us_per_window']:.0f} µs/window, "
                  f"{r['monitor_cpu_s_per_hour']:.3f} CPU s/h", file=sys.stderr, flush=True)
    keys = ("windows_per_hour", "monitor_us_per_window", "feature_us_per_window", "monitor_cpu_s_per_hour",
            "feature_cpu_s_per_hour", "monitor_us_per_window_alarm_clear", "monitor_us_per_window_alarm_raised")
    result = {"benchmark": "window_cost", "nominal_s": args.nominal, "duration_s": args.duration,
              "block": args.block, "rounds": args.rounds, "trees": {}}
    for label, _ in trees:
        rs = runs[label]
        result["trees"][label] = {"config": rs[0]["config"],
                                  **{k: statistics.median(r.get(k, float("nan")) for r in rs) for k in keys},
                                  "runs": rs}
        bare = [r.get("feature_without_hankel_sigma_cpu_s_per_hour") for r in rs]
        if all(b is not None for b in bare):
            result["trees"][label]["feature_without_hankel_sigma_cpu_s_per_hour"] = statistics.median(bare)
    lines = ["# Monitor CPU per window and per hour of data (chain4, 4 channels, 100 Hz, default configuration)",
             "", f"`python benchmarks/window_cost.py --before OLD_CHECKOUT` — {args.rounds} alternating rounds, "
             f"median; {args.nominal:g} s nominal, {args.duration:g} s monitored in blocks of {args.block} samples; "
             "CPU time of one process, BLAS single-threaded.", "",
             "| tree | hop | window | windows/h | monitor µs/window | (alarm clear / raised) | feature µs/window "
             "| monitor CPU s/h | feature CPU s/h |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for label, _ in trees:
        r = result["trees"][label]
        c = r["config"]
        lines.append(f"| {label} | {c['hop_s']:g} s | {c['window_s']:g} s | {r['windows_per_hour']:.0f} | "
                     f"{r['monitor_us_per_window']:.0f} | {r['monitor_us_per_window_alarm_clear']:.0f} / "
                     f"{r['monitor_us_per_window_alarm_raised']:.0f} | {r['feature_us_per_window']:.0f} | "
                     f"{r['monitor_cpu_s_per_hour']:.3f} | {r['feature_cpu_s_per_hour']:.3f} |")
    if len(trees) == 2:
        b, a = (result["trees"][label] for label, _ in trees)
        ratio = a["monitor_cpu_s_per_hour"] / b["monitor_cpu_s_per_hour"]
        fratio = a["feature_cpu_s_per_hour"] / b["feature_cpu_s_per_hour"]
        result["cpu_per_hour_ratio"] = {"monitor": ratio, "feature": fratio}
        lines += ["", f"CPU per hour of data, after / before: monitor {ratio:.2f}x, feature {fratio:.2f}x."]
        if "feature_without_hankel_sigma_cpu_s_per_hour" in a:
            bare = a["feature_without_hankel_sigma_cpu_s_per_hour"]
            lines += [f"Of the feature's {a['feature_cpu_s_per_hour']:.3f} CPU s/h after, the data Hankel's σ "
                      f"(hankel_sigma: WindowSVD on every window) takes {a['feature_cpu_s_per_hour'] - bare:.3f}; "
                      f"without it the feature costs {bare:.3f} CPU s/h ({bare / b['feature_cpu_s_per_hour']:.2f}x "
                      "before)."]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.quick:
        sys.path.insert(0, str(ROOT))
        from svfdi_stream.engine.bench import machine_info, write_results

        result["machine"] = machine_info()
        write_results(args.out / "window_cost", result, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
