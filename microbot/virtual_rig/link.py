"""Clients of a virtual rig's command channel (``microbot.virtual_rig.device``): ``VirtualRigProcess`` starts one as a
child
process and talks to it over its stdin/stdout; ``RigControl`` attaches to one that runs elsewhere through its TCP
control address (``microbot rig virtual --control HOST:PORT``). Both take the rig's commands (``state``,
``advance``, ``place``, ``camera``, ``mr``) and keep the latest truth the rig reported (``latest``), which a
virtual clock (``microbot.envs.clock.VirtualClock``) reads."""
from __future__ import annotations

import contextlib
import json
import os
import selectors
import socket
import subprocess
import sys
import threading
from pathlib import Path

import microbot
from microbot.envs.clock import VirtualClock
from microbot.hw._process import quit_process


class RigLink:
    """A virtual rig's commands, one at a time: ``command(line) -> dict`` (a RuntimeError if refused)."""

    latest: dict | None = None  # the latest reply that carried the truth (``t``, pose, frames)
    clock_kind: str = "real"

    def _exchange(self, line: str, timeout: float) -> dict:
        raise NotImplementedError

    def command(self, line: str, timeout: float = 10.0) -> dict:
        out = self._exchange(line.strip(), timeout)
        if not out.get("ok"):
            raise RuntimeError(f"virtual rig refused {line!r}: {out.get('error')}")
        if isinstance(out.get("frames"), dict) and "t" in out:  # advance, place (virtual clock): the truth
            self.latest = out
        return out

    def state(self) -> dict:
        return self.command("state")

    def advance(self, seconds: float) -> dict:
        """Virtual clock: the world ``seconds`` on; returns the rig's truth then."""
        return self.command(f"advance {seconds!r}", timeout=60.0)

    def clock(self) -> VirtualClock | None:
        """The rig's virtual clock (None if it runs in real time)."""
        if self.clock_kind != "virtual":
            return None
        return VirtualClock(self.advance, latest=lambda: self.latest)


class VirtualRigProcess(RigLink):
    """``microbot rig virtual`` as a child process: ``port``, ``cameras``, ``command(line)``, ``state()``.

    For tests and benchmarks: a real process with its own GIL, reached exactly like hardware. ``args`` are the
    command's flags (e.g. ``["--clock", "virtual", "--plant", "ideal"]``)."""

    def __init__(self, args: list[str] | None = None, start_timeout_s: float = 180.0):
        env = dict(os.environ)
        root = str(Path(microbot.__file__).resolve().parent.parent)  # the folder microbot is imported from
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        # its own session: a signal to the host's process group (Ctrl-C, a scheduler's SIGTERM) reaches the host
        # alone, which then switches the coils off and stops this rig itself; if the host dies, even by SIGKILL, the
        # rig reads end-of-file on its stdin and stops (``microbot.virtual_rig.serve``)
        self._proc = subprocess.Popen([sys.executable, "-m", "microbot", "rig", "virtual", *(args or [])],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1, env=env,
                                      start_new_session=True)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._proc.stdout, selectors.EVENT_READ)
        self._lock = threading.Lock()
        try:
            info = self._readline(start_timeout_s)
        except Exception:
            self.close()
            raise
        self.info = info
        self.port, self.cameras = info["port"], list(info["cameras"])
        self.live = info.get("live")  # ws://HOST:PORT with --live
        self.control = info.get("control")  # HOST:PORT with --control
        self.clock_kind = info.get("clock", "real")
        self.plant = info.get("plant")

    def _readline(self, timeout: float) -> dict:
        if not self._sel.select(timeout):
            raise TimeoutError(f"virtual rig said nothing within {timeout} s")
        line = self._proc.stdout.readline()
        if not line:
            raise RuntimeError(f"virtual rig exited (code {self._proc.poll()})")
        return json.loads(line)

    def _exchange(self, line: str, timeout: float) -> dict:
        with self._lock:
            self._proc.stdin.write(line + "\n")
            self._proc.stdin.flush()
            return self._readline(timeout)

    def alive(self) -> bool:
        return self._proc.poll() is None

    def close(self) -> int | None:
        return quit_process(self._proc, timeout=10)

    def __enter__(self) -> VirtualRigProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RigControl(RigLink):
    """A virtual rig started elsewhere, reached through its TCP control address ``HOST:PORT``."""

    def __init__(self, address: str, timeout_s: float = 10.0):
        host, _, port = address.rpartition(":")
        if not port.isdigit():
            raise ValueError(f"--rig-control {address!r}: expected HOST:PORT")
        self.address = address
        try:
            self._sock = socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s)
        except OSError as e:
            raise ConnectionError(f"--rig-control {address}: cannot connect ({e})") from None
        self._file = self._sock.makefile("rw", encoding="utf-8", newline="\n")
        self._lock = threading.Lock()
        self.clock_kind = self.command("state").get("clock", "real")

    def _exchange(self, line: str, timeout: float) -> dict:
        with self._lock:
            self._sock.settimeout(timeout)
            try:
                self._file.write(line + "\n")
                self._file.flush()
                reply = self._file.readline()
            except OSError as e:
                raise ConnectionError(f"virtual rig control {self.address}: {e}") from None
        if not reply:
            raise ConnectionError(f"virtual rig control {self.address} closed the connection")
        return json.loads(reply)

    def close(self) -> None:
        for f in (self._file, self._sock):
            with contextlib.suppress(OSError):
                f.close()
