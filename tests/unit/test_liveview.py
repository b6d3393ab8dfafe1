"""The live view (services.recorder.liveview) with a real WebSocket client on real sockets:
either subprotocol name is accepted, a client receives the advertised channels and their
messages, and a client that joins late receives the latched state at once (issue 30)."""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from common.messages import ClockTick, encode
from services.recorder.liveview import (
    LEGACY_PROTOCOL,
    SDK_PROTOCOL,
    offered_protocols,
    rewrite_protocol,
)
from services.recorder.recording import STREAMS, TOPICS, LiveView, Recording
from tests.support.patience import patient
from tests.unit.test_recorder import KEYS, PORTS, _feed, _state

#: The latched viewer topics a late client must get without waiting.
LATCHED = {TOPICS[n] for n in TOPICS if n not in STREAMS}


class WsClient:
    """A minimal WebSocket client (RFC 6455) speaking the Foxglove protocol's JSON ops."""

    def __init__(self, port: int, protocols: str) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=patient(10.0))
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade"
            f"\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {protocols}\r\n\r\n".encode()
        )
        buf = b""
        while b"\r\n\r\n" not in buf:
            chunk = self.sock.recv(4096)
            assert chunk, "closed during the handshake"
            buf += chunk
        head, self.buf = buf.split(b"\r\n\r\n", 1)
        self.head = head.decode("latin-1")
        self.channels: dict[str, dict] = {}  # topic -> advertised channel

    def protocol(self) -> str | None:
        for line in self.head.split("\r\n")[1:]:
            key, _, value = line.partition(":")
            if key.strip().lower() == "sec-websocket-protocol":
                return value.strip()
        return None

    def _need(self, n: int) -> None:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            assert chunk, "connection closed"
            self.buf += chunk

    def frames(self) -> Iterator[tuple[int, bytes]]:
        """Server frames (unmasked, unfragmented here): (opcode, payload)."""
        while True:
            self._need(2)
            n, i = self.buf[1] & 0x7F, 2
            if n in (126, 127):
                width = 2 if n == 126 else 8
                self._need(2 + width)
                n, i = int.from_bytes(self.buf[2 : 2 + width], "big"), 2 + width
            self._need(i + n)
            opcode, payload = self.buf[0] & 0x0F, self.buf[i : i + n]
            self.buf = self.buf[i + n :]
            yield opcode, payload

    def send_json(self, doc: dict) -> None:
        data = json.dumps(doc).encode()
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                bytes([0x80 | 126]) + struct.pack(">H", n))
        self.sock.sendall(head + mask + bytes(b ^ mask[k % 4] for k, b in enumerate(data)))

    def advertised(self, topics: set[str]) -> None:
        """Read until every topic in ``topics`` is advertised."""
        for opcode, payload in self.frames():
            if opcode == 1:
                msg = json.loads(payload)
                if msg["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in msg["channels"]})
            if topics <= set(self.channels):
                return

    def subscribe(self, topics: set[str]) -> dict[int, str]:
        subs = {k: t for k, t in enumerate(sorted(topics), start=1)}
        self.send_json({"op": "subscribe", "subscriptions": [
            {"id": k, "channelId": self.channels[t]["id"]} for k, t in subs.items()]})
        return subs

    def messages(self, subs: dict[int, str], want: set[str]) -> dict[str, bytes]:
        """Message data (opcode 1: subscription id, timestamp, payload) until one of each
        topic in ``want`` has come: topic -> the latest payload."""
        got: dict[str, bytes] = {}
        for opcode, payload in self.frames():
            if opcode == 2 and payload[0] == 1:
                (sub,) = struct.unpack_from("<I", payload, 1)
                got[subs[sub]] = payload[13:]
            if want <= set(got):
                return got
        raise AssertionError("unreachable")

    def close(self) -> None:
        self.sock.close()


def until_subscribed(recording: Recording, topics: set[str]) -> None:
    """Wait until the server has registered a subscriber of every topic in ``topics``: a
    subscribe request is only sent when ``subscribe`` returns, and a message of a stream
    (not latched) logged before the server has it never reaches the client."""
    assert recording.live is not None
    deadline = time.monotonic() + patient(10.0)
    while not all(recording.live.subscribers(t) for t in topics):
        assert time.monotonic() < deadline, f"never subscribed: {sorted(topics)}"
        time.sleep(0.01)


def _decode(channel: dict, data: bytes):
    pool = descriptor_pool.DescriptorPool()
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    for file in fds.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"])
                                           ).FromString(data)


