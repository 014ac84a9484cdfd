"""Sources: every input encoding reads back exactly; time-stamp problems become events."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from svfdi_stream.errors import RecordingError
from svfdi_stream.io import cdr
from svfdi_stream.io.decode import ENCODINGS
from svfdi_stream.io.schema import SAMPLE_BATCH, encode_sample_batch, schema_data
from svfdi_stream.io.source import Recording, SampleBlock
from svfdi_stream.io.writer import write_recording
from svfdi_stream.results import StreamEvent

T0 = 1_700_000_000_123_456_789
PERIOD = 10_000_000
NAMES = ("q1", "q2", "q3")


def _signal(n: int, p: int = 3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return T0 + PERIOD * np.arange(n, dtype=np.int64), rng.standard_normal((n, p))


def _split(items) -> tuple[np.ndarray, np.ndarray, list[StreamEvent]]:
    ts, ys, ev = [], [], []
    for it in items:
        if isinstance(it, SampleBlock):
            assert (np.diff(it.t_ns) > 0).all()
            ts.append(it.t_ns)
            ys.append(it.y)
        else:
            ev.append(it)
    return np.concatenate(ts), np.concatenate(ys), ev


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_round_trip_exact(tmp_path, encoding):
    t, y = _signal(1234)
    y[5, 1] = 1e-300
    y[6, 2] = -0.0
    path = tmp_path / f"{encoding}.mcap"
    write_recording(path, t, y, NAMES, encoding=encoding, batch_size=100)
    rec = Recording(path)
    assert (rec.topic, rec.encoding, rec.channels, rec.period_ns) == ("/plant/outputs", encoding, NAMES, PERIOD)
    tt, yy, ev = rec.read_all()
    assert ev == []
    assert tt.dtype == np.int64 and yy.dtype == np.float64
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(yy, y)
    assert np.signbit(yy[6, 2])


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_any_block_size_gives_the_same_samples(tmp_path, encoding):
    t, y = _signal(777, p=2)
    path = tmp_path / "r.mcap"
    write_recording(path, t, y, ("a", "b"), encoding=encoding, batch_size=64)
    rec = Recording(path)
    for bs in (1, 13, 500, 100_000):
        blocks = [b for b in rec.blocks(block_size=bs) if isinstance(b, SampleBlock)]
        assert max(len(b) for b in blocks) <= bs
        tt, yy, _ = _split(blocks)
        np.testing.assert_array_equal(tt, t)
        np.testing.assert_array_equal(yy, y)


def test_irregular_batch_times_are_kept(tmp_path):
    t, y = _signal(300)
    t = t + np.random.default_rng(1).integers(-PERIOD // 5, PERIOD // 5, t.size)  # jitter within tolerance
    path = tmp_path / "jitter.mcap"
    write_recording(path, t, y, NAMES)
    tt, yy, ev = Recording(path).read_all()
    np.testing.assert_array_equal(tt, t)
    assert ev == []


# ---- a ROS 2 JointState recording made with mcap_ros2's own writer, as a robot would -------------


def _robot_bag(path, n=500, field_values=None):
    """JointState at 100 Hz with names, all three arrays, header stamps, jittered log times, other topics."""
    rng = np.random.default_rng(7)
    pos = rng.standard_normal((n, 3))
    vel = rng.standard_normal((n, 3))
    eff = rng.standard_normal((n, 3))
    stamps = T0 + PERIOD * np.arange(n, dtype=np.int64)
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        js = w.register_msgdef("sensor_msgs/msg/JointState", cdr.JOINT_STATE_DEF)
        tf = w.register_msgdef("std_msgs/msg/String", "string data\n")
        for k in range(n):
            s = int(stamps[k])
            msg = {
                "header": {"stamp": {"sec": s // 10**9, "nanosec": s % 10**9}, "frame_id": "base_link"},
                "name": list(NAMES),
                "position": pos[k].tolist(),
                "velocity": vel[k].tolist(),
                "effort": eff[k].tolist(),
            }
            log_time = s + int(rng.integers(50_000, 400_000))  # transport delay
            w.write_message("/joint_states", js, msg, log_time=log_time, sequence=k)
            if k % 10 == 0:
                w.write_message("/rosout_text", tf, {"data": f"tick {k}"}, log_time=log_time)
        w.finish()
    return stamps, pos, vel, eff


def test_jointstate_from_mcap_ros2_writer(tmp_path):
    path = tmp_path / "robot.mcap"
    stamps, pos, vel, eff = _robot_bag(path)
    rec = Recording(path)  # /rosout_text is not plant output: the topic is found
    assert (rec.topic, rec.encoding, rec.channels, rec.period_ns) == ("/joint_states", "ros2-jointstate", NAMES, PERIOD)
    tt, yy, ev = rec.read_all()
    assert ev == []
    np.testing.assert_array_equal(tt, stamps)  # header stamps, not the jittered log times
    np.testing.assert_array_equal(yy, pos)
    for field, want in (("velocity", vel), ("effort", eff)):
        _, yy, _ = Recording(path, field=field).read_all()
        np.testing.assert_array_equal(yy, want)


def test_jointstate_decoder_matches_mcap_ros2(tmp_path):
    path = tmp_path / "robot.mcap"
    _robot_bag(path, n=50)
    with open(path, "rb") as f:
        ref = [
            (d.header.stamp.sec * 10**9 + d.header.stamp.nanosec, list(d.position))
            for _, ch, _, d in make_reader(f, decoder_factories=[Ros2DecoderFactory()]).iter_decoded_messages()
            if ch.topic == "/joint_states"
        ]
    tt, yy, _ = Recording(path).read_all()
    assert tt.tolist() == [r[0] for r in ref]
    assert yy.tolist() == [r[1] for r in ref]


def test_channel_selection_by_name(tmp_path):
    path = tmp_path / "robot.mcap"
    _, pos, _, _ = _robot_bag(path, n=40)
    rec = Recording(path, channels=["q3", "q1"])
    assert rec.channels == ("q3", "q1")
    _, yy, _ = rec.read_all()
    np.testing.assert_array_equal(yy, pos[:, [2, 0]])
    with pytest.raises(RecordingError, match="no channel q9"):
        Recording(path, channels=["q9"])


def test_jointstate_names_changing_in_odd_messages(tmp_path):
    """Messages that do not fit the first message's layout are parsed one by one, and checked."""
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        js = w.register_msgdef("sensor_msgs/msg/JointState", cdr.JOINT_STATE_DEF)
        for k in range(20):
            frame = "odd" if k == 7 else "base"  # a different frame id changes the layout
            msg = {"header": {"stamp": {"sec": 1, "nanosec": k * 1000}, "frame_id": frame},
                   "name": ["a", "b"], "position": [k, -k], "velocity": [], "effort": []}
            w.write_message("/js", js, msg, log_time=10**9 + k * 1000)
        w.write_message("/js", js, {"header": {"stamp": {"sec": 1, "nanosec": 99_000}, "frame_id": "base"},
                                    "name": ["a", "c"], "position": [0, 0], "velocity": [], "effort": []},
                        log_time=10**9 + 99_000)
        w.finish()
    rec = Recording(path)
    items = rec.blocks()
    with pytest.raises(RecordingError, match="channel names change"):
        got = []
        for it in items:
            got.append(it)
    tt, yy, _ = _split(got)
    assert yy[:, 0].tolist() == list(range(20))


