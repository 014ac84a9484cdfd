"""Detection quality over a grid of seeded simulations (DESIGN.md, "Detection quality").

Grid: plants (paper-uncoupled, paper-coupled, chain4) × excitation (ambient, impulse) × SNR (40/30/20 dB)
× each parameter × drop of 1/2/5/10/20 % × abrupt and ramp (300 s) faults. Per cell (plant, excitation,
SNR) one signature is learned with no options (auto-configuration) from one hour of nominal data (seed
101; longer for plants whose auto-configured window is longer than chain4's 68 s, so that every signature
sees as many windows) with model fault directions for every parameter (central differences ±5 %, 1800 s
runs, seed 7); impulse runs (an impulse every 30 s) drop a warm-up of five slowest decay times, at most
6000 s, so that the nominal response is periodic; each fault run (seed from its grid index, onset after
warm-up) is monitored and scored:

- detected: the first alarm raised at or after the onset, within the run; delay = raise time - onset;
- top-1 isolation: the best hypothesis of that alarm's latest ranking (pooled since the onset, at the end
  of the run) is the faulty parameter; drift error = |estimated - true drift| in percentage points;
- false alarms per hour: alarms on independent nominal runs (seeds 5000+) per cell, and alarms raised
  before the onset of the fault runs;
- isolability: the signature's pairs that cannot be told apart and the parameters it reports as not
  reliably detectable, plus the confusions measured.

The targets section uses chain4, 100 Hz, 40 dB, ambient excitation: labelled fault directions of the
four springs (one recording each at -5 %, seeds 401-404), 5 % spring drops (seeds 600+), an unlabelled
signature (no directions) on 10 % drops, 24 one-hour nominal runs (seeds 7000-7023) at the default false
alarm rate, excitation level ×2 and ×0.5, and the cost per window at the default configuration.

``--carry`` runs instead the comparison of chain4 with seeded random plants (benchmarks/carry.py: the
accumulated GLR with labelled and with modal directions, delay and calibration tables) and writes
detection_carry.json / .md.

Usage: ``python benchmarks/detection.py [--quick] [--carry] [--workers 2] [-o benchmarks/results]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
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

PLANTS = ("paper-uncoupled", "paper-coupled", "chain4")
EXCITATIONS = ("ambient", "impulse")
SNRS = (40.0, 30.0, 20.0)
DRIFTS = (0.01, 0.02, 0.05, 0.10, 0.20)
SHAPES = ("abrupt", "ramp")
RAMP_S = 300.0
IMPULSE_PERIOD_S = 30.0
NOMINAL_S = 3600.0
NOMINAL_SEED = 101
MODEL_SEED = 7
CHAIN4_WINDOW_S = 68.3  # the auto-configured chain4 window: the reference for the nominal duration


# What the committed full run shows, written after reading it (``--render`` re-renders the markdown).
FINDINGS = """
Full grid, not reduced: 3 plants × 2 excitations × 3 SNRs × every parameter × 5 drops × abrupt/ramp =
1800 fault runs, plus 36 h of nominal runs and the chain4 targets (about 5 min on 2 processes).

- chain4 targets (labelled directions of k1-k4, default 1 false alarm per 24 h): all 20 spring drops of
  5 % detected; 19/20 within 120 s, the other one k4 at 130 s (k4, the softest spring on the lightest
  mass, moves the feature least: its 5 % drop sits just under one window's GLR threshold, and the CUSUM
  needs a few windows of full coverage); top-1 isolation 20/20; drift estimate within 0.65 points
  (median 0.18). 24 one-hour nominal runs: 1 alarm (0.042/h measured against 0.042/h calibrated);
  excitation ×2: 0 in 2 h, ×0.5: 1 in 2 h (the simulator scales its measurement noise with the
  excitation, so a level change is a scaled nominal run, and the features are scale invariant: that
  alarm is an ordinary false alarm at the calibrated rate).
- Unlabelled signature (omnibus T² and its CUSUM only): all 20 drops of 10 % detected, k1-k3 within
  39-96 s (mostly T²), k4 only by the CUSUM after 141-220 s.
