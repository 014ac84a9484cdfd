"""An ``Origin`` check in front of foxglove-sdk's WebSocket server, which has none (0.30: no hook sees
the handshake's headers).

A web page open in the user's browser may open ``ws://127.0.0.1:8765``; the browser then sends the page's
``Origin``, and a server that does not check it lets any site read the stream. The gate listens where the
user asked (``--host``/``--port``), reads each handshake, refuses a browser origin that is not allowed
(``403``) and relays the others byte for byte to the SDK server. That one listens on a free loopback port
with a throwaway self-signed TLS certificate the gate pins, so a page cannot go round the gate either:
browsers refuse ``wss://`` to an untrusted certificate, and plain ``ws://`` to it fails.

Allowed by default: handshakes without ``Origin`` (native clients: the Foxglove desktop app, scripts).
``allowed`` lists origins to let in too, e.g. ``https://app.foxglove.dev`` for Foxglove in a browser;
``*`` lets every origin in.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import ipaddress
import select
import socket
import ssl
import tempfile
import threading
from collections.abc import Iterable

_HEAD_LIMIT = 16384  # bytes of handshake headers read before giving up on a client
_FORBIDDEN = b"HTTP/1.1 403 Forbidden\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"


def self_signed() -> tuple[bytes, bytes]:
    """(certificate PEM, PKCS#8 key PEM) for 127.0.0.1, valid for a day, made fresh for one server."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "svfdi-stream foxglove (this run only)")])
    now = _dt.datetime.now(_dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - _dt.timedelta(minutes=5))
            .not_valid_after(now + _dt.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                           critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    return (cert.public_bytes(serialization.Encoding.PEM),
            key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                              serialization.NoEncryption()))


def _origin(head: bytes) -> str | None:
    for line in head.split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"origin":
            return value.strip().decode("latin-1")
    return None


def _normal(origin: str) -> str:
    return origin.strip().rstrip("/").lower()


class OriginGate:
    """Listen on ``host:port``; relay allowed handshakes to ``127.0.0.1:inner_port`` over TLS (``cert``)."""

    def __init__(self, host: str, port: int, *, inner_port: int, cert: bytes, allowed: Iterable[str] = ()) -> None:
        self.allowed = frozenset(_normal(o) for o in allowed)
        self.refused: list[str] = []  # origins turned away, newest last
        self._inner_port = int(inner_port)
        ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH)
        with tempfile.NamedTemporaryFile(suffix=".pem") as f:  # load_verify_locations(cadata=) wants str
            f.write(cert)
            f.flush()
            ctx.load_verify_locations(f.name)
        self._ctx = ctx
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.create_server((host.strip("[]"), int(port)), family=family, backlog=16)
        self.port = int(self._sock.getsockname()[1])
        self._closed = False
        self._live: set[socket.socket] = set()
        self._lock = threading.Lock()
        threading.Thread(target=self._accept, name="svfdi-origin-gate", daemon=True).start()

    def allows(self, origin: str | None) -> bool:
        return origin is None or "*" in self.allowed or _normal(origin) in self.allowed

    def _accept(self) -> None:
        while not self._closed:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            threading.Thread(target=self._handle, args=(conn,), daemon=True).start()

    def _handle(self, conn: socket.socket) -> None:
        up = None
        try:
            conn.settimeout(10.0)
            head = b""
            while b"\r\n\r\n" not in head and len(head) < _HEAD_LIMIT:
                more = conn.recv(4096)
                if not more:
                    return
                head += more
            origin = _origin(head.split(b"\r\n\r\n", 1)[0])
            if not self.allows(origin):
                self.refused.append(origin or "")
                conn.sendall(_FORBIDDEN)
                return
            raw = socket.create_connection(("127.0.0.1", self._inner_port), timeout=10.0)
            up = self._ctx.wrap_socket(raw, server_hostname="127.0.0.1")
            up.sendall(head)
            with self._lock:
                self._live.update((conn, up))
            self._pump(conn, up)
        except OSError:
            return
        finally:
            with self._lock:
                self._live.discard(conn)
                if up is not None:
                    self._live.discard(up)
            for s in (conn, up):
                if s is not None:
                    with contextlib.suppress(OSError):
                        s.close()

    def _pump(self, conn: socket.socket, up: ssl.SSLSocket) -> None:
        """Both directions in one thread (an SSL socket is not to be read and written from two)."""
        conn.settimeout(None)
        up.settimeout(None)
        while not self._closed:
            ready = [up] if up.pending() else select.select([conn, up], [], [], 1.0)[0]
            for s in ready:
                data = s.recv(65536)
                if not data:
                    return
                (up if s is conn else conn).sendall(data)

    def close(self) -> None:
        self._closed = True
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)  # wakes the accepting thread (close alone does not)
        with contextlib.suppress(OSError):
            self._sock.close()
        with self._lock:
            live, self._live = list(self._live), set()
        for s in live:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
