"""Schemas, the recording writer (read back by mcap's own readers) and the output recording sink."""

from __future__ import annotations

import os
import re
import signal
from importlib import resources

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as PbDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from svfdi_stream import __version__
from svfdi_stream.errors import ConfigError
from svfdi_stream.io import schema
from svfdi_stream.io.decode import ENCODINGS
from svfdi_stream.io.writer import OutputRecording, read_output, signals_to_interrupt, write_recording
from svfdi_stream.results import AlarmEvent, Hypothesis, StreamEvent, WindowBatch

F = descriptor_pb2.FieldDescriptorProto
_TYPES = {"int64": F.TYPE_INT64, "double": F.TYPE_DOUBLE, "string": F.TYPE_STRING, "sfixed64": F.TYPE_SFIXED64,
          "bool": F.TYPE_BOOL}


def _proto_fields(text: str) -> dict[str, list[tuple]]:
    """Messages of a .proto file: name -> [(field, number, type, repeated, packed)] (a small parser)."""
    text = re.sub(r"//[^\n]*", "", text)
    out = {}
    for name, body in re.findall(r"message\s+(\w+)\s*\{([^}]*)\}", text):
        fields = []
        for m in re.finditer(r"(repeated\s+)?([\w.]+)\s+(\w+)\s*=\s*(\d+)\s*(\[[^\]]*\])?\s*;", body):
            rep, ftype, fname, num, opts = m.groups()
            fields.append((fname, int(num), ftype, bool(rep), "packed = true" in (opts or "")))
        out[name] = fields
    return out


def _descriptor_fields(fdp) -> dict[str, list[tuple]]:
    out = {}
    for msg in fdp.message_type:
        rows = []
        for f in msg.field:
            ftype = f.type_name.lstrip(".").removeprefix(fdp.package + ".") if f.type_name else next(
                k for k, v in _TYPES.items() if v == f.type)
            rows.append((f.name, f.number, ftype, f.label == F.LABEL_REPEATED, f.options.packed))
        out[msg.name] = rows
    return out


@pytest.mark.parametrize(("proto", "build"), [("sample_batch.proto", schema.sample_batch_file),
                                              ("outputs.proto", schema.outputs_file)])
def test_shipped_proto_matches_the_descriptor(proto, build):
    text = resources.files("svfdi_stream.io").joinpath(proto).read_text()
    parsed = _proto_fields(text)
    fdp = build()
    assert re.search(r"package\s+(\w+);", text).group(1) == fdp.package
    assert parsed == _descriptor_fields(fdp)
    assert "SampleBatch" in parsed or "Window" in parsed


@settings(max_examples=40, deadline=None)
@given(
    t0=st.integers(-(2**62), 2**62), period=st.integers(0, 2**40), n=st.integers(0, 5), p=st.integers(1, 4),
    explicit=st.booleans(), data=st.data(),
)
def test_sample_batch_wire_codec_matches_protobuf(t0, period, n, p, explicit, data):
    vals = np.array(data.draw(st.lists(st.floats(allow_nan=False, width=64), min_size=n * p, max_size=n * p)))
    times = np.array(data.draw(st.lists(st.integers(-(2**63), 2**63 - 1), min_size=n, max_size=n)), np.int64)
    names = [f"ch{i}" for i in range(p)]
    Batch = schema.message_class(schema.SAMPLE_BATCH)
    ref = Batch(t0_ns=t0, period_ns=period, channels=names, values=vals.tolist(),
                t_ns=times.tolist() if explicit else [])
    raw = schema.encode_sample_batch(t0, period, names, vals, times if explicit else None)
    assert raw == ref.SerializeToString()
    d_t0, d_period, d_names, d_vals, d_t = schema.decode_sample_batch(raw)
    assert (d_t0, d_period, d_names) == (t0, period, names)
    np.testing.assert_array_equal(d_vals, vals)
    if explicit and n:
        np.testing.assert_array_equal(d_t, times)
    else:
        assert d_t is None


