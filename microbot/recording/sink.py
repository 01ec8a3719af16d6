"""Where the logger's blocks go: one interface, an in-process and a background implementation.

``RolloutLogger`` gathers the logged worlds, stamps them with log times and hands them to a sink; the sink's
``Recorder`` turns them into MCAP messages. ``InlineSink`` runs the recorder in this process; ``BackgroundSink``
(``microbot.recording.worker``) runs it in a writer process. Both have the same methods:

``send(name, *args)``: call ``Recorder.<name>(*args)`` (``setup``, ``block``, ``set_obstacles``, ``set_path``,
``image``, ``message``, ``end_episodes``, ``training``), in order; ``check()``: raise a failure reported so far;
``flush()``: everything sent is written and its chunk finished; ``close(t_ns)``: finish the file; ``abort()``: stop
after a failure, raising nothing. ``paths``: segment files written (final after ``close``); ``live_stats``: the live
view's counts (``live.LiveServer.stats``; final after ``close``, None without one). I/O failures raise ``LoggingError``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol

from microbot.live.session import LiveSession
from microbot.logging.errors import LoggingError
from microbot.logging.writer import SegmentFile  # noqa: F401 - kept importable from here, where it used to live

from .recorder import Recorder, RecorderConfig
from .worker import BackgroundSink

__all__ = ["BACKGROUND_CALLS", "InlineSink", "LoggingError", "Sink", "open_sink"]

BACKGROUND_CALLS = ("setup", "block", "set_obstacles", "set_path", "image", "message", "end_episodes", "training")


class Sink(Protocol):
    paths: list[Path]
    live_stats: dict | None

    def send(self, name: str, *args) -> None: ...
    def check(self) -> None: ...
    def flush(self) -> None: ...
    def close(self, t_ns: int) -> None: ...
    def abort(self) -> None: ...


class InlineSink:
    """The recorder in this process: ``send`` builds and writes the messages before it returns."""

    def __init__(self, cfg: RecorderConfig) -> None:
        self.recorder = Recorder(cfg)

    @property
    def paths(self) -> list[Path]:
        return list(self.recorder.paths)

    @property
    def live_stats(self) -> dict | None:
        live = self.recorder.live
        return live.stats() if live is not None else self.recorder.live_stats

    def send(self, name: str, *args) -> None:
        if name not in BACKGROUND_CALLS:
            raise ValueError(f"not a recorder call: {name!r}")
        getattr(self.recorder, name)(*args)
        self.recorder.writer.check()

    def check(self) -> None:
        self.recorder.writer.check()

    def flush(self) -> None:
        self.recorder.flush()

    def close(self, t_ns: int) -> None:
        self.recorder.close(t_ns)

    def abort(self) -> None:
        self.recorder.abort()


def open_sink(cfg: RecorderConfig, background: bool) -> Sink:
    """An ``InlineSink``, or with ``background`` a ``worker.BackgroundSink`` (starting it takes a few seconds).
    Opening the first segment fails here, with ``LoggingError``, in both. A ``LiveSession`` serves from this process
    only (``ValueError`` with ``background``)."""
    if background and isinstance(cfg.live, LiveSession):
        raise ValueError("a LiveSession serves from this process: give a background logger an address instead")
    if background:
        return BackgroundSink(cfg)
    return InlineSink(cfg)
