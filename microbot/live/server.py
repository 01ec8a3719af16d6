"""Live view: a run's messages on a Foxglove WebSocket server (``foxglove-sdk``), as its MCAP file holds them.

``LiveServer(address)`` starts the SDK's server (``foxglove.start_server``) on its own ``foxglove.Context`` with the
same topics and schemas as the MCAP writer (``channels.open_channel``). Whoever builds the messages (the
``Recorder``, the virtual rig) hands each one to ``publish``; that never blocks and never waits for a client:

- nothing is queued while no client subscribes to the topic (``Channel.has_sinks``);
- otherwise the message goes into a bounded queue (``queue_size`` messages) that one thread empties into the SDK;
  a full queue drops the message and counts it (``stats()["dropped"]``);
- the SDK keeps at most ``client_backlog`` messages per client and drops a slow client's oldest ones itself
  (it does not count those: see the README).

Time: the server has the SDK's ``time`` capability and publishes the run's clock (``broadcast_time``): before the
first message of each newer log time (ns) the sender thread sends that time, so a viewer that stamps what it
receives with the server's clock (Lichtblick and Foxglove do, for a live connection) plots and logs the run in its
own time (the sim clock: the run's start + simulated time), as the MCAP file does. Time messages are limited by a
token bucket: ``TIME_BURST`` back to back (a training's sampled rollout, ~20-33 log times within a few ms, each gets
its own), then one every ``TIME_EVERY_S`` of wall time, and the newest once the queue is idle. The SDK sends time and
data on two queues and picks between them at random (the sender waits ``TIME_SETTLE_S`` before and after a time
message to keep them apart), so a message can be stamped one log time off now and then, more often when a client is
behind (and a new subscriber's first message a few steps early, with the clock of its subscription: 200-250 ms at
50 ms a step, seen in tests/test_logging_live.py); past the burst, faster than 100 steps a second, steps within one
``TIME_EVERY_S`` share a stamp.

Static data (``STATIC_TOPICS``: the scene, ``/tf_static``, obstacles, path): the newest message of each is kept and
sent again whenever a client subscribes to its topic and every ``static_every_s`` seconds (wall clock) while one
does, with its original log time: a viewer panel added after its topic was subscribed (a layout imported after
connecting) gets it too, although the viewer does not subscribe again. The newest ``/tf`` is kept and sent again
the same way (the recorder publishes it as static): a viewer that connects between a training's sampled rollouts
places every world at once instead of showing "Missing transform" until the next one.

Log replay: the last ``LOG_REPLAY`` lines of ``/log`` (episode starts, outcomes, warnings) are kept and sent again
to a client that subscribes to ``/log`` while no other client does (the SDK cannot address one client of a
channel: another viewer would see the lines twice), so a viewer that opens its log panel late still sees the run's
start.

Phases: a command that writes several logs (a training, then its evaluation) serves them on one server
(``session.LiveSession``); ``begin`` starts the next log's phase there: its own counts, its kept messages and its
own clock, which may start earlier than the last one's (Lichtblick takes a jump back for a seek).

Clients speak the Foxglove WebSocket protocol under its current name, ``foxglove.sdk.v1`` (the SDK refuses the
older name ``foxglove.websocket.v1``): Foxglove, or Lichtblick from the release that added it.
"""
from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import deque

import foxglove
from foxglove.websocket import Capability

from microbot.logging.channels import open_channel
from microbot.logging.errors import LiveViewError
from microbot.logging.schemas import (
    TOPIC_LOG,
    TOPIC_SCENE_OBSTACLES,
    TOPIC_SCENE_PATH,
    TOPIC_SCENE_STATIC,
    TOPIC_TF_STATIC,
)

from .address import LiveAddress, parse_address

__all__ = ["LiveAddress", "LiveServer", "STATIC_TOPICS", "TIME_BURST", "parse_address"]

STATIC_TOPICS = (TOPIC_SCENE_STATIC, TOPIC_TF_STATIC, TOPIC_SCENE_OBSTACLES, TOPIC_SCENE_PATH)
QUEUE_SIZE = 8192  # messages waiting for the sender thread (a few seconds of a 4-world training log)
CLIENT_BACKLOG = 4096  # messages the SDK keeps per client before it drops that client's oldest
STATIC_EVERY_S = 1.0  # s (wall clock) between re-sends of the static topics while a client subscribes
TIME_EVERY_S = 0.01  # s (wall clock): past a burst, the clock is sent at most this often (the SDK disconnects a
# client whose queue of control messages, time ones included, fills: one per step at training speed would fill it)
TIME_BURST = 48  # time messages sent back to back before TIME_EVERY_S applies: a sampled rollout's 20-33 log times
# (below the SDK's 64 control messages a client may have queued)
TIME_SETTLE_S = 0.0005  # s the sender waits before and after a time message, so the SDK sends it after the rows
# before it and before the rows after it: its poller picks at random between its time and data queues when both hold
# messages (tokio::select!). 33-step bursts of 4 worlds on 2 loaded cores: 97-99.6 % of the rows stamped with their
# own time (2.6 % with one time message per 10 ms; ~45 % without the waits, the rest one step late)
LOG_REPLAY = 256  # /log lines kept for a client that subscribes to the log later
CLOSE_TIMEOUT_S = 5.0


