"""Bad input: every case ends in a one-line RecordingError naming the file/topic/field, after all readable
data was yielded, or in a warning event where the data is still usable."""

from __future__ import annotations

import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, Writer

from svfdi_stream.errors import RecordingError
from svfdi_stream.io import cdr
from svfdi_stream.io.mcapfile import MAGIC, OP_CHUNK, _chunk_header, _Registry, split_chunk
from svfdi_stream.io.schema import SAMPLE_BATCH, encode_sample_batch, schema_data
from svfdi_stream.io.source import Recording, SampleBlock
from svfdi_stream.io.writer import write_recording

T0 = 1_000_000_000
PERIOD = 1_000_000
NAMES = ("a", "b", "c")


def _data(n=3000, p=3, seed=0):
    rng = np.random.default_rng(seed)
    return T0 + PERIOD * np.arange(n, dtype=np.int64), rng.standard_normal((n, p))


def _read(path, **kw):
    """(t, y, events, error): everything yielded, and the RecordingError if one ended the read."""
    ts, ys, events = [np.empty(0, np.int64)], [np.empty((0, 3))], []
    rec = Recording(path, **kw)
    try:
        for item in rec.blocks():
            if isinstance(item, SampleBlock):
                ts.append(item.t_ns)
                ys.append(item.y)
            else:
                events.append(item)
    except RecordingError as err:
        assert "\n" not in str(err)
        return np.concatenate(ts), np.concatenate(ys), events, err
    return np.concatenate(ts), np.concatenate(ys), events, None


