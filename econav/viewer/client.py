"""A small client of the Foxglove WebSocket protocol (foxglove/ws-protocol, subprotocol
``foxglove.sdk.v1``) on the standard library and protobuf: it reads the server's advertisements,
subscribes, and decodes each message with the schema its channel advertised (a protobuf
FileDescriptorSet, or a JSON Schema for JSON). The tests use it, and so can a script that wants
the live stream in Python; :class:`WebSocket` alone also speaks to Chromium's DevTools.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import os
import socket
import struct
from dataclasses import dataclass
from typing import Any, Final
from urllib.parse import urlsplit

SUBPROTOCOLS: Final = ("foxglove.sdk.v1", "foxglove.websocket.v1")
_GUID: Final = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
MAX_FRAME: Final = 64 * 1024 * 1024
"""Largest frame read [bytes]."""


class WebSocket:
    """A blocking RFC 6455 client: text and binary frames, unfragmented or fragmented."""

    def __init__(self, url: str, subprotocols: tuple[str, ...] = (), timeout: float = 10.0) -> None:
        u = urlsplit(url)
        if u.scheme != "ws" or u.hostname not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError(f"{url}: a ws:// URL on the loopback is expected")
        self._sock = socket.create_connection((u.hostname, u.port or 80), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        lines = [
            f"GET {u.path or '/'}{'?' + u.query if u.query else ''} HTTP/1.1",
            f"Host: {u.hostname}:{u.port}",
            "Upgrade: websocket",
            "Connection: Upgrade",
            f"Sec-WebSocket-Key: {key}",
            "Sec-WebSocket-Version: 13",
        ]
        if subprotocols:
            lines.append(f"Sec-WebSocket-Protocol: {', '.join(subprotocols)}")
        self._sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        self._buf = b""
        while b"\r\n\r\n" not in self._buf:
            self._fill()
        head, self._buf = self._buf.split(b"\r\n\r\n", 1)
        status, *fields = head.decode("latin-1").split("\r\n")
        headers = {k.strip().lower(): v.strip() for k, v in (f.split(":", 1) for f in fields if ":" in f)}
        if " 101 " not in status + " ":
            raise ConnectionError(f"{url}: {status}")
        accept = base64.b64encode(hashlib.sha1(key.encode() + _GUID).digest()).decode()
        if headers.get("sec-websocket-accept") != accept:
            raise ConnectionError(f"{url}: a wrong Sec-WebSocket-Accept")
        self.subprotocol = headers.get("sec-websocket-protocol")

    def _fill(self) -> None:
        chunk = self._sock.recv(65536)
        if not chunk:
            raise ConnectionError("the server closed the connection")
        self._buf += chunk

    def _take(self, n: int) -> bytes:
        while len(self._buf) < n:
            self._fill()
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def recv(self) -> str | bytes:
        """The next text (str) or binary (bytes) message; answers pings on the way."""
        parts: list[bytes] = []
        kind = 0
        while True:
            b0, b1 = self._take(2)
            op, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._take(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._take(8))[0]
            if n > MAX_FRAME:
                raise ConnectionError(f"a frame of {n} bytes")
            mask = self._take(4) if b1 & 0x80 else b""
            data = self._take(n)
            if mask:
                data = bytes(c ^ mask[i % 4] for i, c in enumerate(data))
            if op == 0x8:
                raise ConnectionError("the server closed the connection")
            if op == 0x9:
                self._send(0xA, data)
                continue
            if op == 0xA:
                continue
            if op in (0x1, 0x2):
                kind = op
            parts.append(data)
            if b0 & 0x80:
                body = b"".join(parts)
                return body.decode() if kind == 0x1 else body

    def send_text(self, text: str) -> None:
        self._send(0x1, text.encode())

    def _send(self, op: int, data: bytes) -> None:
        n = len(data)
        head = bytes([0x80 | op])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        self._sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def settimeout(self, seconds: float) -> None:
        self._sock.settimeout(seconds)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._send(0x8, b"")
        self._sock.close()


@dataclass(frozen=True)
class Advertised:
    """A channel as the server advertised it."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes
    """The schema: a FileDescriptorSet for protobuf, a JSON Schema document for JSON."""


@dataclass(frozen=True)
class Received:
    topic: str
    log_time_ns: int
    message: Any
    """A protobuf message (decoded with the advertised FileDescriptorSet) or a JSON value."""


class FoxgloveClient:
    """Subscribes to a Foxglove WebSocket server's channels and decodes their messages."""

    def __init__(self, url: str, timeout: float = 10.0) -> None:
        self.ws = WebSocket(url, SUBPROTOCOLS, timeout)
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, Advertised] = {}
        self._subs: dict[int, int] = {}
        self._classes: dict[int, Any] = {}

    def _apply(self, doc: dict[str, Any]) -> None:
        if doc.get("op") == "serverInfo":
            self.server_info = doc
        elif doc.get("op") == "advertise":
            for c in doc["channels"]:
                raw = c.get("schema", "")
                enc = c.get("schemaEncoding") or c["encoding"]
                data = base64.b64decode(raw) if enc in ("protobuf", "flatbuffer") else raw.encode()
                self.channels[c["id"]] = Advertised(
                    c["id"], c["topic"], c["encoding"], c["schemaName"], enc, data
                )
        elif doc.get("op") == "unadvertise":
            for cid in doc["channelIds"]:
                self.channels.pop(cid, None)

    def subscribe(self, topics: list[str]) -> None:
        """Subscribe to the advertised channels of ``topics`` (those not advertised are skipped)."""
        subs = []
        for ch in self.channels.values():
            if ch.topic in topics and ch.id not in self._subs.values():
                sid = len(self._subs) + 1
                self._subs[sid] = ch.id
                subs.append({"id": sid, "channelId": ch.id})
        if subs:
            self.ws.send_text(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def recv(self) -> Received | None:
        """The next data message, decoded; None for a control message (applied) or other data."""
        m = self.ws.recv()
        if isinstance(m, str):
            self._apply(json.loads(m))
            return None
        if not m or m[0] != 0x01:  # 1: message data
            return None
        sid, log_ns = struct.unpack_from("<IQ", m, 1)
        ch = self.channels.get(self._subs.get(sid, -1))
        if ch is None:
            return None
        return Received(ch.topic, log_ns, self.decode(ch, m[13:]))

    def decode(self, ch: Advertised, data: bytes) -> Any:
        if ch.encoding == "json":
            return json.loads(data)
        if ch.encoding != "protobuf":
            raise ValueError(f"{ch.topic}: no decoder for {ch.encoding}")
        cls = self._classes.get(ch.id)
        if cls is None:
            cls = self._classes[ch.id] = message_class(ch.schema_name, ch.schema)
        return cls.FromString(data)

    def close(self) -> None:
        self.ws.close()


def message_class(name: str, descriptor_set: bytes) -> Any:
    """The protobuf message class ``name`` of a serialized FileDescriptorSet."""
    from google.protobuf import (  # type: ignore[import-untyped]  # protobuf ships no stubs
        descriptor_pb2,
        descriptor_pool,
        message_factory,
    )

    fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
