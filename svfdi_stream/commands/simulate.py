"""``svfdi simulate``: a plant's outputs (optionally with a fault) into an MCAP recording."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys

ENCODINGS = ("batch", "ros2-jointstate", "ros2-array", "json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", required=True, metavar="NAME|FILE",
                        help="preset (paper-uncoupled, paper-coupled, chain4) or a plant TOML file")
    parser.add_argument("--fault", action="append", default=[], metavar="PARAM:+5%@120s[:ramp=30s]",
                        help="a parameter drift: size in percent, onset time, optional ramp duration; "
                        "repeat for several faults, which apply together")
    parser.add_argument("--environment", metavar="SPEC",
                        help="a temperature that moves parameters, e.g. daily=8,walk=0.5,coef=springs:-0.4%%,record=T: "
                             "a daily cycle of +-8 C (peak at 15 h) plus weather (an Ornstein-Uhlenbeck walk of std "
                             "0.5 C), springs -0.4 %% per C, the temperature written as channel T; keys mean, daily, "
                             "peak, start (hour of day at t=0), period (h, 24), walk, tau (h), coef=springs|dampers|masses|GLOB:C "
                             "(repeatable), record, noise (C), step (s); seeded by --seed; --fault acts on top")
    parser.add_argument("--duration", type=float, default=600.0, metavar="S", help="seconds (default 600)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="sample rate (default 100)")
    parser.add_argument("--excitation", choices=("ambient", "impulse"), default="ambient",
                        help="white-noise forces (default) or a train of impulses")
    parser.add_argument("--impulse-period", type=float, default=None, metavar="S",
                        help="with --excitation impulse: seconds between impulses (default: one at t=0)")
    parser.add_argument("--snr-db", type=float, default=40.0, metavar="DB",
                        help="measurement signal-to-noise ratio (default 40)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    parser.add_argument("--encoding", choices=ENCODINGS, default="batch",
                        help="message encoding of the output topic (default batch)")
    parser.add_argument("--topic", default="/plant/outputs", help="output topic (default /plant/outputs)")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.mcap",
                        help="the recording, or - for an MCAP stream on stdout (e.g. into svfdi monitor -)")
    parser.add_argument("--force", action="store_true",
                        help="replace OUT.mcap even if it exists and was not written by svfdi-stream")
    parser.add_argument("--json", action="store_true", help="print what was written as JSON")
    parser.add_argument("--realtime", action="store_true",
                        help="act as a live logger: write each message when its samples are due by the wall clock "
                        "and flush a chunk every --flush-s seconds (Ctrl-C / SIGTERM finish the file)")
    parser.add_argument("--speed", type=float, default=None, metavar="X",
                        help="with --realtime: X times faster than real time (default 1)")
    parser.add_argument("--flush-s", type=float, default=None, metavar="S",
                        help="with --realtime: seconds of recording per flushed chunk (default 1)")


class _RealTime:
    """Writer wrapper for ``--realtime``: each message waits until its last sample is due by the wall clock
    (at ``speed`` times real time); a chunk is flushed once ``flush_ns`` of recording time have been written."""

    def __init__(self, writer, *, span_ns: int, speed: float, flush_ns: int) -> None:
        self._w, self._span_ns, self._speed, self._flush_ns = writer, span_ns, speed, flush_ns
        self._t0: int | None = None
        self._wall0 = 0.0
        self._flushed_t = 0
        writer.flush()  # the header and schemas go out at once: a follower can open the file

    def __getattr__(self, name):
        return getattr(self._w, name)

    def add_message(self, *, log_time: int, **kw) -> None:
        import time

        due_t = int(log_time) + self._span_ns
        if self._t0 is None:
            self._t0, self._wall0, self._flushed_t = int(log_time), time.monotonic(), int(log_time)
        delay = self._wall0 + (due_t - self._t0) / 1e9 / self._speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        self._w.add_message(log_time=log_time, **kw)
        if due_t - self._flushed_t >= self._flush_ns:
            self._w.flush()
            self._flushed_t = due_t


def run(args: argparse.Namespace) -> int:
    import os

    from svfdi_stream import __version__
    from svfdi_stream.errors import ConfigError
    from svfdi_stream.io import safe_output
    from svfdi_stream.models.environment import parse_environment
    from svfdi_stream.models.plants import get_plant
    from svfdi_stream.models.simulate import parse_fault, simulate

    if args.output == "-" and args.json:
        raise ConfigError("with -o - the recording goes to stdout: --json cannot go there too", field="--json")
    from svfdi_stream.cli import needs

    needs("--speed", "--realtime", given=args.speed is not None, present=args.realtime)
    needs("--flush-s", "--realtime", given=args.flush_s is not None, present=args.realtime)
    needs("--impulse-period", "--excitation impulse", given=args.impulse_period is not None,
          present=args.excitation == "impulse")
    args.speed = 1.0 if args.speed is None else args.speed
    args.flush_s = 1.0 if args.flush_s is None else args.flush_s
    if not (args.speed > 0 and args.flush_s > 0):
        raise ConfigError("--speed and --flush-s must be positive", field="--speed" if args.speed <= 0 else "--flush-s")
    # a live logger writes its file in place (a follower reads it as it grows); otherwise a temporary
    # name renamed when complete, so an interrupted run leaves the old file
    targets = {"-o": args.output}
    inputs = {"--plant": args.plant if os.path.isfile(args.plant) else None}
    safe_output.claim(targets, inputs, force=args.force)
    plant = get_plant(args.plant)
    faults = [parse_fault(f) for f in args.fault]
    environment = parse_environment(args.environment) if args.environment else None
    sim = simulate(plant, duration_s=args.duration, rate_hz=args.rate, excitation=args.excitation,
                   snr_db=args.snr_db, fault=faults, seed=args.seed, impulse_period_s=args.impulse_period,
                   environment=environment)
    from svfdi_stream.io.writer import write_recording

    truth = sim.truth()
    truth["command"] = "svfdi " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["simulate"] else ""
    metadata = {"truth": json.dumps(truth), "generator": f"svfdi-stream {__version__}"}
    out = sys.stdout.buffer if args.output == "-" else args.output
    batch = 100
    wrap = None
    if args.realtime:
        batch = max(1, round(sim.rate_hz / 10))  # a message per 0.1 s
        per_message = 1 if args.encoding.startswith("ros2") else batch
        span_ns = int(round((per_message - 1) * 1e9 / sim.rate_hz))

        def wrap(w):
            return _RealTime(w, span_ns=span_ns, speed=args.speed, flush_ns=int(round(args.flush_s * 1e9)))

    from svfdi_stream.io.output import signals_to_interrupt

    try:
        written = contextlib.nullcontext(targets) if args.realtime else \
            safe_output.outputs(targets, inputs, force=args.force)
        with signals_to_interrupt(), written as tmp:
            if out is not sys.stdout.buffer:
                out = tmp["-o"]
            write_recording(out, sim.t_ns, sim.y, sim.channels, encoding=args.encoding, topic=args.topic,
                            metadata=metadata, batch_size=batch, wrap_writer=wrap)
    except BrokenPipeError:  # the reader of stdout went away: nothing more to say on it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print("svfdi simulate: stdout was closed by its reader; stopped", file=sys.stderr)
        return 0
    summary = {"output": args.output, **truth}
    if args.json:
        print(json.dumps(summary))
    else:
        fault_text = ", ".join(f"{f.parameter} {f.drift:+.1%} at {f.onset_s:g} s"
                               + (f" over {f.ramp_s:g} s" if f.ramp_s else "") for f in faults) or "no fault"
        if environment is not None:
            fault_text += f", temperature {environment.mean_c:g} +- {environment.daily_c:g} C daily"
        print(f"wrote {args.output}: {plant.name}, {sim.y.shape[0]} samples x {len(sim.channels)} channels "
              f"at {sim.rate_hz:g} Hz, {args.excitation}, {fault_text}", file=sys.stderr)
    return 0
