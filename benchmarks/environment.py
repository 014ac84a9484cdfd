"""Environmental variability: false alarms over a day of temperature cycle, and a 5 % spring drop at any phase.

Two plants at 20 Hz, 40 dB, ambient excitation: chain4 and ``chain4-other`` (a seeded 4-mass chain unlike
chain4: other masses and springs, stiffness-proportional damping, 0.2 % on its slowest mode). Both under
``daily=8,walk=0.5,coef=springs:-0.4%,record=T``: a ±8 °C daily cycle (maximum at 15 h) with weather (an
Ornstein-Uhlenbeck walk of 0.5 °C, 6 h), every spring -0.4 %/°C (±3.2 % stiffness, ±1.6 % frequency), the
temperature recorded as channel T (0.02 °C sensor noise).

Per plant, signatures learned from one day (seed 11, 24 h from midnight):

- ``T monitored``: what a new user gets from ``svfdi learn day.mcap`` with T just another channel and no
  rejection (``--nominal-variation off``); no model (its outputs are not the recording's channels);
- ``outputs``: q1..q4 only, no rejection, model fault directions of the four springs;
- ``projection``: q1..q4, the directions of slow nominal variation rejected (no condition channel);
- ``condition T``: q1..q4 monitored, T as a condition channel (reference a function of T, plus any slow
  variation left);
- ``outputs, model-free`` and ``condition T, model-free``: the same without fault directions (modal
  directions: per identified mode its frequency, damping and shape, :mod:`svfdi_stream.detect.modal`; the
  shapes are the default only with nominal variation rejected, so ``outputs, model-free`` asks for them);
- ``condition T, model-free, no shapes``: the modal directions without the shape directions (frequency
  and damping only, the model-free set before they were added).

Scored on data the signatures did not see:

- false alarms in 24 h of a fresh day (seed 12), and of a fresh day 4 °C warmer on average (seed 13);
- a 5 % drop of each spring started at four phases of the cycle: rising (09:00), warmest (15:00), falling
  (21:00) and coldest (03:00), each run from 30 min before the drop to 15 min after (seeds 100+): delay of
  the first alarm raised at or after the drop (missed when none within the 15 min), whether it came
  within 10 min, the first-ranked hypothesis at the raise and at the end of the run, and alarms raised
  before the drop.

End to end (not in ``--quick``): chain4 recordings as ROS 2 Float64MultiArray (channel names in the
channel's ``channels`` metadata): ``svfdi learn day.mcap --condition T --model chain4``, ``svfdi replay``
of the fresh day and of a k3 drop at 15:00.

Usage: ``python benchmarks/environment.py [--quick] [--workers 2] [-o benchmarks/results/environment]``
(``--quick``: the same learning day, 6 h fresh days, k3 only, three signatures; minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from multiprocessing import get_context
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402

RATE_HZ = 20.0
ENV = "daily=8,walk=0.5,coef=springs:-0.4%,record=T"
PHASES = {"coldest 03:00": 3.0, "rising 09:00": 9.0, "warmest 15:00": 15.0, "falling 21:00": 21.0}
BEFORE_S, AFTER_S, TARGET_S = 1800.0, 900.0, 600.0
SPRINGS = ("k1", "k2", "k3", "k4")
SIGNATURES = {  # name: (monitor T as a channel, condition channels, reject slow variation, model directions,
    #                      further options of Signature.learn)
    "T monitored": (True, (), False, False, {}),
    "outputs": (False, (), False, True, {}),
    "projection": (False, (), True, True, {}),
    "condition T": (True, ("T",), True, True, {}),
    "outputs, model-free": (False, (), False, False, {"modal_shapes": True}),
    "condition T, model-free, no shapes": (True, ("T",), True, False, {"modal_shapes": False}),
    "condition T, model-free": (True, ("T",), True, False, {}),
}
QUICK_SIGNATURES = ("outputs", "projection", "condition T")


def other_plant():
    """A seeded 4-mass chain unlike chain4 (stiffness-proportional damping: 0.2 % on the slowest mode)."""
    from svfdi_stream.models.plants import GROUND, Element, Plant, Sensor

    rng = np.random.default_rng(2026)
    m = rng.uniform(0.4, 1.6, 4).round(3)
    k = rng.uniform(4.0, 40.0, 4).round(2)
    values = {f"m{i + 1}": float(m[i]) for i in range(4)} | {f"k{i + 1}": float(k[i]) for i in range(4)}
    elements = [Element("spring", "k1", GROUND, 0)] + [Element("spring", f"k{i + 1}", i - 1, i) for i in range(1, 4)]
    probe = Plant("probe", tuple(values)[:4], tuple(elements), tuple(Sensor(i) for i in range(4)), values, (0, 1, 2, 3))
    w1 = 2 * np.pi * probe.modes().frequency_hz[0]
    beta = 2 * 0.002 / w1  # ζ_i = β ω_i / 2
    values |= {f"d{i + 1}": float(beta * k[i]) for i in range(4)}
    elements += [Element("damper", "d1", GROUND, 0)] + [Element("damper", f"d{i + 1}", i - 1, i) for i in range(1, 4)]
    return Plant("chain4-other", tuple(f"m{i + 1}" for i in range(4)), tuple(elements),
                 tuple(Sensor(i) for i in range(4)), values, (0, 1, 2, 3),
                 note="seeded 4-mass chain (rng 2026), stiffness-proportional damping")


def get(plant_name: str):
    from svfdi_stream.models.plants import get_plant

    return other_plant() if plant_name == "chain4-other" else get_plant(plant_name)


def _env(extra: str = ""):
    from svfdi_stream.models.environment import parse_environment

    return parse_environment(ENV + extra)


def _replay(sig, y: np.ndarray) -> dict:
    from svfdi_stream.detect.monitor import Monitor

    mon = Monitor(sig)
    mon.skip_hankel_sigma()  # nothing here records windows (as ``svfdi replay`` without an output)
    t_ns = np.arange(len(y), dtype=np.int64) * int(1e9 / RATE_HZ)
    block = 72000
    for a in range(0, len(y), block):
        mon.update(y[a:a + block], t_ns[a:a + block])
    return mon.summary(0)


def _columns(spec, channels):
    with_t = spec[0]
    return slice(None) if with_t else slice(0, len(channels) - 1)


def run_plant(job: dict) -> dict:
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import parse_fault, simulate

    plant = get(job["plant"])
    day_s, test_s = 86400.0, job["test_s"]
    t0 = time.time()
    out: dict[str, Any] = {"plant": plant.name, "modes_hz": plant.modes().frequency_hz.round(4).tolist(),
                           "damping": plant.modes().damping_ratio.round(5).tolist()}
    learn = simulate(plant, duration_s=day_s, rate_hz=RATE_HZ, seed=11, environment=_env())
    sigs, learned = {}, {}
    for name in job["signatures"]:
        with_t, conditions, reject, model, extra = SIGNATURES[name]
        cols = _columns(SIGNATURES[name], learn.channels)
        opts = {"model": plant, "model_options": {"parameters": list(SPRINGS)}} if model else {}
        opts |= extra
        t = time.time()
        sig = Signature.learn(learn.y[:, cols], rate_hz=RATE_HZ, channels=learn.channels[cols],
                              conditions=conditions, nominal_variation=reject, **opts)
        sigs[name] = sig
        learned[name] = {"learn_s": round(time.time() - t, 1), "config": sig.config.describe(),
                         "nominal_variation": sig.diagnostics.get("nominal_variation"),
                         "thresholds": {k: v["threshold"] for k, v in sig.thresholds["tests"].items()}}
        print(f"[{plant.name}] learned {name} in {time.time() - t:.0f} s", file=sys.stderr, flush=True)
    out["signatures"] = learned
    del learn

    nominal = {}
    for label, seed, extra in (("fresh day", 12, ""), ("fresh day, 4 °C warmer", 13, ",mean=19")):
        run = simulate(plant, duration_s=test_s, rate_hz=RATE_HZ, seed=seed, environment=_env(extra + ",start=9"))
        T = run.y[:, -1]
        nominal[label] = {"hours": test_s / 3600, "T_range_c": [round(float(T.min()), 2), round(float(T.max()), 2)],
                          "false_alarms": {}}
        for name, sig in sigs.items():
            s = _replay(sig, run.y[:, _columns(SIGNATURES[name], run.channels)])
            nominal[label]["false_alarms"][name] = {
                "count": len(s["alarms"]), "per_24h": len(s["alarms"]) * 86400 / test_s,
                "raised_h": [round(a["raised_s"] / 3600, 2) for a in s["alarms"]],
                "first_hypothesis": [a["isolation_at_raise"][0]["parameter"] if a["isolation_at_raise"] else None
                                     for a in s["alarms"]]}
        print(f"[{plant.name}] {label}: " + ", ".join(f"{k} {v['count']}" for k, v in
                                                       nominal[label]["false_alarms"].items()),
              file=sys.stderr, flush=True)
    out["nominal"] = nominal

    # the true relative frequency shift of each mode under each drop; the two most moved modes (1-based)
    f0 = plant.modes().frequency_hz
    moved = {}
    for spring in job["springs"]:
        shift = np.abs(plant.modes(plant.drifted(spring, -0.05)).frequency_hz / f0 - 1)
        moved[spring] = [int(i) + 1 for i in np.argsort(-shift)[:2]]
    faults = []
    seed = 100
    for spring in job["springs"]:
        for phase, hour in PHASES.items():
            seed += 1
            start_h = (hour - BEFORE_S / 3600) % 24
            run = simulate(plant, duration_s=BEFORE_S + AFTER_S, rate_hz=RATE_HZ, seed=seed,
                           environment=_env(f",start={start_h:g}"), fault=parse_fault(f"{spring}:-5%@{BEFORE_S:g}s"))
            for name, sig in sigs.items():
                s = _replay(sig, run.y[:, _columns(SIGNATURES[name], run.channels)])
                before = [a for a in s["alarms"] if a["raised_s"] < BEFORE_S]
                after = [a for a in s["alarms"] if a["raised_s"] >= BEFORE_S]
                row = {"plant": plant.name, "spring": spring, "phase": phase, "seed": seed, "signature": name,
                       "false_alarms_before": len(before), "detected": bool(after)}
                if after:
                    a = after[0]
                    raise_first = a["isolation_at_raise"][0]["parameter"] if a["isolation_at_raise"] else None
                    row.update(delay_s=round(a["raised_s"] - BEFORE_S, 1), first_at_raise=raise_first,
                               first_latest=a["isolation"][0]["parameter"] if a["isolation"] else None,
                               drift_latest=a["isolation"][0]["drift"] if a["isolation"] else None,
                               nominal_variation=a.get("nominal_variation"))
                    if a.get("modes_at_raise"):  # model-free (modal) isolation: which mode moved, by how much
                        m = a["modes_at_raise"][0]
                        row.update(first_mode=m.get("mode"), first_mode_hz=m.get("frequency_hz"),
                                   most_moved_modes=moved[spring])
                faults.append(row)
        print(f"[{plant.name}] {spring} drops done ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
    out["faults"] = faults
    out["elapsed_s"] = round(time.time() - t0, 1)
    return out


def end_to_end(workdir: Path) -> dict:
    """chain4 as ROS 2 Float64MultiArray recordings through the CLI: learn a day, replay a day, replay a drop."""
    py = [sys.executable, "-m", "svfdi_stream"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    day, fresh, drop, sig = (workdir / n for n in ("day.mcap", "fresh.mcap", "drop.mcap", "sig.json"))
    sim = [*py, "simulate", "--plant", "chain4", "--rate", "20", "--encoding", "ros2-array"]
    cmds = [
        [*sim, "--duration", "86400", "--seed", "11", "--environment", ENV, "-o", str(day)],
        [*sim, "--duration", "86400", "--seed", "12", "--environment", ENV, "-o", str(fresh)],
        [*sim, "--duration", "2700", "--seed", "14", "--environment", ENV + ",start=14.5", "--fault",
         "k3:-5%@1800s", "-o", str(drop)],
        [*py, "learn", str(day), "--condition", "T", "--model", "chain4", "--parameters", ",".join(SPRINGS),
         "-o", str(sig)],
    ]
    for c in cmds:
        subprocess.run(c, check=True, env=env, capture_output=True)
    out = {"commands": [" ".join(["svfdi", *c[3:]]).replace(str(workdir) + "/", "") for c in cmds]}
    for label, rec in (("fresh day", fresh), ("k3 -5 % at 15:00", drop)):
        r = subprocess.run([*py, "replay", str(rec), "--signature", str(sig), "--json"], check=True, env=env,
                           capture_output=True, text=True)
        s = json.loads(r.stdout)
        out[label] = {"alarms": [{"raised_s": a["raised_s"], "first": a["isolation_at_raise"][0]["parameter"],
                                  "nominal_variation": a.get("nominal_variation")} for a in s["alarms"]]}
    return out


def summarise(results: list[dict], names: list[str]) -> dict:
    table = {}
    for res in results:
        plant = res["plant"]
        for name in names:
            rows = [r for r in res["faults"] if r["signature"] == name]
            det = [r for r in rows if r["detected"]]
            delays = np.array([r["delay_s"] for r in det]) if det else np.zeros(0)
            has_names = SIGNATURES[name][3]
            table[f"{plant} | {name}"] = {
                "false_alarms_fresh_day": res["nominal"]["fresh day"]["false_alarms"][name]["per_24h"],
                "false_alarms_warm_day": res["nominal"]["fresh day, 4 °C warmer"]["false_alarms"][name]["per_24h"],
                "false_alarms_before_drops": int(sum(r["false_alarms_before"] for r in rows)),
                "drops": len(rows), "detected": len(det),
                "within_10_min": int(np.sum(delays <= TARGET_S)),
                "delay_median_s": float(np.median(delays)) if len(delays) else None,
                "delay_max_s": float(delays.max()) if len(delays) else None,
                "right_spring_first_at_raise": int(sum(r.get("first_at_raise") == r["spring"] for r in det))
                if has_names else None,
                "right_spring_first_latest": int(sum(r.get("first_latest") == r["spring"] for r in det))
                if has_names else None,
                "named_mode_among_two_most_moved": int(sum(r["first_mode"] in r["most_moved_modes"] for r in det
                                                           if r.get("first_mode") is not None))
                if any(r.get("first_mode") is not None for r in det) else None,
            }
    return table


def report(result: dict) -> str:
    lines = ["# Environmental variability: false alarms and 5 % spring drops under a daily temperature cycle", "",
             f"Command: `{result['command']}`", "",
             f"Environment `{ENV}` at {RATE_HZ:g} Hz, 40 dB, ambient; signatures learned from one day (seed 11), "
             "scored on days and fault runs they did not see (see the script's docstring).", "",
             "| plant | signature | false alarms / 24 h (fresh day) | (4 °C warmer day) | before the drops | "
             "drops found | within 10 min | median / max delay (s) | right spring first (raise / end) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for key, v in result["summary"].items():
        plant, name = key.split(" | ")
        names = "-" if v["right_spring_first_at_raise"] is None else \
            f"{v['right_spring_first_at_raise']} / {v['right_spring_first_latest']} of {v['detected']}"
        if v.get("named_mode_among_two_most_moved") is not None:
            names += f" (mode named: one of the two most moved in {v['named_mode_among_two_most_moved']})"
        delay = "-" if v["delay_median_s"] is None else f"{v['delay_median_s']:.0f} / {v['delay_max_s']:.0f}"
        lines.append(f"| {plant} | {name} | {v['false_alarms_fresh_day']:.2g} | {v['false_alarms_warm_day']:.2g} | "
                     f"{v['false_alarms_before_drops']} | {v['detected']}/{v['drops']} | {v['within_10_min']} | "
                     f"{delay} | {names} |")
    lines += ["", "Delay per phase (s, first alarm at or after the drop; - missed within 15 min):", ""]
    for res in result["plants"]:
        sigs = list(res["signatures"])
        lines += [f"**{res['plant']}** (modes {', '.join(f'{f:.3g}' for f in res['modes_hz'])} Hz, damping "
                  f"{', '.join(f'{100 * z:.2g}' for z in res['damping'])} %)", "",
                  "| spring | phase | " + " | ".join(sigs) + " |", "|---|---|" + "---|" * len(sigs)]
        keyed = {(r["spring"], r["phase"], r["signature"]): r for r in res["faults"]}
        for spring in sorted({r["spring"] for r in res["faults"]}):
            for phase in PHASES:
                cells = []
                for s in sigs:
                    r = keyed.get((spring, phase, s))
                    if r is None:
                        cells.append("")
                    elif not r["detected"]:
                        cells.append("-")
                    else:
                        who = r.get("first_at_raise") or ""
                        cells.append(f"{r['delay_s']:.0f} {who}".strip())
                lines.append(f"| {spring} | {phase} | " + " | ".join(cells) + " |")
        lines += ["", "Nominal variation learned: " + "; ".join(f"{k}: {v['nominal_variation']}" for k, v in
                                                                res["signatures"].items() if v["nominal_variation"]),
                  ""]
    if result.get("end_to_end"):
        e = result["end_to_end"]
        lines += ["End to end through the CLI with ROS 2 Float64MultiArray recordings (chain4):", ""]
        lines += [f"    {c}" for c in e["commands"]]
        lines += ["", f"- fresh day: {len(e['fresh day']['alarms'])} alarm(s) {e['fresh day']['alarms']}",
                  f"- k3 -5 % at 15:00 (30 min into the file): {e['k3 -5 % at 15:00']['alarms']}", ""]
    lines += [f"Elapsed {result['elapsed_s']:.0f} s on {result['machine'].get('cpu', '?')} "
              f"({result['workers']} process(es)).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 h fresh days, k3 only, three signatures")
    ap.add_argument("--workers", type=int, default=2, help="processes (at most 2; one plant each)")
    ap.add_argument("--plants", default="chain4,chain4-other")
    ap.add_argument("--signatures", help="a subset of the signatures, separated by semicolons (default: all; "
                                         "--quick: three)")
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "environment"))
    args = ap.parse_args(argv)
    t0 = time.time()
    names = list(QUICK_SIGNATURES if args.quick else SIGNATURES)
    if args.signatures:
        names = [n.strip() for n in args.signatures.split(";") if n.strip()]
        unknown = [n for n in names if n not in SIGNATURES]
        if unknown:
            ap.error(f"unknown signature(s) {', '.join(unknown)}; known: {', '.join(SIGNATURES)}")
    jobs = [{"plant": p, "test_s": 6 * 3600.0 if args.quick else 86400.0, "signatures": names,
             "springs": ["k3"] if args.quick else list(SPRINGS)} for p in args.plants.split(",")]
    workers = max(1, min(2, args.workers, len(jobs)))
    if workers == 1:
        results = [run_plant(j) for j in jobs]
    else:
        with get_context("spawn").Pool(workers) as pool:
            results = pool.map(run_plant, jobs)
    e2e = None
    if not args.quick:
        with tempfile.TemporaryDirectory() as d:
            e2e = end_to_end(Path(d))
    from svfdi_stream.engine.bench import machine_info, write_results  # after BLAS is pinned

    result = {"command": "python benchmarks/environment.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "environment": ENV, "rate_hz": RATE_HZ, "quick": args.quick, "workers": workers,
              "summary": summarise(results, names), "plants": results, "end_to_end": e2e,
              "elapsed_s": round(time.time() - t0, 1), "machine": machine_info()}
    text = report(result)
    write_results(args.output + ("-quick" if args.quick else ""), result, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