def _array_bag(path, label: str, metadata: dict | None = None, n: int = 30):
    """Float64MultiArray written by mcap_ros2 (the dimension label carries names or not)."""
    y = np.random.default_rng(3).standard_normal((n, 3))
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        s = w.register_msgdef("std_msgs/msg/Float64MultiArray", cdr.FLOAT64_MULTI_ARRAY_DEF)
        if metadata:  # mcap_ros2 cannot set channel metadata: register the channel on the inner writer
            w._channel_ids["/arr"] = w._writer.register_channel("/arr", "cdr", s.id, metadata)
        for k in range(n):
            msg = {"layout": {"dim": [{"label": label, "size": 3, "stride": 3}], "data_offset": 0},
                   "data": y[k].tolist()}
            w.write_message("/arr", s, msg, log_time=T0 + k * PERIOD)
        w.finish()
    return y


def test_float64_multi_array_names(tmp_path):
    y = _array_bag(tmp_path / "a.mcap", "x,y,z")
    rec = Recording(tmp_path / "a.mcap")
    assert rec.channels == ("x", "y", "z") and rec.encoding == "ros2-array"
    np.testing.assert_array_equal(rec.read_all()[1], y)

    _array_bag(tmp_path / "b.mcap", "joints", {"channels": "u,v,w"})
    assert Recording(tmp_path / "b.mcap").channels == ("u", "v", "w")

    _array_bag(tmp_path / "c.mcap", "joints")
    with pytest.raises(RecordingError, match="without channel names") as err:
        Recording(tmp_path / "c.mcap")
    assert "topic /arr" in str(err.value)
    rec = Recording(tmp_path / "c.mcap", channels=["a", "b", "c"])
    assert rec.channels == ("a", "b", "c")
    np.testing.assert_array_equal(rec.read_all()[1], y)


