"""The background MCAP writer: ``BackgroundSink`` (this side) and the process it talks to.

``RolloutLogger(background=True)`` starts ``python -m microbot.recording.worker FD`` with one end of a socketpair as
file descriptor FD: a fresh interpreter (not a fork: the parent may hold CUDA and thread pools; and unlike
multiprocessing's spawn it does not re-import the caller's ``__main__``). The process owns the MCAP file and a
``Recorder``; the training process only gathers and copies the logged worlds. It runs in a session of its own, so a
signal to the training's process group does not reach it: the training closes the log when it stops. If the training
process dies, even by SIGKILL, the writer reads end-of-file on its pipe and closes the file properly (summary
included).

Protocol (pickled tuples): ``("init", RecorderConfig)`` -> ``("ok", paths)`` or ``("error", failure)``; then
``("call", name, args)`` for each ``Recorder`` call, ``("sync",)`` and ``("close", t_ns)``, each of the last two
answered with ``("done", (paths, failure, live_stats))``. A failure is ``(kind, text)``, ``kind`` the name of the
``LoggingError`` class (``LiveViewError`` for the live view), so this side raises the same kind. A failure is also
sent as ``("failed", failure)`` when it happens; after one the process only drains the pipe. A writer process that
dies or stops answering is a ``WriterDied``, saying how it ended.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from multiprocessing import Pipe
from multiprocessing.connection import Connection
from pathlib import Path

import microbot
from microbot.logging.errors import LiveViewError, LoggingError, WriterDied

from .recorder import Recorder, RecorderConfig

START_TIMEOUT_S = 300.0
REPLY_TIMEOUT_S = 600.0
_KINDS = {cls.__name__: cls for cls in (LoggingError, LiveViewError)}


def _failure(e: Exception) -> tuple[str, str]:
    """An exception of the writer process as ``(kind, text)`` for the pipe."""
    if isinstance(e, LoggingError):
        return type(e).__name__ if type(e).__name__ in _KINDS else "LoggingError", str(e)
    return "LoggingError", f"{type(e).__name__}: {e}"


def _error(failure: tuple[str, str]) -> LoggingError:
    kind, text = failure
    return _KINDS.get(kind, LoggingError)(text)


def _ended(proc: subprocess.Popen) -> str:
    """How the writer process ended, in words: ``exit code 1``, ``killed by signal 9 (SIGKILL)`` or still running."""
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(1.0)  # a pipe closed by a dying process: let it finish dying
    code = proc.poll()
    if code is None:
        return "still running"
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by signal {-code} ({signal.Signals(-code).name})"
        return f"killed by signal {-code}"
    return f"exit code {code}"


class BackgroundSink:
    """``sink.Sink`` whose recorder runs in the writer process; ``send`` only pickles onto the pipe."""

    def __init__(self, cfg: RecorderConfig) -> None:
        self.conn, child = Pipe(duplex=True)
        fd = child.fileno()
        root = str(Path(microbot.__file__).resolve().parents[1])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
        # -c, not -m: the package imports this module, and runpy warns when it then runs it a second time as __main__
        code = "from microbot.recording.worker import main; main()"
        # its own session: a signal to the training's process group (Ctrl-C, a scheduler's SIGTERM) reaches the
        # training alone, which then closes the log through this process; a dead training is end-of-file here
        self.proc = subprocess.Popen([sys.executable, "-c", code, str(fd)], pass_fds=(fd,), stdin=subprocess.DEVNULL,
                                     env=env, start_new_session=True)
        child.close()
        self.failed: tuple[str, str] | None = None
        self._send(("init", cfg))
        kind, value = self._recv(START_TIMEOUT_S)
        if kind == "error":
            self.proc.wait(10)
            raise _error(value)
        self.paths: list[Path] = [Path(p) for p in value]
        self.live_stats: dict | None = None

    def send(self, name: str, *args) -> None:
        self._send(("call", name, args))

    def check(self) -> None:
        """Raise the writer's failure, if it reported one (non-blocking)."""
        while self.failed is None and self.conn.poll():
            kind, value = self._recv(0)
            if kind == "failed":
                self.failed = value
        if self.failed is not None:
            raise _error(self.failed)

    def flush(self) -> None:
        self._request(("sync",))
        self.check()

    def close(self, t_ns: int) -> None:
        """Finish the file in the writer process and wait for it to exit."""
        try:
            if self.proc.poll() is None:
                self._request(("close", t_ns))
            elif self.proc.returncode != 0 and self.failed is None:
                raise WriterDied(f"the MCAP writer process died ({_ended(self.proc)}) before it closed the log")
        except WriterDied:
            raise
        except LoggingError as e:
            self.failed = self.failed or _failure(e)
        finally:
            self._stop(REPLY_TIMEOUT_S)
        if self.failed:
            raise _error(self.failed)

    def abort(self) -> None:
        self._stop(10.0)

    def _stop(self, timeout: float) -> None:
        self.conn.close()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()

    def _send(self, msg) -> None:
        try:
            self.conn.send(msg)
        except (BrokenPipeError, OSError) as e:
            raise WriterDied(f"the MCAP writer process died ({_ended(self.proc)}): {e}") from e

    def _recv(self, timeout: float):
        if not self.conn.poll(timeout):
            raise WriterDied(f"the MCAP writer process did not answer within {timeout:g} s ({_ended(self.proc)})")
        try:
            return self.conn.recv()
        except (EOFError, OSError) as e:
            raise WriterDied(f"the MCAP writer process died ({_ended(self.proc)})") from e

    def _request(self, msg) -> None:
        self._send(msg)
        while True:
            kind, value = self._recv(REPLY_TIMEOUT_S)
            if kind == "failed":
                self.failed = self.failed or value
            elif kind == "done":
                paths, failed, self.live_stats = value
                self.paths = [Path(p) for p in paths]
                self.failed = self.failed or failed
                return


