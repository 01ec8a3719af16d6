"""Live view: a run's messages on a Foxglove WebSocket server (``foxglove-sdk``), as its MCAP file holds them.

``LiveServer(address)`` starts the SDK's server (``foxglove.start_server``) on its own ``foxglove.Context`` with the
same topics and schemas as the MCAP writer (``channels.open_channel``). Whoever builds the messages (the
``Recorder``, the virtual rig) hands each one to ``publish``; that never blocks and never waits for a client:

- nothing is queued while no client subscribes to the topic (``Channel.has_sinks``);
- otherwise the message goes into a bounded queue (``queue_size`` messages) that one thread empties into the SDK;
  a full queue drops the message and counts it (``stats()["dropped"]``);
- the SDK keeps at most ``client_backlog`` messages per client and drops a slow client's oldest ones itself
  (it does not count those: see the README).

A viewer that connects late still gets the scene: the newest message of each static topic (``STATIC_TOPICS``) is
kept and sent again whenever a client subscribes to that topic, with its original log time.

Clients speak the Foxglove WebSocket protocol under its current name, ``foxglove.sdk.v1`` (the SDK refuses the
older name ``foxglove.websocket.v1``): Foxglove, or Lichtblick from the release that added it.
"""
from __future__ import annotations

import contextlib
import queue
import threading

import foxglove

from microbot.live_address import LiveAddress, parse_address

from .channels import open_channel
from .errors import LoggingError
from .schemas import TOPIC_SCENE_OBSTACLES, TOPIC_SCENE_PATH, TOPIC_SCENE_STATIC, TOPIC_TF_STATIC

__all__ = ["LiveAddress", "LiveServer", "STATIC_TOPICS", "parse_address"]

STATIC_TOPICS = (TOPIC_SCENE_STATIC, TOPIC_TF_STATIC, TOPIC_SCENE_OBSTACLES, TOPIC_SCENE_PATH)
QUEUE_SIZE = 8192  # messages waiting for the sender thread (a few seconds of a 4-world training log)
CLIENT_BACKLOG = 4096  # messages the SDK keeps per client before it drops that client's oldest
CLOSE_TIMEOUT_S = 5.0


class _Listener:
    """The SDK's ``ServerListener``: counts clients and re-sends the static topics to each new subscriber."""

    def __init__(self, live: LiveServer) -> None:
        self.live = live

    def on_subscribe(self, client, channel) -> None:
        self.live._subscribed(client.id, channel.topic)

    def on_unsubscribe(self, client, channel) -> None:
        self.live._unsubscribed(client.id, channel.topic)


class LiveServer:
    """The SDK WebSocket server and its sender thread; ``publish`` from any thread, ``close`` once.

    ``stats()``: ``address``, ``clients`` (connected and subscribed now), ``clients_max`` (most at once),
    ``subscriptions`` (client-topic pairs now), ``offered`` (messages published while a client subscribed to their
    topic, static re-sends included), ``sent`` (of those, handed to the SDK), ``dropped`` (refused by the full
    queue; ``offered == sent + dropped`` once closed), ``resent`` (static messages sent again to a new
    subscriber), ``queue_size`` and ``client_backlog``.
    """

    def __init__(self, address: LiveAddress, topics=(), *, queue_size: int = QUEUE_SIZE,
                 client_backlog: int = CLIENT_BACKLOG, name: str = "microbot") -> None:
        """``topics``: the channels to open before the server starts. Open every topic known up front here: the
        SDK may refuse a subscription that arrives right after it advertised a channel created while a client was
        connected ("subscribe to unknown channel"), and a viewer subscribes as soon as it sees the advertisement."""
        self.address = address
        self.ctx = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {t: open_channel(t, self.ctx) for t in topics}
        self._static: dict[str, tuple[object, int]] = {}
        self._lock = threading.Lock()
        self._queue: queue.Queue = queue.Queue(maxsize=int(queue_size))
        self._clients: dict[int, set[str]] = {}
        self.offered = self.sent = self.dropped = self.resent = self.clients_max = 0
        self.queue_size, self.client_backlog = int(queue_size), int(client_backlog)
        try:
            self.server = foxglove.start_server(name=name, host=address.host, port=address.port, context=self.ctx,
                                                server_listener=_Listener(self), message_backlog_size=client_backlog)
        except Exception as e:  # the SDK raises RuntimeError (address in use, bad host) or ValueError
            raise LoggingError(f"cannot start the live view server on {address}: {e}") from e
        self.port = self.server.port
        self._thread = threading.Thread(target=self._send_loop, name="microbot-live", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        """What to open in the viewer: ``ws://HOST:PORT``."""
        return f"ws://{LiveAddress(self.address.host, self.port)}"

    def open(self, topics) -> None:
        """Create (advertise) these topics' channels now, so a viewer sees them before their first message."""
        for topic in topics:
            self._channel(topic)

    def publish(self, topic: str, msg, log_time: int, static: bool = False) -> None:
        """Send ``msg`` (a Foxglove message or JSON bytes) on ``topic`` at ``log_time`` (ns) to the clients that
        subscribe to it; ``static``: also keep it for clients that subscribe later. Never blocks."""
        ch = self._channel(topic)
        if static:
            with self._lock:
                self._static[topic] = (msg, int(log_time))
        if ch.has_sinks():
            self._put(ch, msg, int(log_time))

    def stats(self) -> dict:
        with self._lock:
            clients, subs = len(self._clients), sum(map(len, self._clients.values()))
        return {"address": self.url, "clients": clients, "clients_max": self.clients_max, "subscriptions": subs,
                "offered": self.offered, "sent": self.sent, "dropped": self.dropped, "resent": self.resent,
                "queue_size": self.queue_size, "client_backlog": self.client_backlog}

    def close(self) -> dict:
        """Send what is queued (at most ``CLOSE_TIMEOUT_S``), stop the server; returns ``stats()``."""
        if self._thread.is_alive():
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=CLOSE_TIMEOUT_S)
            self._thread.join(CLOSE_TIMEOUT_S)
        self.server.stop()
        return self.stats()

    # ------------------------------------------------------------------ internals
    def _channel(self, topic: str):
        ch = self._channels.get(topic)
        if ch is None:
            with self._lock:
                ch = self._channels.get(topic)
                if ch is None:
                    ch = self._channels[topic] = open_channel(topic, self.ctx)
        return ch

    def _put(self, ch, msg, log_time: int) -> None:
        with self._lock:
            self.offered += 1
        try:
            self._queue.put_nowait((ch, msg, log_time))
        except queue.Full:
            with self._lock:
                self.dropped += 1

    def _send_loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            ch, msg, log_time = item
            ch.log(msg, log_time=log_time)
            self.sent += 1

    def _subscribed(self, client: int, topic: str) -> None:
        with self._lock:
            self._clients.setdefault(client, set()).add(topic)
            self.clients_max = max(self.clients_max, len(self._clients))
            kept = self._static.get(topic)
            ch = self._channels.get(topic)
        if kept is not None and ch is not None:
            self.resent += 1
            self._put(ch, *kept)

    def _unsubscribed(self, client: int, topic: str) -> None:
        with self._lock:
            topics = self._clients.get(client)
            if topics is not None:
                topics.discard(topic)
                if not topics:
                    del self._clients[client]
