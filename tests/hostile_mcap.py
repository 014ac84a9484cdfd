"""Hostile MCAP files, made byte by byte: decompression bombs, absurd declared sizes, zero-filled and
record-storm chunks, 65 536 channels, deeply nested JSON. Each is small on disk (a few bytes to a few
MB); what it would cost to read naively is in its description."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path

import zstandard

MAGIC = b"\x89MCAP0\r\n"
MiB = 1 << 20


def _s(text: str) -> bytes:
    b = text.encode()
    return struct.pack("<I", len(b)) + b


def _map(d: dict[str, str]) -> bytes:
    body = b"".join(_s(k) + _s(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def header() -> bytes:
    return record(0x01, _s("") + _s("hostile"))


def schema(sid: int, name: str = "svfdi.SampleBatch", enc: str = "jsonschema", data: bytes = b"{}") -> bytes:
    return record(0x03, struct.pack("<H", sid) + _s(name) + _s(enc) + struct.pack("<I", len(data)) + data)


def channel(cid: int, sid: int = 1, topic: str = "/plant/outputs", enc: str = "json",
            meta: dict[str, str] | None = None) -> bytes:
    return record(0x04, struct.pack("<HH", cid, sid) + _s(topic) + _s(enc) + _map(meta or {"channels": "a,b"}))


def message(cid: int, t_ns: int, data: bytes, seq: int = 0) -> bytes:
    return record(0x05, struct.pack("<HIQQ", cid, seq, t_ns, t_ns) + data)


def chunk(records: bytes, *, compression: str = "", declared: int | None = None, payload: bytes | None = None,
          start_ns: int = 0) -> bytes:
    """A chunk record; ``payload`` (already compressed) and ``declared`` (uncompressed size) may lie."""
    if payload is None:
        payload = zstandard.ZstdCompressor().compress(records) if compression == "zstd" else records
    usize = len(records) if declared is None else declared
    body = struct.pack("<QQQI", start_ns, start_ns, usize, 0) + _s(compression) + struct.pack("<Q", len(payload))
    return record(0x06, body + payload)


def finish(body: bytes) -> bytes:
    return MAGIC + header() + body + record(0x0F, struct.pack("<I", 0)) + record(0x02, bytes(20)) + MAGIC


def _batch(t0: int, values) -> bytes:
    return json.dumps({"t0_ns": t0, "period_ns": 10_000_000, "channels": ["a", "b"], "values": values}).encode()


def _good_start() -> bytes:
    """A schema, a channel and a few valid JSON batches before the hostile part."""
    msgs = b"".join(message(1, k * 100_000_000, _batch(k * 100_000_000, [[0.1 * k, 0.2]] * 10)) for k in range(3))
    return chunk(schema(1) + channel(1) + msgs, compression="zstd")


def _zeros_zstd(n: int) -> bytes:
    """A zstd frame of ``n`` zero bytes (a multiple of 128 KiB) made of RLE blocks: 4 bytes per 128 KiB,
    no content size in the frame header (as a streaming compressor writes it)."""
    block = 1 << 17
    frame = struct.pack("<I", 0xFD2FB528) + bytes([0x00, (17 - 10) << 3])  # no FCS; window 128 KiB
    count = max(1, n // block)
    rle = struct.pack("<I", (1 << 1) | (block << 3))[:3] + b"\x00"
    last = struct.pack("<I", 1 | (1 << 1) | (block << 3))[:3] + b"\x00"
    return frame + rle * (count - 1) + last


def _zeros_lz4(n: int) -> bytes:
    """An lz4 frame of ``n`` zero bytes (a multiple of 4 MiB): one compressed 4 MiB block repeated."""
    import lz4.frame

    one = lz4.frame.compress(bytes(4 * MiB), block_size=lz4.frame.BLOCKSIZE_MAX4MB, block_linked=False,
                             store_size=False, content_checksum=False)
    head, body = one[:7], one[7:-4]  # magic, FLG, BD, HC | blocks | end mark
    assert one[-4:] == bytes(4)
    return head + body * max(1, n // (4 * MiB)) + bytes(4)


def zstd_bomb(declared: int = 4 << 30, real: int = 4 << 30) -> bytes:
    """A zstd chunk of ~130 KB that expands to ``real`` bytes and declares ``declared``."""
    return finish(_good_start() + chunk(b"", compression="zstd", declared=declared, payload=_zeros_zstd(real)))


def zstd_bomb_small_declared() -> bytes:
    """Declares 1 MB, expands to 1 GiB."""
    return zstd_bomb(declared=MiB, real=1 << 30)


def lz4_bomb() -> bytes:
    """An lz4 chunk of ~4 MB that expands to 1 GiB and says so."""
    return finish(_good_start() + chunk(b"", compression="lz4", declared=1 << 30, payload=_zeros_lz4(1 << 30)))


def declared_huge(declared: int) -> bytes:
    """A tiny chunk whose header declares ``declared`` uncompressed bytes (64 GiB, 2^63, 2^64 - 1)."""
    return finish(_good_start() + chunk(b"", compression="zstd", declared=declared,
                                        payload=zstandard.ZstdCompressor().compress(bytes(100))))


def truncated_bomb() -> bytes:
    """A zstd bomb chunk cut off by the end of the file (no footer): the partial-chunk recovery path."""
    whole = finish(_good_start() + chunk(b"", compression="zstd", declared=4 << 30, payload=_zeros_zstd(4 << 30)))
    return whole[: len(whole) - 40 - 5000]


def zero_chunk(size: int = 30 * MiB) -> bytes:
    """A zstd chunk of ``size`` zero bytes (9-byte records of opcode 0), declaring its true size."""
    return finish(_good_start() + chunk(b"", compression="zstd", declared=size, payload=_zeros_zstd(size)))


def message_storm(size: int = 30 * MiB) -> bytes:
    """A chunk of ``size`` bytes of tiny messages of two alternating lengths (no vectorised path)."""
    a, b = message(1, 5, b""), message(1, 5, b"x")
    pair = a + b
    records = pair * (size // len(pair))
    return finish(_good_start() + chunk(records, compression="zstd"))


def schema_storm(size: int = 30 * MiB) -> bytes:
    """A chunk of ``size`` bytes of schema records (ids cycling through all 65 536)."""
    one = [schema(i, "s", "", b"") for i in range(65536)]
    block = b"".join(one)
    records = block * max(1, size // len(block))
    return finish(_good_start() + chunk(records, compression="zstd"))


def many_channels(n: int = 65536, per_channel: int = 2) -> bytes:
    """``n`` channels (all 65 536 ids), each with messages, all in one chunk."""
    recs = [schema(1)]
    recs += [channel(i, topic=f"/t{i}") for i in range(n)]
    recs += [message(i, k, _batch(k, [[1.0, 2.0]])) for k in range(per_channel) for i in range(n)]
    return finish(chunk(b"".join(recs), compression="zstd"))


def nested_json(depth: int = 200_000) -> bytes:
    """A JSON message nested ``depth`` levels deep (and a schema as deep)."""
    deep = b"[" * depth + b"]" * depth
    bad = b'{"t0_ns": 0, "period_ns": 10000000, "channels": ["a", "b"], "values": ' + deep + b"}"
    return finish(_good_start() + chunk(message(1, 400_000_000, bad), compression="zstd"))


def nested_schema(depth: int = 200_000) -> bytes:
    """A jsonschema nested ``depth`` levels deep."""
    deep = b'{"a":' * depth + b"1" + b"}" * depth
    recs = schema(1, data=deep) + channel(1) + message(1, 0, _batch(0, [[1.0, 2.0]]))
    return finish(chunk(recs, compression="zstd"))


CORPUS: dict[str, Callable[[], bytes]] = {
    "zstd-bomb-4GiB": zstd_bomb,
    "zstd-bomb-declared-1MB": zstd_bomb_small_declared,
    "lz4-bomb-1GiB": lz4_bomb,
    "declared-64GiB": lambda: declared_huge(64 << 30),
    "declared-2^63": lambda: declared_huge(1 << 63),
    "declared-2^64-1": lambda: declared_huge((1 << 64) - 1),
    "truncated-bomb": truncated_bomb,
    "zero-chunk": zero_chunk,
    "message-storm": message_storm,
    "schema-storm": schema_storm,
    "channels-65536": many_channels,
    "nested-json": nested_json,
    "nested-schema": nested_schema,
}


def write_corpus(folder: Path, names=None) -> dict[str, Path]:
    out = {}
    for name in names or CORPUS:
        path = folder / f"{name}.mcap"
        path.write_bytes(CORPUS[name]())
        out[name] = path
    return out
