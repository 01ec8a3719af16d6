"""A minimal Foxglove WebSocket client for the tests: what a viewer does when it opens a live connection.

It speaks the Foxglove WebSocket protocol (``foxglove.websocket.v1``; the SDK's server names it
``foxglove.sdk.v1``, the same protocol, and refuses the old name) and records every message with its log time.
By default it subscribes to every channel the server advertises, as it is advertised; with ``auto=False`` it
subscribes only when asked, the way Lichtblick does (``panel``, below). ``decoded(topic)`` decodes messages as a
viewer does: JSON, or protobuf with the schema the server advertised. ``reading=False`` never reads the socket: a
client that stalls.

Lichtblick's live player (``FoxgloveWebSocketPlayer``), which this follows:

- with the server's ``time`` capability it stamps each message it receives with the newest server time
  (``clock_ns``), else with its own wall clock; the message's log time on the wire is not used. ``stamps(topic)``
  holds those stamps.
- it holds one subscription per topic for all its panels: a panel added later (a layout imported after connecting)
  that needs a topic already subscribed gets only what arrives from then on, as the viewer does not subscribe
  again. ``panel(topics)`` is such a panel: it subscribes to the topics not subscribed yet and records what
  arrives on all of its topics after it was made.
"""
from __future__ import annotations

import base64
import contextlib
import json
import struct
import threading
import time
from collections import defaultdict

from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 1  # server binary opcode: subscription id (u32), log time (u64 ns), payload
TIME = 2  # server binary opcode: the server's time (u64 ns)


class Panel:
    """A viewer panel: the messages (log time, payload, viewer stamp) on its ``topics`` that arrived after it was
    made."""

    def __init__(self, topics) -> None:
        self.topics = set(topics)
        self.messages: dict[str, list[tuple[int, bytes, int | None]]] = defaultdict(list)


class FoxgloveClient:
    def __init__(self, url: str, reading: bool = True, timeout: float = 10.0, auto: bool = True) -> None:
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(url, subprotocols=SUBPROTOCOLS, compression=None,
                                                    open_timeout=timeout, max_size=None))
        self.auto = auto
        self.channels: dict[int, dict] = {}
        self.topics: dict[str, int] = {}
        self._sub_topic: dict[int, str] = {}
        self.subscribed: set[str] = set()
        self.messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
        self._stamps: dict[str, list[int | None]] = defaultdict(list)
        self._arrived: dict[str, list[float]] = defaultdict(list)  # when each message arrived (monotonic s)
        self.panels: list[Panel] = []
        self.clock_ns: int | None = None  # the newest server time (the ``time`` capability)
        self.time_messages = 0
        self.server_info: dict | None = None
        self._decoders: dict = {}
        self._lock = threading.Lock()
        self._next_sub = 0
        self._thread = threading.Thread(target=self._read, daemon=True) if reading else None
        if self._thread is not None:
            self._thread.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, str):
                    self._control(json.loads(frame))
                elif frame[0] == TIME:
                    (self.clock_ns,) = struct.unpack_from("<Q", frame, 1)
                    self.time_messages += 1
                elif frame[0] == MESSAGE_DATA:
                    self._message(frame)
        except ConnectionClosed:
            pass

    def _message(self, frame: bytes) -> None:
        sub, log_time = struct.unpack_from("<IQ", frame, 1)
        data = bytes(frame[13:])
        with self._lock:
            topic = self._sub_topic[sub]
            stamp = self.clock_ns if self.has_time else None
            self.messages[topic].append((log_time, data))
            self._stamps[topic].append(stamp)
            self._arrived[topic].append(time.monotonic())
            for panel in self.panels:
                if topic in panel.topics:
                    panel.messages[topic].append((log_time, data, stamp))

    @property
    def has_time(self) -> bool:
        """Whether the server publishes its clock (its ``time`` capability)."""
        return self.server_info is not None and "time" in self.server_info.get("capabilities", [])

    def _control(self, msg: dict) -> None:
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            with self._lock:
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
                    self.topics[ch["topic"]] = ch["id"]
            if self.auto:
                self.subscribe([ch["topic"] for ch in msg["channels"]])

    def subscribe(self, topics) -> None:
        """Subscribe to those of ``topics`` that are advertised and not subscribed yet."""
        subs = []
        with self._lock:
            for topic in topics:
                if topic in self.subscribed or topic not in self.topics:
                    continue
                self.subscribed.add(topic)
                self._sub_topic[self._next_sub] = topic
                subs.append({"id": self._next_sub, "channelId": self.topics[topic]})
                self._next_sub += 1
        if subs:
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def panel(self, topics) -> Panel:
        """A new panel on ``topics`` (see the module docstring); subscribes to those not subscribed yet."""
        p = Panel(topics)
        with self._lock:
            self.panels.append(p)
        self.subscribe(topics)
        return p

    def wait(self, predicate, timeout: float = 20.0, what: str = "condition") -> None:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise TimeoutError(f"live client: no {what} within {timeout} s")
            time.sleep(0.02)

    def received(self, topic: str) -> list[tuple[int, bytes]]:
        with self._lock:
            return list(self.messages.get(topic, []))

    def stamps(self, topic: str) -> list[int | None]:
        """The viewer's stamp of each message of ``topic`` (as ``received``): the server time when it arrived."""
        with self._lock:
            return list(self._stamps.get(topic, []))

    def arrived(self, topic: str) -> list[float]:
        """When each message of ``topic`` (as ``received``) arrived, ``time.monotonic()`` s."""
        with self._lock:
            return list(self._arrived.get(topic, []))

    def decode(self, topic: str, data: bytes):
        """One payload of ``topic``: a dict for JSON, a protobuf object otherwise."""
        ch = self.channels[self.topics[topic]]
        if ch["encoding"] == "json":
            return json.loads(data)
        if topic not in self._decoders:
            schema = Schema(id=1, name=ch["schemaName"], encoding=ch["schemaEncoding"],
                            data=base64.b64decode(ch["schema"]))
            self._decoders[topic] = DecoderFactory().decoder_for(ch["encoding"], schema)
        return self._decoders[topic](data)

    def decoded(self, topic: str) -> list[tuple[int, object]]:
        """(log time, message) of ``topic``."""
        return [(t, self.decode(topic, d)) for t, d in self.received(topic)]

    @property
    def connected(self) -> bool:
        """Whether the connection is still open (the server has not closed it)."""
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        self._stack.close()
        if self._thread is not None:
            self._thread.join(5)
