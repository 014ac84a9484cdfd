"""Decoders from one topic's raw messages to samples: ``(t_ns (n,) int64, y (n, P) float64)``.

One decoder per encoding, each working on a whole batch of messages (:class:`~.mcapfile.Messages`) at
once so that per-message Python work stays small:

- ``batch``: the project's ``svfdi.SampleBatch`` (protobuf), decoded from the wire with
  ``numpy.frombuffer`` on the packed doubles;
- ``ros2-jointstate`` / ``ros2-array``: ROS 2 CDR, see :mod:`.cdr`;
- ``json``: see :class:`JsonDecoder` for the accepted message shapes.

A decoder learns the channel names from the first message and refuses later messages whose names or
count differ (``RecordingError`` naming the file, topic and field). Zero-length messages are skipped and
counted in ``notes``; the source turns notes into warning events.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from svfdi_stream.errors import RecordingError
from svfdi_stream.io.mcapfile import ChannelInfo, Messages
from svfdi_stream.io.schema import SAMPLE_BATCH, WireError, decode_sample_batch

ENCODINGS = ("batch", "ros2-jointstate", "ros2-array", "json")
JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"


def encoding_of(ch: ChannelInfo) -> str | None:
    """Which of :data:`ENCODINGS` a channel carries, or None when it is none of ours."""
    if ch.message_encoding == "protobuf" and ch.schema_name == SAMPLE_BATCH:
        return "batch"
    if ch.message_encoding == "cdr" and ch.schema_encoding in ("ros2msg", ""):
        name = ch.schema_name.replace("/msg/", "/")
        if name == "sensor_msgs/JointState":
            return "ros2-jointstate"
        if name == "std_msgs/Float64MultiArray":
            return "ros2-array"
    if ch.message_encoding == "json" and ch.schema_encoding in ("jsonschema", ""):
        return "json"
    return None


def describe(ch: ChannelInfo) -> str:
    schema = ch.schema_name or "no schema"
    return f"{ch.topic} ({ch.message_encoding}, {schema})"


def metadata_channels(ch: ChannelInfo) -> tuple[str, ...] | None:
    raw = ch.metadata.get("channels")
    if raw is None:
        return None
    names = tuple(n.strip() for n in raw.split(","))
    return names if all(names) else None


class Decoder:
    """Shared bookkeeping: file/topic for errors, the channel names, the nominal period if carried."""

    encoding = ""
    default_field = ""

    def __init__(self, file: str, channel: ChannelInfo, field: str | None) -> None:
        self.file = file
        self.topic = channel.topic
        self.field = field or self.default_field
        self.channels: tuple[str, ...] | None = None
        self.period_ns: int | None = None
        self.empty = 0  # zero-length messages skipped so far

    def error(self, message: str, field: str | None = None) -> RecordingError:
        return RecordingError(message, file=self.file, topic=self.topic, field=field)

    def set_channels(self, names: tuple[str, ...], t_ns: int, field: str) -> None:
        if self.channels is None:
            if len(names) == 0:
                raise self.error(f"message at log time {t_ns} ns has no channels", field)
            if len(set(names)) != len(names):
                raise self.error(f"channel names repeat: {', '.join(names)}", field)
            self.channels = names
        elif names != self.channels:
            if len(names) != len(self.channels):
                raise self.error(
                    f"message at log time {t_ns} ns has {len(names)} channels, earlier messages "
                    f"{len(self.channels)} ({', '.join(self.channels)})",
                    field,
                )
            raise self.error(
                f"channel names change at log time {t_ns} ns: {', '.join(names)} instead of "
                f"{', '.join(self.channels)}",
                field,
            )

    def decode(self, msgs: Messages) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _empty(self) -> tuple[np.ndarray, np.ndarray]:
        p = len(self.channels) if self.channels else 0
        return np.empty(0, np.int64), np.empty((0, p))


class BatchDecoder(Decoder):
    """``svfdi.SampleBatch``: times from the message (``t_ns`` or ``t0_ns + k·period_ns``)."""

    encoding = "batch"
    default_field = "values"

    def decode(self, msgs: Messages) -> tuple[np.ndarray, np.ndarray]:
        t0s, periods, counts, vals, explicit = [], [], [], [], []
        buf = memoryview(msgs.buf)
        for i in range(len(msgs)):
            size = int(msgs.size[i])
            if size == 0:
                self.empty += 1
                continue
            o = int(msgs.offset[i])
            lt = int(msgs.log_time[i])
            try:
                t0, period, names, v, t = decode_sample_batch(buf[o : o + size])
            except WireError as exc:
                raise self.error(f"message at log time {lt} ns is not a SampleBatch: {exc}") from None
            self.set_channels(tuple(names), lt, "channels")
            p = len(self.channels)
            if v.size % p:
                raise self.error(
                    f"message at log time {lt} ns has {v.size} values, not a multiple of {p} channels",
                    "values",
                )
            n = v.size // p
            if t is not None and t.size != n:
                raise self.error(f"message at log time {lt} ns has {t.size} times for {n} samples", "t_ns")
            if t is None and n > 1 and period <= 0:
                raise self.error(f"message at log time {lt} ns has period_ns {period}", "period_ns")
            if self.period_ns is None and period > 0:
                self.period_ns = period
            t0s.append(t0)
            periods.append(period)
            counts.append(n)
            vals.append(v)
            explicit.append(t)
        if not vals:
            return self._empty()
        counts_a = np.asarray(counts, np.int64)
        total = int(counts_a.sum())
        y = (vals[0] if len(vals) == 1 else np.concatenate(vals)).reshape(total, len(self.channels))
        if any(t is not None for t in explicit):
            t_ns = np.concatenate(
                [t if t is not None else t0 + per * np.arange(n, dtype=np.int64)
                 for t, t0, per, n in zip(explicit, t0s, periods, counts, strict=True)]
            ).astype(np.int64)
        else:
            starts = np.cumsum(counts_a) - counts_a
            k = np.arange(total, dtype=np.int64) - np.repeat(starts, counts_a)
            t0_rep = np.repeat(np.asarray(t0s, np.int64), counts_a)
            t_ns = t0_rep + np.repeat(np.asarray(periods, np.int64), counts_a) * k
        return t_ns, y


class JsonDecoder(Decoder):
    """JSON plant outputs (message encoding ``json``, schema encoding ``jsonschema`` or none).

    Accepted message objects (``values`` is the default field name; ``field=`` picks another key):

    - a batch: ``{"t0_ns": int, "period_ns": int, "channels": [str], "values": [[float] * p] * n}``,
      or with explicit times ``{"t_ns": [int] * n, "channels": [...], "values": [[...]]}``;
    - one sample: ``{"t_ns": int, "channels": [str], "values": [float] * p}``; without ``t_ns`` the
      message's log time is the sample time.

    ``channels`` may be left out when the channel metadata key ``channels`` names them. ``null`` stands
    for a missing value (NaN); Python's ``NaN``/``Infinity`` tokens are accepted too. The schema is
    checked by hand (no jsonschema dependency): wrong types raise ``RecordingError`` naming the field.
    """

    encoding = "json"
    default_field = "values"

    def __init__(self, file: str, channel: ChannelInfo, field: str | None) -> None:
        super().__init__(file, channel, field)
        self.meta_channels = metadata_channels(channel)

    def decode(self, msgs: Messages) -> tuple[np.ndarray, np.ndarray]:
        times: list[np.ndarray] = []
        rows: list[np.ndarray] = []
        for i in range(len(msgs)):
            raw = msgs.data(i)
            lt = int(msgs.log_time[i])
            if len(raw) == 0:
                self.empty += 1
                continue
            try:
                obj = json.loads(bytes(raw))
            except (ValueError, UnicodeDecodeError) as exc:
                raise self.error(f"message at log time {lt} ns is not JSON: {exc}") from None
            except RecursionError:  # nesting deeper than the interpreter's stack: not plant outputs
                raise self.error(f"message at log time {lt} ns is JSON nested too deeply") from None
            t, y = self._one(obj, lt)
            times.append(t)
            rows.append(y)
        if not rows:
            return self._empty()
        return np.concatenate(times), np.concatenate(rows)

    def _one(self, obj: Any, lt: int) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(obj, dict):
            raise self.error(f"message at log time {lt} ns is not a JSON object")
        names = obj.get("channels", self.meta_channels)
        if not isinstance(names, list | tuple) or not all(isinstance(n, str) for n in names):
            raise self.error(f"message at log time {lt} ns has no list of channel names", "channels")
        self.set_channels(tuple(names), lt, "channels")
        p = len(self.channels)
        if self.field not in obj:
            raise self.error(f"message at log time {lt} ns has no field {self.field!r}", self.field)
        vals = obj[self.field]
        try:
            y = np.array(vals, dtype=np.float64)  # null -> nan
        except (TypeError, ValueError):
            raise self.error(f"message at log time {lt} ns: values are not numbers", self.field) from None
        if y.ndim == 1 and y.size == p and not (vals and isinstance(vals[0], list)):
            y = y.reshape(1, p)
        if y.ndim != 2 or y.shape[1] != p:
            raise self.error(
                f"message at log time {lt} ns: values of shape {y.shape} do not fit {p} channels", self.field
            )
        n = y.shape[0]
        t = obj.get("t_ns")
        if t is not None:
            t_arr = np.array(t if isinstance(t, list) else [t])
            if t_arr.dtype.kind not in "iu" or t_arr.shape != (n,):
                raise self.error(f"message at log time {lt} ns: t_ns does not give {n} integer times", "t_ns")
            return t_arr.astype(np.int64), y
        if "t0_ns" in obj or "period_ns" in obj:
            t0, per = obj.get("t0_ns"), obj.get("period_ns")
            if not isinstance(t0, int) or not isinstance(per, int) or isinstance(t0, bool) or per <= 0:
                raise self.error(f"message at log time {lt} ns: t0_ns/period_ns must be integers", "period_ns")
            if self.period_ns is None:
                self.period_ns = per
            return t0 + per * np.arange(n, dtype=np.int64), y
        if n != 1:
            raise self.error(f"message at log time {lt} ns holds {n} samples but no t_ns or t0_ns", "t_ns")
        return np.array([lt], np.int64), y


JSON_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "svfdi plant outputs",
    "description": "n samples of p channels; times t_ns, or t0_ns + k * period_ns, in integer nanoseconds",
    "type": "object",
    "properties": {
        "t0_ns": {"type": "integer"},
        "period_ns": {"type": "integer", "exclusiveMinimum": 0},
        "t_ns": {"oneOf": [{"type": "integer"}, {"type": "array", "items": {"type": "integer"}}]},
        "channels": {"type": "array", "items": {"type": "string"}},
        "values": {
            "oneOf": [
                {"type": "array", "items": {"type": ["number", "null"]}},
                {"type": "array", "items": {"type": "array", "items": {"type": ["number", "null"]}}},
            ]
        },
    },
    "required": ["values"],
}


def json_number(v: float) -> float | None:
    """A value for ``json.dumps``: finite floats as they are, NaN as null (inf stays ``Infinity``)."""
    return None if math.isnan(v) else v
