"""The rig loop's clock: real time, or a virtual rig's own time in lock-step.

``RealEAS`` reads the time and sleeps through a clock, so one loop serves both:

- ``RealClock``: ``time.monotonic`` / ``time.sleep``; frame stamps are ``time.time()``. A real rig always runs on it.
- ``VirtualClock``: the virtual rig's simulated time (s since it started). ``sleep(s)`` asks the rig to advance its
  world by ``s`` (physics, coil lag, camera frames at their capture times) and returns once it has; the rig's reply
  says which camera frames it published (their capture times, which the loop then waits to receive over the
  cameras' own streams) and the true MR pose, which only a virtual rig knows. Lock-step runs as fast as the
  processes allow, faster or slower than real time, and the same run gives the same schedule on a loaded machine.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field


class RealClock:
    """Wall-clock time: the real rig's."""

    virtual = False

    def monotonic(self) -> float:
        """s, for deadlines."""
        return time.monotonic()

    def stamp_now(self) -> float:
        """s, in the frame stamps' time base (``time.time()``)."""
        return time.time()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


@dataclass
class Truth:
    """What a virtual rig reports after advancing: its time (s), the true MR position (m) and axis at that time,
    and per camera view the capture time (s) of its latest frame, the true position (m) and speed (m/s) then."""

    t: float
    position: tuple[float, float, float]
    axis: tuple[float, float, float]
    frames: dict[str, tuple[float, tuple[float, float, float], float]] = field(default_factory=dict)

    @classmethod
    def from_reply(cls, reply: dict) -> Truth:
        frames = {v: (float(f["t"]), tuple(f["position"]), float(f.get("speed", 0.0)))
                  for v, f in reply.get("frames", {}).items()}
        return cls(float(reply["t"]), tuple(reply["position"]), tuple(reply["axis"]), frames)


class VirtualClock:
    """A virtual rig's time, advanced in lock-step: ``advance(seconds) -> reply`` (the rig's ``advance`` command;
    ``microbot.virtual_rig.link.RigLink.advance``) moves the rig's world on and returns its state as a dict (``t``,
    ``position``, ``axis``, ``frames``: see :class:`Truth`). ``latest()``, if given, returns the rig's latest such
    reply (also after commands other than ``advance``, e.g. a ``place``); else the clock keeps its own."""

    virtual = True

    def __init__(self, advance: Callable[[float], dict], latest: Callable[[], dict | None] | None = None):
        self._advance = advance
        self._latest = latest
        self._own = advance(0.0) if latest is None or latest() is None else None
        self._cache: tuple[dict, Truth] | None = None

    @property
    def truth(self) -> Truth:
        """The rig's truth as of its latest reply."""
        reply = self._latest() if self._latest is not None and self._latest() is not None else self._own
        if self._cache is None or self._cache[0] is not reply:
            self._cache = (reply, Truth.from_reply(reply))
        return self._cache[1]

    def monotonic(self) -> float:
        return self.truth.t

    def stamp_now(self) -> float:
        return self.truth.t

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            reply = self._advance(float(seconds))
            if self._latest is None:
                self._own = reply

    def expected_frame(self, view: str) -> float | None:
        """Capture time (s) of the latest frame the rig published for ``view`` (None: none yet)."""
        f = self.truth.frames.get(view)
        return None if f is None else f[0]
