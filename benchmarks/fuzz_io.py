"""Longer fuzz run of the MCAP sources over truncations and byte flips (the test suite runs 30 of each).

For recordings in every input encoding, compressed and not, it damages a copy (cut at a random offset,
or flip 1-4 random bits) and checks the contract of :class:`svfdi_stream.io.Recording`:

- the only exception ever raised is ``RecordingError`` (one line, naming the file);
- a read that ends without error gives exactly the original samples;
- otherwise what was yielded is original samples in order, including every sample of every chunk that
  ends before the first damaged byte.

Usage: ``python benchmarks/fuzz_io.py [--cases N] [--seed S]``; prints a summary, exits 1 on a violation.
"""

from __future__ import annotations

import argparse
import struct
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np
import zstandard
from mcap.writer import CompressionType, Writer

from svfdi_stream.errors import RecordingError
from svfdi_stream.io import cdr
from svfdi_stream.io.mcapfile import OP_CHUNK, _chunk_header, _Registry, split_chunk
from svfdi_stream.io.source import Recording, SampleBlock
from svfdi_stream.io.writer import write_recording

NAMES = ("a", "b", "c")


def make_recordings(d: Path) -> list[tuple[Path, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(0)
    n = 3000
    t = 10**9 + 10**6 * np.arange(n, dtype=np.int64)
    y = rng.standard_normal((n, 3))
    out = []
    for enc in ("batch", "ros2-jointstate", "ros2-array", "json"):
        p = d / f"{enc}.mcap"
        write_recording(p, t, y, NAMES, encoding=enc, batch_size=20)
        out.append((p, t, y))
    for compression in (CompressionType.NONE, CompressionType.ZSTD):
        p = d / f"js-{compression.name}.mcap"
        with open(p, "wb") as f:
            w = Writer(f, chunk_size=12_000, compression=compression, enable_data_crcs=True)
            w.start("ros2", "fuzz")
            sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg", cdr.JOINT_STATE_DEF.encode())
            cid = w.register_channel("/js", "cdr", sid)
            for ti, data in zip(t.tolist(), cdr.encode_joint_states(t, y, NAMES), strict=True):
                w.add_message(cid, log_time=ti, publish_time=ti, data=data)
            w.finish()
        out.append((p, t, y))
    return out


def chunk_ends(raw: bytes, t: np.ndarray, path: Path) -> list[tuple[int, int]]:
    """(end offset, samples up to and including this chunk) per chunk of an intact file."""
    rec = Recording(path)
    dec = rec._new_decoder()
    out, total, pos = [], 0, 8
    while pos + 9 <= len(raw):
        op, ln = struct.unpack_from("<BQ", raw, pos)
        if op == OP_CHUNK:
            body = raw[pos + 9 : pos + 9 + ln]
            _, usize, _, comp, o = _chunk_header(body)
            data = bytes(body[o:]) if comp == "" else zstandard.ZstdDecompressor().decompress(
                body[o:], max_output_size=usize)
            _, msgs, _ = split_chunk(data, _Registry())
            for m in msgs.values():
                if m.channel_id in rec._ids:
                    total += len(dec.decode(m)[0])
            out.append((pos + 9 + ln, total))
        if op == 0x0F:
            break
        pos += 9 + ln
    return out


def check(path: Path, damaged: bytes, offset: int, t, y, ends) -> tuple[str | None, str]:
    """(violation or None, outcome: "clean", "partial" or "refused")."""
    problem, outcome = _check(path, damaged, offset, t, y, ends)
    return problem, outcome


def _check(path: Path, damaged: bytes, offset: int, t, y, ends) -> tuple[str | None, str]:
    bad = path.with_name("damaged.mcap")
    bad.write_bytes(damaged)
    ts = [np.empty(0, np.int64)]
    ys = [np.empty((0, 3))]
    err = None
    try:
        rec = Recording(bad)
    except RecordingError as exc:
        if "\n" in str(exc) or str(bad) not in str(exc):
            return f"error message not one line naming the file: {exc!r}", "refused"
        need = max([k for e, k in ends if e <= offset], default=0)
        return (f"refused although {need} samples lie before the damage: {exc}" if need else None), "refused"
    except Exception:  # noqa: BLE001 - this is what the fuzzer looks for
        return "unexpected exception:\n" + traceback.format_exc(), "refused"
    try:
        for item in rec.blocks():
            if isinstance(item, SampleBlock):
                ts.append(item.t_ns)
                ys.append(item.y)
    except RecordingError as exc:
        err = exc
        if "\n" in str(exc) or str(bad) not in str(exc):
            return f"error message not one line naming the file: {exc!r}", "partial"
    except Exception:  # noqa: BLE001 - this is what the fuzzer looks for
        return "unexpected exception:\n" + traceback.format_exc(), "partial"
    tt, yy = np.concatenate(ts), np.concatenate(ys)
    need = max([k for e, k in ends if e <= offset], default=0)
    if err is None:
        if not (np.array_equal(tt, t) and np.array_equal(yy, y, equal_nan=True)):
            return f"clean read but {len(tt)} of {len(t)} samples or different values", "clean"
        return None, "clean"
    idx = np.searchsorted(t, tt)
    if len(tt) and not ((idx < len(t)).all() and (t[np.minimum(idx, len(t) - 1)] == tt).all()):
        return "yielded times that are not in the original", "partial"
    if len(tt) and not np.array_equal(yy, y[idx]):
        return "yielded values that differ from the original", "partial"
    if len(tt) < need or not np.array_equal(tt[:need], t[:need]):
        return f"only {len(tt)} samples yielded, {need} lie before the damage at {offset}", "partial"
    return None, "partial"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=2000, help="damaged copies per recording")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    failures = 0
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        for path, t, y in make_recordings(Path(d)):
            raw = path.read_bytes()
            ends = chunk_ends(raw, t, path)
            outcome = {"clean": 0, "partial": 0, "refused": 0}
            for _ in range(args.cases):
                if rng.random() < 0.4:
                    offset = int(rng.integers(0, len(raw)))
                    damaged = raw[:offset]
                else:
                    buf = bytearray(raw)
                    flips = rng.integers(0, len(raw), int(rng.integers(1, 5)))
                    for i in flips:
                        buf[int(i)] ^= 1 << int(rng.integers(0, 8))
                    offset = int(flips.min())
                    damaged = bytes(buf)
                problem, kind = check(path, damaged, offset, t, y, ends)
                outcome[kind] += 1
                if problem:
                    failures += 1
                    print(f"{path.name}: damage at {offset}: {problem}", file=sys.stderr)
            print(f"{path.name}: {args.cases} damaged copies: {outcome['clean']} read cleanly (data intact), "
                  f"{outcome['partial']} read up to the damage then RecordingError, "
                  f"{outcome['refused']} refused with RecordingError")
    print(f"{failures} violations in {time.perf_counter() - t_start:.1f} s")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