def _data(n=500, p=3):
    rng = np.random.default_rng(5)
    return 10**18 + 2_500_000 * np.arange(n, dtype=np.int64), rng.standard_normal((n, p))


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_recording_is_readable_by_mcap_and_well_formed(tmp_path, encoding):
    t, y = _data()
    path = tmp_path / "r.mcap"
    write_recording(path, t, y, ["x", "y", "z"], encoding=encoding, metadata={"plant": "chain4"}, batch_size=50)
    factories = [PbDecoderFactory(), Ros2DecoderFactory()]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=factories)
        header = reader.get_header()
        summary = reader.get_summary()
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        assert [m.metadata for m in reader.iter_metadata()] == [{"plant": "chain4"}]
        (channel,) = summary.channels.values()
        decoded = list(reader.iter_decoded_messages()) if encoding != "json" else None
        f.seek(0)
        msgs = list(make_reader(f).iter_messages())
    assert all(m.publish_time == m.log_time for _, _, m in msgs)
    expected_messages = {"batch": 10, "json": 10}.get(encoding, 500)
    assert len(msgs) == expected_messages
    if encoding.startswith("ros2"):
        assert header.profile == "ros2" and "offered_qos_profiles" in channel.metadata
    if encoding == "ros2-jointstate":
        d = decoded[7].decoded_message
        assert list(d.name) == ["x", "y", "z"] and list(d.position) == y[7].tolist()
        assert d.header.stamp.sec * 10**9 + d.header.stamp.nanosec == t[7]
        assert list(d.velocity) == [] and list(d.effort) == []
    elif encoding == "ros2-array":
        d = decoded[3].decoded_message
        assert list(d.data) == y[3].tolist() and d.layout.dim[0].label == "x,y,z"
        assert channel.metadata["channels"] == "x,y,z"
    elif encoding == "batch":
        d = decoded[1].decoded_message
        assert d.t0_ns == t[50] and d.period_ns == 2_500_000 and list(d.values) == y[50:100].ravel().tolist()
        assert list(d.t_ns) == []


def test_write_recording_validates(tmp_path):
    t, y = _data(10)
    with pytest.raises(ConfigError, match="encoding"):
        write_recording(tmp_path / "a.mcap", t, y, "abc", encoding="csv")
    with pytest.raises(ConfigError, match="shape"):
        write_recording(tmp_path / "a.mcap", t, y[:, :2], "abc")
    with pytest.raises(ConfigError, match="increasing"):
        write_recording(tmp_path / "a.mcap", t[::-1], y, "abc")
    with pytest.raises(ConfigError, match="unique"):
        write_recording(tmp_path / "a.mcap", t, y, "aab")


# ---- output recording ---------------------------------------------------------------------------


def _windows(n=50, r=3, params=("k1", "k2"), start=0):
    rng = np.random.default_rng(start)
    return WindowBatch(
        t_ns=10**9 + 10**7 * np.arange(start, start + n, dtype=np.int64), index=np.arange(start, start + n),
        sigma=rng.random((n, r)), statistic=rng.random(n), threshold=np.full(n, 0.9),
        alarm=rng.random(n) > 0.5, scores=rng.random((n, len(params))), parameters=params)


RAISE = AlarmEvent("raised", 10**9 + 10**8, 10, 2.5, 0.9, onset_ns=10**9 + 5 * 10**7,
                   isolation=(Hypothesis("k2", 0.8, -0.05), Hypothesis("k1", 0.1, 0.01)))
CLEAR = AlarmEvent("cleared", 10**9 + 3 * 10**8, 30, 0.5, 0.9, isolation=(Hypothesis("k2", 0.7, -0.04),))


def test_output_round_trip(tmp_path):
    path = tmp_path / "out.mcap"
    a, b = _windows(), _windows(start=50)
    meta = {"config": {"rows": 10, "cols": 100}, "signature_sha256": "ab12"}
    with OutputRecording(path, channels=["y0", "y1"], rank=3, parameters=["k1", "k2"], metadata=meta) as out:
        out.on_samples(np.arange(10), np.zeros((10, 2)))
        out.on_windows(a)
        out.on_event(RAISE)
        out.on_event(StreamEvent("gap", 10**9 + 2 * 10**8, "gap of 3.0 periods; windows restart"))
        out.on_windows(b)
        out.on_event(CLEAR)
        out.on_windows(WindowBatch.empty(3, ("k1", "k2")))
    got = read_output(path)
    for name in ("t_ns", "index", "sigma", "statistic", "threshold", "alarm", "scores"):
        np.testing.assert_array_equal(getattr(got.windows, name), np.concatenate([getattr(a, name), getattr(b, name)]))
    assert got.windows.parameters == ("k1", "k2")
    assert got.alarms == [RAISE, CLEAR]
    assert got.events == [StreamEvent("gap", 10**9 + 2 * 10**8, "gap of 3.0 periods; windows restart")]
    levels = [(e["level"], e["name"]) for e in got.log]
    assert levels == [(3, "svfdi.monitor"), (2, "svfdi.input"), (2, "svfdi.monitor")]  # WARNING, INFO, INFO
    assert "alarm raised" in got.log[0]["message"] and "k2 -5.0%" in got.log[0]["message"]
    assert got.metadata["svfdi"]["version"] == __version__
    assert got.metadata["svfdi"]["signature_sha256"] == "ab12"
    assert got.metadata["svfdi"]["config"] == '{"rows": 10, "cols": 100}'
    assert got.metadata["svfdi.status"]["status"] == "completed"
    assert got.metadata["svfdi.status"]["windows"] == "100"


