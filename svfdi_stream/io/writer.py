"""Writing MCAP: plant-output recordings (``svfdi simulate``) in every input encoding.

:func:`write_recording` writes samples ``y`` (n, p) at times ``t_ns`` (n,) int64 to one topic:

- ``batch``: one ``svfdi.SampleBatch`` per ``batch_size`` samples (explicit ``t_ns`` only when the
  batch is not evenly spaced), log time = the batch's first sample;
- ``ros2-jointstate``: one ``sensor_msgs/msg/JointState`` per sample as a robot publishes it (names,
  positions, ``header.stamp`` = sample time, empty velocity/effort), profile ``ros2``;
- ``ros2-array``: one ``std_msgs/msg/Float64MultiArray`` per sample, channel names in the channel
  metadata ``channels`` and in ``layout.dim[0].label``;
- ``json``: batches ``{"t0_ns", "period_ns", "channels", "values"}`` with a jsonschema.

Chunks are zstd-compressed with CRCs (chunk and data section); ``publish_time`` equals ``log_time``.
:func:`mcap_writer` is the writer wrapper that finishes the file on every exit path. The monitor's output
recording (:class:`~.output.OutputRecording`, :func:`~.output.read_output`) is re-exported here.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import IO

import numpy as np
from mcap.writer import CompressionType, Writer

from svfdi_stream import __version__
from svfdi_stream.errors import ConfigError
from svfdi_stream.io import cdr
from svfdi_stream.io.decode import ENCODINGS, FLOAT64_MULTI_ARRAY, JOINT_STATE, JSON_SCHEMA

# The monitor's output sink lives in .output; re-exported so every writer is importable from here.
from svfdi_stream.io.output import OutputRecording, read_output, signals_to_interrupt  # noqa: E402, F401
from svfdi_stream.io.schema import SAMPLE_BATCH, encode_sample_batch, schema_data

LIBRARY = f"svfdi-stream/{__version__}"
CHUNK_SIZE = 1 << 20


class _CountingStream:
    """A write-only stream (a pipe) that knows its position: mcap's Writer asks ``tell()``."""

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw
        self._pos = 0

    def write(self, data: bytes) -> int:
        self._raw.write(data)
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        self._raw.flush()


@contextmanager
def mcap_writer(path: str | os.PathLike | IO[bytes], *, profile: str = "", chunk_size: int = CHUNK_SIZE
                ) -> Iterator[Writer]:
    """An started ``mcap.writer.Writer`` on ``path`` that is finished and closed however the block exits.

    ``path`` may also be an open binary stream (e.g. ``sys.stdout.buffer``): written and flushed, not closed.
    """
    own = not hasattr(path, "write")
    f = open(path, "wb") if own else _CountingStream(path)  # noqa: SIM115 - closed below
    try:
        w = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start(profile=profile, library=LIBRARY)
        try:
            yield w
        finally:
            w.finish()
    finally:
        if own:
            f.close()
        else:
            f.flush()