def serve(conn: Connection) -> None:
    """Body of the writer process: one ``Recorder``, driven by the messages on ``conn`` until ``close`` or EOF."""
    _, cfg = conn.recv()
    try:
        rec = Recorder(cfg)
    except (LoggingError, ValueError) as e:
        conn.send(("error", _failure(e)))
        return
    conn.send(("ok", [str(p) for p in rec.paths]))
    failed, last_t = None, cfg.start_ns
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the training process is gone: finish the file
            msg, conn = ("close", None), None
        if failed is None:
            try:
                last_t = _apply(rec, msg, last_t)
            except Exception as e:
                failed = _failure(e)
                rec.abort()
                if conn is not None:
                    conn.send(("failed", failed))
        if conn is None:
            return
        if msg[0] in ("sync", "close"):
            live = rec.live.stats() if rec.live is not None else rec.live_stats
            conn.send(("done", ([str(p) for p in rec.paths], failed, live)))
        if msg[0] == "close":
            return


def _apply(rec: Recorder, msg: tuple, last_t: int) -> int:
    """Carry out one message; returns the newest log time seen (for a close after the parent died)."""
    kind = msg[0]
    if kind == "call":
        name, args = msg[1], msg[2]
        getattr(rec, name)(*args)
        rec.writer.check()
        if name == "block":
            last_t = int(args[5][-1])  # times_next
        elif name != "setup":  # every other call ends with its log time
            last_t = max(last_t, int(args[-1]))
    elif kind == "sync":
        rec.flush()
    elif kind == "close":
        rec.close(msg[1] if msg[1] is not None else last_t)
    return last_t


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or not argv[0].isdigit():
        raise SystemExit("usage: python -m microbot.recording.worker FD  (started by RolloutLogger(background=True))")
    serve(Connection(int(argv[0])))


if __name__ == "__main__":
    main()
