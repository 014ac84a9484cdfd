"""Watch a simulated plant live in Rerun: the monitor embedded in your own loop.

The chain4 plant (four masses, ambient excitation) is simulated, its first 20 minutes learn the nominal
signature, and a fresh run in which spring k2 loses 5 % is then fed, a tenth of a second at a time and
paced by the wall clock, through :class:`svfdi_stream.detect.monitor.Monitor` into a live Rerun viewer: the
σ (here: principal-angle tangent) trends, the detection statistic against its threshold, the alarm and
its isolation ranking appear as they happen.

    python examples/live_rerun.py --rerun-serve             # web viewer on 127.0.0.1 (prints the URL)
    python examples/live_rerun.py --rerun-spawn             # native viewer (needs a display)
    python examples/live_rerun.py --rerun-connect           # a viewer you started with `rerun`
    python examples/live_rerun.py --rerun-save live.rrd --speed 0   # no viewer, as fast as it goes

In your own loop, the four lines that matter are the ``Monitor(signature)``, ``RerunSink(..., live=True)``,
``monitor.update(y, t_ns)`` and the three ``sink.on_*`` calls below.
"""

from __future__ import annotations

import argparse
import sys
import time

from svfdi_stream.detect.monitor import Monitor
from svfdi_stream.models.plants import get_plant
from svfdi_stream.sinks.rerun import RerunSink, add_rerun_arguments, feature_label, sink_from_args
from svfdi_stream.detect.signature import Signature
from svfdi_stream.models.simulate import parse_fault, simulate

BLOCK_S = 0.1  # what a data-acquisition loop would hand over at a time


def learn_signature(plant, *, nominal_s: float, seed: int) -> Signature:
    """A nominal signature from a simulated run, with model fault directions for the four springs."""
    nominal = simulate(plant, duration_s=nominal_s, seed=seed)
    return Signature.learn(nominal.y, rate_hz=nominal.rate_hz, channels=nominal.channels, model=plant,
                           model_options={"parameters": ["k1", "k2", "k3", "k4"], "duration_s": 600})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=900.0, metavar="S", help="seconds of the watched run")
    parser.add_argument("--fault", default="k2:-5%@300s", metavar="PARAM:DRIFT@ONSET",
                        help="the drift in the watched run (default k2:-5%%@300s); 'none' for a nominal run")
    parser.add_argument("--speed", type=float, default=10.0, metavar="X",
                        help="play X times faster than real time (default 10); 0: as fast as possible")
    parser.add_argument("--signature", metavar="SIG.json", help="use this signature instead of learning one")
    parser.add_argument("--seed", type=int, default=2, help="seed of the watched run (default 2)")
    add_rerun_arguments(parser)
    args = parser.parse_args(argv)
    if not any((args.rerun_save, args.rerun_connect, args.rerun_serve, args.rerun_spawn)):
        args.rerun_serve = True  # works without a display: open the printed URL

    plant = get_plant("chain4")
    if args.signature:
        signature = Signature.load(args.signature)
    else:
        print("learning the nominal signature from 20 simulated minutes ...", file=sys.stderr)
        signature = learn_signature(plant, nominal_s=1200.0, seed=101)
    fault = None
    if args.fault.lower() != "none":
        fault = parse_fault(args.fault)
    run = simulate(plant, duration_s=args.duration, seed=args.seed, fault=fault)

    monitor = Monitor(signature)
    sink: RerunSink = sink_from_args(args, channels=run.channels, rank=monitor.rank,
                                     hankel_rank=monitor.hankel_rank, parameters=monitor.parameters, live=True,
                                     feature_label=feature_label(monitor.config),
                                     recording_name=f"chain4 live ({args.fault})")
    step = max(1, int(round(BLOCK_S * run.rate_hz)))
    wall0 = time.monotonic()
    with sink:
        for start in range(0, len(run.t_ns), step):
            t_ns, y = run.t_ns[start:start + step], run.y[start:start + step]
            if args.speed > 0:  # pace by the recording clock, as live data would arrive
                due = wall0 + (t_ns[-1] - run.t_ns[0]) / 1e9 / args.speed
                time.sleep(max(0.0, due - time.monotonic()))
            update = monitor.update(y, t_ns)
            sink.on_samples(t_ns, y)
            sink.on_windows(update.windows)
            for event in update.events:
                sink.on_event(event)
                best = event.isolation[0] if event.isolation else None
                guess = f"; best hypothesis {best.parameter} {best.drift:+.1%}" if best else ""
                print(f"{(event.t_ns - run.t_ns[0]) / 1e9:7.1f} s  alarm {event.kind}{guess}", file=sys.stderr)
    alarms = monitor.summary(int(run.t_ns[0]))["alarms"]
    print(f"{monitor.windows} windows, {len(alarms)} alarm(s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
