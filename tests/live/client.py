"""A minimal Foxglove WebSocket client for the tests: what a viewer does when it opens a live connection.

It speaks the Foxglove WebSocket protocol (``foxglove.websocket.v1``; the SDK's server names it
``foxglove.sdk.v1``, the same protocol, and refuses the old name), subscribes to every channel the server
advertises, as it is advertised, and records every message with its log time. ``decoded(topic)`` decodes them as
a viewer does: JSON, or protobuf with the schema the server advertised. ``reading=False`` never reads the socket:
a client that stalls.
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


class FoxgloveClient:
    def __init__(self, url: str, reading: bool = True, timeout: float = 10.0) -> None:
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(url, subprotocols=SUBPROTOCOLS, compression=None,
                                                    open_timeout=timeout, max_size=None))
        self.channels: dict[int, dict] = {}
        self.topics: dict[str, int] = {}
        self._sub_topic: dict[int, str] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
        self.server_info: dict | None = None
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
                elif frame[0] == MESSAGE_DATA:
                    sub, log_time = struct.unpack_from("<IQ", frame, 1)
                    with self._lock:
                        self.messages[self._sub_topic[sub]].append((log_time, bytes(frame[13:])))
        except ConnectionClosed:
            pass

    def _control(self, msg: dict) -> None:
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            subs = []
            with self._lock:
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
                    self.topics[ch["topic"]] = ch["id"]
                    self._sub_topic[self._next_sub] = ch["topic"]
                    subs.append({"id": self._next_sub, "channelId": ch["id"]})
                    self._next_sub += 1
            self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def wait(self, predicate, timeout: float = 20.0, what: str = "condition") -> None:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise TimeoutError(f"live client: no {what} within {timeout} s")
            time.sleep(0.02)

    def received(self, topic: str) -> list[tuple[int, bytes]]:
        with self._lock:
            return list(self.messages.get(topic, []))

    def decoded(self, topic: str) -> list[tuple[int, object]]:
        """(log time, message) of ``topic``: a dict for JSON, a protobuf object otherwise."""
        ch = self.channels[self.topics[topic]]
        if ch["encoding"] == "json":
            return [(t, json.loads(d)) for t, d in self.received(topic)]
        schema = Schema(id=1, name=ch["schemaName"], encoding=ch["schemaEncoding"],
                        data=base64.b64decode(ch["schema"]))
        dec = DecoderFactory().decoder_for(ch["encoding"], schema)
        return [(t, dec(d)) for t, d in self.received(topic)]

    def close(self) -> None:
        self._stack.close()
        if self._thread is not None:
            self._thread.join(5)