def write_recording(
    path: str | os.PathLike,
    t_ns: np.ndarray,
    y: np.ndarray,
    channels: Sequence[str],
    *,
    encoding: str = "batch",
    topic: str = "/plant/outputs",
    metadata: dict[str, str] | None = None,
    batch_size: int = 100,
    wrap_writer: Callable[[Writer], Writer] | None = None,
) -> None:
    """Write plant outputs to an MCAP file in one of the input encodings.

    Parameters
    ----------
    path : path of the new file (overwritten), or an open binary stream (e.g. stdout).
    t_ns : (n,) int, strictly increasing sample times in ns.
    y : (n, p) float, the samples.
    channels : p names.
    encoding : ``"batch"``, ``"ros2-jointstate"``, ``"ros2-array"`` or ``"json"``.
    topic : the topic.
    metadata : written as the MCAP metadata record ``svfdi`` (e.g. plant, fault, command).
    batch_size : samples per message for ``batch`` and ``json``.
    wrap_writer : optional ``f(writer) -> writer`` wrapping the started writer before anything is written
        (``svfdi simulate --realtime`` paces ``add_message`` by the wall clock and flushes chunks with it).

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> from svfdi_stream.io import Recording
    >>> path = os.path.join(tempfile.mkdtemp(), "r.mcap")
    >>> write_recording(path, np.arange(5) * 10_000_000, np.ones((5, 2)), ["a", "b"])
    >>> Recording(path).channels
    ('a', 'b')
    """
    t_ns = np.asarray(t_ns)
    y = np.asarray(y, dtype=np.float64)
    channels = tuple(str(c) for c in channels)
    if encoding not in ENCODINGS:
        raise ConfigError(f"unknown encoding {encoding!r}; choose one of {', '.join(ENCODINGS)}", field="encoding")
    if t_ns.ndim != 1 or t_ns.dtype.kind not in "iu":
        raise ConfigError("t_ns must be a 1-d integer array of nanoseconds", field="t_ns")
    t_ns = t_ns.astype(np.int64)
    if y.ndim != 2 or y.shape[0] != t_ns.shape[0] or y.shape[1] != len(channels):
        raise ConfigError(
            f"y has shape {y.shape}; expected ({t_ns.shape[0]}, {len(channels)}) for the times and channels",
            field="y",
        )
    if len(channels) == 0 or len(set(channels)) != len(channels) or any("," in c or not c for c in channels):
        raise ConfigError("channel names must be non-empty, unique and without commas", field="channels")
    if len(t_ns) > 1 and not (np.diff(t_ns) > 0).all():
        raise ConfigError("t_ns must be strictly increasing", field="t_ns")
    if batch_size < 1:
        raise ConfigError("batch_size must be >= 1", field="batch_size")
    period = int(np.median(np.diff(t_ns))) if len(t_ns) > 1 else 0
    profile = "ros2" if encoding.startswith("ros2") else ""
    with mcap_writer(path, profile=profile) as w:
        if wrap_writer is not None:
            w = wrap_writer(w)
        if metadata:
            w.add_metadata("svfdi", {str(k): str(v) for k, v in metadata.items()})
        if encoding == "batch":
            _write_batches(w, topic, t_ns, y, channels, period, batch_size)
        elif encoding == "json":
            _write_json(w, topic, t_ns, y, channels, period, batch_size)
        elif encoding == "ros2-jointstate":
            sid = w.register_schema(JOINT_STATE, "ros2msg", cdr.JOINT_STATE_DEF.encode())
            cid = w.register_channel(topic, "cdr", sid, {"offered_qos_profiles": cdr.OFFERED_QOS})
            _write_each(w, cid, t_ns, cdr.encode_joint_states(t_ns, y, channels))
        else:
            sid = w.register_schema(FLOAT64_MULTI_ARRAY, "ros2msg", cdr.FLOAT64_MULTI_ARRAY_DEF.encode())
            meta = {"channels": ",".join(channels), "offered_qos_profiles": cdr.OFFERED_QOS}
            cid = w.register_channel(topic, "cdr", sid, meta)
            _write_each(w, cid, t_ns, cdr.encode_multi_arrays(y, ",".join(channels)))


def _write_each(w: Writer, cid: int, t_ns: np.ndarray, payloads: list[bytes]) -> None:
    for k, (t, data) in enumerate(zip(t_ns.tolist(), payloads, strict=True)):
        w.add_message(channel_id=cid, log_time=t, publish_time=t, data=data, sequence=k & 0xFFFFFFFF)


def _batches(t_ns: np.ndarray, batch_size: int, period: int) -> Iterator[tuple[int, int, bool]]:
    """(start, stop, evenly spaced) for each batch."""
    for i in range(0, len(t_ns), batch_size):
        t = t_ns[i : i + batch_size]
        even = len(t) < 2 or bool((np.diff(t) == period).all())
        yield i, i + len(t), even


def _write_batches(w, topic, t_ns, y, channels, period, batch_size) -> None:
    sid = w.register_schema(SAMPLE_BATCH, "protobuf", schema_data(SAMPLE_BATCH))
    cid = w.register_channel(topic, "protobuf", sid)
    for k, (a, b, even) in enumerate(_batches(t_ns, batch_size, period)):
        t0 = int(t_ns[a])
        data = encode_sample_batch(t0, period, channels, y[a:b], None if even else t_ns[a:b])
        w.add_message(channel_id=cid, log_time=t0, publish_time=t0, data=data, sequence=k)


def _write_json(w, topic, t_ns, y, channels, period, batch_size) -> None:
    sid = w.register_schema("svfdi.SampleBatch", "jsonschema", json.dumps(JSON_SCHEMA).encode())
    cid = w.register_channel(topic, "json", sid, {"channels": ",".join(channels)})
    for k, (a, b, even) in enumerate(_batches(t_ns, batch_size, period)):
        t0 = int(t_ns[a])
        block = y[a:b]
        values = block.tolist()
        if not np.isfinite(block).all():
            values = [[None if v != v else v for v in row] for row in values]
        obj: dict = {"t0_ns": t0, "period_ns": period} if even and period > 0 else {"t_ns": t_ns[a:b].tolist()}
        obj["channels"] = list(channels)
        obj["values"] = values
        data = json.dumps(obj, separators=(",", ":")).encode()
        w.add_message(channel_id=cid, log_time=t0, publish_time=t0, data=data, sequence=k)
