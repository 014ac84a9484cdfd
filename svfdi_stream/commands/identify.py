"""``svfdi identify``: modes of a recording by ERA (NExT correlations for ambient data).

Reads one topic of a recording, runs :func:`svfdi_stream.models.era.identify` on its samples and prints the
natural frequencies (Hz), damping ratios with their statistical uncertainty and the modal quality
indicators (MPC, EMAC = the input- and output-side modal amplitude coherences together, MAC). With
``--json``: ``{"recording", "topic", "samples", "modes": [{"frequency_hz", "damping_ratio", "shape",
"mac", ...}], ...}`` sorted by frequency (the fields of :meth:`~svfdi_stream.models.era.ModalResult.to_json`).

When the stream has gaps, the longest gap-free stretch is identified (correlations and impulse responses
need evenly spaced samples) and the output says so.
"""

from __future__ import annotations

import argparse
import json
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="REC.mcap")
    parser.add_argument("--topic", metavar="T", help="input topic (found automatically when only one fits)")
    parser.add_argument("--order", type=int, metavar="N",
                        help="ERA model order (twice the number of modes); default chosen from the data")
    parser.add_argument("--json", action="store_true", help="print the modes as one JSON object")
    from svfdi_stream.commands.replay import add_max_gap_argument

    add_max_gap_argument(parser, "4 sample periods")


def _longest_stretch(recording: Any) -> tuple[Any, Any, int, int]:
    """(t_ns, y) of the longest gap-free stretch, the total sample count and the number of gaps."""
    import numpy as np

    from svfdi_stream.io.source import SampleBlock

    stretches: list[list[SampleBlock]] = [[]]
    gaps = 0
    for item in recording.blocks():
        if isinstance(item, SampleBlock):
            stretches[-1].append(item)
        elif item.kind == "gap":
            gaps += 1
            stretches.append([])
    total = sum(len(b) for s in stretches for b in s)
    best = max(stretches, key=lambda s: sum(len(b) for b in s))
    p = len(recording.channels)
    if not best:
        return np.empty(0, np.int64), np.empty((0, p)), total, gaps
    return (np.concatenate([b.t_ns for b in best]), np.concatenate([b.y for b in best]), total, gaps)


def format_modes(doc: dict[str, Any]) -> str:
    """A small table: frequency, damping ± std, MPC, EMAC, MAC per mode."""
    lines = [f"{doc['recording']}: {doc['samples']} samples of {', '.join(doc['channels'])} at "
             f"{1.0 / doc['sample_period_s']:g} Hz, {doc['kind']} data, ERA order {doc['order']} "
             f"(L={doc['rows']}, K={doc['cols']}, lag stride {doc['decimation']})"]
    if doc.get("note"):
        lines.append(f"  note: {doc['note']}")
    lines.append(f"  {'mode':>4s}  {'f [Hz]':>10s}  {'± std':>9s}  {'zeta [%]':>9s}  {'± std':>8s}  "
                 f"{'MPC':>6s}  {'EMAC':>6s}  {'MAC':>6s}")

    def pm(v: float | None, scale: float, fmt: str) -> str:
        return "n/a" if v is None else format(v * scale, fmt)

    for i, m in enumerate(doc["modes"], start=1):
        lines.append(f"  {i:4d}  {m['frequency_hz']:10.5f}  {pm(m['std_frequency_hz'], 1, '9.2e'):>9s}  "
                     f"{100 * m['damping_ratio']:9.4f}  {pm(m['std_damping_ratio'], 100, '8.4f'):>8s}  "
                     f"{m['mpc']:6.3f}  {m['emac']:6.3f}  {m['mac']:6.3f}")
    if not doc["modes"]:
        lines.append("  no physical modes found")
    lines.append(f"  uncertainty: {doc['uncertainty']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.models import era
    from svfdi_stream.errors import ConfigError, DataError
    from svfdi_stream.io.source import Recording

    if args.order is not None and args.order < 1:
        raise ConfigError(f"--order must be a positive integer, got {args.order}", field="--order")
    recording = Recording(args.recording, topic=args.topic, max_gap_s=args.max_gap)
    t_ns, y, total, gaps = _longest_stretch(recording)
    if recording.period_ns <= 0:
        raise DataError(f"too little data: {total} sample(s), no sample period", file=args.recording,
                        topic=recording.topic)
    dt = recording.period_ns * 1e-9
    try:
        result = era.identify(y, dt, args.order, channels=recording.channels)
    except (DataError, ConfigError) as err:
        field = {"order": "--order"}.get(err.field or "", None if err.field in (None, "y", "markov") else err.field)
        raise type(err)(err.message, file=args.recording, topic=recording.topic, field=field) from None
    doc: dict[str, Any] = {"recording": args.recording, "topic": recording.topic, "samples": int(y.shape[0]),
                           **result.to_json()}
    for m in doc["modes"]:  # EMAC: both sides of the modal amplitude coherence at once
        m["emac"] = m["mac"] * m["mac_out"]
    if gaps:
        doc["note"] = (f"{gaps} gap(s) in the stream: identified the longest gap-free stretch, "
                       f"{y.shape[0]} of {total} samples")
    if recording.bridged_samples:
        doc["bridged_samples"] = recording.bridged_samples
        doc["note"] = ((doc.get("note", "") + "; ") if gaps else "") + (
            f"{recording.bridged_samples} dropped samples bridged by interpolation")
    if args.json:
        print(json.dumps(doc))
    else:
        print(format_modes(doc))
    return 0