class _Listener:
    """The SDK's ``ServerListener``: counts clients and tells the sender thread of each new subscription."""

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
    topic, re-sends included), ``sent`` (of those, handed to the SDK), ``dropped`` (refused by the full queue;
    ``offered == sent + dropped`` once closed), ``resent`` (static messages sent again: to a new subscriber or
    every ``static_every_s``), ``replayed`` (log lines sent again to a late ``/log`` subscriber), ``queue_size``
    and ``client_backlog``; the counts and ``clients_max`` are the current phase's (since the start or ``begin``).
    """

    def __init__(self, address: LiveAddress, topics=(), *, queue_size: int = QUEUE_SIZE,
                 client_backlog: int = CLIENT_BACKLOG, static_every_s: float = STATIC_EVERY_S,
                 name: str = "microbot") -> None:
        """``topics``: the channels to open before the server starts. Open every topic known up front here: the
        SDK may refuse a subscription that arrives right after it advertised a channel created while a client was
        connected ("subscribe to unknown channel"), and a viewer subscribes as soon as it sees the advertisement."""
        self.address = address
        self.ctx = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {t: open_channel(t, self.ctx) for t in topics}
        self._static: dict[str, tuple[object, int]] = {}
        self._log: deque[tuple[object, int, bool]] = deque(maxlen=LOG_REPLAY)  # (msg, log time, sent to a new client)
        self._lock = threading.Lock()
        self._queue: queue.Queue = queue.Queue(maxsize=int(queue_size))
        self._clients: dict[int, set[str]] = {}
        self.offered = self.sent = self.dropped = self.resent = self.replayed = self.clients_max = 0
        self.queue_size, self.client_backlog = int(queue_size), int(client_backlog)
        self.static_every_s = float(static_every_s)
        self._clock_ns = 0  # the newest log time handed to the SDK
        self._sent_clock_ns = 0  # the newest time sent to the clients
        self._tokens, self._tokens_at = float(TIME_BURST), time.monotonic()  # time messages allowed now; when (s)
        try:
            self.server = foxglove.start_server(name=name, host=address.host, port=address.port, context=self.ctx,
                                                capabilities=[Capability.Time], server_listener=_Listener(self),
                                                message_backlog_size=client_backlog)
        except Exception as e:  # the SDK raises RuntimeError (address in use, bad host) or ValueError
            raise LiveViewError(f"cannot start the live view server on {address}: {e}") from e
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
        with self._lock:
            live = ch.has_sinks()
            if static:
                self._static[topic] = (msg, int(log_time))
            elif topic == TOPIC_LOG:  # sent now to a client the listener has not told of yet: it has this line
                unseen = live and not any(TOPIC_LOG in topics for topics in self._clients.values())
                self._log.append((msg, int(log_time), unseen))
        if live:
            self._put(("data", ch, msg, int(log_time)))

    def stats(self) -> dict:
        with self._lock:
            clients, subs = len(self._clients), sum(map(len, self._clients.values()))
        return {"address": self.url, "clients": clients, "clients_max": self.clients_max, "subscriptions": subs,
                "offered": self.offered, "sent": self.sent, "dropped": self.dropped, "resent": self.resent,
                "replayed": self.replayed, "queue_size": self.queue_size, "client_backlog": self.client_backlog}

    def begin(self) -> None:
        """A new phase on this server (the evaluation after a training, a chain's next stage: ``session``): its counts
        start from zero (``clients_max`` from the clients subscribed now); the kept static messages and log lines are
        let go (the next log sends its own); the clock starts again, so the next message's time goes out even if it
        is earlier than the last one (Lichtblick takes a jump back for a seek)."""
        with self._lock:
            self.offered = self.sent = self.dropped = self.resent = self.replayed = 0
            self.clients_max = len(self._clients)
            self._static.clear()
            self._log.clear()
        self._control(("begin",))

    def settle(self, timeout_s: float = CLOSE_TIMEOUT_S) -> dict:
        """Wait (at most ``timeout_s`` s) until what was published so far is handed to the SDK; returns
        ``stats()``, whose ``offered == sent + dropped`` then holds."""
        done = threading.Event()
        self._control(("sync", done))
        done.wait(timeout_s)
        return self.stats()

    def close(self) -> dict:
        """Send what is queued (at most ``CLOSE_TIMEOUT_S``), stop the server; returns ``stats()``."""
        if self._thread.is_alive():
            self._control(None)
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

    def _control(self, item: tuple) -> None:
        """Queue an item for the sender thread that must not be dropped (waits for room, ``CLOSE_TIMEOUT_S`` at
        most)."""
        if self._thread.is_alive():
            with contextlib.suppress(queue.Full):
                self._queue.put(item, timeout=CLOSE_TIMEOUT_S)

    def _put(self, item: tuple, count: int = 1) -> None:
        """Queue ``item`` for the sender thread; ``count``: the messages it stands for (offered, or dropped)."""
        with self._lock:
            self.offered += count
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._lock:
                self.dropped += count

    def _send_loop(self) -> None:
        """The sender thread: queued messages in order, each newer log time sent first; the static topics again
        every ``static_every_s`` while a client subscribes."""
        due = time.monotonic() + self.static_every_s
        while True:
            behind = self._clock_ns > self._sent_clock_ns
            wait = min(due, self._next_token_at()) if behind else due
            try:
                item = self._queue.get(timeout=max(0.0, wait - time.monotonic()))
            except queue.Empty:
                item = ("statics",) if time.monotonic() >= due else ("clock",)
            if item is None:
                return
            if item[0] == "data":
                self._send(*item[1:])
            elif item[0] == "statics":
                self._send_statics()
                due = time.monotonic() + self.static_every_s
            elif item[0] == "clock":
                self._time(force=True)
            elif item[0] == "begin":  # a new phase: its first message sends its time, earlier or not
                self._clock_ns = self._sent_clock_ns = 0
            elif item[0] == "sync":
                item[1].set()
            else:  # ("again", [(ch, msg, log_time), ...]): a new subscriber's static message or log lines
                if self._clock_ns:
                    self._time(force=True, again=True)  # a clock for a client that has none yet
                for ch, msg, log_time in item[1]:
                    self._send(ch, msg, log_time)

    def _send(self, ch, msg, log_time: int) -> None:
        """Hand ``msg`` to the SDK; a newer log time (ns) than any before goes out first, while the bucket allows."""
        if log_time > self._clock_ns:
            self._clock_ns = log_time
            self._time()
        ch.log(msg, log_time=log_time)
        with self._lock:
            self.sent += 1

    def _time(self, force: bool = False, again: bool = False) -> None:
        """Send the clock (the newest log time) if it moved on and a token is left (``TIME_BURST`` at most, one more
        every ``TIME_EVERY_S`` s), or anyway with ``force``; ``again``: also when it did not move (for a new client)."""
        if self._clock_ns <= self._sent_clock_ns and not again:
            return
        now = time.monotonic()
        self._tokens = min(float(TIME_BURST), self._tokens + (now - self._tokens_at) / TIME_EVERY_S)
        self._tokens_at = now
        if force or self._tokens >= 1.0:
            time.sleep(TIME_SETTLE_S)  # the rows before it leave the SDK's data queue first...
            self.server.broadcast_time(self._clock_ns)
            self._sent_clock_ns, self._tokens = self._clock_ns, max(0.0, self._tokens - 1.0)
            time.sleep(TIME_SETTLE_S)  # ...and it leaves before the rows after it

    def _next_token_at(self) -> float:
        """When (``time.monotonic``, s) the bucket holds a whole token again."""
        return self._tokens_at + max(0.0, 1.0 - self._tokens) * TIME_EVERY_S

    def _send_statics(self) -> None:
        with self._lock:
            kept = [(self._channels[t], *m) for t, m in self._static.items() if t in self._channels]
        for ch, msg, log_time in kept:
            if ch.has_sinks():
                with self._lock:
                    self.offered += 1
                    self.resent += 1
                self._send(ch, msg, log_time)

    def _subscribed(self, client: int, topic: str) -> None:
        with self._lock:
            alone = not any(topic in topics for c, topics in self._clients.items() if c != client)
            self._clients.setdefault(client, set()).add(topic)
            self.clients_max = max(self.clients_max, len(self._clients))
            ch = self._channels.get(topic)
            again = [self._static[topic]] if topic in self._static else []
            if topic == TOPIC_LOG and alone:
                again = [(msg, t) for msg, t, sent in self._log if not sent]
                self.replayed += len(again)
            elif again:
                self.resent += 1
        if ch is not None:
            self._put(("again", [(ch, msg, t) for msg, t in again]), count=len(again))

    def _unsubscribed(self, client: int, topic: str) -> None:
        with self._lock:
            topics = self._clients.get(client)
            if topics is not None:
                topics.discard(topic)
                if not topics:
                    del self._clients[client]
