"""Log times (ns since the Unix epoch) of the logged states.

Sim clock: a run's log time is its wall-clock start (``start_ns``, default: when the logger was made) plus the
simulated time, step index x ``control_period_s``; so a viewer shows the day the run was made, and every message
still carries the simulated time as ``time_s`` = (log time - start) in s (steps that were run but not logged, a
training batch left out of the sample, move it on too: ``skip``). Wall clock (the rig's default): the host
clock when a block is logged, earlier steps of the block one control period apart. Either way a step's root state
is at frame time ``f`` and its ``next`` state at ``f + 1``; log times never go backwards.
"""
from __future__ import annotations

import time

import numpy as np


class Clock:
    """Log times for blocks of steps; ``last_ns`` is the newest time handed out (None before the first)."""

    def __init__(self, control_period_s: float, wall_clock: bool, start_ns: int | None = None) -> None:
        self.dt_ns = int(round(control_period_s * 1e9))
        self.wall_clock = bool(wall_clock)
        self.start_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.last_ns: int | None = None

    def seconds(self, t_ns: int) -> float:
        """``t_ns`` as seconds since the start (the simulated time on the sim clock)."""
        return (t_ns - self.start_ns) * 1e-9

    def now(self) -> int:
        """The time for a message that belongs to no step (warnings, obstacles): the newest step's time (sim),
        or the host clock but never before the newest step (wall)."""
        if self.wall_clock:
            return max(time.time_ns(), self.last_ns or 0)
        return self.last_ns if self.last_ns is not None else self.start_ns

    def skip(self, frame: int) -> None:
        """Steps up to frame index ``frame`` ran without being logged: on the sim clock the newest time is frame
        ``frame``'s from now on (the wall clock moves on by itself)."""
        if not self.wall_clock:
            self.last_ns = max(self.last_ns or self.start_ns, self.start_ns + int(frame) * self.dt_ns)

    def block(self, frame: int, steps: int, has_next: bool) -> tuple[np.ndarray, np.ndarray]:
        """(root times, next times), each (steps,) int64 ns, for ``steps`` states from frame index ``frame``."""
        i = np.arange(steps, dtype=np.int64)
        if self.wall_clock:
            root, nxt = self._wall(i, steps, has_next)
        else:
            root = self.start_ns + (frame + i) * self.dt_ns
            nxt = root + self.dt_ns if has_next else root
        self.last_ns = int(nxt[-1])
        return root, nxt

    def _wall(self, i: np.ndarray, steps: int, has_next: bool) -> tuple[np.ndarray, np.ndarray]:
        nxt = time.time_ns() - (steps - 1 - i) * self.dt_ns  # the newest state is "now"
        last = -1 if self.last_ns is None else self.last_ns
        if nxt[0] <= last:  # the clock did not move on (or the block is older than the last one)
            nxt = nxt + (last + 1 - nxt[0])
        if not has_next:
            return nxt, nxt
        # a root state (logged at episode starts) lies between the previous state and its own step
        root = np.maximum(nxt - self.dt_ns, np.concatenate([[last], nxt[:-1]]))
        return root, nxt