- Ambient grid: every mass and spring drop of 5 % or more is detected on chain4 and paper-coupled at all
  three SNRs, and on paper-uncoupled at 40 dB; paper-uncoupled's slow third mass (m3, k3: 0.1 Hz) drops to
  83 % at 30 dB and 33 % at 20 dB (its signature lists m3 and k3 as not reliably detectable there). No
  damper drop is detected (the signatures say so beforehand: "not reliably detectable"), so P(detect)
  reads at most 0.67 with the dampers counted. Top-1 isolation among all 12 (or 9) model directions is
  1.00 on chain4, 0.83-1.00 on paper-coupled, 0.33-1.00 per parameter on paper-uncoupled, whose m_i and
  k_i act on one mode each and cannot be told apart (listed under isolability). 1 % drops are mostly
  missed (0-25 %); 2 % are detected in 0-50 % of the runs. No false alarm in any ambient cell's 2 h of
  nominal runs or before any onset.
- Impulse grid (one impulse every 30 s, sv feature phase-locked to the period by the auto-configuration):
  detection is high (0.56-1.00 at 5 %, and 1 % drops are detected in 44-89 % of the runs) but isolation
  is poor (top-1 0.08-0.43 at 5 %): the normalised singular-value magnitudes carry too little direction
  for 9-12 parameters, and the isolability matrix of those signatures says many pairs cannot be told
  apart. chain4 impulse at 20 dB: 34 alarms before the onset in the fault runs and 1 in 2 h of nominal
  runs, a calibration that did not hold there (3 before onset at 30 dB).
- Ramps (300 s) are detected with the ramp's delay added; their drift estimate (pooled since the onset)
  is within 1.2 points (median) on chain4 ambient.
- Cost per window of the whole monitor update at the chain4 default configuration: 676 µs on one thread
  in this run (528-1035 µs over runs of the same code on the shared 2-core machine).
"""


def _cell_key(plant: str, excitation: str, snr: float) -> str:
    return f"{plant}/{excitation}/{snr:g}dB"


def _warmup_s(plant) -> float:
    """Impulse trains start from rest: 5 slowest decay times (at most 6000 s) until the response is periodic."""
    lam = np.linalg.eigvals(plant.state_space().A)
    return float(min(6000.0, 5.0 / max(float(np.min(np.abs(lam.real))), 1e-9)))


def _simulate(plant_name: str, *, duration_s: float, excitation: str, snr_db: float, seed: int, fault=None,
              force_std: float = 1.0):
    """Ambient runs start stationary; impulse runs are simulated with a warm-up that is then dropped."""
    from dataclasses import replace

    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.models.simulate import simulate

    plant = get_plant(plant_name)
    warm = _warmup_s(plant) if excitation == "impulse" else 0.0
    warm = float(np.ceil(warm / IMPULSE_PERIOD_S) * IMPULSE_PERIOD_S)
    moved = None if fault is None else replace(fault, onset_s=fault.onset_s + warm)
    sim = simulate(plant, duration_s=duration_s + warm, rate_hz=100.0, excitation=excitation,
                   snr_db=snr_db, seed=seed, fault=moved, force_std=force_std,
                   impulse_period_s=IMPULSE_PERIOD_S if excitation == "impulse" else None)
    if warm == 0.0:
        return sim
    n = int(round(duration_s * 100.0))
    return replace(sim, y=sim.y[-n:], t_ns=sim.t_ns[:n], fault=fault)


def learn_cell(task: dict) -> dict:
    """Learn one cell's signature; returns its path and a summary."""
    from svfdi_stream.detect.autoconfig import auto_configure
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.detect.signature import Signature

    plant = get_plant(task["plant"])
    nom = _simulate(task["plant"], duration_s=task["nominal_s"], excitation=task["excitation"],
                    snr_db=task["snr"], seed=NOMINAL_SEED)
    params = task.get("parameters") or list(plant.parameters)
    t0 = time.perf_counter()
    # as many nominal windows as chain4 gets from its hour: slower plants (longer windows) get longer runs
    window_s = auto_configure([nom.y], rate_hz=nom.rate_hz).window_s
    needed = task["nominal_s"] * window_s / CHAIN4_WINDOW_S
    if needed > task["nominal_s"] * 1.05:
        task = {**task, "nominal_s": float(np.ceil(needed / 600.0) * 600.0)}
        nom = _simulate(task["plant"], duration_s=task["nominal_s"], excitation=task["excitation"],
                        snr_db=task["snr"], seed=NOMINAL_SEED)
    try:
        opts = {"parameters": params, "duration_s": task["model_s"], "snr_db": task["snr"], "seed": MODEL_SEED,
                "excitation": task["excitation"],
                "impulse_period_s": IMPULSE_PERIOD_S if task["excitation"] == "impulse" else None}
        sig = Signature.learn(nom.y, rate_hz=nom.rate_hz, channels=nom.channels, model=plant, model_options=opts)
    except Exception as err:  # a cell that cannot be learned is reported, not fatal
        return {**task, "error": f"{type(err).__name__}: {err}"}
    sig.save(task["path"])
    diag = sig.diagnostics
    return {**task, "learn_s": time.perf_counter() - t0, "config": sig.config.to_json(),
            "thresholds": {k: v["threshold"] for k, v in sig.thresholds["tests"].items()},
            "not_isolable": diag["isolability"]["not_isolable"],
            "not_reliably_detectable": [k for k, v in diag["detectability"]["per_parameter"].items()
                                        if not v["reliably_detectable"]]}


