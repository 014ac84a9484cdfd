"""Process-plant benchmark: seeded pump-loop experiments scored with outlier F1 and the NAB score.

Each experiment (``svfdi_stream.models.process.simulate_process``, seeds 1..N): a 1 Hz pump loop with 8
mixed-unit sensors, 400 nominal rows, then anomalies (valve closures, cavitation bursts, sensor biases,
leaks, rotor imbalance) that come and go; a logger that drops about 5 % of its samples singly and has two
gaps of 1-4 min. As a user would: ``svfdi learn`` with its defaults on an MCAP file (ROS 2
Float64MultiArray with channel names) of the first 400 rows as recorded, then ``svfdi replay --json`` of
the whole experiment. A row is flagged when an alarm is raised at its time (raised_s <= t < cleared_s).

Scores, on the rows after the first 400 (as the issue's testbed is scored):

- outlier F1 = 2 TP / (2 TP + FP + FN) over the recorded rows pooled over all experiments; with the
  false-alarm rate FP / (FP + TN) and the missed rate FN / (TP + FN);
- NAB score (standard profile: A_TP = 1, A_FP = 0.11, A_FN = 1), written from the public NAB rules:
  the true changepoints are the rows where the anomaly label switches (starts and ends of anomalies);
  each gets a window of 60 s centred on it (±30 s, clipped, windows merged if they overlap); the
  predicted changepoints are the rows where the flag switches (raises and clears). In a window only the
  first prediction counts, scored A_TP · σ(y) / σ(-1) with y ∈ [-1, 0] its relative position from the
  window's start to its end and σ(y) = 2 / (1 + e^{5y}) - 1; a prediction outside every window scores
  A_FP · σ(y) with y the distance past the end of the preceding window over that window's width
  (-A_FP when no window precedes it; σ = -1 once y > 3); each window without a prediction scores -A_FN.
  Summed over all experiments, normalised 100 (S - S_null) / (S_perfect - S_null) with S_null = -A_FN ·
  windows (no predictions) and S_perfect = A_TP · windows.

Detectors compared in the same run: ``learn`` defaults (auto: the process feature on this data) and the
subspace feature forced (``--feature subspace``, what auto-configuration chose before it existed); and
``learn`` defaults on the same seeds with every anomaly 0.3 times as large (subtle anomalies).

Usage: ``python benchmarks/process.py [--quick] [--experiments N] [-o benchmarks/results]``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

A_TP, A_FP, A_FN = 1.0, 0.11, 1.0  # NAB standard profile
NAB_WINDOW_S = 60.0
NOMINAL_ROWS = 400
SUBTLE = "auto, anomalies x0.3"
TAIL_S = 90.0  # false-alarm rows this close after an anomaly's end are counted apart (recovery, hysteresis)


# ------------------------------------------------------------------ scorers
def outlier_counts(label: np.ndarray, flag: np.ndarray) -> dict[str, int]:
    label, flag = np.asarray(label, bool), np.asarray(flag, bool)
    return {"tp": int(np.sum(label & flag)), "fp": int(np.sum(~label & flag)), "fn": int(np.sum(label & ~flag)),
            "tn": int(np.sum(~label & ~flag))}


def outlier_scores(c: dict[str, int]) -> dict[str, float]:
    """F1, false-alarm rate and missed rate from pooled counts."""
    tp, fp, fn, tn = c["tp"], c["fp"], c["fn"], c["tn"]
    return {"f1": 2 * tp / max(2 * tp + fp + fn, 1), "false_alarm_rate": fp / max(fp + tn, 1),
            "missed_rate": fn / max(tp + fn, 1)}


def changepoints(t_s: np.ndarray, label: np.ndarray) -> np.ndarray:
    """Times of the rows where a 0/1 sequence switches."""
    lab = np.asarray(label, int)
    idx = np.flatnonzero(np.diff(lab) != 0) + 1
    return np.asarray(t_s, float)[idx]


def _sigma(y: float) -> float:
    return -1.0 if y > 3.0 else 2.0 / (1.0 + np.exp(5.0 * y)) - 1.0


def nab_windows(true_cp: np.ndarray, t_start: float, t_end: float, width_s: float = NAB_WINDOW_S) -> list:
    """Windows [c - w/2, c + w/2] clipped to the scored span, overlapping ones merged."""
    wins: list[list[float]] = []
    for c in sorted(true_cp):
        lo, hi = max(c - width_s / 2, t_start), min(c + width_s / 2, t_end)
        if wins and lo <= wins[-1][1]:
            wins[-1][1] = max(wins[-1][1], hi)
        else:
            wins.append([lo, hi])
    return [tuple(w) for w in wins]


def nab_raw(true_cp: np.ndarray, pred_cp: np.ndarray, t_start: float, t_end: float,
            width_s: float = NAB_WINDOW_S) -> dict[str, float]:
    """One experiment's raw NAB sums: score S, windows, and the counts (see the module docstring)."""
    wins = nab_windows(true_cp, t_start, t_end, width_s)
    scored = [False] * len(wins)
    s = 0.0
    tp = fp = 0
    max_tp = _sigma(-1.0)
    for p in sorted(pred_cp):
        inside = [i for i, (lo, hi) in enumerate(wins) if lo <= p <= hi]
        if inside:
            i = inside[0]
            if scored[i]:
                continue  # only the first detection of a window counts
            lo, hi = wins[i]
            y = -(hi - p) / max(hi - lo, 1e-9)
            s += A_TP * _sigma(y) / max_tp
            scored[i] = True
            tp += 1
        else:
            before = [w for w in wins if w[1] < p]
            if not before:
                s += -A_FP
            else:
                lo, hi = before[-1]
                s += A_FP * _sigma((p - hi) / max(hi - lo, 1e-9))
            fp += 1
    missed = scored.count(False)
    s -= A_FN * missed
    return {"score": s, "windows": len(wins), "tp": tp, "fp": fp, "missed": missed}