def test_output_is_foxglove_shaped(tmp_path):
    """foxglove.Log with its own schema; windows carry a google.protobuf.Timestamp; zstd chunks."""
    path = tmp_path / "out.mcap"
    with OutputRecording(path, channels=["y0"], rank=3, parameters=["k1", "k2"]) as out:
        out.on_windows(_windows(5))
        out.on_event(RAISE)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[PbDecoderFactory()])
        summary = reader.get_summary()
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        by_topic = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        assert by_topic == {"/svfdi/windows": "svfdi.Window", "/svfdi/alarms": "svfdi.Alarm",
                            "/svfdi/log": "foxglove.Log", "/svfdi/events": "svfdi.StreamEvent"}
        msgs = {ch.topic: d for _, ch, _, d in reader.iter_decoded_messages()}
    assert msgs["/svfdi/log"].level == 3 and msgs["/svfdi/log"].timestamp.seconds == 1
    assert msgs["/svfdi/windows"].timestamp.nanos == 4 * 10**7
    assert len(msgs["/svfdi/alarms"].isolation) == 2


def test_output_finished_on_exception_and_interrupt(tmp_path):
    for exc, status in ((ValueError("bad input"), "failed"), (KeyboardInterrupt(), "interrupted")):
        path = tmp_path / f"{status}.mcap"
        with pytest.raises(type(exc)):
            with OutputRecording(path, channels=["y0"], rank=3, parameters=["k1", "k2"]) as out:
                out.on_windows(_windows(20))
                raise exc
        got = read_output(path)  # the seeking reader needs a finished file
        assert len(got.windows) == 20 and got.metadata["svfdi.status"]["status"] == status


def test_close_is_idempotent_and_unclosed_outputs_are_finished(tmp_path):
    out = OutputRecording(tmp_path / "a.mcap", channels=["y0"], rank=3, parameters=["k1", "k2"])
    out.on_windows(_windows(3))
    out.close()
    out.close()
    assert out.closed and len(read_output(tmp_path / "a.mcap").windows) == 3
    dropped = OutputRecording(tmp_path / "b.mcap", channels=["y0"], rank=3, parameters=["k1", "k2"])
    dropped.on_windows(_windows(4))
    del dropped  # the finalizer finishes the file
    got = read_output(tmp_path / "b.mcap")
    assert len(got.windows) == 4 and got.metadata["svfdi.status"]["status"] == "finished without close()"


def test_sigterm_becomes_a_clean_finish(tmp_path):
    path = tmp_path / "term.mcap"
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt):
        with signals_to_interrupt(), OutputRecording(path, channels=["y0"], rank=3, parameters=["k1", "k2"]) as out:
            out.on_windows(_windows(7))
            os.kill(os.getpid(), signal.SIGTERM)
            pytest.fail("SIGTERM did not interrupt")
    assert signal.getsignal(signal.SIGTERM) is before
    got = read_output(path)
    assert len(got.windows) == 7 and got.metadata["svfdi.status"]["status"] == "interrupted"


def test_output_carries_hankel_sigma_and_counts_nan_windows(tmp_path):
    """hankel_sigma round-trips per window; windows with a NaN statistic (a gap in the data) are counted."""
    path = tmp_path / "out.mcap"
    a = _windows()
    hs = np.sort(np.random.default_rng(3).random((50, 4)), axis=1)[:, ::-1]
    hs[7] = np.nan
    stat = a.statistic.copy()
    stat[[7, 8]] = np.nan
    a = WindowBatch(t_ns=a.t_ns, index=a.index, sigma=a.sigma, statistic=stat, threshold=a.threshold,
                    alarm=a.alarm, scores=a.scores, parameters=a.parameters, hankel_sigma=hs)
    with OutputRecording(path, channels=["y0", "y1"], rank=3, parameters=["k1", "k2"], hankel_rank=4) as out:
        out.on_windows(a)
    got = read_output(path)
    np.testing.assert_array_equal(got.windows.hankel_sigma, hs)
    assert got.metadata["svfdi.status"]["nan_windows"] == "2"
    with OutputRecording(tmp_path / "bad.mcap", channels=["y0"], rank=3, hankel_rank=2) as out, \
            pytest.raises(ConfigError, match="hankel_sigma"):
        out.on_windows(a)
