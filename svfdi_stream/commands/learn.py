"""``svfdi learn``: a nominal signature from one or more recordings.

Every nominal recording is read on one topic and split at its gaps (and at non-finite samples) into
gap-free segments; windows never span two segments. All recordings must have the same channels, in the
same order, and the same sample rate. Without options the configuration (feature, decimation, block rows,
window, rank, hop) is chosen from the data and printed with the reasons; each option overrides one choice.

Fault directions for isolation come from a model (``--model NAME|FILE``: finite differences on the
simulated plant) or, model-free, from labelled recordings of known drifts
(``--fault-recording k3=-5%:rec.mcap``, repeatable; a parameter may have several).

Nominal variation (temperature, load; see :mod:`svfdi_stream.detect.nuisance`): from nominal recordings that
span the conditions (several files, or one long one), the directions along which the features move slowly
are learned and rejected (``--nominal-variation off`` to keep every direction); ``--condition T[,..]`` names
measured condition channels that are read with the outputs but not monitored: the reference becomes a
smooth function of them.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import sys
from typing import Any

from svfdi_stream.commands.replay import parse_channels

_FAULT_REC = re.compile(r"^(?P<param>[A-Za-z_]\w*)=(?P<drift>[+-]?(?:\d+(?:\.\d*)?|\.\d+))(?P<pct>%?):(?P<path>.+)$")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("nominal", nargs="+", metavar="NOMINAL.mcap", help="nominal recordings")
    parser.add_argument("-o", "--output", required=True, metavar="SIG.json", help="signature file to write")
    parser.add_argument("--force", action="store_true",
                        help="replace SIG.json even if it exists and was not written by svfdi-stream")
    parser.add_argument("--topic", metavar="T", help="input topic (found automatically when only one fits)")
    parser.add_argument("--field", metavar="F", help="which field holds the samples (see svfdi replay)")
    parser.add_argument("--channels", metavar="A,B,...", type=parse_channels, dest="names",
                        help="channel names when the recordings have none (see svfdi replay)")
    parser.add_argument("--feature", choices=("auto", "sv", "subspace", "process"), default="auto",
                        help="sv: the paper's normalised singular values (impulse data); subspace: principal "
                             "angles to the nominal subspace (ambient data); process: level, spread and "
                             "coupling of the standardised channels (process plants); auto: chosen from the data")
    parser.add_argument("--normalise", choices=("energy", "sigma1", "raw"), default="energy",
                        help="singular-value normalisation of the sv feature (raw: none)")
    parser.add_argument("--decimate", type=int, metavar="Q", help="decimation factor (anti-alias filtered)")
    parser.add_argument("--rows", type=int, metavar="L", help="block rows")
    parser.add_argument("--cols", type=int, metavar="K", help="Hankel columns")
    parser.add_argument("--rank", type=int, metavar="R", help="rank (singular values / subspace dimension)")
    parser.add_argument("--hop", type=int, metavar="H", help="decimated samples between windows")
    parser.add_argument("--false-alarms-per-hour", type=float, metavar="F", default=None,
                        help="target false-alarm rate of the calibrated thresholds (default 1 per 24 h)")
    parser.add_argument("--model", metavar="NAME|FILE", help="plant model for fault directions (finite differences)")
    parser.add_argument("--parameters", metavar="P1,P2,...",
                        help="with --model: the parameters to learn directions for (default: all)")
    parser.add_argument("--model-duration", type=float, metavar="S", default=1800.0,
                        help="with --model: seconds simulated per finite-difference run (default 1800)")
    parser.add_argument("--model-snr-db", type=float, metavar="DB", default=40.0,
                        help="with --model: measurement SNR of the model runs (default 40)")
    parser.add_argument("--condition", metavar="CH[,CH]", type=parse_channels, default=(),
                        help="measured condition channels (e.g. T): not monitored, the nominal reference becomes a "
                             "smooth function of them")
    parser.add_argument("--nominal-variation", choices=("auto", "off"), default="auto",
                        help="auto (default): learn the directions of slow nominal variation (what changing "
                             "conditions move) and test only what they cannot explain; off: test every direction")
    parser.add_argument("--fault-recording", action="append", default=[], metavar="PARAM=DRIFT:REC.mcap",
                        help="labelled recording of a known drift (e.g. k3=-5%%:rec.mcap), repeatable")
    from svfdi_stream.commands.replay import add_max_gap_argument

    add_max_gap_argument(parser, "4 sample periods, at most an eighth of the chosen window")


def parse_fault_recording(text: str) -> tuple[str, float, str]:
    """``k3=-5%:rec.mcap`` → ("k3", -0.05, "rec.mcap"); a drift without % is a fraction."""
    from svfdi_stream.errors import ConfigError

    m = _FAULT_REC.match(text.strip())
    if not m:
        raise ConfigError(f"cannot read {text!r}: expected PARAM=DRIFT:REC.mcap, e.g. k3=-5%:rec.mcap",
                          field="--fault-recording")
    drift = float(m["drift"]) / (100.0 if m["pct"] else 1.0)
    if drift == 0 or drift <= -1.0:
        raise ConfigError(f"drift {drift:+.0%} of {m['param']} cannot be learned from", field="--fault-recording")
    return m["param"], drift, m["path"]


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_segments(path: str, *, topic: str | None, field: str | None,
                  channels: tuple[str, ...] | None, names: tuple[str, ...] | None = None,
                  max_gap_s: float | None = None) -> tuple[Any, list, dict[str, Any]]:
    """The recording, its gap-free finite segments (dropped samples up to ``max_gap_s`` bridged) and a
    provenance entry."""
    import numpy as np

    from svfdi_stream.errors import SignatureError
    from svfdi_stream.io.source import Recording, SampleBlock

    rec = Recording(path, topic=topic, field=field, channels=names, max_gap_s=max_gap_s)
    if channels is not None and tuple(rec.channels) != channels:
        raise SignatureError(f"channels {', '.join(rec.channels)} differ from the first recording's "
                             f"{', '.join(channels)}", file=path, field="channels")
    segments: list[list[np.ndarray]] = [[]]
    for item in rec.blocks():
        if isinstance(item, SampleBlock):
            y = item.y
            bad = ~np.all(np.isfinite(y), axis=1)
            if bad.any():  # non-finite samples split the segment
                edges = np.flatnonzero(np.diff(np.concatenate([[True], bad, [True]]).astype(int)))
                runs = list(zip(edges[::2], edges[1::2], strict=True))
                for j, (a, b) in enumerate(runs):
                    if j > 0 or bad[0]:
                        segments.append([])
                    segments[-1].append(y[a:b])
                if bad[-1]:
                    segments.append([])
            else:
                segments[-1].append(y)
        elif item.kind == "gap":
            segments.append([])
    segs = [np.concatenate(s) for s in segments if s and sum(len(b) for b in s) > 0]
    entry = {"file": path, "sha256": _sha256(path), "topic": rec.topic, "channels": list(rec.channels),
             "samples": int(sum(len(s) for s in segs)), "segments": len(segs), **rec.timing()}
    return rec, segs, entry


def _read_all(args: argparse.Namespace, max_gap_s: float | None) -> tuple:
    """Every nominal recording: channels, period, segments and provenance entries."""
    from svfdi_stream.errors import DataError, SignatureError

    channels: tuple[str, ...] | None = None
    period_ns = None
    nominal, sources = [], []
    for path in args.nominal:
        rec, segs, entry = read_segments(path, topic=args.topic, field=args.field, channels=channels,
                                         names=args.names, max_gap_s=max_gap_s)
        if channels is None:
            channels, period_ns = tuple(rec.channels), rec.period_ns
        elif rec.period_ns and period_ns and abs(rec.period_ns - period_ns) > 1e-3 * period_ns:
            raise SignatureError(f"sample period {rec.period_ns} ns differs from the first recording's "
                                 f"{period_ns} ns", file=path, field="period")
        if not segs:
            raise DataError("no samples on the topic", file=path, topic=rec.topic)
        nominal += segs
        sources.append(entry)
    if not period_ns:
        raise DataError("cannot tell the sample rate (a single sample?)", file=args.nominal[0])
    return channels, period_ns, nominal, sources


def timing_text(sources: list[dict[str, Any]], nominal: list) -> str:
    """What the nominal recordings hold, for an error saying their timing cannot support a window."""
    longest = max((len(s) for s in nominal), default=0)
    period = sources[0]["period_s"] if sources else 0.0
    gaps = sum(e.get("gaps", 0) for e in sources)
    bridged = sum(e.get("bridged_samples", 0) for e in sources)
    return (f"the recordings hold at most {longest} samples ({longest * period:g} s) without a gap over the "
            f"--max-gap of {sources[0]['max_gap_s']:g} s ({gaps} such gaps; {bridged} dropped samples bridged)")


#: A model mode further than this (relative) from every mode ERA finds in the nominal data: the model does
#: not fit (chain4's four modes come out within 0.4 % from 30 min of its data; paper-coupled's against
#: paper-uncoupled data are 17-28 % off).
MODE_TOLERANCE = 0.03
#: ERA runs on at most this much of the longest nominal segment (30 min of chain4: about 3 s).
MODE_CHECK_S = 1800.0


def model_mode_check(model: Any, nominal: list, rate_hz: float, columns: list[int]) -> tuple[str, str | None]:
    """The model's modes against the modes ERA identifies in the nominal data: (a line, a warning or None)."""
    import numpy as np

    from svfdi_stream.errors import SvfdiError
    from svfdi_stream.models import era

    longest = max(nominal, key=len)[: int(MODE_CHECK_S * rate_hz), columns]
    model_f = model.modes().frequency_hz
    try:
        data_f = era.identify(longest, 1.0 / rate_hz).frequency_hz
    except SvfdiError as err:
        return f"model {model.name}: its modes could not be checked against the data ({err})", None
    if data_f.size == 0:
        return f"model {model.name}: ERA finds no mode in the nominal data to check its modes against", None
    nearest = data_f[np.argmin(np.abs(data_f[None, :] - model_f[:, None]), axis=1)]
    off = nearest / model_f - 1.0
    pairs = ", ".join(f"{m:.4g} Hz ({d:.4g}, {o:+.1%})" for m, d, o in zip(model_f, nearest, off, strict=True))
    line = f"model {model.name}: its modes against the nearest ERA modes of the nominal data: {pairs}"
    worst = float(np.max(np.abs(off)))
    if worst <= MODE_TOLERANCE:
        return line, None
    return line, (f"the model {model.name} does not fit the data: its modes are up to {worst:.0%} off the modes "
                  f"ERA finds in the nominal recordings (more than {MODE_TOLERANCE:.0%}); its fault directions "
                  "will rank the wrong parameters: give --model the plant the data come from")


