"""Errors a user can cause and fix (a bad recipe, a missing checkpoint, a wrong device): the ``microbot`` command
prints these as one line and exits with their ``exit_status`` (2; a failed write 74); anything else is a bug and
keeps its traceback."""
from __future__ import annotations


class UserError(Exception):
    """Base of the errors the command line reports as one line (the message names the thing that is wrong)."""

    exit_status = 2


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

    def __init__(self, what: str, kept: str = "", hint: str = ""):
        self.what, self.kept, self.hint = what, kept, hint
        super().__init__("; ".join(part for part in (what, kept, hint) if part))

    def but(self, kept: str | None = None, hint: str | None = None) -> WriteError:
        """The same failure with another ``kept`` or ``hint`` (a caller that knows more about how to go on)."""
        return WriteError(self.what, self.kept if kept is None else kept, self.hint if hint is None else hint)
