"""``svfdi simulate``: a plant's outputs (optionally with a fault) into an MCAP recording."""

from __future__ import annotations

import argparse
import json
import sys

ENCODINGS = ("batch", "ros2-jointstate", "ros2-array", "json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", required=True, metavar="NAME|FILE",
                        help="preset (paper-uncoupled, paper-coupled, chain4) or a plant TOML file")
    parser.add_argument("--fault", metavar="PARAM:+5%@120s[:ramp=30s]",
                        help="a parameter drift: relative size, onset time, optional ramp duration")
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
    parser.add_argument("-o", "--output", required=True, metavar="OUT.mcap")
    parser.add_argument("--json", action="store_true", help="print what was written as JSON")


def run(args: argparse.Namespace) -> int:
    from svfdi_stream import __version__
    from svfdi_stream.plants import get_plant
    from svfdi_stream.simulate import parse_fault, simulate

    plant = get_plant(args.plant)
    fault = parse_fault(args.fault) if args.fault else None
    sim = simulate(plant, duration_s=args.duration, rate_hz=args.rate, excitation=args.excitation,
                   snr_db=args.snr_db, fault=fault, seed=args.seed, impulse_period_s=args.impulse_period)
    from svfdi_stream.io.writer import write_recording

    truth = sim.truth()
    truth["command"] = "svfdi " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["simulate"] else ""
    metadata = {"truth": json.dumps(truth), "generator": f"svfdi-stream {__version__}"}
    write_recording(args.output, sim.t_ns, sim.y, sim.channels, encoding=args.encoding, topic=args.topic,
                    metadata=metadata)
    summary = {"output": args.output, **truth}
    if args.json:
        print(json.dumps(summary))
    else:
        fault_text = "no fault" if fault is None else (
            f"{fault.parameter} {fault.drift:+.1%} at {fault.onset_s:g} s"
            + (f" over {fault.ramp_s:g} s" if fault.ramp_s else ""))
        print(f"wrote {args.output}: {plant.name}, {sim.y.shape[0]} samples x {len(sim.channels)} channels "
              f"at {sim.rate_hz:g} Hz, {args.excitation}, {fault_text}", file=sys.stderr)
    return 0