def _chunks(raw: bytes) -> list[tuple[int, int, int]]:
    """(start, end, messages) of each chunk record of an intact file."""
    out = []
    pos = 8
    while pos + 9 <= len(raw):
        op, ln = struct.unpack_from("<BQ", raw, pos)
        if op == OP_CHUNK:
            body = raw[pos + 9 : pos + 9 + ln]
            _, usize, _, _, o = _chunk_header(body)
            data = zstandard.ZstdDecompressor().decompress(body[o:], max_output_size=usize)
            _, msgs, _ = split_chunk(data, _Registry())
            out.append((pos, pos + 9 + ln, sum(len(m) for m in msgs.values())))
        if op == 0x0F:  # data end
            break
        pos += 9 + ln
    return out


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A JointState recording (one message per sample) in several zstd chunks, and its samples."""
    t, y = _data()
    path = tmp_path_factory.mktemp("good") / "good.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=16_000, compression=CompressionType.ZSTD, enable_data_crcs=True)
        w.start("ros2", "test")
        sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg", cdr.JOINT_STATE_DEF.encode())
        cid = w.register_channel("/joint_states", "cdr", sid)
        for ti, data in zip(t.tolist(), cdr.encode_joint_states(t, y, NAMES), strict=True):
            w.add_message(cid, log_time=ti, publish_time=ti, data=data)
        w.finish()
    raw = path.read_bytes()
    chunks = _chunks(raw)
    assert len(chunks) >= 5 and sum(c[2] for c in chunks) == len(t)
    return raw, t, y, chunks


def _samples_before(chunks, offset: int) -> int:
    """Samples in the chunks that end before ``offset`` (all must be yielded)."""
    return sum(n for start, end, n in chunks if end <= offset)


def _check_damaged(raw, t, y, chunks, damaged: bytes, offset: int) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bad.mcap"
        path.write_bytes(damaged)
        try:
            tt, yy, _, err = _read(path)
        except RecordingError as exc:  # refused at once (nothing readable before the damage)
            assert _samples_before(chunks, offset) == 0, str(exc)
            assert str(path) in str(exc)
            return
    if err is None:  # a clean result must be the whole, unchanged recording
        np.testing.assert_array_equal(tt, t)
        np.testing.assert_array_equal(yy, y)
        return
    assert str(path) in str(err) and "damaged from byte" in str(err)
    need = _samples_before(chunks, offset)
    assert len(tt) >= need
    # what was yielded is real data, in order, up to the damage: a subsequence of the original
    idx = np.searchsorted(t, tt)
    assert (idx < len(t)).all() and (t[idx] == tt).all()
    np.testing.assert_array_equal(yy, y[idx])
    np.testing.assert_array_equal(tt[:need], t[:need])


# ---- not an MCAP at all ---------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="cannot open") as err:
        Recording(tmp_path / "nope.mcap")
    assert "nope.mcap" in str(err.value)


def test_empty_file(tmp_path):
    (tmp_path / "e.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match="e.mcap: the file is empty"):
        Recording(tmp_path / "e.mcap")


def test_not_an_mcap(tmp_path):
    (tmp_path / "x.mcap").write_text("time,y1,y2\n0,1,2\n")
    with pytest.raises(RecordingError, match="x.mcap: not an MCAP file"):
        Recording(tmp_path / "x.mcap")


def test_only_the_magic(tmp_path):
    (tmp_path / "m.mcap").write_bytes(MAGIC)
    with pytest.raises(RecordingError, match="no channels"):
        Recording(tmp_path / "m.mcap")


# ---- damaged files --------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["first chunk", "middle chunk", "summary", "last byte"])
def test_truncated(good, where):
    raw, t, y, chunks = good
    mid = chunks[len(chunks) // 2]
    offset = {"first chunk": chunks[0][0] + 100, "middle chunk": (mid[0] + mid[1]) // 2,
              "summary": chunks[-1][1] + 200, "last byte": len(raw) - 1}[where]
    _check_damaged(raw, t, y, chunks, raw[:offset], offset)


def test_truncated_mid_chunk_reports_the_offset(good, tmp_path):
    raw, t, y, chunks = good
    start, end, _ = chunks[2]
    cut = (start + end) // 2
    (tmp_path / "cut.mcap").write_bytes(raw[:cut])
    tt, yy, events, err = _read(tmp_path / "cut.mcap")
    assert f"damaged from byte {start}" in str(err) and f"ends at byte {cut}" in str(err)
    assert len(tt) == _samples_before(chunks, cut)
    np.testing.assert_array_equal(tt, t[: len(tt)])
    assert events[-1].kind == "gap"


def test_truncated_big_chunk_recovers_its_complete_zstd_blocks(tmp_path):
    """zstd decodes block by block (128 KiB): the complete blocks of a cut chunk are recovered."""
    t, y = _data(8000)
    path = tmp_path / "big.mcap"
    write_recording(path, t, y, NAMES, encoding="ros2-jointstate")
    raw = path.read_bytes()
    (start, end, n), *_ = _chunks(raw)
    cut = start + (end - start) * 3 // 4
    (tmp_path / "cut.mcap").write_bytes(raw[:cut])
    tt, yy, _, err = _read(tmp_path / "cut.mcap")
    assert f"damaged from byte {start}" in str(err) and "messages of it recovered" in str(err)
    assert 0 < len(tt) < n
    np.testing.assert_array_equal(yy, y[: len(tt)])


def test_unfinished_recording(tmp_path):
    """A logger killed before finish(): the chunks already flushed are all read."""
    t, y = _data(2000)
    path = tmp_path / "unfinished.mcap"
    f = open(path, "wb")  # noqa: SIM115
    w = Writer(f, chunk_size=8000)
    w.start()
    sid = w.register_schema(SAMPLE_BATCH, "protobuf", schema_data(SAMPLE_BATCH))
    cid = w.register_channel("/y", "protobuf", sid)
    for k in range(0, 2000, 10):
        w.add_message(cid, log_time=int(t[k]), publish_time=int(t[k]),
                      data=encode_sample_batch(int(t[k]), PERIOD, NAMES, y[k : k + 10]))
    f.close()  # no finish()
    tt, yy, _, err = _read(path)
    assert "without a footer" in str(err)
    assert 1000 < len(tt) < 2000
    np.testing.assert_array_equal(yy, y[: len(tt)])


def test_flipped_byte_inside_a_chunk(good, tmp_path):
    raw, t, y, chunks = good
    start, end, n = chunks[1]
    bad = bytearray(raw)
    bad[(start + end) // 2] ^= 0x40
    (tmp_path / "flip.mcap").write_bytes(bytes(bad))
    tt, yy, events, err = _read(tmp_path / "flip.mcap")
    assert f"damaged from byte {start}" in str(err)
    # everything outside the bad chunk is read, and a gap marks the hole
    assert len(tt) == len(t) - n
    assert any(e.kind == "gap" and "unreadable" in e.message for e in events)
    keep = np.r_[0 : chunks[0][2], chunks[0][2] + n : len(t)]
    np.testing.assert_array_equal(tt, t[keep])
    np.testing.assert_array_equal(yy, y[keep])


def test_flipped_byte_inside_an_uncompressed_chunk_is_caught_by_its_crc(tmp_path):
    t, y = _data(500)
    path = tmp_path / "u.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, chunk_size=4000)
        w.start()
        sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg", cdr.JOINT_STATE_DEF.encode())
        cid = w.register_channel("/js", "cdr", sid)
        for ti, data in zip(t.tolist(), cdr.encode_joint_states(t, y, NAMES), strict=True):
            w.add_message(cid, log_time=ti, publish_time=ti, data=data)
        w.finish()
    raw = bytearray(path.read_bytes())
    i = raw.index(np.float64(y[200, 1]).tobytes())  # a sample value inside a chunk
    raw[i] ^= 0x01
    path.write_bytes(bytes(raw))
    _, yy, _, err = _read(path)
    assert "fails its CRC check" in str(err)
    assert not np.isin(yy[:, 1], [y[200, 1]]).any() or len(yy) < len(y)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(0.0, 1.0))
def test_fuzz_truncation(good, frac):
    raw, t, y, chunks = good
    offset = int(frac * (len(raw) - 1))
    _check_damaged(raw, t, y, chunks, raw[:offset], offset)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(0.0, 1.0), bit=st.integers(0, 7))
def test_fuzz_byte_flip(good, frac, bit):
    raw, t, y, chunks = good
    offset = int(frac * (len(raw) - 1))
    bad = bytearray(raw)
    bad[offset] ^= 1 << bit
    _check_damaged(raw, t, y, chunks, bytes(bad), offset)


# ---- recordings that are intact but do not hold what is asked ------------------------------------


def _with_channel(path, topic, message_encoding, schema_name, schema_encoding, payloads):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(schema_name, schema_encoding, b"x") if schema_name else 0
        cid = w.register_channel(topic, message_encoding, sid)
        for k, data in enumerate(payloads):
            w.add_message(cid, log_time=T0 + k * PERIOD, publish_time=T0 + k * PERIOD, data=data)
        w.finish()


def test_unknown_message_encoding(tmp_path):
    path = tmp_path / "cbor.mcap"
    _with_channel(path, "/y", "cbor", "Thing", "cddl", [b"\x01"])
    with pytest.raises(RecordingError, match=r"no topic in a supported encoding .*topics: /y \(cbor, Thing\)"):
        Recording(path)
    with pytest.raises(RecordingError, match="topic /y: unsupported message encoding 'cbor'"):
        Recording(path, topic="/y")


def test_foreign_protobuf_schema(tmp_path):
    path = tmp_path / "pb.mcap"
    _with_channel(path, "/pose", "protobuf", "foxglove.PoseInFrame", "protobuf", [b""])
    with pytest.raises(RecordingError, match="unsupported message encoding 'protobuf' with schema 'foxglove"):
        Recording(path, topic="/pose")


def test_topic_missing(tmp_path):
    t, y = _data(50)
    write_recording(tmp_path / "r.mcap", t, y, NAMES)
    with pytest.raises(RecordingError, match=r"topic /nope: no such topic; topics: /plant/outputs"):
        Recording(tmp_path / "r.mcap", topic="/nope")


def test_field_missing(tmp_path):
    t, y = _data(50)
    write_recording(tmp_path / "js.mcap", t, y, NAMES, encoding="ros2-jointstate")
    with pytest.raises(RecordingError, match="field accel: no field 'accel' in sensor_msgs/msg/JointState"):
        Recording(tmp_path / "js.mcap", field="accel")
    with pytest.raises(RecordingError, match="field velocity: .*velocity is empty for 3 channels"):
        Recording(tmp_path / "js.mcap", field="velocity")
    write_recording(tmp_path / "j.mcap", t, y, NAMES, encoding="json")
    with pytest.raises(RecordingError, match="field temperature: .*no field 'temperature'"):
        Recording(tmp_path / "j.mcap", field="temperature")
    write_recording(tmp_path / "b.mcap", t, y, NAMES)
    with pytest.raises(RecordingError, match="field position: no field 'position' in svfdi.SampleBatch"):
        Recording(tmp_path / "b.mcap", field="position")


@pytest.mark.parametrize("encoding", ["batch", "ros2-jointstate", "json"])
def test_zero_length_messages(tmp_path, encoding):
    t, y = _data(40)
    good_path = tmp_path / "g.mcap"
    write_recording(good_path, t, y, NAMES, encoding=encoding, batch_size=10)
    from mcap.reader import make_reader

    with open(good_path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        msgs = [(m.log_time, m.data) for _, _, m in r.iter_messages()]
    ch = next(iter(summary.channels.values()))
    schema = summary.schemas[ch.schema_id]
    path = tmp_path / "z.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(schema.name, schema.encoding, schema.data)
        cid = w.register_channel(ch.topic, ch.message_encoding, sid, ch.metadata)
        for k, (lt, data) in enumerate(msgs):
            w.add_message(cid, log_time=lt, publish_time=lt, data=data)
            if k == 1:
                w.add_message(cid, log_time=lt + 1, publish_time=lt + 1, data=b"")
        w.finish()
    tt, yy, events, err = _read(path)
    assert err is None
    np.testing.assert_array_equal(yy, y)
    assert any("1 empty messages skipped" in e.message for e in events)
    _with_channel(tmp_path / "all.mcap", ch.topic, ch.message_encoding, schema.name, schema.encoding, [b""] * 5)
    with pytest.raises(RecordingError, match="all 5 messages are empty"):
        Recording(tmp_path / "all.mcap")


def test_channel_count_changes_between_messages(tmp_path):
    t, y = _data(40, p=4)
    payloads = [encode_sample_batch(int(t[0]), PERIOD, NAMES, y[:10, :3]),
                encode_sample_batch(int(t[10]), PERIOD, (*NAMES, "d"), y[10:20])]
    path = tmp_path / "c.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(SAMPLE_BATCH, "protobuf", schema_data(SAMPLE_BATCH))
        cid = w.register_channel("/y", "protobuf", sid)
        for k, data in enumerate(payloads):
            w.add_message(cid, log_time=int(t[10 * k]), publish_time=int(t[10 * k]), data=data)
        w.finish()
    tt, yy, _, err = _read(path)
    assert len(tt) == 10  # the first message came through
    assert "field channels" in str(err) and "has 4 channels, earlier messages 3" in str(err)


def test_values_not_a_multiple_of_the_channels(tmp_path):
    path = tmp_path / "v.mcap"
    _with_channel(path, "/y", "protobuf", SAMPLE_BATCH, "protobuf",
                  [encode_sample_batch(T0, PERIOD, NAMES, np.arange(7.0))])
    with pytest.raises(RecordingError, match="field values: .*7 values, not a multiple of 3 channels"):
        Recording(path)


def test_garbage_payloads(tmp_path):
    path = tmp_path / "pb.mcap"
    _with_channel(path, "/y", "protobuf", SAMPLE_BATCH, "protobuf", [b"\xff\xff\xff"])
    with pytest.raises(RecordingError, match="topic /y: message at log time .* is not a SampleBatch"):
        Recording(path)
    _with_channel(path, "/y", "cdr", "sensor_msgs/msg/JointState", "ros2msg", [b"\x00\x01\x00\x00\x05"])
    with pytest.raises(RecordingError, match="not a valid ros2-jointstate CDR message"):
        Recording(path)
    _with_channel(path, "/y", "json", "", "", [b"[1, 2"])
    with pytest.raises(RecordingError, match="is not JSON"):
        Recording(path)
    _with_channel(path, "/y", "json", "", "", [b'{"channels": ["a"], "values": ["x"]}'])
    with pytest.raises(RecordingError, match="field values: .*not numbers"):
        Recording(path)


def test_nan_inf_samples_pass_with_a_warning(tmp_path):
    t, y = _data(100)
    y[3] = [np.nan, np.inf, -np.inf]
    write_recording(tmp_path / "n.mcap", t, y, NAMES)
    _, yy, events, err = _read(tmp_path / "n.mcap")
    assert err is None and np.isnan(yy[3, 0]) and np.isinf(yy[3, 1:]).all()
    assert [e.kind for e in events] == ["warning"] and "1 samples with NaN or inf" in events[0].message


def test_time_going_backwards(tmp_path):
    t, y = _data(100)
    t = t.copy()
    t[60:] -= 30 * PERIOD
    path = tmp_path / "back.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg", cdr.JOINT_STATE_DEF.encode())
        cid = w.register_channel("/js", "cdr", sid)
        for ti, data in zip(t.tolist(), cdr.encode_joint_states(t, y, NAMES), strict=True):
            w.add_message(cid, log_time=ti, publish_time=ti, data=data)
        w.finish()
    tt, _, events, err = _read(path)
    assert err is None and len(tt) == 100
    assert [e.kind for e in events] == ["gap"] and "backwards by 29000000 ns" in events[0].message
