"""TensorBoard scalars of a training run (``tb/``), and what a failed write of them does.

TensorBoard writes its event file from a thread of its own; a full disk or a vanished folder makes that thread
print a traceback and the next call raise. :class:`Scalars` keeps the thread quiet and turns the failure into the
run's logging policy: with ``log.required`` a :class:`~microbot.errors.WriteError` naming the folder and the cause;
without it one warning, and the run goes on without scalars (as the MCAP log does).
"""
from __future__ import annotations

import threading
import warnings
from pathlib import Path

from microbot.errors import WriteError
from microbot.files.atomic import reason


class Scalars:
    """``add_scalar`` and ``close`` of a ``SummaryWriter`` writing to ``folder``; see the module docstring."""

    def __init__(self, folder: Path, required: bool):
        from torch.utils.tensorboard import SummaryWriter  # optional: tensorboard may be absent (the caller checks)

        self.folder, self.required = Path(folder), required
        self.failed: WriteError | None = None
        self._hook = threading.excepthook
        threading.excepthook = self._thread_failed
        try:
            self._writer = SummaryWriter(str(self.folder))
        except OSError as e:
            self._writer, threading.excepthook = None, self._hook  # no writer thread was started
            self._fail(e)

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self._guarded("add_scalar", tag, value, step)

    def flush(self) -> None:
        """Write what is queued to the event file now."""
        self._guarded("flush")

    def close(self) -> None:
        """Flush and close the event file; safe to call twice."""
        try:
            self._guarded("close")
        finally:
            self._writer = None
            if threading.excepthook == self._thread_failed:
                threading.excepthook = self._hook

    def _guarded(self, name: str, *args) -> None:
        if self._writer is None:
            return
        try:
            getattr(self._writer, name)(*args)
        except OSError as e:
            self._fail(e)

    def _fail(self, e: OSError) -> None:
        self.failed = WriteError(f"cannot write TensorBoard scalars to {self.folder}: "
                                 f"{reason(e, self.folder / 'events')}")
        self._writer = None  # its writer thread is gone: nothing more can be written, and closing would raise again
        if self.required:
            raise self.failed
        warnings.warn(f"TensorBoard scalars turned off: {self.failed}; training goes on without them "
                      "(log.required=false)", RuntimeWarning, stacklevel=4)

    def _thread_failed(self, args) -> None:
        """The event writer's thread failed on a write: quiet here, raised by the next call in the main thread."""
        if isinstance(args.exc_value, OSError) and type(args.thread).__name__ == "_AsyncWriterThread":
            return
        self._hook(args)
