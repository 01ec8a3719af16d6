"""The ``--live [HOST:]PORT`` address of a live view (standard library only, so a command checks it before its
heavy imports). The server itself is ``microbot.live.server``."""
from __future__ import annotations

import socket
import sys
from dataclasses import dataclass

from microbot.errors import UserError

DEFAULT_HOST = "127.0.0.1"  # loopback unless the user names a host: a live view is not served to the network


@dataclass(frozen=True)
class LiveAddress:
    """Where the live server listens: ``host`` (an IP or name) and ``port`` (1..65535, or 0: any free port)."""

    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{host}:{self.port}"


def parse_address(text: str) -> LiveAddress:
    """``PORT``, ``HOST:PORT`` or ``[IPv6]:PORT`` -> ``LiveAddress`` (host 127.0.0.1 unless given);
    ``ValueError`` naming what is wrong."""
    s = str(text).strip()
    host, sep, port = s.rpartition(":")
    if not sep:
        host, port = "", s
    host = host.strip()
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"live address {text!r}: write an IPv6 host in brackets, e.g. [::1]:8765")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"live address {text!r}: the port must be a number from 0 to 65535 ([HOST:]PORT)")
    if sep and not host:
        raise ValueError(f"live address {text!r}: empty host before ':' ([HOST:]PORT)")
    return LiveAddress(host or DEFAULT_HOST, int(port))


LIVE_HELP = ("also serve the run live to Foxglove/Lichtblick (Open connection -> Foxglove WebSocket -> "
             "ws://HOST:PORT); host 127.0.0.1 unless given")


def check_free(addr: LiveAddress) -> None:
    """``ValueError`` unless a TCP server could listen on ``addr`` now (the host resolves, the port is free)."""
    try:
        infos = socket.getaddrinfo(addr.host, addr.port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise ValueError(f"live address {addr}: unknown host {addr.host!r} ({e.strerror})") from None
    family, kind, proto, _, where = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server does: a closed port is free
        try:
            s.bind(where)
        except OSError as e:
            raise ValueError(f"live address {addr}: cannot listen there ({e.strerror})") from None


def from_cli(text: str | None) -> LiveAddress | None:
    """A command's ``--live`` value, or None without one; ``UserError`` (one line) for a bad address or one that
    cannot be listened on. Says on stderr where to connect."""
    if text is None:
        return None
    try:
        addr = parse_address(text)
        check_free(addr)
    except ValueError as e:
        raise UserError(f"--live: {e}") from None
    print(f"live view: ws://{addr} (Foxglove or Lichtblick: Open connection -> Foxglove WebSocket)",
          file=sys.stderr, flush=True)
    return addr
