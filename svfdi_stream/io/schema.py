"""Protobuf schemas of the project: the input batch ``svfdi.SampleBatch`` and the output messages.

protoc is not needed: the descriptors are built here in code (``FileDescriptorProto``), mirroring the
shipped ``sample_batch.proto`` and ``outputs.proto`` (a test compares them field by field), and the
message classes come from a private descriptor pool so they never clash with other users of the default
pool.

``SampleBatch`` holds n samples of p channels: ``values`` is the row-major n × p array, ``t_ns`` the
optional explicit sample times, otherwise ``t0_ns + k * period_ns``. :func:`decode_sample_batch` reads the
wire format directly, taking the packed doubles with ``numpy.frombuffer`` (no per-value Python objects).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

SAMPLE_BATCH = "svfdi.SampleBatch"
WINDOW = "svfdi.Window"
ALARM = "svfdi.Alarm"
STREAM_EVENT = "svfdi.StreamEvent"

_F = descriptor_pb2.FieldDescriptorProto
_TIMESTAMP_FILE = "google/protobuf/timestamp.proto"


def _message(fdp: descriptor_pb2.FileDescriptorProto, name: str, fields: list[tuple]) -> None:
    """Add message ``name`` with ``fields`` = [(name, number, type, repeated, type_name?)]."""
    msg = fdp.message_type.add(name=name)
    for spec in fields:
        fname, number, ftype, repeated = spec[:4]
        f = msg.field.add(name=fname, number=number, type=ftype)
        f.label = _F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL
        f.json_name = _json_name(fname)
        if len(spec) > 4:
            f.type_name = spec[4]


def _json_name(name: str) -> str:
    head, *rest = name.split("_")
    return head + "".join(w[:1].upper() + w[1:] for w in rest)


def sample_batch_file() -> descriptor_pb2.FileDescriptorProto:
    """The ``FileDescriptorProto`` of ``sample_batch.proto``."""
    fdp = descriptor_pb2.FileDescriptorProto(name="svfdi/sample_batch.proto", package="svfdi", syntax="proto3")
    _message(
        fdp,
        "SampleBatch",
        [
            ("t0_ns", 1, _F.TYPE_INT64, False),
            ("period_ns", 2, _F.TYPE_INT64, False),
            ("channels", 3, _F.TYPE_STRING, True),
            ("values", 4, _F.TYPE_DOUBLE, True),
            ("t_ns", 5, _F.TYPE_SFIXED64, True),
        ],
    )
    for f in fdp.message_type[0].field:
        if f.type in (_F.TYPE_DOUBLE, _F.TYPE_SFIXED64):
            f.options.packed = True
    return fdp


def outputs_file() -> descriptor_pb2.FileDescriptorProto:
    """The ``FileDescriptorProto`` of ``outputs.proto`` (window, alarm and stream-event messages)."""
    fdp = descriptor_pb2.FileDescriptorProto(name="svfdi/outputs.proto", package="svfdi", syntax="proto3")
    fdp.dependency.append(_TIMESTAMP_FILE)
    ts = (_F.TYPE_MESSAGE, ".google.protobuf.Timestamp")
    _message(
        fdp,
        "Window",
        [
            ("timestamp", 1, ts[0], False, ts[1]),
            ("t_ns", 2, _F.TYPE_INT64, False),
            ("index", 3, _F.TYPE_INT64, False),
            ("sigma", 4, _F.TYPE_DOUBLE, True),
            ("statistic", 5, _F.TYPE_DOUBLE, False),
            ("threshold", 6, _F.TYPE_DOUBLE, False),
            ("alarm", 7, _F.TYPE_BOOL, False),
            ("scores", 8, _F.TYPE_DOUBLE, True),
            ("hankel_sigma", 9, _F.TYPE_DOUBLE, True),
        ],
    )
    _message(
        fdp,
        "Hypothesis",
        [
            ("parameter", 1, _F.TYPE_STRING, False),
            ("score", 2, _F.TYPE_DOUBLE, False),
            ("drift", 3, _F.TYPE_DOUBLE, False),
        ],
    )
    _message(
        fdp,
        "Alarm",
        [
            ("timestamp", 1, ts[0], False, ts[1]),
            ("kind", 2, _F.TYPE_STRING, False),
            ("t_ns", 3, _F.TYPE_INT64, False),
            ("window", 4, _F.TYPE_INT64, False),
            ("statistic", 5, _F.TYPE_DOUBLE, False),
            ("threshold", 6, _F.TYPE_DOUBLE, False),
            ("onset_ns", 7, _F.TYPE_INT64, False),
            ("has_onset", 8, _F.TYPE_BOOL, False),
            ("isolation", 9, _F.TYPE_MESSAGE, True, ".svfdi.Hypothesis"),
        ],
    )
    _message(
        fdp,
        "StreamEvent",
        [
            ("timestamp", 1, ts[0], False, ts[1]),
            ("kind", 2, _F.TYPE_STRING, False),
            ("t_ns", 3, _F.TYPE_INT64, False),
            ("message", 4, _F.TYPE_STRING, False),
        ],
    )
    return fdp


def _timestamp_file() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(fdp)
    return fdp


@cache
def _pool() -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(_timestamp_file())
    pool.Add(sample_batch_file())
    pool.Add(outputs_file())
    return pool


def message_class(full_name: str) -> type[Any]:
    """The generated protobuf class of ``full_name`` (e.g. ``"svfdi.SampleBatch"``)."""
    return message_factory.GetMessageClass(_pool().FindMessageTypeByName(full_name))


@cache
def schema_data(full_name: str) -> bytes:
    """The MCAP schema data for ``full_name``: a serialized ``FileDescriptorSet`` with its dependencies."""
    files = {SAMPLE_BATCH: [sample_batch_file()]}.get(full_name, [_timestamp_file(), outputs_file()])
    return descriptor_pb2.FileDescriptorSet(file=files).SerializeToString()


def timestamp(t_ns: int) -> tuple[int, int]:
    """(seconds, nanos) of a ``google.protobuf.Timestamp`` for integer nanoseconds (floor division)."""
    s, n = divmod(int(t_ns), 1_000_000_000)
    return s, n


# --------------------------------------------------------------------------------------------------
# SampleBatch wire format, read and written directly.


class WireError(ValueError):
    """The bytes are not a well-formed ``SampleBatch``; the message says which field."""


def _varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= len(buf):
            raise WireError("varint runs past the end of the message")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise WireError("varint longer than 10 bytes")


def _signed(v: int) -> int:
    return v - (1 << 64) if v >= 1 << 63 else v


def decode_sample_batch(buf: bytes) -> tuple[int, int, list[str], np.ndarray, np.ndarray | None]:
    """Decode one serialized ``SampleBatch`` without building protobuf objects.

    Returns
    -------
    t0_ns, period_ns : int
    channels : list of str
    values : (m,) float64, flat row-major (m = n·p); a read-only view on ``buf`` where possible
    t_ns : (n,) int64 or None when the message has no explicit times

    Raises
    ------
    WireError
        On malformed bytes (the caller adds file and topic).
    """
    t0 = period = 0
    channels: list[str] = []
    values: list[np.ndarray] = []
    times: list[np.ndarray] = []
    pos = 0
    end = len(buf)
    while pos < end:
        key, pos = _varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            v, pos = _varint(buf, pos)
            if number == 1:
                t0 = _signed(v)
            elif number == 2:
                period = _signed(v)
        elif wire == 2:
            n, pos = _varint(buf, pos)
            stop = pos + n
            if stop > end:
                raise WireError(f"field {number} runs past the end of the message")
            if number == 4:
                if n % 8:
                    raise WireError("packed values length is not a multiple of 8")
                values.append(np.frombuffer(buf, "<f8", n // 8, pos))
            elif number == 5:
                if n % 8:
                    raise WireError("packed t_ns length is not a multiple of 8")
                times.append(np.frombuffer(buf, "<i8", n // 8, pos))
            elif number == 3:
                try:
                    channels.append(bytes(buf[pos:stop]).decode())
                except UnicodeDecodeError as exc:
                    raise WireError("channel name is not UTF-8") from exc
            pos = stop
        elif wire == 1:  # a non-packed double or sfixed64
            if pos + 8 > end:
                raise WireError(f"field {number} runs past the end of the message")
            if number == 4:
                values.append(np.frombuffer(buf, "<f8", 1, pos))
            elif number == 5:
                times.append(np.frombuffer(buf, "<i8", 1, pos))
            pos += 8
        elif wire == 5:
            pos += 4
        else:
            raise WireError(f"unsupported wire type {wire} for field {number}")
        if pos > end:
            raise WireError(f"field {number} runs past the end of the message")
    vals = values[0] if len(values) == 1 else np.concatenate(values) if values else np.empty(0)
    t = None
    if times:
        t = times[0] if len(times) == 1 else np.concatenate(times)
    return t0, period, channels, vals.astype(np.float64, copy=False), t


def _key(number: int, wire: int) -> bytes:
    return _encode_varint((number << 3) | wire)


def _encode_varint(v: int) -> bytes:
    v &= (1 << 64) - 1
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def encode_sample_batch(
    t0_ns: int, period_ns: int, channels: list[str] | tuple[str, ...], values: np.ndarray,
    t_ns: np.ndarray | None = None,
) -> bytes:
    """Serialize one ``SampleBatch`` (the same bytes protobuf itself writes; tested against it)."""
    parts = []
    if t0_ns:
        parts += [_key(1, 0), _encode_varint(int(t0_ns))]
    if period_ns:
        parts += [_key(2, 0), _encode_varint(int(period_ns))]
    for name in channels:
        raw = name.encode()
        parts += [_key(3, 2), _encode_varint(len(raw)), raw]
    data = np.ascontiguousarray(values, dtype="<f8").tobytes()
    if data:
        parts += [_key(4, 2), _encode_varint(len(data)), data]
    if t_ns is not None and len(t_ns):
        raw = np.ascontiguousarray(t_ns, dtype="<i8").tobytes()
        parts += [_key(5, 2), _encode_varint(len(raw)), raw]
    return b"".join(parts)

