"""Low-level MCAP reading: the summary, and the data section in file order with every check on.

Why not ``mcap.reader``: its seeking reader fails at once on a truncated file with a misleading error,
its non-seeking reader raises bare ``struct.error`` / ``EndOfFile`` without saying where, and both build
one Python object per message. Here the data section is read record by record in file order (so a stream
such as stdin works too), every chunk's CRC is checked, the messages of a chunk are located with numpy
(one vectorised pass when the chunk holds equal-sized messages, the common one-message-per-sample case),
and damage is reported as a :class:`Damage` item with the byte offset where it starts. The caller yields
all readable data first and raises afterwards.

Record layout (MCAP spec): opcode u8, length u64, body. Message body: channel_id u16, sequence u32,
log_time u64, publish_time u64, data.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import IO

import numpy as np
import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
_KNOWN = set(range(0x01, 0x10))
_FOOTER_LEN = 9 + 20
_STREAM_RECORD_LIMIT = 1 << 31  # no file size to check against: refuse records over 2 GiB
_MSG_HEAD = 22  # channel_id, sequence, log_time, publish_time

#: Largest uncompressed chunk read, in MiB, unless the environment variable ``SVFDI_MAX_CHUNK_MB`` says
#: otherwise. Writers use chunks of 1-4 MiB (this package 1 MiB, the mcap CLI 4 MiB); a chunk's declared
#: size is the output limit of its decompression, and a chunk declaring more than this is skipped as
#: damage, so a hostile file costs a few times this much memory (the chunk, and the positions, lengths
#: and times of its records: a storm of 31-byte empty messages needs about as much again), not the
#: 4 GiB or 2^63 bytes it asks for.
DEFAULT_MAX_CHUNK_MB = 32
#: Schema and channel records one chunk may hold (ids are u16: twice every id is already a storm).
MAX_CHUNK_DEFINITIONS = 2 * 65536
_ZSTD_FEED = 256  # bytes of compressed input per step of a streaming decompression (≤ 8 MiB out)


def max_chunk_bytes() -> int:
    """The uncompressed chunk size limit in bytes (``SVFDI_MAX_CHUNK_MB``, default 32 MiB)."""
    text = os.environ.get("SVFDI_MAX_CHUNK_MB", "")
    try:
        mb = float(text) if text else DEFAULT_MAX_CHUNK_MB
    except ValueError:
        mb = DEFAULT_MAX_CHUNK_MB
    return int(max(mb, 1.0) * (1 << 20))


class McapFormatError(ValueError):
    """A record that cannot be parsed; ``offset`` is where it starts in the file."""

    def __init__(self, message: str, offset: int | None = None) -> None:
        super().__init__(message)
        self.offset = offset


@dataclass(frozen=True)
class ChannelInfo:
    """A channel and its schema (schema fields empty when the channel has none)."""

    id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]
    schema_name: str = ""
    schema_encoding: str = ""
    schema_data: bytes = b""


@dataclass
class Messages:
    """Messages of one channel from one chunk, in file order, as offsets into one buffer.

    ``buf[offset[i] : offset[i] + size[i]]`` is message i's data; ``log_time`` its log time (ns).
    """

    channel_id: int
    buf: bytes
    offset: np.ndarray
    size: np.ndarray
    log_time: np.ndarray

    def __len__(self) -> int:
        return int(self.offset.shape[0])

    def take(self, sel: slice | np.ndarray) -> Messages:
        """The messages ``sel`` (a slice or an index/boolean array) of this batch."""
        return Messages(self.channel_id, self.buf, self.offset[sel], self.size[sel], self.log_time[sel])

    def data(self, i: int) -> memoryview:
        o = int(self.offset[i])
        return memoryview(self.buf)[o : o + int(self.size[i])]

    def uniform(self) -> np.ndarray | None:
        """(n, size) uint8 view of all payloads when they all have the same size, else None."""
        n = len(self)
        if n == 0 or not (self.size == self.size[0]).all():
            return None
        size = int(self.size[0])
        raw = np.frombuffer(self.buf, np.uint8)
        o = self.offset
        if n > 1 and (np.diff(o) == o[1] - o[0]).all() and o[1] - o[0] >= size:
            stride = int(o[1] - o[0])
            return np.lib.stride_tricks.as_strided(raw[int(o[0]) :], (n, size), (stride, 1), writeable=False)
        return raw[o[:, None] + np.arange(size)]


@dataclass(frozen=True)
class Damage:
    """Unreadable bytes starting at ``offset``; ``lost_from_ns`` is the first lost log time if known."""

    offset: int
    message: str
    fatal: bool
    lost_from_ns: int | None = None


@dataclass
class Summary:
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    message_counts: dict[int, int] | None = None
    message_start_ns: int | None = None
    message_end_ns: int | None = None


# --------------------------------------------------------------------------------------------------
# record bodies


def _u16(b, o):
    return struct.unpack_from("<H", b, o)[0]


def _u32(b, o):
    return struct.unpack_from("<I", b, o)[0]


def _u64(b, o):
    return struct.unpack_from("<Q", b, o)[0]


def _str(b, o) -> tuple[str, int]:
    n = _u32(b, o)
    o += 4
    if o + n > len(b):
        raise McapFormatError("string runs past the end of its record")
    return bytes(b[o : o + n]).decode("utf-8"), o + n


def _bytes(b, o) -> tuple[bytes, int]:
    n = _u32(b, o)
    o += 4
    if o + n > len(b):
        raise McapFormatError("byte array runs past the end of its record")
    return bytes(b[o : o + n]), o + n


def _str_map(b, o) -> tuple[dict[str, str], int]:
    n = _u32(b, o)
    o += 4
    end = o + n
    if end > len(b):
        raise McapFormatError("map runs past the end of its record")
    out = {}
    while o < end:
        k, o = _str(b, o)
        v, o = _str(b, o)
        out[k] = v
    return out, o


def parse_schema(b) -> tuple[int, str, str, bytes]:
    sid = _u16(b, 0)
    name, o = _str(b, 2)
    enc, o = _str(b, o)
    data, o = _bytes(b, o)
    return sid, name, enc, data


def parse_channel(b) -> tuple[int, int, str, str, dict[str, str]]:
    cid = _u16(b, 0)
    sid = _u16(b, 2)
    topic, o = _str(b, 4)
    enc, o = _str(b, o)
    meta, o = _str_map(b, o)
    return cid, sid, topic, enc, meta


def parse_metadata(b) -> tuple[str, dict[str, str]]:
    name, o = _str(b, 0)
    meta, _ = _str_map(b, o)
    return name, meta


class _Registry:
    """Schemas and channels seen so far; turns channel records into :class:`ChannelInfo`."""

    def __init__(self) -> None:
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, ChannelInfo] = {}

    def add_schema(self, body) -> None:
        sid, name, enc, data = parse_schema(body)
        self.schemas[sid] = (name, enc, data)

    def add_channel(self, body) -> ChannelInfo | None:
        cid, sid, topic, enc, meta = parse_channel(body)
        if cid in self.channels:
            return None
        name, senc, data = self.schemas.get(sid, ("", "", b""))
        info = ChannelInfo(cid, topic, enc, meta, name, senc, data)
        self.channels[cid] = info
        return info


# --------------------------------------------------------------------------------------------------
# chunk contents


def split_chunk(data: bytes, reg: _Registry) -> tuple[list[ChannelInfo], dict[int, Messages], bool]:
    """Records of a decompressed chunk: new channels, messages by channel, and whether all was parsed.

    The records are framed in one compiled pass (:func:`~.records.walk`, bounded time on any content); a
    record that cannot be in a chunk (opcode 0x00 of a zero-filled chunk, a Footer, ...), a message shorter
    than its header or more than :data:`MAX_CHUNK_DEFINITIONS` schemas and channels make the chunk damaged.
    """
    from svfdi_stream.io import records

    fr = records.walk(data, MAX_CHUNK_DEFINITIONS)
    if fr.status == records.BAD_OPCODE:
        raise McapFormatError(f"record opcode 0x{data[fr.stop]:02x} at offset {fr.stop} cannot be in a chunk")
    if fr.status == records.SHORT_MESSAGE:
        raise McapFormatError(f"message record at offset {fr.stop} is shorter than its header")
    if fr.status == records.TOO_MANY_DEFINITIONS:
        raise McapFormatError(f"more than {MAX_CHUNK_DEFINITIONS} schema and channel records")
    new: list[ChannelInfo] = []
    view = memoryview(data)
    for p in fr.def_pos.tolist():
        body = view[p + 9 : p + 9 + _u64(data, p + 1)]
        if data[p] == OP_SCHEMA:
            reg.add_schema(body)
        else:
            info = reg.add_channel(body)
            if info is not None:
                new.append(info)
    complete = fr.stop >= len(data)
    out: dict[int, Messages] = {}
    n = len(fr.msg_pos)
    if n == 0:
        return new, out, complete
    cid, offset, size, log_time = fr.cid, fr.msg_pos, fr.msg_len, fr.log_time
    offset += 9 + _MSG_HEAD  # in place: a record storm's arrays are as large as its data
    size -= _MSG_HEAD
    first = cid[0]
    if (cid == first).all():
        out[int(first)] = Messages(int(first), data, offset, size, log_time)
        return new, out, complete
    # by channel, in file order within each: one sort, not a pass per channel (65 536 channels)
    order = np.argsort(cid, kind="stable")
    sorted_cid = cid[order]
    starts = np.concatenate([[0], np.flatnonzero(np.diff(sorted_cid)) + 1, [n]])
    for a, b in zip(starts[:-1].tolist(), starts[1:].tolist(), strict=True):
        sel = order[a:b]
        c = int(sorted_cid[a])
        out[c] = Messages(c, data, offset[sel], size[sel], log_time[sel])
    return new, out, complete


def _chunk_header(body) -> tuple[int, int, int, str, int]:
    """(message_start_time, uncompressed_size, uncompressed_crc, compression, records offset)."""
    start_time = _u64(body, 0)
    usize = _u64(body, 16)
    crc = _u32(body, 24)
    comp, o = _str(body, 28)
    _u64(body, o)  # records length: the records run to the end of the body (checked by the CRC)
    return start_time, usize, crc, comp, o + 8


def _decompress(comp: str, payload, usize: int, partial: bool) -> bytes:
    """The chunk's records, never more than ``usize`` bytes (the caller caps ``usize`` first).

    ``partial``: the payload is cut off (the end of the file); decompress what it holds, in bounded steps.
    """
    if comp == "":
        return bytes(payload[:usize])
    if comp == "zstd":
        if not partial:
            return zstandard.ZstdDecompressor().decompress(payload, max_output_size=usize)
        obj = zstandard.ZstdDecompressor().decompressobj()
        out: list[bytes] = []
        got = 0
        view = memoryview(payload)
        try:
            for i in range(0, len(view), _ZSTD_FEED):
                piece = obj.decompress(bytes(view[i : i + _ZSTD_FEED]))
                got += len(piece)
                out.append(piece)
                if got > usize:
                    raise McapFormatError(f"decompresses to more than the {usize} bytes it declares")
        except zstandard.ZstdError:
            pass  # the cut: keep what came before
        return b"".join(out)
    if comp == "lz4":
        try:
            import lz4.frame
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise McapFormatError("chunk uses lz4 compression and the lz4 package is not installed") from exc
        dec = lz4.frame.LZ4FrameDecompressor()
        try:
            data = dec.decompress(bytes(payload), max_length=usize + 1)
        except RuntimeError:
            if not partial:
                raise
            return b""
        if len(data) > usize:
            raise McapFormatError(f"decompresses to more than the {usize} bytes it declares")
        return data
    raise McapFormatError(f"unsupported chunk compression {comp!r}")


# --------------------------------------------------------------------------------------------------
# file-order reading


class _Input:
    """A binary stream with exact reads and a byte position."""

    def __init__(self, f: IO[bytes]) -> None:
        self.f = f
        self.pos = 0
        self.size: int | None = None
        try:
            if f.seekable():
                here = f.tell()
                self.size = f.seek(0, os.SEEK_END)
                f.seek(here)
        except (OSError, ValueError):
            self.size = None

    def read(self, n: int) -> bytes:
        data = self.f.read(n)
        if data is None:
            data = b""
        while len(data) < n:
            more = self.f.read(n - len(data))
            if not more:
                break
            data += more
        self.pos += len(data)
        return data

    def skip(self, n: int) -> int:
        """Move ``n`` bytes on without keeping them; the bytes skipped (fewer at the end of the input)."""
        if self.size is not None:
            n = min(n, self.size - self.pos)
            self.f.seek(n, os.SEEK_CUR)
            self.pos += n
            return n
        done = 0
        while done < n:
            got = len(self.read(min(n - done, 1 << 20)))
            if not got:
                break
            done += got
        return done

    def short(self, n: int) -> bool:
        """True when reading ``n`` bytes would wait: only inputs with ``ready(n)`` (live ones) can say."""
        ready = getattr(self.f, "ready", None)
        return ready is not None and not ready(n)


def read_items(f: IO[bytes], *, validate_crcs: bool = True) -> Iterator[ChannelInfo | Messages | Damage]:
    """Everything in the data section in file order: channels, message batches, and damage found.

    A non-fatal :class:`Damage` (a chunk with a bad CRC or undecodable data) is followed by the rest of
    the file; a fatal one (truncation, a record that cannot be framed) ends the iteration. Raises
    :class:`McapFormatError` only for input that is not MCAP at all (empty, wrong magic).
    """
    inp = _Input(f)
    magic = inp.read(8)
    if len(magic) == 0:
        raise McapFormatError("the file is empty", 0)
    if magic != MAGIC:
        if len(magic) < 8 and MAGIC.startswith(magic):
            yield Damage(0, "the file ends inside the MCAP magic", True)
            return
        raise McapFormatError("not an MCAP file (the first bytes are not the MCAP magic)", 0)
    reg = _Registry()
    crc = zlib.crc32(magic) if validate_crcs else 0
    first_odd: int | None = None
    crc_known = True  # False once a record was skipped unread
    pending: list[tuple[int, int, int, bytes]] = []  # unchunked messages: (cid, log_time, pos, data)

    def flush_pending() -> Iterator[Messages]:
        by: dict[int, list] = {}
        for cid, lt, _p, d in pending:
            by.setdefault(cid, []).append((lt, d))
        pending.clear()
        for cid, rows in by.items():
            buf = b"".join(d for _, d in rows)
            size = np.array([len(d) for _, d in rows], np.int64)
            offset = np.concatenate([[0], np.cumsum(size)[:-1]]).astype(np.int64)
            yield Messages(cid, buf, offset, size, np.array([lt for lt, _ in rows], np.int64))

    while True:
        at = inp.pos
        if pending and inp.short(9):  # a live input with nothing more yet: what is here goes out now
            yield from flush_pending()
        head = inp.read(9)
        if len(head) < 9:
            yield from flush_pending()
            what = "without a footer (the recording was not finished, or it is truncated)"
            yield Damage(at, f"the file ends at byte {inp.pos} {what}", True)
            return
        op, ln = struct.unpack("<BQ", head)
        limit = _STREAM_RECORD_LIMIT if inp.size is None else inp.size - inp.pos
        if op not in _KNOWN and op < 0x80:
            yield from flush_pending()
            yield Damage(at, f"unknown record opcode 0x{op:02x} at byte {at}", True)
            return
        if ln > limit:
            yield from flush_pending()
            if op == OP_CHUNK and inp.size is not None:
                yield from _partial_chunk(inp, at, reg)
                return
            yield Damage(at, f"record at byte {at} claims {ln} bytes, more than the file holds", True)
            return
        if op == OP_CHUNK and ln > max_chunk_bytes() + (1 << 20):  # more than any chunk within the limit
            yield from flush_pending()
            if inp.skip(ln) < ln:
                yield Damage(at, f"the file ends at byte {inp.pos}, inside a record starting at byte {at}", True)
                return
            yield Damage(at, f"chunk at byte {at} is {ln} bytes long, more than the limit of "
                         f"{max_chunk_bytes() >> 20} MiB (SVFDI_MAX_CHUNK_MB); skipped", False)
            crc_known = False
            continue
        if pending and inp.short(ln):
            yield from flush_pending()
        body = inp.read(ln)
        if len(body) < ln:
            yield from flush_pending()
            if op == OP_CHUNK:
                yield from _partial_chunk_body(body, at, reg, inp.pos)
                return
            yield Damage(at, f"the file ends at byte {inp.pos}, inside a record starting at byte {at}", True)
            return
        if op == OP_DATA_END:
            yield from flush_pending()
            if validate_crcs and crc_known and ln >= 4:
                expected = _u32(body, 0)
                if expected and expected != crc:
                    where = f"first suspicious record at byte {first_odd}" if first_odd else "somewhere before"
                    yield Damage(first_odd or 8, f"data section CRC mismatch ({where} byte {at})", True)
            return
        if validate_crcs:
            crc = zlib.crc32(body, zlib.crc32(head, crc))
        try:
            if op == OP_MESSAGE:
                if ln < _MSG_HEAD:
                    raise McapFormatError(f"message record of length {ln} is shorter than its header")
                cid = _u16(body, 0)
                pending.append((cid, _u64(body, 6), at, body[_MSG_HEAD:]))
                if len(pending) >= 4096:
                    yield from flush_pending()
                continue
            yield from flush_pending()
            if op == OP_CHUNK:
                yield from _chunk(body, at, reg, validate_crcs)
            elif op == OP_SCHEMA:
                reg.add_schema(body)
            elif op == OP_CHANNEL:
                info = reg.add_channel(body)
                if info is not None:
                    yield info
            elif op == OP_FOOTER:
                return
            elif op not in _KNOWN and first_odd is None:
                first_odd = at
        except (McapFormatError, struct.error, UnicodeDecodeError) as exc:
            yield from flush_pending()
            yield Damage(at, f"record at byte {at} cannot be parsed ({_reason(exc)})", True)
            return


def _reason(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text


def _too_large(at: int, usize: int) -> str | None:
    limit = max_chunk_bytes()
    if usize <= limit:
        return None
    return (f"chunk at byte {at} declares {usize} bytes uncompressed, more than the limit of {limit >> 20} MiB "
            "(SVFDI_MAX_CHUNK_MB)")


def _chunk(body: bytes, at: int, reg: _Registry, validate_crcs: bool) -> Iterator[ChannelInfo | Messages | Damage]:
    start_time, usize, crc, comp, o = _chunk_header(body)
    refused = _too_large(at, usize)
    if refused:
        yield Damage(at, refused, False, start_time)
        return
    try:
        data = _decompress(comp, memoryview(body)[o:], usize, partial=False)
    except (zstandard.ZstdError, McapFormatError, RuntimeError, ValueError) as exc:
        yield Damage(at, f"chunk at byte {at} cannot be decompressed ({_reason(exc)})", False, start_time)
        return
    if len(data) != usize:
        yield Damage(at, f"chunk at byte {at} decompresses to {len(data)} bytes, not {usize}", False, start_time)
        return
    if validate_crcs and crc and zlib.crc32(data) != crc:
        yield Damage(at, f"chunk at byte {at} fails its CRC check", False, start_time)
        return
    try:
        new, msgs, complete = split_chunk(data, reg)
    except (McapFormatError, struct.error, UnicodeDecodeError, IndexError) as exc:
        yield Damage(at, f"chunk at byte {at} holds unparsable records ({_reason(exc)})", False, start_time)
        return
    yield from new
    yield from msgs.values()
    if not complete:
        yield Damage(at, f"chunk at byte {at} ends inside a record", False, start_time)


def _partial_chunk(inp: _Input, at: int, reg: _Registry) -> Iterator[ChannelInfo | Messages | Damage]:
    body = inp.f.read()
    inp.pos += len(body)
    yield from _partial_chunk_body(body, at, reg, inp.pos)


def _partial_chunk_body(body: bytes, at: int, reg: _Registry, end: int) -> Iterator[ChannelInfo | Messages | Damage]:
    """Recover the complete records at the start of a chunk cut off by the end of the file."""
    msg = f"the file ends at byte {end}, inside the chunk starting at byte {at}"
    try:
        start_time, usize, _crc, comp, o = _chunk_header(body)
        refused = _too_large(at, usize)
        if refused:
            yield Damage(at, f"{msg}; {refused}", True, start_time)
            return
        data = _decompress(comp, memoryview(body)[o:], usize, partial=True)
        new, msgs, _ = split_chunk(data, reg)
    except (McapFormatError, struct.error, UnicodeDecodeError, IndexError, zstandard.ZstdError, ValueError,
            RuntimeError):
        yield Damage(at, msg, True)
        return
    yield from new
    yield from msgs.values()
    n = sum(len(m) for m in msgs.values())
    yield Damage(at, f"{msg} ({n} messages of it recovered)", True, start_time)


# --------------------------------------------------------------------------------------------------
# summary


def read_summary(f: IO[bytes]) -> Summary | None:
    """The summary section of a finished file, or None when absent, unreadable or failing its CRC."""
    try:
        size = f.seek(0, os.SEEK_END)
        if size < 8 + _FOOTER_LEN + 8:
            return None
        f.seek(size - 8 - _FOOTER_LEN)
        tail = f.read(_FOOTER_LEN + 8)
        if tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
            return None
        summary_start, _offset_start, summary_crc = struct.unpack_from("<QQI", tail, 9)
        if summary_start == 0 or summary_start >= size:
            return None
        f.seek(summary_start)
        data = f.read(size - 8 - _FOOTER_LEN - summary_start)
        if summary_crc:
            crc = zlib.crc32(tail[:9 + 16], zlib.crc32(data))
            if crc != summary_crc:
                return None
        reg = _Registry()
        out = Summary()
        pos = 0
        chans = []
        while pos + 9 <= len(data):
            op, ln = struct.unpack_from("<BQ", data, pos)
            body = memoryview(data)[pos + 9 : pos + 9 + ln]
            if len(body) < ln:
                return None
            if op == OP_SCHEMA:
                reg.add_schema(body)
            elif op == OP_CHANNEL:
                chans.append(body)
            elif op == OP_STATISTICS:
                out.message_start_ns = _u64(body, 8 + 2 + 4 * 4)
                out.message_end_ns = _u64(body, 8 + 2 + 4 * 4 + 8)
                o = 8 + 2 + 4 * 4 + 16
                n = _u32(body, o)
                o += 4
                counts = {}
                for _ in range(n // 10):
                    cid, cnt = struct.unpack_from("<HQ", body, o)
                    counts[cid] = cnt
                    o += 10
                out.message_counts = counts
            pos += 9 + ln
        for body in chans:
            reg.add_channel(body)
        out.channels = reg.channels
        return out
    except (OSError, ValueError, struct.error, McapFormatError, UnicodeDecodeError):
        return None
    finally:
        try:
            f.seek(0)
        except (OSError, ValueError):
            pass


