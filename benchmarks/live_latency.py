"""Alarm latency of the online monitor on a recording that a logger is still writing.

Per run, a logger process writes plant outputs in real time with mcap's ``Writer`` (one message per
``--batch`` samples, written when its last sample is due by the wall clock, a chunk flushed every
``--flush-s`` seconds), and ``svfdi monitor FILE --follow --json-lines`` watches the file. The data are
three seeded AR(1) channels at 100 Hz whose amplitude triples at a random moment (uniform over one flush
period, so the alarm falls anywhere between two flushes); the signature (singular values, L=4, K=40,
hop 10 samples = 0.1 s) is learned from 300 s of the same process.

The latency of an alarm is the time from the logger's write of the message holding the samples that
raise it (the last sample of the raising window) to the moment the ``alarm_raised`` line is read from the
monitor's stdout. It splits into the wait for the next flush (the logger's) and flush-to-line (the
monitor's: polling, reading, decoding, windows, test, print). The target is one hop plus one flush. Both
processes stamp ``time.monotonic()`` (one system-wide clock on Linux).

Usage::

    python benchmarks/live_latency.py [--runs 10] [--flush-s 1.0] [-o benchmarks/results/live_latency.json]
    python benchmarks/live_latency.py --quick -o /tmp/smoke.json        # one short run (the test suite)

Writes the JSON (every alarm, per-run details and the distribution) and a Markdown table beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from svfdi_stream.engine.bench import write_results

CHANNELS = ["y0", "y1", "y2"]
RATE_HZ = 100.0
PERIOD_NS = 10_000_000
HOP = 10
T0_NS = 1_700_000_000_000_000_000


def ar1(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((n + 50, len(CHANNELS)))
    y = np.empty_like(e)
    y[0] = e[0]
    for i in range(1, len(e)):
        y[i] = 0.8 * y[i - 1] + e[i]
    return y[50:]


def learn_signature(path: Path) -> None:
    from svfdi_stream.detect.autoconfig import Config
    from svfdi_stream.detect.signature import Signature

    cfg = Config(feature="sv", rate_hz=RATE_HZ, decimate=1, rows=4, cols=40, rank=3, hop=HOP, normalise="raw")
    Signature.learn(ar1(30000, seed=1), rate_hz=RATE_HZ, channels=CHANNELS, config=cfg).save(path)


# ---------------------------------------------------------------------------------------------- logger


def logger_main(opt: dict) -> None:
    """The logger process: real-time messages, a flush every ``flush_s``; stamps saved at the end."""
    from mcap.writer import CompressionType, Writer

    from svfdi_stream.io.schema import SAMPLE_BATCH, encode_sample_batch, schema_data

    d = np.load(opt["npz"])
    t, y = d["t_ns"].astype(np.int64), d["y"]
    batch, flush_s = int(opt["batch"]), float(opt["flush_s"])
    writes, flushes = [], []
    with open(opt["out"], "wb") as f:
        w = Writer(f, chunk_size=1 << 24, compression=CompressionType.ZSTD)  # chunks end at our flushes only
        w.start(library="live-latency-logger")
        cid = w.register_channel("/plant/outputs", "protobuf",
                                 w.register_schema(SAMPLE_BATCH, "protobuf", schema_data(SAMPLE_BATCH)))
        w.flush()
        wall0 = time.monotonic()
        per_flush = max(1, round(flush_s * RATE_HZ / batch))  # messages per flush: every flush_s of data
        try:
            for k, a in enumerate(range(0, len(t), batch)):
                b = min(a + batch, len(t))
                due = wall0 + (int(t[b - 1]) - int(t[0])) / 1e9  # the message's last sample exists
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                wall = time.monotonic()
                w.add_message(channel_id=cid, log_time=int(t[a]), publish_time=int(t[a]), sequence=k,
                              data=encode_sample_batch(int(t[a]), PERIOD_NS, CHANNELS, y[a:b], None))
                writes.append((int(t[a]), int(t[b - 1]), wall))
                if len(writes) % per_flush == 0:
                    w.flush()
                    flushes.append((len(writes), time.monotonic()))
            w.flush()
            flushes.append((len(writes), time.monotonic()))
        finally:
            w.finish()
    Path(opt["stamps"]).write_text(json.dumps({"writes": writes, "flushes": flushes}))


# ---------------------------------------------------------------------------------------------- one run


def one_run(workdir: Path, sig: Path, *, run: int, seed: int, onset_s: float, tail_s: float, flush_s: float,
            batch: int) -> dict:
    n = int(round((onset_s + tail_s) * RATE_HZ))
    y = ar1(n, seed)
    change = int(round(onset_s * RATE_HZ))
    y[change:] *= 3.0
    npz = workdir / f"run{run}.npz"
    np.savez(npz, t_ns=T0_NS + np.arange(n, dtype=np.int64) * PERIOD_NS, y=y)
    rec, stamps = workdir / f"run{run}.mcap", workdir / f"run{run}.stamps.json"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    mon = subprocess.Popen([sys.executable, "-m", "svfdi_stream", "monitor", str(rec), "--follow", "--json-lines",
                            "--signature", str(sig), "--idle-timeout", "60"], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    lines: list[tuple[float, dict]] = []

    def read() -> None:
        for line in mon.stdout:
            lines.append((time.monotonic(), json.loads(line)))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    opt = {"npz": str(npz), "out": str(rec), "stamps": str(stamps), "batch": batch, "flush_s": flush_s}
    logger = subprocess.run([sys.executable, __file__, "--logger", json.dumps(opt)], env=env, timeout=600)
    if logger.returncode != 0:
        raise SystemExit(f"run {run}: the logger failed ({logger.returncode})")
    rc = mon.wait(timeout=120)
    reader.join(timeout=10)
    stderr = mon.stderr.read()
    if rc != 0:
        raise SystemExit(f"run {run}: the monitor failed ({rc}): {stderr.strip()}")
    st = json.loads(stamps.read_text())
    writes = st["writes"]
    flush_at = []  # per message: wall time of the flush that shipped it
    k = 0
    for upto, wall in st["flushes"]:
        while k < upto:
            flush_at.append(wall)
            k += 1
    alarms = []
    for wall_line, ev in lines:
        if ev.get("event") != "alarm_raised":
            continue
        t_alarm = int(ev["t_ns"])
        m = next(i for i, (ta, tb, _) in enumerate(writes) if ta <= t_alarm <= tb)
        written = writes[m][2]
        alarms.append({"alarm_t_s": ev["t_s"], "onset_s": onset_s, "latency_s": wall_line - written,
                       "flush_wait_s": flush_at[m] - written, "flush_to_line_s": wall_line - flush_at[m]})
    summary = lines[-1][1] if lines else {}
    for p in (npz, rec, stamps):
        p.unlink(missing_ok=True)
    return {"run": run, "seed": seed, "onset_s": onset_s, "samples": summary.get("samples"),
            "windows": summary.get("windows"), "alarms": alarms}


def distribution(values: list[float]) -> dict:
    v = np.asarray(values, float)
    if not v.size:
        return {"n": 0}
    return {"n": int(v.size), "min": float(v.min()), "median": float(np.median(v)),
            "p90": float(np.quantile(v, 0.9)), "max": float(v.max()), "mean": float(v.mean())}


def markdown(doc: dict) -> str:
    s = doc["settings"]
    rows = [("alarm latency (write → line)", doc["latency_s"]), ("  wait for the logger's flush", doc["flush_wait_s"]),
            ("  flush → alarm line (monitor)", doc["flush_to_line_s"])]
    out = [
        "# Live alarm latency (`monitor --follow --json-lines`)",
        "",
        f"Command: `{doc['command']}`",
        "",
        f"{s['runs']} runs; logger: one message per {s['batch']} samples at {RATE_HZ:g} Hz written in real time, "
        f"a chunk flushed every {s['flush_s']:g} s; hop {s['hop_s']:g} s; target one hop + one flush = "
        f"{doc['target_s']:g} s. Machine: {doc['machine']}.",
        "",
        "| seconds | n | min | median | p90 | max | mean |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, d in rows:
        if d.get("n"):
            out.append(f"| {name} | {d['n']} | {d['min']:.3f} | {d['median']:.3f} | {d['p90']:.3f} | {d['max']:.3f} "
                       f"| {d['mean']:.3f} |")
    out += ["", f"Within the target: {doc['within_target']} of {doc['latency_s'].get('n', 0)} alarms. "
            f"Runs without an alarm: {doc['runs_without_alarm']}.", ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--flush-s", type=float, default=1.0)
    ap.add_argument("--batch", type=int, default=10, help="samples per message (default 10 = 0.1 s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="one short run (smoke test)")
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "live_latency.json"))
    ap.add_argument("--logger", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.logger:
        logger_main(json.loads(args.logger))
        return 0
    runs = 1 if args.quick else args.runs
    flush_s = min(args.flush_s, 0.3) if args.quick else args.flush_s
    rng = np.random.default_rng(args.seed)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    results = []
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        sig = workdir / "sig.json"
        learn_signature(sig)
        for run in range(runs):
            # after the source's opening peek (2.56 s of data) and the monitor's start-up (--quick: not, its
            # latency means nothing); the change falls anywhere in a flush period
            onset = (1.5 if args.quick else 8.0) + float(rng.uniform(0.0, flush_s))
            r = one_run(workdir, sig, run=run, seed=100 + run, onset_s=round(onset, 2),
                        tail_s=1.0 if args.quick else 3.0, flush_s=flush_s, batch=args.batch)
            results.append(r)
            lat = [f"{a['latency_s']:.3f}" for a in r["alarms"]]
            print(f"run {run}: onset {r['onset_s']:.2f} s, alarm latency {', '.join(lat) or 'no alarm'} s",
                  file=sys.stderr)
    alarms = [a for r in results for a in r["alarms"][:1]]
    hop_s = HOP / RATE_HZ
    target = hop_s + flush_s
    cmd = "python benchmarks/live_latency.py" + (" --quick" if args.quick else f" --runs {runs} --flush-s {flush_s:g}")
    doc = {
        "command": cmd,
        "settings": {"runs": runs, "flush_s": flush_s, "batch": args.batch, "rate_hz": RATE_HZ, "hop_s": hop_s,
                     "seed": args.seed},
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, load average "
                   f"{load_before:.1f} before and {os.getloadavg()[0]:.1f} after the runs",
        "target_s": target,
        "latency_s": distribution([a["latency_s"] for a in alarms]),
        "flush_wait_s": distribution([a["flush_wait_s"] for a in alarms]),
        "flush_to_line_s": distribution([a["flush_to_line_s"] for a in alarms]),
        "within_target": sum(a["latency_s"] <= target for a in alarms),
        "runs_without_alarm": sum(not r["alarms"] for r in results),
        "runs": results,
    }
    text = markdown(doc)
    write_results(out, doc, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
