"""ROS 2 ``sensor_msgs/msg/JointState`` and ``std_msgs/msg/Float64MultiArray`` in CDR, read and written fast.

Both messages have a layout that is the same in every message of a topic except for the numbers: the
joint names, frame id and array lengths do not change from one sample to the next. So the first message
is parsed in full into a *template* (where each field sits), and all messages of a batch with the same
size are checked against the template's fixed bytes and read with one numpy view each for the stamp and
for the selected double array. Messages that do not fit the template are parsed one by one. Either way
the result equals ``mcap_ros2``'s generic decoder (tested), at a fraction of its per-message cost.

CDR (XCDR1, as ROS 2 writes it): a 4-byte encapsulation header (byte 1: 1 = little endian, 0 = big), then
the fields with each primitive aligned to its size relative to the end of the header; a sequence is a u32
count and its elements; a string a u32 length including the NUL, the bytes and the NUL. Empty double
sequences are not padded (as Fast-CDR and mcap_ros2 do).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from svfdi_stream.io.decode import Decoder, metadata_channels
from svfdi_stream.io.mcapfile import ChannelInfo, Messages

_SEP = "=" * 80
_TIME = "# Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "# Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
JOINT_STATE_DEF = (
    "std_msgs/Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    f"{_SEP}\nMSG: std_msgs/Header\n{_HEADER}{_SEP}\nMSG: builtin_interfaces/Time\n{_TIME}"
)
FLOAT64_MULTI_ARRAY_DEF = (
    "MultiArrayLayout layout\nfloat64[] data\n"
    f"{_SEP}\nMSG: std_msgs/MultiArrayLayout\nMultiArrayDimension[] dim\nuint32 data_offset\n"
    f"{_SEP}\nMSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n"
)
# What `ros2 bag record` writes for a default reliable, volatile publisher (rosbag2 YAML form).
OFFERED_QOS = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
    "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false"
)


class CdrError(ValueError):
    pass


class _Reader:
    """Field offsets of one CDR message (``o`` is an absolute offset in ``buf``)."""

    def __init__(self, buf, start: int, size: int) -> None:
        if size < 4:
            raise CdrError(f"{size} bytes is too short for a CDR message")
        self.buf = buf
        self.base = start + 4
        self.end = start + size
        kind = buf[start + 1]
        if buf[start] != 0 or kind not in (0, 1):
            raise CdrError(f"unsupported CDR encapsulation {bytes(buf[start:start + 2]).hex()}")
        self.le = kind == 1
        self.e = "<" if self.le else ">"
        self.o = self.base

    def align(self, n: int) -> None:
        self.o += -(self.o - self.base) % n

    def u32(self) -> int:
        self.align(4)
        if self.o + 4 > self.end:
            raise CdrError("message ends inside a field")
        (v,) = struct.unpack_from(self.e + "I", self.buf, self.o)
        self.o += 4
        return v

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.o + n > self.end:
            raise CdrError("bad string length")
        s = bytes(self.buf[self.o : self.o + n - 1]).decode("utf-8")
        self.o += n
        return s

    def doubles(self) -> tuple[int, int]:
        """(offset, count) of a float64 sequence; skips over it."""
        n = self.u32()
        if n:
            self.align(8)
        at = self.o
        self.o += 8 * n
        if self.o > self.end:
            raise CdrError("message ends inside a float64 sequence")
        return at, n


@dataclass(frozen=True)
class _Template:
    """Where a message's varying parts are: stamp offset (or -1), the arrays by field name."""

    size: int
    le: bool
    names: tuple[str, ...]
    stamp: int
    arrays: dict[str, tuple[int, int]]

    def fixed_mask(self) -> np.ndarray:
        """Bytes that must equal the template's in every message with this layout."""
        m = np.ones(self.size, bool)
        if self.stamp >= 0:
            m[self.stamp : self.stamp + 8] = False
        for at, n in self.arrays.values():
            m[at : at + 8 * n] = False
        return m


def _parse_joint_state(buf, start: int, size: int) -> _Template:
    r = _Reader(buf, start, size)
    r.align(4)
    stamp = r.o
    r.o += 8
    r.string()  # frame_id
    names = tuple(r.string() for _ in range(r.u32()))
    arrays = {f: r.doubles() for f in ("position", "velocity", "effort")}
    arrays = {f: (at - start, n) for f, (at, n) in arrays.items()}
    return _Template(size, r.le, names, stamp - start, arrays)


def _parse_multi_array(buf, start: int, size: int) -> _Template:
    r = _Reader(buf, start, size)
    labels = []
    for _ in range(r.u32()):
        labels.append(r.string())
        r.u32()
        r.u32()
    r.u32()  # data_offset
    at, n = r.doubles()
    return _Template(size, r.le, tuple(labels), -1, {"data": (at - start, n)})


