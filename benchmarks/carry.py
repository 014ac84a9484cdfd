"""Detection that carries to plants nobody tuned for: chain4 and seeded random plants (``--carry``).

Per plant (chain4 and :data:`svfdi_stream.models.random_plants.BENCHMARK_PLANTS`: four masses with spread
modes and lighter damping, five masses with a cross spring and three clustered modes), 100 Hz, 40 dB,
ambient excitation, one hour of nominal data (seed 101), what a plain ``svfdi learn`` gives: the
auto-configuration (hop 1 s) and 24 surrogate nominal hours:

- two signatures, both with the accumulated GLR calibrated for 1 false alarm per 24 h (held-out windows
  and the surrogate hours): *labelled* (one -5 % recording of every spring, 1800 s, seeds 401+)
  and *modal* (no model, no labels: the modes identified from the nominal hour);
- fault runs (simulated once, replayed through both signatures): every spring -5 % at 300 s, runs of
  900 s, seeds 60000 + 1000 · plant + 10 · spring + repeat (never used for anything else);
- fresh nominal: 24 one-hour runs (seeds 70000 + 100 · plant + h) through both signatures, and 4 h each
  at the excitation level ×2 and ×0.5 (seeds 80000+, 81000+).

Scored: delay = first alarm raised at or after the onset; top-1 isolation and drift error (latest
estimate, pooled since the onset, at the end of the run; and at the raise); for the modal signature the
best-scored mode at the raise and whether it is among the modes the fault moves most (the two largest
relative frequency changes of the true plant). Nothing here is tuned on these seeds.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

PLANTS = ("chain4", "rand-spread", "rand-clustered")
RATE_HZ = 100.0
SNR_DB = 40.0
ONSET_S = 300.0
RUN_S = 900.0
DRIFT = -0.05


def _plant(name: str):
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.models.random_plants import BENCHMARK_PLANTS, benchmark_plant

    return benchmark_plant(name) if name in BENCHMARK_PLANTS else get_plant(name)


def _sim(name: str, *, duration_s: float, seed: int, fault=None, force_std: float = 1.0):
    from svfdi_stream.models.simulate import simulate

    return simulate(_plant(name), duration_s=duration_s, rate_hz=RATE_HZ, snr_db=SNR_DB, seed=seed, fault=fault,
                    force_std=force_std)


def springs(name: str) -> list[str]:
    return [p for p in _plant(name).parameters if p.startswith("k")]


def moved_modes(name: str, spring: str, top: int = 2) -> list[int]:
    """1-based numbers of the modes whose frequency the fault moves most (relative)."""
    p = _plant(name)
    f0 = p.modes().frequency_hz
    f1 = p.modes(p.drifted(spring, DRIFT)).frequency_hz
    return [int(i) + 1 for i in np.argsort(-np.abs(f1 / f0 - 1))[:top]]


def learn(task: dict) -> dict:
    """Both signatures of one plant; returns their paths and what they say."""
    from svfdi_stream.detect.autoconfig import auto_configure
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import Fault

    name = task["plant"]
    nom = _sim(name, duration_s=task["nominal_s"], seed=101)
    cfg = auto_configure([nom.y], rate_hz=RATE_HZ)
    if task.get("hop_s") is not None:  # else the auto-configuration's hop, the default of learn
        cfg = replace(cfg, hop=max(1, int(round(task["hop_s"] * RATE_HZ / cfg.decimate))))
    out: dict[str, Any] = {"plant": name, "config": cfg.to_json(), "signatures": {}}
    for kind in task["kinds"]:
        t0 = time.perf_counter()
        lab = []
        if kind == "labelled":
            for j, k in enumerate(springs(name)):
                rec = _sim(name, duration_s=task["labelled_s"], seed=401 + j, fault=Fault(k, DRIFT, 0.0))
                lab.append((k, DRIFT, rec.y, f"simulated {k} {DRIFT:+.0%} seed {401 + j}"))
        sig = Signature.learn(nom.y, rate_hz=RATE_HZ, channels=nom.channels, config=cfg, fault_recordings=lab,
                              surrogate_hours=task["surrogate_hours"])
        path = Path(task["dir"]) / f"{name}.{kind}.json"
        sig.save(path)
        acc = sig.thresholds["tests"]["accumulated"]
        out["signatures"][kind] = {
            "path": str(path), "learn_s": time.perf_counter() - t0,
            "thresholds": {k: v["threshold"] for k, v in sig.thresholds["tests"].items()},
            "surrogate_hours": acc["surrogate_hours"], "held_out_max": acc["held_out_max"],
            "mean_error_var": acc.get("mean_error_var"),
            "modes_hz": None if sig.modal is None else sig.modal.frequency_hz.round(4).tolist(),
            "power": sig.diagnostics.get("power", {}), "describe": sig.describe()}
    p = _plant(name)
    md = p.modes()
    out["plant_modes"] = {"frequency_hz": md.frequency_hz.round(4).tolist(),
                          "damping_ratio": md.damping_ratio.round(5).tolist(), "note": p.note}
    return out


class _Cached:
    """A feature extractor whose one ``update`` returns features already computed by an extractor of the
    same configuration and reference (both signatures of a plant share them: the same nominal hour)."""

    def __init__(self, feature, feats) -> None:
        self._f, self._x = feature, feats

    def update(self, y):
        return self._x

    def __getattr__(self, name):
        return getattr(self._f, name)


def _features(sigs: dict, y) -> dict:
    """Per signature the extractor to use: one feature pass for all signatures that share config and reference."""
    out, done = {}, []
    for kind, sig in sigs.items():
        same = [f for s, f in done if s.config == sig.config and s.reference == sig.reference]
        if same:
            out[kind] = same[0]
        else:
            f = sig.make_feature()
            t0 = time.perf_counter()
            f = _Cached(f, f.update(y))
            f.cost_s = time.perf_counter() - t0
            out[kind] = f
            done.append((sig, f))
    return out


def _score(sig, sim, onset_s: float | None, feature=None) -> dict[str, Any]:
    from svfdi_stream.detect.monitor import Monitor

    mon = Monitor(sig)
    if feature is not None:
        mon._feature = feature
    t0 = time.perf_counter()
    up = mon.update(sim.y, sim.t_ns)
    cost = time.perf_counter() - t0 + (0.0 if feature is None else feature.cost_s)
    alarms = mon.summary(int(sim.t_ns[0]))["alarms"]
    out: dict[str, Any] = {"alarms": len(alarms), "windows": len(up.windows), "cost_s": cost}
    if onset_s is None:
        out["test_us_per_window"] = _streamed_test_cost(sig, mon, feature)
        return out
    after = [a for a in alarms if a["raised_s"] >= onset_s]
    out["alarms_before_onset"] = len(alarms) - len(after)
    out["detected"] = bool(after)
    if after:
        a = after[0]
        out["delay_s"] = a["raised_s"] - onset_s
        if a["isolation"]:
            out.update(top1=a["isolation"][0]["parameter"], drift_est=a["isolation"][0]["drift"],
                       top1_at_raise=a["isolation_at_raise"][0]["parameter"],
                       drift_at_raise=a["isolation_at_raise"][0]["drift"])
        if a.get("modes_at_raise"):
            out["modes_at_raise"] = a["modes_at_raise"][:2]
            out["modes"] = a["modes"][:2]
    return out


def _streamed_test_cost(sig, mon, feature, windows: int = 1000) -> float | None:
    """µs per window of the accumulated test alone, fed one window at a time as a live stream does."""
    from svfdi_stream.detect.accumulate import AccumulatedGLR

    if mon._acc is None or feature is None:
        return None
    w = (feature.update(None)[:windows] - mon._mean) @ mon._W
    acc = AccumulatedGLR.from_json(sig.thresholds["tests"]["accumulated"]["test"])
    acc.update(w[:1])  # compiled once
    acc.reset()
    t0 = time.perf_counter()
    for i in range(len(w)):
        acc.update(w[i:i + 1])
    return 1e6 * (time.perf_counter() - t0) / max(len(w), 1)


def fault_task(task: dict) -> list[dict]:
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import Fault

    sigs = {k: Signature.load(p) for k, p in task["signatures"].items()}
    out = []
    for rep in range(task["repeats"]):
        seed = task["seed"] + rep
        sim = _sim(task["plant"], duration_s=RUN_S, seed=seed, fault=Fault(task["spring"], DRIFT, ONSET_S))
        feats = _features(sigs, sim.y)
        for kind, sig in sigs.items():
            r = _score(sig, sim, ONSET_S, feats[kind])
            out.append({"plant": task["plant"], "signature": kind, "spring": task["spring"], "seed": seed,
                        "moved_modes": task["moved"], **r})
    return out


def nominal_task(task: dict) -> list[dict]:
    from svfdi_stream.detect.signature import Signature

    sigs = {k: Signature.load(p) for k, p in task["signatures"].items()}
    out = []
    for h in range(task["hours"]):
        seed = task["seed"] + h
        sim = _sim(task["plant"], duration_s=3600.0, seed=seed, force_std=task["force_std"])
        feats = _features(sigs, sim.y)
        for kind, sig in sigs.items():
            out.append({"plant": task["plant"], "signature": kind, "force_std": task["force_std"], "seed": seed,
                        "hours": 1.0, **_score(sig, sim, None, feats[kind])})
    return out


def plan(quick: bool) -> dict:
    from svfdi_stream.detect.signature import DEFAULT_SURROGATE_HOURS

    if quick:
        return {"plants": ("rand-spread",), "repeats": 2, "nominal_hours": 2, "level_hours": 1,
                "surrogate_hours": 6.0, "nominal_s": 3600.0, "labelled_s": 1800.0, "hop_s": None}
    # the defaults of learn: the auto-configuration's hop (1 s) and its surrogate hours
    return {"plants": PLANTS, "repeats": 4, "nominal_hours": 24, "level_hours": 4,
            "surrogate_hours": DEFAULT_SURROGATE_HOURS, "nominal_s": 3600.0, "labelled_s": 1800.0, "hop_s": None}


def run(pool, quick: bool, tmp: Path) -> dict:
    pl = plan(quick)
    # one task per signature (both processes busy), merged per plant
    parts = pool.map(learn, [{"plant": n, "kinds": (k,), "dir": str(tmp), **pl} for n in pl["plants"]
                             for k in ("labelled", "modal")], chunksize=1)
    learned = []
    for part in parts:
        if learned and learned[-1]["plant"] == part["plant"]:
            learned[-1]["signatures"].update(part["signatures"])
        else:
            learned.append(part)
    tasks, ntasks = [], []
    for i, c in enumerate(learned):
        name = c["plant"]
        sigs = {k: v["path"] for k, v in c["signatures"].items()}
        for j, k in enumerate(springs(name)):
            tasks.append({"plant": name, "spring": k, "repeats": pl["repeats"], "signatures": sigs,
                          "seed": 60000 + 1000 * i + 10 * j, "moved": moved_modes(name, k)})
        for force, hours, base in ((1.0, pl["nominal_hours"], 70000), (2.0, pl["level_hours"], 80000),
                                   (0.5, pl["level_hours"], 81000)):
            for start in range(0, hours, 6):  # six hours per task: both processes stay busy
                ntasks.append({"plant": name, "signatures": sigs, "force_std": force,
                               "hours": min(6, hours - start), "seed": base + 100 * i + start})
    faults = [r for rs in pool.map(fault_task, tasks, chunksize=1) for r in rs]
    noms = [r for rs in pool.map(nominal_task, ntasks, chunksize=1) for r in rs]
    return {"plan": {k: (list(v) if isinstance(v, tuple) else v) for k, v in pl.items()}, "learned": learned,
            "faults": faults, "nominal": noms, "summary": summarise(learned, faults, noms, pl)}


def _stats(xs: list[float]) -> dict:
    if not xs:
        return {"median": None, "p90": None, "max": None}
    return {"median": float(np.median(xs)), "p90": float(np.percentile(xs, 90)), "max": float(np.max(xs))}


def summarise(learned, faults, noms, pl) -> dict:
    out = {}
    for c in learned:
        name = c["plant"]
        for kind, s in c["signatures"].items():
            rs = [r for r in faults if r["plant"] == name and r["signature"] == kind]
            det = [r for r in rs if r["detected"]]
            delays = [r["delay_s"] for r in det]
            entry: dict[str, Any] = {
                "runs": len(rs), "detected": len(det), "delay_s": _stats(delays),
                "within_150_s": sum(d <= 150 for d in delays), "within_300_s": sum(d <= 300 for d in delays),
                "alarms_before_onset": sum(r["alarms_before_onset"] for r in rs),
                "threshold": s["thresholds"]["accumulated"], "surrogate_hours": s["surrogate_hours"]}
            if kind == "labelled":
                entry["top1"] = sum(r.get("top1") == r["spring"] for r in det)
                entry["top1_at_raise"] = sum(r.get("top1_at_raise") == r["spring"] for r in det)
                errs = [abs(r["drift_est"] - DRIFT) * 100 for r in det if r.get("drift_est") is not None]
                entry["drift_error_pp"] = _stats(errs)
                raise_err = [(r["drift_at_raise"] - DRIFT) * 100 for r in det if r.get("drift_at_raise") is not None]
                entry["drift_at_raise_bias_pp"] = float(np.median(raise_err)) if raise_err else None
                entry["drift_within_1_5_pp"] = sum(e <= 1.5 for e in errs)
            else:
                named = [r for r in det if r.get("modes_at_raise")]
                entry["moved_mode_named_at_raise"] = sum(r["modes_at_raise"][0]["mode"] in r["moved_modes"]
                                                         for r in named)
                entry["moved_mode_named_latest"] = sum(r["modes"][0]["mode"] in r["moved_modes"] for r in named)
            for force in (1.0, 2.0, 0.5):
                ns = [r for r in noms if r["plant"] == name and r["signature"] == kind and r["force_std"] == force]
                hours = sum(r["hours"] for r in ns)
                alarms = sum(r["alarms"] for r in ns)
                entry[f"nominal_x{force:g}"] = {"hours": hours, "alarms": alarms,
                                                "per_24h": 24.0 * alarms / hours if hours else None}
            cost = [r["cost_s"] / r["windows"] for r in noms if r["plant"] == name and r["signature"] == kind
                    and r["windows"]]
            entry["cost_per_window_us"] = float(np.median(cost) * 1e6) if cost else None
            tc = [r["test_us_per_window"] for r in noms if r["plant"] == name and r["signature"] == kind
                  and r.get("test_us_per_window") is not None]
            entry["test_us_per_window"] = float(np.median(tc)) if tc else None
            out[f"{name}/{kind}"] = entry
    return out


def _f(v, fmt="{:.0f}"):
    return "–" if v is None else fmt.format(v)


def markdown(rep: dict) -> list[str]:
    L = ["## Carry: chain4 and random plants, 5 % spring drops, accumulated GLR (1 false alarm per 24 h)", "",
         "Generated by `python benchmarks/detection.py --carry" + (" --quick" if rep["quick"] else "")
         + " -o benchmarks/results`; see benchmarks/carry.py for the seeds. One hour of nominal data per plant.",
         ""]
    for c in rep["carry"]["learned"]:
        cfg = c["config"]
        pm = c["plant_modes"]
        L.append(f"- **{c['plant']}**: modes {', '.join(f'{f:.3g}' for f in pm['frequency_hz'])} Hz, damping "
                 f"{', '.join(f'{z:.2%}' for z in pm['damping_ratio'])}; config Q={cfg['decimate']}, L={cfg['rows']}, "
                 f"K={cfg['cols']}, r={cfg['rank']}, window {cfg['window_s']:.0f} s, hop {cfg['hop_s']:.1f} s"
                 + (f"; modes identified {', '.join(f'{f:.3g}' for f in c['signatures']['modal']['modes_hz'])} Hz"
                    if c["signatures"].get("modal", {}).get("modes_hz") else ""))
    L += ["", "### Delay (5 % drop of each spring, abrupt)", "",
          "| plant / directions | runs | detected | median s | p90 s | max s | ≤150 s | top-1 | drift err pp "
          "(median / max) | drift at raise: median error pp | moved mode named (raise / latest) |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    S = rep["carry"]["summary"]
    for key, e in S.items():
        d = e["delay_s"]
        top = f"{e['top1']}/{e['detected']}" if "top1" in e else "–"
        drift = (f"{_f(e['drift_error_pp']['median'], '{:.2f}')} / {_f(e['drift_error_pp']['max'], '{:.2f}')}"
                 if "drift_error_pp" in e else "–")
        named = (f"{e['moved_mode_named_at_raise']} / {e['moved_mode_named_latest']} of {e['detected']}"
                 if "moved_mode_named_at_raise" in e else "–")
        L.append(f"| {key} | {e['runs']} | {e['detected']} | {_f(d['median'])} | {_f(d['p90'])} | {_f(d['max'])} | "
                 f"{e['within_150_s']} | {top} | {drift} | {_f(e.get('drift_at_raise_bias_pp'), '{:+.2f}')} | {named} |")
    L += ["", "### Calibration (fresh nominal runs; target 1 false alarm per 24 h)", "",
          "| plant / directions | threshold | surrogate h | nominal h | alarms | realised per 24 h "
          "| ×2 level: alarms / h | ×0.5 level: alarms / h | alarms before onset | accumulated test µs per "
          "streamed window | whole monitor µs per window |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, e in S.items():
        n1, n2, n5 = e["nominal_x1"], e["nominal_x2"], e["nominal_x0.5"]
        L.append(f"| {key} | {e['threshold']:.2f} | {e['surrogate_hours']:.0f} | {n1['hours']:.0f} | {n1['alarms']} | "
                 f"{_f(n1['per_24h'], '{:.2f}')} | {n2['alarms']} / {n2['hours']:.0f} | "
                 f"{n5['alarms']} / {n5['hours']:.0f} | "
                 f"{e['alarms_before_onset']} | {_f(e.get('test_us_per_window'))} | {_f(e['cost_per_window_us'])} |")
    L.append("")
    return L
