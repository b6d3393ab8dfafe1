"""The live view: the viewer channels served to the Foxglove app over its WebSocket protocol.

Two things the foxglove-sdk server (0.30.3) does not do on its own (issue 30):

- **Both subprotocol names.** The sdk accepts only ``foxglove.sdk.v1``; a client that offers
  only ``foxglove.websocket.v1`` (the @foxglove/ws-protocol client, older Foxglove and
  Lichtblick builds) gets HTTP 400. The two are the same protocol under two names (Foxglove's
  stance, foxglove discussion 1131; Lichtblick added the new name as an alias, PR 819), so
  `SubprotocolProxy` listens on the public port and, for a client that offers only the old
  name, asks the sdk server (on a loopback port of its own) for the new one and answers with
  the old one; every byte after the handshake passes through unchanged.
- **Latching.** A client that joins late would wait for the next message of each channel:
  the regions of interest come once at the start and a coarse plan every few minutes. The
  server keeps the latest message of every latched channel and sends it again when a client
  subscribes (`LiveServer.on_subscribe`): that client has the regions, the current plans, the
  latest maps, the camera's calibration, the path and the rover's frames at once. The
  server has its own context, so a resent message goes to the viewers only, never twice
  into the recording. (A client already subscribed gets it again too: harmless, each is a
  whole state, replaced by entity id or as the latest grid.)

Threads, not asyncio: the recording is fed synchronously (`services.recorder.recording`).
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
from collections import Counter
from dataclasses import dataclass

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

log = logging.getLogger("recorder")

SDK_PROTOCOL = "foxglove.sdk.v1"
LEGACY_PROTOCOL = "foxglove.websocket.v1"
#: Largest HTTP request head of a WebSocket handshake accepted [bytes].
MAX_HEAD = 16 * 1024


def _split_head(data: bytes) -> tuple[bytes, bytes] | None:
    end = data.find(b"\r\n\r\n")
    return None if end < 0 else (data[: end + 4], data[end + 4 :])


def _read_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """An HTTP head (through the blank line) and whatever came after it."""
    buf = b""
    while (parts := _split_head(buf)) is None:
        chunk = sock.recv(4096)
        if not chunk or len(buf) > MAX_HEAD:
            raise ConnectionError("no complete HTTP head")
        buf += chunk
    return parts


def offered_protocols(head: bytes) -> list[str]:
    """The subprotocols a handshake request offers (``Sec-WebSocket-Protocol``, any case)."""
    names: list[str] = []
    for line in head.split(b"\r\n")[1:]:
        key, _, value = line.partition(b":")
        if key.strip().lower() == b"sec-websocket-protocol":
            names += [p.strip() for p in value.decode("latin-1").split(",") if p.strip()]
    return names


def rewrite_protocol(head: bytes, name: str) -> bytes:
    """``head`` with its ``Sec-WebSocket-Protocol`` header(s) replaced by one naming ``name``."""
    lines = head.rstrip(b"\r\n").split(b"\r\n")
    kept = [ln for ln in lines
            if ln.partition(b":")[0].strip().lower() != b"sec-websocket-protocol"]
    return b"\r\n".join([*kept, f"Sec-WebSocket-Protocol: {name}".encode()]) + b"\r\n\r\n"


class SubprotocolProxy:
    """Listens on ``host:port`` and passes connections to the sdk server on ``target_port``
    (loopback), translating the subprotocol of clients that offer only the legacy name."""

    def __init__(self, host: str, port: int, target_port: int) -> None:
        self.target_port = target_port
        self._listener = socket.create_server((host, port))
        self.port: int = self._listener.getsockname()[1]
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._closed = False
        threading.Thread(target=self._accept, name="live-view-proxy", daemon=True).start()

    def close(self) -> None:
        self._closed = True
        with contextlib.suppress(OSError):
            self._listener.close()
        with self._lock:
            for s in self._open:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                    s.close()
            self._open.clear()

    def _accept(self) -> None:
        while not self._closed:
            try:
                conn, _addr = self._listener.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _track(self, *socks: socket.socket) -> None:
        with self._lock:
            self._open.update(socks)

    def _serve(self, client: socket.socket) -> None:
        upstream = None
        try:
            head, rest = _read_head(client)
            offered = offered_protocols(head)
            legacy = SDK_PROTOCOL not in offered and LEGACY_PROTOCOL in offered
            if legacy:
                head = rewrite_protocol(head, SDK_PROTOCOL)
            upstream = socket.create_connection(("127.0.0.1", self.target_port), timeout=10)
            upstream.settimeout(None)
            self._track(client, upstream)
            upstream.sendall(head + rest)
            if legacy:  # the answer names the protocol the client asked for
                answer, more = _read_head(upstream)
                if answer.startswith(b"HTTP/1.1 101"):
                    answer = rewrite_protocol(answer, LEGACY_PROTOCOL)
                client.sendall(answer + more)
            threading.Thread(target=_pump, args=(upstream, client), daemon=True).start()
            _pump(client, upstream)
        except (OSError, ConnectionError) as exc:
            log.debug("live view connection ended: %s", exc)
            for s in (client, upstream):
                if s is not None:
                    with contextlib.suppress(OSError):
                        s.close()


def _pump(src: socket.socket, dst: socket.socket) -> None:
    """Copy ``src`` to ``dst`` until either ends, then close both."""
    try:
        while chunk := src.recv(65536):
            dst.sendall(chunk)
    except OSError:
        pass
    finally:
        for s in (src, dst):
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                s.close()


@dataclass
class _Latest:
    channel: foxglove.Channel
    data: bytes | None = None
    log_time: int = 0


class LiveServer(ServerListener):
    """The viewer channels on a Foxglove WebSocket server of their own context, latched.

    ``publish`` logs one message (already serialised) on a topic; the latest message of a
    ``latch`` topic is sent again to a client when it subscribes."""

    def __init__(self, name: str, host: str = "127.0.0.1", port: int = 8765) -> None:
        self.context = foxglove.Context()
        self._topics: dict[str, _Latest] = {}
        self._by_id: dict[int, _Latest] = {}
        self._subscribed: Counter[int] = Counter()  # channel id -> clients subscribed
        self._lock = threading.Lock()
        self.server = foxglove.start_server(
            name=name, host="127.0.0.1", port=0, context=self.context, server_listener=self
        )
        try:
            self.proxy = SubprotocolProxy(host, port, self.server.port)
        except OSError:
            self.server.stop()
            raise

    @property
    def port(self) -> int:
        """The public TCP port (resolved when 0 was asked for)."""
        return self.proxy.port

    def declare(self, topic: str, schema: foxglove.Schema, encoding: str) -> None:
        """Advertise ``topic`` from now on (a viewer's layout finds it before its first
        message)."""
        with self._lock:
            if topic not in self._topics:
                channel = foxglove.Channel(topic, schema=schema, message_encoding=encoding,
                                           context=self.context)
                entry = self._topics[topic] = _Latest(channel)
                self._by_id[channel.id()] = entry

    def publish(self, topic: str, schema: foxglove.Schema, encoding: str, data: bytes,
                log_time: int, latch: bool) -> None:
        """Log ``data`` on ``topic`` (declared if new); kept as its latest if ``latch``."""
        self.declare(topic, schema, encoding)
        with self._lock:
            entry = self._topics[topic]
            if latch:
                entry.data, entry.log_time = data, log_time
        entry.channel.log(data, log_time=log_time)

    def subscribers(self, topic: str) -> int:
        """How many clients the server has subscribed to ``topic`` (0 if not declared): a
        message logged once this is positive reaches them."""
        with self._lock:
            entry = self._topics.get(topic)
            return 0 if entry is None else self._subscribed[entry.channel.id()]

    # -- foxglove.websocket.ServerListener ---------------------------------------------------
    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        """A client subscribed: send it the channel's latest message if it is latched."""
        with self._lock:
            self._subscribed[channel.id] += 1
            entry = self._by_id.get(channel.id)
            latest = None if entry is None or entry.data is None else (entry.data, entry.log_time)
        if entry is not None and latest is not None:
            entry.channel.log(latest[0], log_time=latest[1])

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._subscribed[channel.id] = max(0, self._subscribed[channel.id] - 1)

    def close(self) -> None:
        self.proxy.close()
        self.server.stop()