class _CdrDecoder(Decoder):
    fields: tuple[str, ...] = ()

    def _parse(self, buf, start: int, size: int) -> _Template:
        raise NotImplementedError

    def _names(self, tpl: _Template, lt: int) -> tuple[str, ...]:
        raise NotImplementedError

    def decode(self, msgs: Messages) -> tuple[np.ndarray, np.ndarray]:
        keep = msgs.size > 0
        if not keep.all():
            self.empty += int((~keep).sum())
            msgs = msgs.take(keep)
        if len(msgs) == 0:
            return self._empty()
        t_out = np.empty(len(msgs), np.int64)
        y_out: np.ndarray | None = None
        done = np.zeros(len(msgs), bool)
        # groups of equal size: one template each (almost always a single group)
        sizes = np.unique(msgs.size)
        for size in sizes.tolist():
            sel = np.flatnonzero((msgs.size == size) & ~done)
            tpl = self._template(msgs, int(sel[0]))
            rows = _gather(msgs, sel, size)
            ok = (rows[:, tpl.fixed_mask()] == rows[0, tpl.fixed_mask()]).all(axis=1)
            good = sel[ok]
            t, y = self._read(tpl, rows[ok], msgs.log_time[good])
            if y_out is None:
                y_out = np.empty((len(msgs), y.shape[1]))
            t_out[good] = t
            y_out[good] = y
            done[good] = True
        for i in np.flatnonzero(~done).tolist():  # odd ones out: parse one by one
            tpl = self._template(msgs, i)
            row = _gather(msgs, np.array([i]), int(msgs.size[i]))
            t, y = self._read(tpl, row, msgs.log_time[i : i + 1])
            t_out[i] = t[0]
            y_out[i] = y[0]
        return t_out, y_out

    def _template(self, msgs: Messages, i: int) -> _Template:
        lt = int(msgs.log_time[i])
        try:
            tpl = self._parse(msgs.buf, int(msgs.offset[i]), int(msgs.size[i]))
        except (CdrError, struct.error, UnicodeDecodeError) as exc:
            raise self.error(f"message at log time {lt} ns is not a valid {self.encoding} CDR message: {exc}") from None
        names = self._names(tpl, lt)
        self.set_channels(names, lt, self.name_field)
        at, n = tpl.arrays[self.field]
        if n != len(names):
            what = "empty" if n == 0 else f"{n} values"
            raise self.error(
                f"message at log time {lt} ns: {self.field} is {what} for {len(names)} channels", self.field
            )
        return tpl

    def _read(self, tpl: _Template, rows: np.ndarray, log_time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = "<" if tpl.le else ">"
        at, n = tpl.arrays[self.field]
        y = np.ascontiguousarray(rows[:, at : at + 8 * n]).view(e + "f8").astype(np.float64)
        if tpl.stamp < 0:
            return log_time.astype(np.int64), y
        st = np.ascontiguousarray(rows[:, tpl.stamp : tpl.stamp + 8])
        sec = st[:, :4].copy().view(e + "i4")[:, 0].astype(np.int64)
        nsec = st[:, 4:].copy().view(e + "u4")[:, 0].astype(np.int64)
        t = sec * 1_000_000_000 + nsec
        unset = (sec == 0) & (nsec == 0)
        if unset.any():  # a publisher that leaves the header empty: use the log time
            t = np.where(unset, log_time, t)
        return t, y


def _gather(msgs: Messages, sel: np.ndarray, size: int) -> np.ndarray:
    raw = np.frombuffer(msgs.buf, np.uint8)
    o = msgs.offset[sel]
    if len(sel) > 1 and (np.diff(o) == o[1] - o[0]).all() and o[1] - o[0] >= size:
        stride = int(o[1] - o[0])
        return np.lib.stride_tricks.as_strided(raw[int(o[0]) :], (len(sel), size), (stride, 1), writeable=False)
    return raw[o[:, None] + np.arange(size)]


class JointStateDecoder(_CdrDecoder):
    """``sensor_msgs/msg/JointState``: channels from ``name``, values from ``position`` (or velocity,
    effort), time from ``header.stamp`` (the log time where the stamp is zero)."""

    encoding = "ros2-jointstate"
    default_field = "position"
    fields = ("position", "velocity", "effort")
    name_field = "name"

    def _parse(self, buf, start, size):
        return _parse_joint_state(buf, start, size)

    def _names(self, tpl, lt):
        return tpl.names


class ArrayDecoder(_CdrDecoder):
    """``std_msgs/msg/Float64MultiArray`` of p values per sample; time is the log time.

    Channel names: the channel metadata key ``channels`` (comma separated), else ``layout.dim[0].label``
    when it lists p comma-separated names, else the ``channels=`` argument of the recording.
    """

    encoding = "ros2-array"
    default_field = "data"
    fields = ("data",)
    name_field = "channels"

    def __init__(self, file: str, channel: ChannelInfo, field: str | None) -> None:
        super().__init__(file, channel, field)
        self.meta_channels = metadata_channels(channel)
        self.arg_channels: tuple[str, ...] | None = None
        self.named_by_argument = False

    def _parse(self, buf, start, size):
        return _parse_multi_array(buf, start, size)

    def _names(self, tpl, lt):
        n = tpl.arrays["data"][1]
        if self.meta_channels is not None:
            return self.meta_channels
        if tpl.names:
            label = tuple(s.strip() for s in tpl.names[0].split(","))
            if len(label) == n and all(label):
                return label
        if self.arg_channels is not None:
            self.named_by_argument = True
            return self.arg_channels
        raise self.error(
            "Float64MultiArray without channel names (no 'channels' channel metadata, no names in "
            "layout.dim[0].label): name them with channels=/--channels",
            "channels",
        )


# --------------------------------------------------------------------------------------------------
# writing


def _cdr_string(s: str, o: int) -> tuple[bytes, int]:
    """Aligned u32 length + bytes + NUL, starting at body offset ``o``; returns bytes and new offset."""
    pad = -o % 4
    raw = s.encode() + b"\0"
    out = b"\0" * pad + struct.pack("<I", len(raw)) + raw
    return out, o + len(out)


def joint_state_layout(names: tuple[str, ...], frame_id: str = "") -> tuple[bytes, bytes, int]:
    """Bytes of a little-endian JointState around its stamp and positions (velocity, effort empty).

    Returns (prefix after the 4-byte header and the 8-byte stamp, up to the position data; suffix after
    the positions; the position count). A message is ``b"\\0\\1\\0\\0" + stamp + prefix + doubles + suffix``.
    """
    o = 8
    parts = []
    b, o = _cdr_string(frame_id, o)
    parts.append(b)
    pad = -o % 4
    parts.append(b"\0" * pad + struct.pack("<I", len(names)))
    o += pad + 4
    for n in names:
        b, o = _cdr_string(n, o)
        parts.append(b)
    pad = -o % 4
    parts.append(b"\0" * pad + struct.pack("<I", len(names)))
    o += pad + 4
    if names:
        pad = -o % 8
        parts.append(b"\0" * pad)
        o += pad
    o += 8 * len(names)
    pad = -o % 4
    suffix = b"\0" * pad + struct.pack("<II", 0, 0)  # empty velocity and effort
    return b"".join(parts), suffix, len(names)


def encode_joint_states(t_ns: np.ndarray, y: np.ndarray, names: tuple[str, ...]) -> list[bytes]:
    """One CDR JointState per row of ``y`` (position), stamped with ``t_ns``."""
    prefix, suffix, _ = joint_state_layout(names)
    sec, nsec = np.divmod(np.asarray(t_ns, np.int64), 1_000_000_000)
    n, p = y.shape
    head = b"\0\1\0\0"
    rec = np.dtype([("h", "S4"), ("sec", "<i4"), ("nsec", "<u4"), ("pre", f"V{len(prefix)}"),
                    ("y", "<f8", (p,)), ("suf", f"V{len(suffix)}")])
    arr = np.zeros(n, rec)
    arr["h"] = head
    arr["sec"] = sec
    arr["nsec"] = nsec
    arr["pre"] = np.void(prefix) if prefix else arr["pre"]
    arr["y"] = y
    arr["suf"] = np.void(suffix)
    raw = arr.tobytes()
    size = rec.itemsize
    return [raw[i * size : (i + 1) * size] for i in range(n)]


def encode_multi_arrays(y: np.ndarray, label: str) -> list[bytes]:
    """One little-endian CDR Float64MultiArray per row of ``y``, with one dimension named ``label``."""
    n, p = y.shape
    parts = [struct.pack("<I", 1)]  # one dimension
    b, o = _cdr_string(label, 4)
    parts.append(b)
    pad = -o % 4
    parts.append(b"\0" * pad + struct.pack("<IIII", p, p, 0, p))  # size, stride, data_offset, data count
    o += pad + 16
    if p:
        parts.append(b"\0" * (-o % 8))
    prefix = b"\0\1\0\0" + b"".join(parts)
    body = np.ascontiguousarray(y, "<f8")
    return [prefix + body[i].tobytes() for i in range(n)]
