"""The Foxglove sink against a WebSocket client on loopback speaking the Foxglove WebSocket protocol.

The client does what the Foxglove app does: offers the protocol's subprotocols, reads ``serverInfo`` and
``advertise``, sends ``subscribe`` for every advertised channel and decodes the binary ``messageData``
frames (opcode 1, subscription id u32, log time u64, payload): JSON for the windows, protobuf
``foxglove.Log`` (decoded with the schema the server advertised) for the log.
"""

from __future__ import annotations

import base64
import json
import struct
import threading
import time

import numpy as np
import pytest

from svfdi_stream.sinks.foxglove import LOG_TOPIC, WINDOWS_TOPIC, FoxgloveServerError, FoxgloveSink
from svfdi_stream.results import AlarmEvent, Hypothesis, StreamEvent, WindowBatch

websockets_sync = pytest.importorskip("websockets.sync.client")
ConnectionClosed = pytest.importorskip("websockets.exceptions").ConnectionClosed

# foxglove-sdk 0.30 answers with "foxglove.sdk.v1"; older servers with "foxglove.websocket.v1"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class FoxgloveClient:
    """A minimal Foxglove WebSocket client in a thread: subscribes to everything, keeps what arrives."""

    def __init__(self, url: str, timeout_s: float = 20.0) -> None:
        self.url = url
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}  # channel id -> advertisement
        self.messages: dict[str, list[tuple[int, object]]] = {}  # topic -> [(log_time, decoded)]
        self.subprotocol: str | None = None
        self.subscribed = threading.Event()
        self._subs: dict[int, int] = {}  # subscription id -> channel id
        self._decoders: dict[int, object] = {}
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._timeout = timeout_s
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            deadline = time.monotonic() + self._timeout
            while True:  # the server may still be starting
                try:
                    ws = websockets_sync.connect(self.url, subprotocols=SUBPROTOCOLS, open_timeout=5, proxy=None)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.05)
            with ws:
                self.subprotocol = ws.subprotocol
                while not self._stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.1)
                    except TimeoutError:
                        continue
                    except ConnectionClosed:
                        return
                    self._handle(ws, frame)
        except BaseException as exc:  # noqa: BLE001 - reported by wait()
            if not self._stop.is_set():
                self._error = exc

    def _handle(self, ws, frame) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                subs = []
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
                    sub_id = len(self._subs) + 1
                    self._subs[sub_id] = ch["id"]
                    self._decoders[ch["id"]] = _decoder(ch)
                    subs.append({"id": sub_id, "channelId": ch["id"]})
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                self.subscribed.set()
            return
        op = frame[0]
        if op != 1:  # messageData
            return
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        ch = self.channels[self._subs[sub_id]]
        payload = frame[13:]
        self.messages.setdefault(ch["topic"], []).append((log_time, self._decoders[ch["id"]](payload)))

    def wait_for(self, pred, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not pred():
            if self._error is not None:
                raise self._error
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out; got {({k: len(v) for k, v in self.messages.items()})}")
            time.sleep(0.01)


    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def _decoder(ch: dict):
    if ch["encoding"] == "json":
        return lambda b: json.loads(bytes(b))
    if ch["encoding"] == "protobuf" and ch.get("schemaEncoding") == "protobuf":
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
        return lambda b: cls.FromString(bytes(b))
    return bytes


def batch(n: int, rank: int = 3, start: int = 0, alarm_from: int | None = None) -> WindowBatch:
    idx = np.arange(start, start + n, dtype=np.int64)
    hankel = np.column_stack([0.5 / (k + 1) + 0.001 * idx for k in range(2)])
    sigma = np.column_stack([1.0 / (k + 1) + 0.01 * idx for k in range(rank)])
    stat = 0.1 * idx
    stat[0] = np.nan  # not finite: must still be valid JSON
    alarm = np.zeros(n, bool) if alarm_from is None else idx >= alarm_from
    return WindowBatch(t_ns=1_000_000_000 + idx * 10_000_000, index=idx, sigma=sigma, statistic=stat,
                       threshold=np.full(n, 2.0), alarm=alarm, scores=np.column_stack([idx * 0.0 + 1, idx * 0.5]),
                       parameters=("k1", "k2"), hankel_sigma=hankel)


@pytest.fixture()
def sink():
    s = FoxgloveSink(channels=["y0", "y1"], rank=3, parameters=["k1", "k2"], port=0, hankel_rank=2)
    yield s
    s.close()


def test_client_subscribes_and_receives_sigma_and_log(sink):
    assert sink.url.startswith("ws://127.0.0.1:") and sink.port > 0
    client = FoxgloveClient(sink.url)
    try:
        client.wait_for(lambda: sink.subscribed_topics() == {WINDOWS_TOPIC, LOG_TOPIC})
        assert client.subprotocol in SUBPROTOCOLS
        assert client.server_info["op"] == "serverInfo"
        ads = {c["topic"]: c for c in client.channels.values()}
        win = ads[WINDOWS_TOPIC]
        assert win["encoding"] == "json" and win["schemaEncoding"] == "jsonschema"
        schema = json.loads(win["schema"])
        assert {"sigma", "hankel_sigma", "statistic", "threshold"} <= set(schema["properties"])
        assert schema["properties"]["hankel_sigma"]["minItems"] == 2
        assert ads[LOG_TOPIC]["schemaName"] == "foxglove.Log" and ads[LOG_TOPIC]["encoding"] == "protobuf"

        sink.on_samples(np.arange(3), np.zeros((3, 2)))
        sink.on_windows(batch(50))
        raised = AlarmEvent("raised", 1_490_000_000, 49, 4.5, 2.0, 1_000_400_000,
                            (Hypothesis("k2", 0.9, -0.05), Hypothesis("k1", 0.1, 0.01)))
        sink.on_event(raised)
        sink.on_event(StreamEvent("gap", 1_000_500_000, "gap of 5000000000 ns (500.0 periods); windows restart"))
        client.wait_for(lambda: len(client.messages.get(WINDOWS_TOPIC, [])) >= 50
                        and len(client.messages.get(LOG_TOPIC, [])) >= 2)
    finally:
        client.close()

    windows = client.messages[WINDOWS_TOPIC]
    assert [m["index"] for _, m in windows] == list(range(50))
    t, first = windows[0]
    assert t == 1_000_000_000 and first["t_ns"] == t
    assert first["statistic"] is None  # NaN sent as null
    np.testing.assert_allclose([m["sigma"] for _, m in windows], batch(50).sigma)
    np.testing.assert_allclose([m["hankel_sigma"] for _, m in windows], batch(50).hankel_sigma)
    assert windows[-1][1]["threshold"] == 2.0 and windows[-1][1]["scores"] == [1.0, 24.5]

    logs = [m for _, m in client.messages[LOG_TOPIC]]
    assert logs[0].level == 3 and logs[0].name == "svfdi.monitor"  # WARNING
    assert "alarm raised at window 49" in logs[0].message and "best at raise: k2 -5.0%" in logs[0].message
    assert logs[0].timestamp.seconds == 1 and logs[0].timestamp.nanos == 490_000_000
    assert logs[1].name == "svfdi.input" and logs[1].message.startswith("gap: gap of")


def test_close_stops_the_server(sink):
    client = FoxgloveClient(sink.url)
    client.wait_for(lambda: WINDOWS_TOPIC in sink.subscribed_topics())
    sink.close()
    sink.close()  # idempotent
    sink.on_windows(batch(3))  # after close: ignored, no error
    client.close()
    with pytest.raises(OSError):
        websockets_sync.connect(sink.url, subprotocols=SUBPROTOCOLS, open_timeout=2, proxy=None)


def test_nothing_is_encoded_without_subscribers(sink):
    sink.on_windows(batch(20))
    assert sink.windows == 20


def test_port_in_use_is_a_one_line_error(sink):
    with pytest.raises(FoxgloveServerError, match=f"cannot start the Foxglove server on 127.0.0.1:{sink.port}") as e:
        FoxgloveSink(channels=["y0"], rank=1, port=sink.port)
    assert "\n" not in str(e.value)
