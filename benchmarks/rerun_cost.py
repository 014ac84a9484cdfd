"""What the Rerun sink costs a replay: time with vs without ``--rerun-save``, and the .rrd size of an hour.

Run from the repository root::

    python benchmarks/rerun_cost.py            # one hour of chain4, 11 interleaved pairs; writes benchmarks/results/
    python benchmarks/rerun_cost.py --quick    # smoke run: 5 minutes, 1 pair, nothing written

What is measured, in one process, single-threaded BLAS (``OPENBLAS_NUM_THREADS=1``), after a warm-up run
(imports, numba caches and the page cache are not counted):

- ``without_s`` / ``with_s``: wall-clock time of ``replay_file`` on the recording, without a sink and with
  the sink ``svfdi replay --rerun-save OUT.rrd`` builds (``sink_from_args``: replay mode, windows sent as
  columns, raw channels at the default 10 Hz display rate). The two are run alternately, ``--repeat`` pairs, so
  both see the same machine load; ``slowdown`` is the median over pairs of with / without - 1
  (target: at most 0.20), ``cpu_slowdown`` the same for CPU time (all threads of the process);
- ``rrd_mb_per_hour``: size of that .rrd scaled to one hour of recording (target: a few MB), and
  ``rrd_mb_per_hour_without_raw``: the same with the raw channels off (``raw_rate_hz=0``), which shows
  how much of it the raw display traces take;
- ``identical``: the with-Rerun replay's summary equals the plain one (the sink does not change results);
- ``hankel_sigma_share`` / ``logging_share``: a third run per round with a sink that records nothing
  (``replay`` computes the data Hankel's σ of every window only when a sink records windows, so that run
  costs the σ the Rerun panel shows, not its logging): the slowdown splits into that σ (null / plain - 1)
  and the sink's own logging (with / null - 1), medians over the rounds.

The recording is chain4 under ambient excitation at 100 Hz with a 5 % drop of k2 half-way (so alarms,
their text logs and the isolation bars are part of the cost), the signature is the bundled
``recordings/chain4.signature.json`` (the default, automatic configuration; learned here if it is missing).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SIGNATURE = ROOT / "recordings" / "chain4.signature.json"


def make_recording(folder: Path, *, duration_s: float, seed: int = 7) -> Path:
    """chain4, ambient, 100 Hz, k2 -5 % at half-time: ``svfdi simulate --plant chain4 --duration D
    --fault k2:-5%@{D/2}s --seed 7 -o rec.mcap``."""
    from svfdi_stream.io.writer import write_recording
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.models.simulate import Fault, simulate

    sim = simulate(get_plant("chain4"), duration_s=duration_s, seed=seed, fault=Fault("k2", -0.05, duration_s / 2))
    path = folder / "chain4-k2.mcap"
    write_recording(path, sim.t_ns, sim.y, sim.channels)
    return path


def load_signature(folder: Path):
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.detect.signature import Signature
    from svfdi_stream.models.simulate import simulate

    if SIGNATURE.is_file():
        return Signature.load(SIGNATURE), str(SIGNATURE.relative_to(ROOT))
    plant = get_plant("chain4")
    nominal = simulate(plant, duration_s=1200, seed=1000)
    sig = Signature.learn(nominal.y, rate_hz=nominal.rate_hz, channels=nominal.channels, model=plant,
                          model_options={"parameters": ["k1", "k2", "k3", "k4"], "duration_s": 600})
    return sig, "learned here (20 min nominal, model directions for k1..k4)"


def _rerun_factory(path: Path, **sink_options):
    """What ``svfdi replay --rerun-save PATH`` passes to ``replay_file`` (or a RerunSink with options)."""
    from svfdi_stream.sinks.rerun import RerunSink, sink_from_args

    def factory(monitor, recording):
        if sink_options:
            return RerunSink(mode="save", target=path, channels=recording.channels, rank=monitor.rank,
                             parameters=monitor.parameters, **sink_options)
        return sink_from_args(SimpleNamespace(rerun_save=str(path)), channels=recording.channels,
                              rank=monitor.rank, hankel_rank=monitor.hankel_rank, parameters=monitor.parameters,
                              live=False)

    return factory


class _NullSink:
    """A sink that records nothing: the replay then computes what a window-recording sink would get."""

    def on_samples(self, t_ns, y) -> None: ...

    def on_windows(self, batch) -> None: ...

    def on_event(self, event) -> None: ...

    def close(self, *args, **kwargs) -> None: ...


def _timed(fn):
    """Wall-clock and CPU seconds (all threads of this process, so the SDK's writer thread counts too)."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def measure(*, duration_s: float, repeat: int) -> dict:
    from svfdi_stream.replay import replay_file

    with tempfile.TemporaryDirectory(prefix="rerun-cost-") as tmp:
        folder = Path(tmp)
        rec = make_recording(folder, duration_s=duration_s)
        signature, signature_from = load_signature(folder)
        rrd = folder / "out.rrd"
        replay_file(rec, signature)  # warm-up: imports, numba caches, page cache
        replay_file(rec, signature, extra_sinks=[_rerun_factory(rrd)])
        without, with_, null, ratios, cpu_ratios, sigma_ratios, log_ratios = [], [], [], [], [], [], []
        plain = rerun = None
        for _ in range(repeat):
            t_a, c_a, plain = _timed(lambda: replay_file(rec, signature))
            t_n, c_n, _ = _timed(lambda: replay_file(rec, signature, extra_sinks=[_NullSink()]))
            rrd.unlink(missing_ok=True)
            t_b, c_b, rerun = _timed(lambda: replay_file(rec, signature, extra_sinks=[_rerun_factory(rrd)]))
            without.append(t_a)
            null.append(t_n)
            with_.append(t_b)
            ratios.append(t_b / t_a)
            cpu_ratios.append(c_b / c_a)
            sigma_ratios.append(c_n / c_a)
            log_ratios.append(c_b / c_n)
        size = rrd.stat().st_size
        no_raw = folder / "no-raw.rrd"
        replay_file(rec, signature, extra_sinks=[_rerun_factory(no_raw, raw_rate_hz=0.0)])
        size_no_raw = no_raw.stat().st_size
        summary = plain.summary
        recorded_s = summary["samples"] / summary["config"]["rate_hz"]
        per_hour = 3600.0 / recorded_s / 1e6
        return {
            "benchmark": "rerun_cost",
            "recording": {"plant": "chain4", "excitation": "ambient", "rate_hz": summary["config"]["rate_hz"],
                          "duration_s": recorded_s, "fault": f"k2 -5 % at {duration_s / 2:g} s",
                          "samples": summary["samples"], "windows": summary["windows"],
                          "alarms": len(summary["alarms"])},
            "signature": signature_from,
            "config": {k: summary["config"][k] for k in ("feature", "decimate", "rows", "cols", "rank", "hop")},
            "parameters": len(signature.parameters),
            "repeat": repeat,
            "without_s": without,
            "with_s": with_,
            "without_median_s": statistics.median(without),
            "with_median_s": statistics.median(with_),
            "slowdown": statistics.median(ratios) - 1.0,
            "slowdown_per_pair": [r - 1.0 for r in ratios],
            "cpu_slowdown": statistics.median(cpu_ratios) - 1.0,
            "null_sink_s": null,
            "hankel_sigma_share": statistics.median(sigma_ratios) - 1.0,
            "logging_share": statistics.median(log_ratios) - 1.0,
            "target_slowdown": 0.20,
            "rrd_bytes": size,
            "rrd_mb_per_hour": size * per_hour,
            "rrd_mb_per_hour_without_raw": size_no_raw * per_hour,
            "identical": _same(plain.summary, rerun.summary),
            "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                        "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "rerun_sdk": _rerun_version()},
            "command": "python benchmarks/rerun_cost.py" + ("" if duration_s == 3600 else f" --duration {duration_s:g}")
            + ("" if repeat == 11 else f" --repeat {repeat}"),
        }