# ---- time stamps ---------------------------------------------------------------------------------


def _write_times(path, t, y, encoding="ros2-jointstate"):
    """Like write_recording, but without its checks, so that bad time stamps can be written."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        if encoding == "batch":
            sid = w.register_schema(SAMPLE_BATCH, "protobuf", schema_data(SAMPLE_BATCH))
            cid = w.register_channel("/y", "protobuf", sid)
            names = NAMES[: y.shape[1]]
            payloads = [encode_sample_batch(int(ti), PERIOD, names, yi[None]) for ti, yi in zip(t, y, strict=True)]
        else:
            sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg", cdr.JOINT_STATE_DEF.encode())
            cid = w.register_channel("/y", "cdr", sid)
            payloads = cdr.encode_joint_states(t, y, NAMES[: y.shape[1]])
        for ti, data in zip(t.tolist(), payloads, strict=True):
            w.add_message(cid, log_time=max(ti, 0), data=data, publish_time=max(ti, 0))
        w.finish()


@pytest.mark.parametrize("encoding", ["ros2-jointstate", "batch"])
def test_gap_splits_blocks_without_interpolation(tmp_path, encoding):
    t, y = _signal(200, p=2)
    t[120:] += 5 * PERIOD  # 5 samples missing
    _write_times(tmp_path / "g.mcap", t, y, encoding)
    rec = Recording(tmp_path / "g.mcap")
    items = list(rec.blocks())
    kinds = [type(i).__name__ if isinstance(i, SampleBlock) else i.kind for i in items]
    assert kinds == ["SampleBlock", "gap", "SampleBlock"]
    assert items[1].t_ns == t[120] and "6.0 periods" in items[1].message
    tt, yy, _ = _split(items)
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(yy, y)


def test_duplicate_stamps_dropped_with_a_warning(tmp_path):
    t, y = _signal(50, p=2)
    t = np.insert(t, 10, t[10])
    y = np.insert(y, 10, [9.0, 9.0], axis=0)
    _write_times(tmp_path / "d.mcap", t, y)
    tt, yy, ev = Recording(tmp_path / "d.mcap").read_all()
    assert [e.kind for e in ev] == ["warning"] and "repeated time stamp" in ev[0].message
    assert len(tt) == 50 and (np.diff(tt) > 0).all()


def test_backwards_time_is_a_gap(tmp_path):
    t, y = _signal(60, p=2)
    t[30:] -= 100 * PERIOD  # a clock reset
    _write_times(tmp_path / "b.mcap", t, y)
    items = list(Recording(tmp_path / "b.mcap").blocks())
    gaps = [i for i in items if isinstance(i, StreamEvent)]
    assert [g.kind for g in gaps] == ["gap"] and "backwards" in gaps[0].message
    tt, _, _ = _split(items)
    np.testing.assert_array_equal(tt, t)


def test_irregular_sampling_warned(tmp_path):
    t, y = _signal(60, p=2)
    t = np.insert(t, 20, t[19] + PERIOD // 5)  # an extra sample: intervals of 0.2 and 0.8 periods
    y = np.insert(y, 20, y[19], axis=0)
    _write_times(tmp_path / "i.mcap", t, y)
    _, _, ev = Recording(tmp_path / "i.mcap").read_all()
    assert [e.kind for e in ev] == ["warning"] and "irregular sampling" in ev[0].message


def test_nan_and_inf_pass_through_with_a_warning(tmp_path):
    t, y = _signal(100, p=3)
    y[10, 0] = np.nan
    y[50, 2] = np.inf
    path = tmp_path / "n.mcap"
    write_recording(path, t, y, NAMES, encoding="json")
    tt, yy, ev = Recording(path).read_all()
    assert np.isnan(yy[10, 0]) and np.isposinf(yy[50, 2])
    np.testing.assert_array_equal(np.isfinite(yy), np.isfinite(y))
    assert ev and all(e.kind == "warning" and "NaN or inf" in e.message for e in ev)


# ---- topics, streams, file layouts -------------------------------------------------------------


def test_topic_choice(tmp_path):
    t, y = _signal(20)
    path = tmp_path / "two.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(SAMPLE_BATCH, "protobuf", schema_data(SAMPLE_BATCH))
        for topic in ("/left", "/right"):
            cid = w.register_channel(topic, "protobuf", sid)
            w.add_message(cid, log_time=T0, publish_time=T0, data=encode_sample_batch(T0, PERIOD, NAMES, y))
        w.finish()
    with pytest.raises(RecordingError, match="2 topics hold plant outputs, choose one: /left, /right"):
        Recording(path)
    assert Recording(path, topic="/right").topic == "/right"


def test_unchunked_and_interleaved_files(tmp_path):
    t, y = _signal(300, p=3)
    payloads = cdr.encode_joint_states(t, y, NAMES)
    for chunking in (True, False):
        path = tmp_path / f"u{chunking}.mcap"
        with open(path, "wb") as f:
            w = Writer(f, use_chunking=chunking, chunk_size=4000)
            w.start()
            sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg", cdr.JOINT_STATE_DEF.encode())
            cid = w.register_channel("/js", "cdr", sid)
            other = w.register_channel("/other", "json", 0)
            for k, (ti, data) in enumerate(zip(t.tolist(), payloads, strict=True)):
                w.add_message(cid, log_time=ti, data=data, publish_time=ti)
                if k % 3 == 0:
                    w.add_message(other, log_time=ti, data=b"{}", publish_time=ti)
            w.finish()
        tt, yy, ev = Recording(path, topic="/js").read_all()
        np.testing.assert_array_equal(tt, t)
        np.testing.assert_array_equal(yy, y)
        assert ev == []


def test_from_stream(tmp_path):
    t, y = _signal(2000, p=3)
    path = tmp_path / "s.mcap"
    write_recording(path, t, y, NAMES, encoding="ros2-jointstate")
    stream = io.BytesIO(path.read_bytes())
    stream.seekable = lambda: False  # a pipe
    rec = Recording.from_stream(stream)
    assert (rec.path, rec.encoding, rec.channels, rec.period_ns) == ("<stdin>", "ros2-jointstate", NAMES, PERIOD)
    tt, yy, _ = rec.read_all()
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(yy, y)
    with pytest.raises(RecordingError, match="only once"):
        list(rec.blocks())