def nab_normalised(raws: list[dict[str, float]]) -> float:
    S = sum(r["score"] for r in raws)
    n = sum(r["windows"] for r in raws)
    s_null, s_perfect = -A_FN * n, A_TP * n
    return 100.0 * (S - s_null) / max(s_perfect - s_null, 1e-12)


# ------------------------------------------------------------------ experiments
def _cli(argv: list[str]) -> tuple[int, str, str]:
    from svfdi_stream.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def flags_from_alarms(t_s: np.ndarray, alarms: list[dict[str, Any]]) -> np.ndarray:
    flag = np.zeros(len(t_s), bool)
    for a in alarms:
        end = np.inf if a["cleared_s"] is None else a["cleared_s"]
        flag |= (t_s >= a["raised_s"]) & (t_s < end)
    return flag


def run_experiment(seed: int, workdir: Path, features: tuple[str, ...], size_scale: float = 1.0) -> dict[str, Any]:
    from svfdi_stream.io.writer import write_recording
    from svfdi_stream.models.process import simulate_process

    run = simulate_process(seed=seed, nominal_rows=NOMINAL_ROWS, size_scale=size_scale)
    rec, first = workdir / f"exp{seed}.mcap", workdir / f"exp{seed}-first400.mcap"
    write_recording(rec, run.t_ns, run.y, run.channels, encoding="ros2-array")
    write_recording(first, run.t_ns[:NOMINAL_ROWS], run.y[:NOMINAL_ROWS], run.channels, encoding="ros2-array")
    t_s = (run.t_ns - run.t_ns[0]) / 1e9
    scored = slice(NOMINAL_ROWS, None)
    out: dict[str, Any] = {"seed": seed, "rows": len(t_s), "anomalies": [a.to_json() for a in run.anomalies]}
    for feature in features:
        sig = workdir / f"exp{seed}-{feature}.json"
        opts = [] if feature == "auto" else ["--feature", feature]
        code, _, err = _cli(["learn", str(first), "-o", str(sig), *opts])
        if code != 0:
            out[feature] = {"error": err.strip()}
            continue
        chosen = json.loads(sig.read_text())["config"]
        code, text, err = _cli(["replay", str(rec), "--signature", str(sig), "--json"])
        if code != 0:
            out[feature] = {"error": err.strip()}
            continue
        summary = json.loads(text)
        flag = flags_from_alarms(t_s, summary["alarms"])
        lab, fl, ts = run.label[scored], flag[scored], t_s[scored]
        true_cp = changepoints(ts, lab)
        pred_cp = changepoints(ts, fl)
        ends = np.array([a.end_s for a in run.anomalies])
        after = np.array([np.any((t - ends >= 0) & (t - ends <= TAIL_S)) for t in ts]) if len(ends) else \
            np.zeros(len(ts), bool)
        kinds = {}
        for a in run.anomalies:
            on = (ts >= a.start_s) & (ts < a.end_s)
            if on.any():
                kinds.setdefault(a.kind, []).append(float(fl[on].mean()))
        out[feature] = {"counts": outlier_counts(lab, fl),
                        "fp_rows_after_an_end": int(np.sum(fl & ~lab & after)),
                        "flagged_share_by_kind": kinds,
                        "nab": nab_raw(true_cp, pred_cp, float(ts[0]), float(ts[-1])),
                        "config": {k: chosen[k] for k in ("feature", "rows", "cols", "rank", "hop", "window_s")},
                        "bridged_samples": summary.get("bridged_samples"), "alarms": len(summary["alarms"]),
                        "channels_first": [a["channels"][0]["channel"] for a in summary["alarms"]
                                           if a.get("channels")]}
    return out