def _score(sig, sim, onset_s: float | None) -> dict[str, Any]:
    from svfdi_stream.detect.monitor import Monitor

    mon = Monitor(sig)
    up = mon.update(sim.y, sim.t_ns)
    summ = mon.summary(int(sim.t_ns[0]))
    raised = list(summ["alarms"])
    before = [a for a in raised if onset_s is not None and a["raised_s"] < onset_s]
    after = [a for a in raised if onset_s is None or a["raised_s"] >= onset_s]
    out: dict[str, Any] = {"windows": len(up.windows), "alarms": len(raised), "alarms_before_onset": len(before)}
    if onset_s is not None:
        if after:
            a = after[0]
            out.update(detected=True, delay_s=a["raised_s"] - onset_s,
                       top1=a["isolation"][0]["parameter"] if a["isolation"] else None,
                       drift_est=a["isolation"][0]["drift"] if a["isolation"] else None,
                       top1_at_raise=a["isolation_at_raise"][0]["parameter"] if a["isolation_at_raise"] else None)
        else:
            out.update(detected=False)
    return out


def fault_runs(task: dict) -> list[dict]:
    """Every run of one (cell, parameter): drifts × shapes."""
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import Fault

    sig = Signature.load(task["path"])
    out = []
    for i, (drift, shape) in enumerate((d, s) for d in task["drifts"] for s in task["shapes"]):
        seed = task["seed"] + i
        fault = Fault(task["parameter"], -drift, task["onset_s"], RAMP_S if shape == "ramp" else 0.0)
        try:
            sim = _simulate(task["plant"], duration_s=task["duration_s"], excitation=task["excitation"],
                            snr_db=task["snr"], seed=seed, fault=fault)
            r = _score(sig, sim, task["onset_s"])
        except Exception as err:  # reported per run
            r = {"detected": False, "alarms_before_onset": 0, "error": f"{type(err).__name__}: {err}"}
        out.append({"cell": task["cell"], "parameter": task["parameter"], "drift": -drift, "shape": shape,
                    "seed": seed, **r})
    return out


def nominal_runs(task: dict) -> dict:
    from svfdi_stream.detect.signature import Signature

    sig = Signature.load(task["path"])
    alarms, hours = 0, 0.0
    for k in range(task["count"]):
        sim = _simulate(task["plant"], duration_s=task["duration_s"], excitation=task["excitation"],
                        snr_db=task["snr"], seed=task["seed"] + k, force_std=task.get("force_std", 1.0))
        r = _score(sig, sim, None)
        alarms += r["alarms"]
        hours += task["duration_s"] / 3600.0
    return {"cell": task["cell"], "force_std": task.get("force_std", 1.0), "alarms": alarms, "hours": hours,
            "seeds": [task["seed"], task["seed"] + task["count"] - 1]}


# ---------------------------------------------------------------------------------------------- targets

