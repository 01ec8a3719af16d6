"""Errors a user can cause and fix (a bad recipe, a missing checkpoint, a wrong device): the ``microbot`` command
prints these as one line and exits with their ``exit_status`` (2; a failed write 74; a log writer process that died
75); anything else is a bug and keeps its traceback."""
from __future__ import annotations


class UserError(Exception):
    """Base of the errors the command line reports as one line (the message names the thing that is wrong)."""

    exit_status = 2


class Resumable(UserError):
    """A stop that says what happened (``what``) and how to go on (``hint``, e.g. ``continue with ... --resume
    RUN``); ``but(hint=...)``: the same stop as told by a caller that knows better how to go on (a chain)."""

    def __init__(self, what: str, hint: str = ""):
        self.what, self.hint = what, hint
        super().__init__(f"{what}; {hint}" if hint else what)

    def but(self, hint: str) -> Resumable:
        told = type(self).__new__(type(self))  # its other attributes (a signal's number) kept
        told.__dict__.update(self.__dict__)
        told.hint, told.args = hint, (f"{self.what}; {hint}" if hint else self.what,)
        return told


class ConfigError(UserError, ValueError):
    """A recipe, a config file or an override is invalid; the message names the key and where it came from."""


class CheckpointError(UserError):
    """A checkpoint or run folder is missing, unreadable, or not a microbot checkpoint."""


class RunDirError(UserError):
    """A run folder cannot be used as asked (it exists and is finished, it is a file, it cannot be created)."""


class WriteError(UserError):
    """A file of a run could not be written (a full disk, a read-only or vanished folder). The message says which
    file and why (``what``), what is kept (``kept``) and how to go on (``hint``); exit status 74 (sysexits'
    EX_IOERR), so a script can tell "free space and run again" from a wrong input (2)."""

    exit_status = 74
    remedy = "free space, then "  # said before ``hint``: the usual cause of a failed write is a full disk

    def __init__(self, what: str, kept: str = "", hint: str = ""):
        """``hint``: how to go on once the cause is gone, e.g. ``continue with --resume RUN``."""
        self.what, self.kept, self.hint = what, kept, hint
        super().__init__("; ".join(part for part in (what, kept, self.remedy + hint if hint else "") if part))

    def but(self, kept: str | None = None, hint: str | None = None) -> WriteError:
        """The same failure with another ``kept`` or ``hint`` (a caller that knows more about how to go on)."""
        return type(self)(self.what, self.kept if kept is None else kept, self.hint if hint is None else hint)


class WriterLost(WriteError):
    """A process of the command's own that writes its log (the background MCAP writer) died or stopped answering:
    killed, out of memory, not a full disk. Says how it ended, what is kept and how to go on, like a failed write;
    exit status 75 (sysexits' EX_TEMPFAIL: run again)."""

    exit_status = 75
    remedy = ""