def run(args: argparse.Namespace) -> int:
    from svfdi_stream.detect.signature import DEFAULT_FALSE_ALARMS_PER_HOUR, Signature
    from svfdi_stream.errors import ConfigError, DataError

    for name in ("decimate", "rows", "cols", "rank", "hop"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ConfigError(f"--{name} must be a positive integer, got {v}", field=f"--{name}")
    far = DEFAULT_FALSE_ALARMS_PER_HOUR if args.false_alarms_per_hour is None else args.false_alarms_per_hour
    if not far > 0:
        raise ConfigError(f"--false-alarms-per-hour must be positive, got {far}", field="--false-alarms-per-hour")
    if args.model and args.fault_recording:
        raise ConfigError("give fault directions from --model or from --fault-recording, not both", field="--model")
    labelled = [parse_fault_recording(t) for t in args.fault_recording]
    from svfdi_stream.io import safe_output

    inputs = {"NOMINAL.mcap": args.nominal, "--fault-recording": [p for _, _, p in labelled],
              "--model": args.model if args.model and os.path.isfile(args.model) else None}
    safe_output.claim({"-o": args.output}, inputs, force=args.force)

    channels, period_ns, nominal, sources = _read_all(args, args.max_gap)
    rate_hz = 1e9 / period_ns

    fault_recordings = []
    for param, drift, path in labelled:
        rec, segs, entry = read_segments(path, topic=args.topic, field=args.field, channels=channels,
                                         names=args.names, max_gap_s=args.max_gap)
        if not segs:
            raise DataError("no samples on the topic", file=path, topic=rec.topic)
        longest = max(segs, key=len)
        fault_recordings.append((param, drift, longest, path))
        sources.append({**entry, "role": f"labelled {param} {drift:+.1%}"})

    model, model_options = None, {}
    if args.model:
        from svfdi_stream.models.plants import get_plant

        model = get_plant(args.model)
        monitored = tuple(c for c in channels if c not in args.condition)
        if tuple(model.channels) != monitored:
            raise ConfigError(f"the model's outputs {', '.join(model.channels)} differ from the recordings' "
                              f"monitored channels {', '.join(monitored)}", field="--model")
        params = model.parameters if not args.parameters else tuple(p.strip() for p in args.parameters.split(",")
                                                                     if p.strip())
        model_options = {"parameters": list(params), "duration_s": float(args.model_duration),
                         "snr_db": float(args.model_snr_db)}
    elif args.parameters:
        raise ConfigError("--parameters needs --model", field="--parameters")

    command = "svfdi learn " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["learn"] else ""
    import numpy as np

    def learn(nominal: list, sources: list) -> Any:
        try:
            return Signature.learn(nominal, rate_hz=rate_hz, channels=channels, feature=args.feature,
                                   decimate=args.decimate, rows=args.rows, cols=args.cols, rank=args.rank,
                                   hop=args.hop, normalise=args.normalise, false_alarms_per_hour=far, model=model,
                                   model_options=model_options, fault_recordings=fault_recordings,
                                   sources=sources, command=command, conditions=args.condition,
                                   nominal_variation=args.nominal_variation == "auto")
        except DataError as err:  # the data as a whole: say what the recordings hold
            raise DataError(f"{err.message}; {timing_text(sources, nominal)}", file=", ".join(args.nominal),
                            field=err.field) from None
        except np.linalg.LinAlgError as err:  # degenerate data the checks above did not foresee
            raise DataError(f"the nominal data are degenerate for this configuration ({err})",
                            file=", ".join(args.nominal)) from None

    sig = learn(nominal, sources)
    from svfdi_stream.io.source import max_gap_limit

    limit = max_gap_limit(period_ns, sig.config.window_s, args.max_gap)
    if max(e["longest_bridged_s"] for e in sources) > limit + 1e-9:
        # the default bridged more than an eighth of the chosen window: read again with that limit
        channels, period_ns, nominal, sources = _read_all(args, limit)
        sig = learn(nominal, sources)
    with safe_output.outputs({"-o": args.output}, inputs, force=args.force) as tmp:
        sig.save(tmp["-o"])
    print(f"signature {args.output}: {len(nominal)} nominal segments, {sig.stats['windows']} windows "
          f"({sig.stats['effective_windows']:.0f} effective), channels {', '.join(channels)} at {rate_hz:g} Hz")
    print(sig.describe())
    if model is not None:
        line, warning = model_mode_check(model, nominal, rate_hz,
                                         [i for i, c in enumerate(channels) if c not in args.condition])
        print(line)
        if warning:
            print(f"svfdi learn: warning: {warning}", file=sys.stderr)
    return 0