def target_runs(task: dict) -> dict:
    """chain4 40 dB ambient: labelled springs, unlabelled omnibus, excitation change, cost per window."""
    from svfdi_stream.detect.monitor import Monitor
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import Fault

    kind = task["kind"]
    nom = _simulate("chain4", duration_s=task["nominal_s"], excitation="ambient", snr_db=40.0, seed=NOMINAL_SEED)
    if kind == "labelled":
        springs = ["k1", "k2", "k3", "k4"]
        lab = []
        for j, k in enumerate(springs):
            rec = _simulate("chain4", duration_s=task["labelled_s"], excitation="ambient", snr_db=40.0,
                            seed=401 + j, fault=Fault(k, -0.05, 0.0))
            lab.append((k, -0.05, rec.y, f"simulated {k} -5 % seed {401 + j}"))
        sig = Signature.learn(nom.y, rate_hz=100.0, channels=nom.channels, fault_recordings=lab)
    else:
        sig = Signature.learn(nom.y, rate_hz=100.0, channels=nom.channels)
    res: dict[str, Any] = {"kind": kind, "config": sig.config.to_json(),
                           "false_alarms_per_hour": sig.thresholds["false_alarms_per_hour"],
                           "thresholds": {k: v["threshold"] for k, v in sig.thresholds["tests"].items()}}
    if sig.directions is not None:
        res["isolability"] = sig.diagnostics["isolability"]
    runs = []
    drift = -0.05 if kind == "labelled" else -0.10
    for j, k in enumerate(["k1", "k2", "k3", "k4"]):
        for rep in range(task["repeats"]):
            seed = 600 + 10 * j + rep + (0 if kind == "labelled" else 500)
            sim = _simulate("chain4", duration_s=task["onset_s"] + 400.0, excitation="ambient", snr_db=40.0,
                            seed=seed, fault=Fault(k, drift, task["onset_s"]))
            mon = Monitor(sig)
            up = mon.update(sim.y, sim.t_ns)
            summ = mon.summary(0)
            after = [a for a in summ["alarms"] if a["raised_s"] >= task["onset_s"]]
            r: dict[str, Any] = {"parameter": k, "drift": drift, "seed": seed, "detected": bool(after),
                                 "alarms_before_onset": sum(a["raised_s"] < task["onset_s"] for a in summ["alarms"])}
            if after:
                a = after[0]
                r["delay_s"] = a["raised_s"] - task["onset_s"]
                r["onset_error_s"] = None if a["onset_s"] is None else a["onset_s"] - task["onset_s"]
                if a["isolation"]:
                    r.update(top1=a["isolation"][0]["parameter"], drift_est=a["isolation"][0]["drift"],
                             top1_at_raise=a["isolation_at_raise"][0]["parameter"])
                # which test was above its threshold at the raise
                idx = int(np.searchsorted(up.windows.t_ns, int(round(a["raised_s"] * 1e9))))
                r["tests_at_raise"] = [name for name, v in mon.last_ratios.items()
                                       if idx < len(v) and v[idx] >= 1.0]
            runs.append(r)
    res["runs"] = runs
    if kind == "labelled":
        nominal = []
        for force in (1.0, 2.0, 0.5):
            count = task["nominal_hours"] if force == 1.0 else task["level_hours"]
            alarms = 0
            for h in range(count):
                sim = _simulate("chain4", duration_s=3600.0, excitation="ambient", snr_db=40.0,
                                seed=(7000 if force == 1.0 else 8000 + int(force * 10)) + h, force_std=force)
                mon = Monitor(sig)
                t0 = time.perf_counter()
                up = mon.update(sim.y, sim.t_ns)
                dt = time.perf_counter() - t0
                alarms += len(mon.summary(0)["alarms"])
                if force == 1.0 and h == 0:
                    res["cost_per_window_us"] = 1e6 * dt / max(len(up.windows), 1)
                    res["cost_windows"] = len(up.windows)
            nominal.append({"force_std": force, "hours": count, "alarms": alarms})
        res["nominal"] = nominal
    return res


# ---------------------------------------------------------------------------------------------- driver

