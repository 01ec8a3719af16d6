"""A command run as a subprocess in a process group of its own and signalled there, as a terminal's Ctrl-C
(SIGINT) or a scheduler's stop (SIGTERM) reaches a whole group: ``start`` it, ``stop_group_at`` a line it prints,
``check_stop`` what it ended with."""
from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from microbot.logging.replay import summarize


def start(cmd: list[str]) -> subprocess.Popen:
    """``cmd`` (``microbot ...``: a printed command, run as printed) in a new session: its own process group."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    if cmd[0] == "microbot":  # a printed command, run as printed
        cmd = [sys.executable, "-m", *cmd]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # its own process group: the one the test signals


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def stop_group_at(p: subprocess.Popen, ready, what: str, sig: int = signal.SIGTERM) -> tuple[str, str, list[int]]:
    """Read the trainer's stdout until ``ready(line)``, then send ``sig`` to its whole process group; returns its
    stdout, stderr and the helper processes it had then."""
    lines = []
    deadline = time.monotonic() + 300
    while True:
        line = p.stdout.readline()
        assert line or p.poll() is None, f"{what}: ended first\n{''.join(lines)}{p.stderr.read()[-3000:]}"
        lines.append(line)
        if ready(line):
            break
        assert time.monotonic() < deadline, what
    helpers = _children(p.pid)
    os.killpg(p.pid, sig)
    out, err = p.communicate(timeout=120)
    return "".join(lines) + out, err, helpers


def check_stop(p, out: str, err: str, helpers: list[int], run: Path, what: str, sig: int = signal.SIGTERM,
               rig: bool = True, flags: bool | None = None) -> list[str]:
    """One line naming the signal, exit 128 + its number (143, 130), helpers gone, every MCAP whole (``rig``: the
    line says the coils are at 0 A; ``flags``, by default ``rig``: its command has the rig flags); returns the
    command it prints."""
    assert p.returncode == 128 + sig, f"{what}: {err[-3000:]}"
    assert "Traceback" not in err and "WriterDied" not in err, f"{what}: {err[-3000:]}"
    assert out.splitlines()[0] == f"out: {run}", what
    lines = [x for x in err.splitlines() if x.startswith("microbot train:")]
    assert len(lines) == 1 and signal.Signals(sig).name in lines[0], f"{what}: {err[-3000:]}"
    assert ("0 A" in lines[0]) == rig, f"{what}: {lines[0]}"
    assert "not connected" not in lines[0] and "rig stopped (" not in lines[0], lines[0]  # a signal, not a fault
    deadline = time.monotonic() + 15
    while any(Path(f"/proc/{h}").exists() and "zombie" not in _status(h) for h in helpers):
        assert time.monotonic() < deadline, f"{what}: helper processes {helpers} outlived the trainer"
        time.sleep(0.2)
    for q in sorted((run / "rollouts").glob("*.mcap")):
        assert summarize([q]).complete, f"{what}: {q.name} has no index"
    command = lines[0].rsplit(" with ", 1)[1]
    assert ("--rig virtual" in command) == (rig if flags is None else flags), command
    return shlex.split(command)


def _status(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text().lower()
    except OSError:
        return "zombie"