def _merge(dicts: list[dict[str, list[float]]]) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for d in dicts:
        for k, v in d.items():
            out.setdefault(k, []).extend(v)
    return out


def summarise(exps: list[dict[str, Any]], features: tuple[str, ...]) -> dict[str, Any]:
    table = {}
    for f in features:
        ok = [e[f] for e in exps if "counts" in e.get(f, {})]
        counts = {k: sum(o["counts"][k] for o in ok) for k in ("tp", "fp", "fn", "tn")}
        table[f] = {"experiments": len(ok), "errors": len(exps) - len(ok), **outlier_scores(counts),
                    "nab": nab_normalised([o["nab"] for o in ok]),
                    "changepoints": sum(o["nab"]["windows"] for o in ok),
                    "changepoints_missed": sum(o["nab"]["missed"] for o in ok),
                    "fp_share_after_an_end": sum(o["fp_rows_after_an_end"] for o in ok) / max(counts["fp"], 1),
                    "flagged_share_by_kind": {k: float(np.mean(v)) for k, v in sorted(
                        _merge([o["flagged_share_by_kind"] for o in ok]).items())},
                    "counts": counts}
    return table


def markdown(doc: dict[str, Any]) -> str:
    lines = ["# Process-plant benchmark (simulated pump loop)", "",
             f"Command: `{doc['command']}`  ", f"{doc['experiments']} experiments (seeds {doc['seeds']}), "
             f"{doc['seconds']:.0f} s on {doc['machine']}.", "",
             "Scored on the rows after the first 400 of each experiment; NAB standard profile, 60 s windows "
             "(see the module docstring of benchmarks/process.py for exactly what is implemented).", "",
             "| detector | NAB | F1 | false-alarm rate | missed rate | changepoints missed | errors |",
             "|---|---|---|---|---|---|---|"]
    for f, r in doc["table"].items():
        names = {"auto": "learn defaults (auto)", SUBTLE: "learn defaults, anomalies x0.3"}
        name = names.get(f, f"learn --feature {f}")
        lines.append(f"| {name} | {r['nab']:.1f} | "
                     f"{r['f1']:.3f} | {r['false_alarm_rate']:.1%} | {r['missed_rate']:.1%} | "
                     f"{r['changepoints_missed']} of {r['changepoints']} | {r['errors']} |")
    lines += ["", f"Where the false alarms are: the share of false-alarm rows within {TAIL_S:g} s after an anomaly "
              "ends (the plant recovering through its lags, the window and the alarm's clearing hysteresis): "
              + ", ".join(f"{f} {r['fp_share_after_an_end']:.0%}" for f, r in doc["table"].items()) + ".", "",
              "Share of each anomaly kind's rows flagged:", "", "| detector | " + " | ".join(
                  sorted(next(iter(doc["table"].values()))["flagged_share_by_kind"])) + " |",
              "|---|" + "---|" * len(next(iter(doc["table"].values()))["flagged_share_by_kind"])]
    for f, r in doc["table"].items():
        lines.append(f"| {f} | " + " | ".join(f"{v:.0%}" for _, v in sorted(r["flagged_share_by_kind"].items()))
                     + " |")
    lines += ["", "Configurations chosen by `learn` defaults: "
              + ", ".join(sorted({json.dumps(e['auto']['config'], sort_keys=True) for e in doc['runs']
                                  if 'config' in e.get('auto', {})}))[:2000], ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 experiments, the auto detector only")
    ap.add_argument("--experiments", type=int, default=34)
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    n = 4 if args.quick else args.experiments
    features = ("auto",) if args.quick else ("auto", "subspace")
    seeds = list(range(1, n + 1))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        exps = [run_experiment(s, Path(tmp), features) for s in seeds]
        if not args.quick:  # the same seeds with anomalies of 0.3 times the size: subtle ones
            for e, s in zip(exps, seeds, strict=True):
                e[SUBTLE] = run_experiment(s, Path(tmp), ("auto",), size_scale=0.3)["auto"]
    if not args.quick:
        features = (*features, SUBTLE)
    from svfdi_stream.engine.bench import machine_info, write_results

    mi = machine_info()
    doc = {"quick": args.quick, "experiments": n, "seeds": f"{seeds[0]}-{seeds[-1]}",
           "command": "python benchmarks/process.py" + (" --quick" if args.quick else "")
           + ("" if args.experiments == 34 or args.quick else f" --experiments {args.experiments}"),
           "seconds": time.perf_counter() - t0, "machine": mi.get("cpu", "unknown"), "machine_info": mi,
           "nab_profile": {"A_TP": A_TP, "A_FP": A_FP, "A_FN": A_FN, "window_s": NAB_WINDOW_S},
           "table": summarise(exps, features), "runs": exps}
    write_results(Path(args.output) / "process", doc, markdown(doc))
    print(markdown(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