def _plan(quick: bool, tmp: Path) -> tuple[list[dict], dict]:
    from svfdi_stream.models.plants import get_plant

    if quick:
        plants, excs, snrs, drifts, shapes = ("chain4",), ("ambient",), (40.0,), (0.05, 0.20), ("abrupt",)
        params = {"chain4": ["k2", "k4"]}
        sizes = {"nominal_s": 1200.0, "model_s": 600.0, "fa_runs": 1, "fa_s": 1800.0}
        targets = {"nominal_s": 1200.0, "labelled_s": 600.0, "repeats": 1, "onset_s": 200.0, "nominal_hours": 1,
                   "level_hours": 1}
    else:
        plants, excs, snrs, drifts, shapes = PLANTS, EXCITATIONS, SNRS, DRIFTS, SHAPES
        params = {p: list(get_plant(p).parameters) for p in plants}
        sizes = {"nominal_s": NOMINAL_S, "model_s": 1800.0, "fa_runs": 2, "fa_s": 3600.0}
        targets = {"nominal_s": NOMINAL_S, "labelled_s": 1800.0, "repeats": 5, "onset_s": 300.0,
                   "nominal_hours": 24, "level_hours": 2}
    cells = []
    for plant in plants:
        for exc in excs:
            for snr in snrs:
                key = _cell_key(plant, exc, snr)
                cells.append({"cell": key, "plant": plant, "excitation": exc, "snr": snr,
                              "path": str(tmp / (key.replace("/", "_") + ".json")), "parameters": params[plant],
                              "nominal_s": sizes["nominal_s"], "model_s": sizes["model_s"]})
    return cells, {"drifts": drifts, "shapes": shapes, "sizes": sizes, "targets": targets, "params": params}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a small subset (chain4, ambient, 40 dB, k2/k4)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("-o", "--output", default=None, help="directory for detection.json and detection.md")
    ap.add_argument("--no-targets", action="store_true", help="skip the chain4 targets section")
    ap.add_argument("--render", metavar="JSON", help="only rewrite detection.md from an existing detection.json")
    ap.add_argument("--carry", action="store_true", help="chain4 and random plants with the accumulated GLR "
                                                         "(benchmarks/carry.py) instead of the grid")
    args = ap.parse_args(argv)
    if args.carry:
        return _carry(args)
    if args.render:
        rep = json.loads(Path(args.render).read_text())
        Path(args.render).with_suffix(".md").write_text(carry_text(rep) if "carry" in rep else markdown(rep) + "\n")
        return 0
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmpdir:
        cells, plan = _plan(args.quick, Path(tmpdir))
        ctx = get_context("spawn" if sys.platform == "darwin" else "fork")
        with ctx.Pool(max(1, args.workers)) as pool:
            tgt = [] if args.no_targets else [
                pool.apply_async(target_runs, ({"kind": k, **plan["targets"]},)) for k in ("labelled", "unlabelled")]
            learned = pool.map(learn_cell, cells, chunksize=1)
            ok = [c for c in learned if "error" not in c]
            tasks = []
            for c in ok:
                win = c["config"]["window_s"]
                onset = max(300.0, 2.0 * win)
                duration = onset + max(600.0, 6.0 * win) + (RAMP_S if "ramp" in plan["shapes"] else 0.0)
                for j, param in enumerate(c["parameters"]):
                    base = 100_000 * (cells.index(next(x for x in cells if x["cell"] == c["cell"])) + 1) + 1000 * j
                    tasks.append({**c, "parameter": param, "drifts": plan["drifts"], "shapes": plan["shapes"],
                                  "onset_s": onset, "duration_s": duration, "seed": base})
            nom_tasks = [{**c, "count": plan["sizes"]["fa_runs"], "duration_s": plan["sizes"]["fa_s"],
                          "seed": 5000 + 100 * i} for i, c in enumerate(ok)]
            runs = [r for rs in pool.map(fault_runs, tasks, chunksize=1) for r in rs]
            noms = pool.map(nominal_runs, nom_tasks, chunksize=1)
            targets = [t.get() for t in tgt]
    report = summarise(learned, runs, noms, targets, plan, quick=args.quick)
    report["elapsed_s"] = time.perf_counter() - t_start
    report["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(), "workers": args.workers}
    text = json.dumps(report, indent=1, sort_keys=True)
    if args.output:
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        (out / "detection.json").write_text(text + "\n")
        (out / "detection.md").write_text(markdown(report) + "\n")
    else:
        print(markdown(report))
    return 0


def _carry(args) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import carry

    from svfdi_stream.engine.bench import machine_info, write_results

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmpdir:
        ctx = get_context("spawn" if sys.platform == "darwin" else "fork")
        with ctx.Pool(max(1, args.workers)) as pool:
            rep = {"quick": args.quick, "carry": carry.run(pool, args.quick, Path(tmpdir))}
    rep["elapsed_s"] = time.perf_counter() - t0
    rep["machine"] = {**machine_info(), "workers": args.workers}
    text = carry_text(rep)
    if args.output:
        write_results(Path(args.output) / ("detection_carry_quick" if args.quick else "detection_carry"), rep, text)
    else:
        print(text)
    return 0


def carry_text(rep: dict) -> str:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import carry

    return "\n".join(["# Detection on plants nobody tuned for", "",
                      f"{rep['elapsed_s'] / 60:.0f} min on {rep['machine']['workers']} worker processes; every "
                      "number is measured.", "",
                      *(["## Findings (read from the numbers below)", "", CARRY_FINDINGS.strip(), ""]
                        if CARRY_FINDINGS and not rep["quick"] else []), *carry.markdown(rep)]) + "\n"


# What the committed --carry run shows, written after reading it (``--render`` re-renders the markdown).
CARRY_FINDINGS = """
Chain4 and two seeded random plants (benchmarks/carry.py), 5 % drops of every spring, at the defaults of
a plain `svfdi learn` (hop 1 s, the surrogate budget of 30 000 windows: 8.8 surrogate hours), the
accumulated GLR at 1 false alarm per 24 h; seeds never used for anything else. Load average 6-9 on the
shared 2-core machine during the run.

- Labelled directions: every drop detected on all three plants; median / p90 / max delay chain4 55 / 97 /
  124 s, rand-spread 29 / 47 / 60 s, rand-clustered 47 / 99 / 141 s: all 56 runs within 150 s (the same
  as at a 4 s hop: 56 / 28 / 48 s). Top-1 isolation 56/56; the latest drift estimate (pooled since the
  onset) within 0.94 / 0.80 / 1.20 points. The estimate at the raise is biased large: median error
  -13.9 / -2.9 / -7.2 points for a -5 % drop (the raise comes when the accumulated mean is high, and the
  monitor divides by a covered fraction floored at 0.25); the pooled estimate at the end of the run is
  the one within 1.2 points.
- Modal directions (no model, no labels): 55 of 56 drops detected, median 156 / 59 / 194 s (p90 341 / 169
  / 315 s, max 529 s); the best-scored mode is one of the two whose frequency the drop moves most in
  15/15, 16/16 and 21/24 alarms (latest ranking; 15 / 14 / 14 at the raise).
- Calibration NOT met: 24 fresh nominal hours per plant gave 3 / 18 / 4 false alarms with labelled
  directions and 2 / 6 / 2 with modal ones (chain4 / rand-spread / rand-clustered; target 1); excitation
  ×2 gave 0-2 alarms in 4 h and ×0.5 0-1 (target 0). Against the previous run (hop 4 s, 12 surrogate
  hours, the short-lag error of the mean: 2 / 17 / 4 and 0 / 3 / 0) nothing improved: the variance floor
  of long accumulations now comes from the surrogate hours' means (1.0-10 times the short-lag one on the
  labelled directions), and that did not move the counts. What the diagnosis on rand-spread (labelled)
  found instead: every other hour's mean sits on the same side of the nominal hour's, along the k1
  projection by up to 7 times the hour-to-hour spread (10 hours examined; the nominal hour, seed 101,
  has a 13-29 % higher output rms than each of six others), and one fresh hour (seed 70102, 2 alarms) has
  a per-window variance of the k3 projection 1.8 times the nominal hour's, its alarms won by single
  windows (length 1), not by long accumulations. The surrogate hours inherit the nominal hour's
  periodogram and show less of both (per-window variances 0.65-1.45 times the nominal's), so the
  1-per-24-h tail is fitted on data lighter-tailed than fresh hours. A reference subspace fitted on half
  the hour moves the other half's mean by at most 0.23 (whitened units), so overfitting of the
  reference is not the cause. One hour of nominal data from a plant damped at 0.15 % does not pin its
  own mean and spread to the precision a 1-per-24-h threshold needs; more nominal hours (learn accepts
  several recordings) are the remedy the data point to, not measured here.
- Cost: the accumulated test fed one window at a time costs 102-290 µs per window here (loaded machine;
  60-90 µs at a load of 3, against 11-19 ms for the previous implementation measured minutes apart on the
  same machine); the whole monitor including the feature 0.7 / 1.7 / 3.5 ms per window.
"""


def _rate(xs: list[bool]) -> float | None:
    return None if not xs else float(np.mean(xs))


def summarise(learned, runs, noms, targets, plan, *, quick: bool) -> dict:
    cells = {}
    for c in learned:
        key = c["cell"]
        entry: dict[str, Any] = {k: c.get(k) for k in ("plant", "excitation", "snr")}
        if "error" in c:
            entry["error"] = c["error"]
            cells[key] = entry
            continue
        entry.update(config={k: c["config"][k] for k in ("feature", "decimate", "rows", "cols", "rank", "hop",
                                                         "window_s", "hop_s")},
                     nominal_s=c["nominal_s"], thresholds=c["thresholds"], not_isolable=c["not_isolable"],
                     not_reliably_detectable=c["not_reliably_detectable"])
        mine = [r for r in runs if r["cell"] == key]
        by = {}
        for param in c["parameters"]:
            for drift in plan["drifts"]:
                for shape in plan["shapes"]:
                    rs = [r for r in mine if r["parameter"] == param and r["drift"] == -drift and r["shape"] == shape]
                    by.setdefault(f"{drift:.0%}/{shape}", []).extend(rs)
        table = {}
        for k, rs in by.items():
            det = [r for r in rs if r["detected"]]
            delays = [r["delay_s"] for r in det]
            table[k] = {"runs": len(rs), "detection": _rate([r["detected"] for r in rs]),
                        "mean_delay_s": float(np.mean(delays)) if delays else None,
                        "p95_delay_s": float(np.percentile(delays, 95)) if delays else None,
                        "top1": _rate([r.get("top1") == r["parameter"] for r in det]),
                        "drift_error_pp": float(np.median([abs(r["drift_est"] - r["drift"]) * 100 for r in det
                                                           if r.get("drift_est") is not None]))
                        if det else None}
        entry["by_drift"] = table
        per_param = {}
        for param in c["parameters"]:
            rs = [r for r in mine if r["parameter"] == param and abs(r["drift"]) >= 0.05]
            det = [r for r in rs if r["detected"]]
            conf: dict[str, int] = {}
            for r in det:
                if r.get("top1") and r["top1"] != param:
                    conf[r["top1"]] = conf.get(r["top1"], 0) + 1
            per_param[param] = {"detection_ge5": _rate([r["detected"] for r in rs]),
                                "top1_ge5": _rate([r.get("top1") == param for r in det]), "confused_with": conf}
        entry["per_parameter_drift_ge_5pct"] = per_param
        n = [x for x in noms if x["cell"] == key]
        hours = sum(x["hours"] for x in n)
        alarms = sum(x["alarms"] for x in n)
        pre_h = sum(r.get("onset_s", 0) for r in mine) / 3600.0
        entry["false_alarms"] = {"nominal_hours": hours, "nominal_alarms": alarms,
                                 "per_hour": alarms / hours if hours else None,
                                 "pre_onset_alarms": sum(r["alarms_before_onset"] for r in mine)}
        del pre_h
        cells[key] = entry
    return {"quick": quick, "grid": {"plants": sorted({c["plant"] for c in learned}),
                                     "drifts": list(plan["drifts"]), "shapes": list(plan["shapes"]),
                                     "ramp_s": RAMP_S, "impulse_period_s": IMPULSE_PERIOD_S,
                                     "sizes": plan["sizes"]},
            "cells": cells, "runs": runs, "targets": targets}


def _f(v, fmt="{:.0f}", none="–"):
    return none if v is None else fmt.format(v)


def markdown(rep: dict) -> str:
    L = ["# Detection quality", ""]
    L.append(f"Generated by `python benchmarks/detection.py{' --quick' if rep['quick'] else ''} -o "
             f"benchmarks/results` in {rep.get('elapsed_s', 0) / 60:.0f} min on {rep['machine']['workers']} "
             "worker processes. Seeds are fixed (see the module docstring); every number below is measured.")
    L.append("")
    if not rep["quick"] and FINDINGS:
        L += ["## Findings (read from the numbers below)", "", FINDINGS.strip(), ""]
    for t in rep["targets"]:
        L += _targets_md(t)
    L += ["## Grid", "", f"Drops {', '.join(f'{d:.0%}' for d in rep['grid']['drifts'])}; shapes "
          f"{', '.join(rep['grid']['shapes'])} (ramp {rep['grid']['ramp_s']:.0f} s); impulse excitation: one "
          f"impulse every {rep['grid']['impulse_period_s']:.0f} s. Signatures: auto-configuration, model "
          "directions of every parameter.", ""]
    for key, c in rep["cells"].items():
        L.append(f"### {key}")
        L.append("")
        if "error" in c:
            L += [f"Not learned: {c['error']}", ""]
            continue
        cfg = c["config"]
        fa = c["false_alarms"]
        L.append(f"Config: {cfg['feature']}, Q={cfg['decimate']}, L={cfg['rows']}, K={cfg['cols']}, "
                 f"r={cfg['rank']}, window {cfg['window_s']:.0f} s, hop {cfg['hop_s']:.1f} s, learned from "
                 f"{c['nominal_s'] / 3600:.1f} h nominal. False alarms: "
                 f"{fa['nominal_alarms']} in {fa['nominal_hours']:.1f} h of nominal runs, "
                 f"{fa['pre_onset_alarms']} before the onset in fault runs.")
        L.append(f"Not reliably detectable (signature): {', '.join(c['not_reliably_detectable']) or 'none'}; "
                 f"cannot be told apart: {', '.join(f'{a}~{b}' for a, b, _ in c['not_isolable']) or 'none'}.")
        L.append("")
        L.append("| drop/shape | runs | P(detect) | mean delay s | p95 delay s | top-1 | drift err (pp, median) |")
        L.append("|---|---|---|---|---|---|---|")
        for k, v in c["by_drift"].items():
            L.append(f"| {k} | {v['runs']} | {_f(v['detection'], '{:.2f}')} | {_f(v['mean_delay_s'])} | "
                     f"{_f(v['p95_delay_s'])} | {_f(v['top1'], '{:.2f}')} | {_f(v['drift_error_pp'], '{:.1f}')} |")
        L.append("")
        L.append("Per parameter (drops ≥ 5 %): " + "; ".join(
            f"{p} det {_f(v['detection_ge5'], '{:.2f}')} top-1 {_f(v['top1_ge5'], '{:.2f}')}"
            + (f" (→ {', '.join(f'{a}×{n}' for a, n in v['confused_with'].items())})" if v["confused_with"] else "")
            for p, v in c["per_parameter_drift_ge_5pct"].items()))
        L.append("")
    return "\n".join(L)


def _targets_md(t: dict) -> list[str]:
    runs = t["runs"]
    det = [r for r in runs if r["detected"]]
    delays = [r["delay_s"] for r in det]
    cfg = t["config"]
    L = [f"## Targets: chain4, 100 Hz, 40 dB, ambient — {t['kind']} signature", ""]
    L.append(f"Config (auto): {cfg['feature']}, Q={cfg['decimate']}, L={cfg['rows']}, K={cfg['cols']}, "
             f"r={cfg['rank']}, window {cfg['window_s']:.1f} s, hop {cfg['hop_s']:.1f} s; thresholds for "
             f"{t['false_alarms_per_hour']:.4f} false alarms/h.")
    drift = runs[0]["drift"] if runs else 0
    L.append(f"{abs(drift):.0%} drops of k1-k4, {len(runs)} runs: detected {len(det)}/{len(runs)}, delay mean "
             f"{_f(np.mean(delays) if delays else None)} s, max {_f(max(delays) if delays else None)} s, "
             f"within 120 s: {sum(d <= 120 for d in delays)}/{len(runs)}.")
    if t["kind"] == "labelled":
        top = [r.get("top1") == r["parameter"] for r in det]
        errs = [abs(r["drift_est"] - r["drift"]) * 100 for r in det if r.get("drift_est") is not None]
        L.append(f"Top-1 isolation {_f(np.mean(top) if top else None, '{:.0%}')} ({sum(top)}/{len(det)}); drift "
                 f"estimate error max {_f(max(errs) if errs else None, '{:.2f}')} pp, median "
                 f"{_f(np.median(errs) if errs else None, '{:.2f}')} pp.")
        for n in t.get("nominal", []):
            L.append(f"Nominal, excitation ×{n['force_std']:g}: {n['alarms']} alarms in {n['hours']} h.")
        if "cost_per_window_us" in t:
            L.append(f"Cost per window (whole monitor update, one thread): {t['cost_per_window_us']:.0f} µs "
                     f"over {t['cost_windows']} windows.")
    else:
        tests = sorted({x for r in det for x in r.get("tests_at_raise", [])})
        L.append(f"Tests above threshold at the raises: {', '.join(tests) or 'none'} (no directions: the omnibus "
                 "T² and its CUSUM).")
    L.append("")
    L.append("| parameter | seed | delay s | onset err s | top-1 (at raise) | drift est |")
    L.append("|---|---|---|---|---|---|")
    for r in runs:
        L.append(f"| {r['parameter']} | {r['seed']} | {_f(r.get('delay_s'))} | {_f(r.get('onset_error_s'))} | "
                 f"{r.get('top1', '–')} ({r.get('top1_at_raise', '–')}) | {_f(r.get('drift_est'), '{:+.3f}')} |")
    L.append("")
    return L


if __name__ == "__main__":
    sys.exit(main())
