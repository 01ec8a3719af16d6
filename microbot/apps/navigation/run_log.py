"""The log of one policy run in sim (``follow``, ``navigate`` among static or moving obstacles), opened in one place:
an MCAP file of every world (``mode="eval"``) in the env's own workspace, coils and control period, and with a
live view (``live``, ``"[HOST:]PORT"``) the run paced at real time, one control period a step, so a viewer watches
it happen instead of receiving it in one burst. Times s, lengths m.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path

from tensordict import TensorDictBase

from microbot.recording import RolloutLogger


def check_live_log(live: str | None, mcap: str | Path | None) -> None:
    """``ValueError`` for a live view without a log: it serves what the log writes (checked before the run starts)."""
    if live is not None and mcap is None:
        raise ValueError("a live view needs an MCAP log (mcap=...): it serves what the log writes")


def open_run_log(mcap: str | Path | None, env, metadata: Mapping[str, str], live: str | None = None,
                 obstacles=None, planned_path=None) -> RolloutLogger | None:
    """The run's ``RolloutLogger`` (None without ``mcap``), replacing an earlier file: ``env`` (a ``SimEAS``) gives
    the ROI, floor, coils and control period; ``obstacles`` (dicts in m) and ``planned_path`` ((K, 3) m) are drawn."""
    check_live_log(live, mcap)
    if mcap is None:
        return None
    if live is not None:
        print(f"live view: the run is paced at real time, {env.cfg.control_period * 1e3:g} ms (one control period) "
              "a step", file=sys.stderr, flush=True)
    return RolloutLogger(mcap, mode="eval", control_period_s=float(env.cfg.control_period), roi=env.roi,
                         floor_z=env.floor_z, coil_poses=env.field_model.coil_poses(), obstacles=obstacles,
                         planned_path=planned_path, overwrite=True, metadata=dict(metadata), live=live)


class RealTime:
    """Paces a loop at ``period_s`` (s) of wall time a step: ``wait()`` after each step sleeps until it is due. A
    loop that falls behind goes on from now (it never catches up in a burst)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._due: float | None = None

    def wait(self) -> None:
        now = time.monotonic()
        self._due = (now if self._due is None else self._due) + self.period_s
        if self._due > now:
            time.sleep(self._due - now)
        else:
            self._due = now


def step_logger(log: RolloutLogger | None, live: str | None, period_s: float
                ) -> Callable[[TensorDictBase], None] | None:
    """What a run calls with each step's tensordict: ``log.log``, and with a live view also a ``RealTime`` wait."""
    if log is None:
        return None
    if live is None:
        return log.log
    pace = RealTime(period_s)

    def on_step(td: TensorDictBase) -> None:
        log.log(td)
        pace.wait()
    return on_step