def _same(a: dict, b: dict) -> bool:
    strip = ("recording",)
    return {k: v for k, v in a.items() if k not in strip} == {k: v for k, v in b.items() if k not in strip}


def _rerun_version() -> str:
    import rerun

    return rerun.__version__


def markdown(r: dict) -> str:
    rec = r["recording"]
    lines = [
        "# Rerun sink cost",
        "",
        f"`{r['command']}` — {rec['duration_s'] / 3600:g} h of {rec['plant']} ({rec['excitation']}, "
        f"{rec['rate_hz']:g} Hz, {rec['fault']}; {rec['windows']} windows, {rec['alarms']} alarm(s)), signature "
        f"{r['signature']} ({r['config']['feature']}, rank {r['config']['rank']}, {r['parameters']} parameters), "
        f"{r['repeat']} interleaved pairs, single-threaded BLAS, rerun-sdk {r['machine']['rerun_sdk']}, "
        f"{r['machine']['cpus']} cores shared with other work.",
        "",
        "| | median s | runs (s) |",
        "|---|---:|---|",
        f"| replay | {r['without_median_s']:.2f} | {', '.join(f'{t:.2f}' for t in r['without_s'])} |",
        f"| replay with a sink that records nothing | {statistics.median(r['null_sink_s']):.2f} | "
        f"{', '.join(f'{t:.2f}' for t in r['null_sink_s'])} |",
        f"| replay --rerun-save | {r['with_median_s']:.2f} | {', '.join(f'{t:.2f}' for t in r['with_s'])} |",
        "",
        f"- slowdown (median of per-pair ratios): **{r['slowdown']:+.1%}** (target ≤ +{r['target_slowdown']:.0%}); "
        f"per pair: {', '.join(f'{s:+.1%}' for s in r['slowdown_per_pair'])}",
        f"- CPU time (all threads, less sensitive to other load) slowdown: {r['cpu_slowdown']:+.1%}; split (CPU, "
        f"medians of per-round ratios): the data Hankel's σ of every window, computed only when a sink records "
        f"windows, {r['hankel_sigma_share']:+.1%}; the sink's own logging {r['logging_share']:+.1%}",
        f"- .rrd of one hour: **{r['rrd_mb_per_hour']:.2f} MB**, of which the raw channels' 10 Hz display traces "
        f"take {r['rrd_mb_per_hour'] - r['rrd_mb_per_hour_without_raw']:.2f} MB (σ, statistic, alarms and "
        f"isolation alone: {r['rrd_mb_per_hour_without_raw']:.2f} MB)",
        f"- summaries with and without the sink identical: {r['identical']}",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: 5 minutes, 1 pair, nothing written")
    parser.add_argument("--duration", type=float, default=3600.0, metavar="S", help="recording length (3600)")
    parser.add_argument("--repeat", type=int, default=11, metavar="N", help="interleaved pairs (11)")
    parser.add_argument("-o", "--output", metavar="DIR", help=f"where to write the results (default {RESULTS})")
    args = parser.parse_args(argv)
    if args.quick:
        args.duration, args.repeat = 300.0, 1
    result = measure(duration_s=args.duration, repeat=args.repeat)
    text = markdown(result)
    print(text)
    if not args.quick or args.output:
        from svfdi_stream.engine.bench import write_results  # not at the top: numpy must load after BLAS is pinned

        write_results(Path(args.output or RESULTS) / "rerun_cost", result, text, indent=2)
    return 0 if result["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
