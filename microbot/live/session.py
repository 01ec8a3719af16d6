"""``LiveSession``: one live server for a whole command, kept open from one log to the next.

``microbot train RECIPE --live ADDR`` writes several logs one after another: the training's (each stage's, for a
chain), then its evaluation's. Each used to start a server of its own and close it at its end, so a viewer lost
the connection between them, and the evaluation (~3 s) was over before Lichtblick's 3 s reconnect. A session
serves them all on one server: the first log that attaches starts it with that log's topics (``LiveServer`` wants
the topics known up front), each later one opens its own topics on it and begins a new phase there
(``LiveServer.begin``: its own counts, its own clock); ``detach`` hands a log its phase's counts, and the command
closes the session at its end. Used from the process that builds the messages (not a background writer).

A topic that a later log opens while a viewer is connected (an evaluation world the training did not log) is
advertised to it then, and the SDK (0.30) may refuse a subscription that comes right after that advertisement
("subscribe to unknown channel": it sends the advertisement before it records the channel for the client; ~1 in 8
of a test client's instant subscriptions here). The shipped layout's panels use topics the training opens.
"""
from __future__ import annotations

from microbot.logging.errors import LiveViewError

from .address import LiveAddress, check_free
from .server import LiveServer

__all__ = ["LiveSession", "LiveTarget"]


class LiveSession:
    """The live server of one command at ``address`` (started by the first ``attach``); ``close`` once at the end."""

    def __init__(self, address: LiveAddress) -> None:
        self.address = address
        self.server: LiveServer | None = None

    def check(self) -> None:
        """``LiveViewError`` unless the server runs or could start on ``address`` now."""
        if self.server is None:
            try:
                check_free(self.address)
            except ValueError as e:
                raise LiveViewError(f"cannot start the live view server on {self.address}: {e}") from None

    def attach(self, topics) -> LiveServer:
        """The server for the next log, which publishes on ``topics``: started with them, or (already running) with
        them opened and a new phase begun."""
        if self.server is None:
            self.server = LiveServer(self.address, topics)
        else:
            self.server.open(topics)
            self.server.begin()
        return self.server

    def detach(self) -> dict | None:
        """The phase's counts once what its log published is handed to the SDK (``LiveServer.settle``); the server
        goes on. None once the session is closed."""
        return self.server.settle() if self.server is not None else None

    def close(self) -> dict | None:
        """Stop the server (if it started); returns its last phase's counts."""
        stats, self.server = (self.server.close() if self.server is not None else None), None
        return stats

    def __enter__(self) -> LiveSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# what a log's ``live`` takes: an address (a server of its own) or a command's session
LiveTarget = str | LiveAddress | LiveSession