def test_the_handshake_rewrites_only_the_protocol_header() -> None:
    head = (b"GET / HTTP/1.1\r\nHost: h\r\nsec-websocket-protocol: " + LEGACY_PROTOCOL.encode()
            + b", x\r\nUpgrade: websocket\r\n\r\n")
    assert offered_protocols(head) == [LEGACY_PROTOCOL, "x"]
    out = rewrite_protocol(head, SDK_PROTOCOL)
    assert offered_protocols(out) == [SDK_PROTOCOL]
    assert out.startswith(b"GET / HTTP/1.1\r\nHost: h\r\nUpgrade: websocket\r\n")
    assert out.endswith(b"\r\n\r\n")


@pytest.fixture
def recording(tmp_path: Path) -> Iterator[Recording]:
    rec = Recording(tmp_path / "live.mcap", KEYS, PORTS, None, live=LiveView(port=0))
    try:
        yield rec
    finally:
        rec.close()


@pytest.mark.parametrize("offered", [LEGACY_PROTOCOL, SDK_PROTOCOL,
                                     f"{LEGACY_PROTOCOL}, {SDK_PROTOCOL}"])
def test_a_client_of_either_protocol_name_connects(recording: Recording, offered: str) -> None:
    assert recording.port is not None
    client = WsClient(recording.port, offered)
    try:
        assert client.head.startswith("HTTP/1.1 101")
        assert client.protocol() == (LEGACY_PROTOCOL if offered == LEGACY_PROTOCOL
                                     else SDK_PROTOCOL)
        client.advertised(set(TOPICS.values()))
        assert set(client.channels) == set(TOPICS.values())  # the viewer channels, no raw one
    finally:
        client.close()


def test_a_client_receives_messages_and_a_late_one_the_latched_state(
    recording: Recording,
) -> None:
    assert recording.port is not None
    early = WsClient(recording.port, LEGACY_PROTOCOL)
    late = None
    try:
        early.advertised(set(TOPICS.values()))
        subs = early.subscribe({TOPICS["tf"], TOPICS["image"]})
        until_subscribed(recording, {TOPICS["tf"], TOPICS["image"]})
        recording.add(KEYS.clock, encode(ClockTick(mission_time_s=1.0)))
        for key, msg in _feed():  # regions, Phi_c, an image, a plan, detections, statuses
            recording.add(key, encode(msg))
        got = early.messages(subs, {TOPICS["tf"], TOPICS["image"]})
        tf = _decode(early.channels[TOPICS["tf"]], got[TOPICS["tf"]])
        assert [t.child_frame_id for t in tf.transforms] == ["base_link", "mast", "camera"]

        # long after the regions, the plan and the map: a new client gets them at once
        recording.add(KEYS.odometry, encode(_state(t=7.0)))
        late = WsClient(recording.port, SDK_PROTOCOL)
        latched = {TOPICS[n] for n in ("regions", "coarse_plan", "phi_c", "detections",
                                       "calibration", "tf", "status", "path")}
        assert latched <= LATCHED
        late.advertised(latched)
        subs = late.subscribe(latched)
        got = late.messages(subs, latched)
        regions = _decode(late.channels[TOPICS["regions"]], got[TOPICS["regions"]])
        assert "roi-a x50" in {t.text for e in regions.entities for t in e.texts}
        grid = _decode(late.channels[TOPICS["phi_c"]], got[TOPICS["phi_c"]])
        assert grid.column_count == 100
        status = json.loads(got[TOPICS["status"]])
        assert status["images"] == 1
        tf = _decode(late.channels[TOPICS["tf"]], got[TOPICS["tf"]])
        assert tf.transforms[0].timestamp.seconds == 7  # the latest, not the first
    finally:
        early.close()
        if late is not None:
            late.close()
