"""Message building: a block of staged steps as named per-step lists, and the one plot-row / event builder.

A block holds T steps x k logged worlds as three arrays (float32, bool, int64; last dim = the columns of
``gather.Columns``). ``Side`` reads one side of it (the root state, ``"r."``, or the ``next`` state, ``"n."``)
into python lists indexed ``[t][j]`` once per block, so building a message is list indexing. Non-finite values
become ``None`` here and are left out of the messages (``compact``), which then validate against their schemas.
Units: positions m, currents A, field T (``fmag`` in mT), distance m.
"""
from __future__ import annotations

import math

import numpy as np

from . import scene as S
from .schemas import TRAINING_BATCH_SCHEMA

_TRAINING_FIELDS = TRAINING_BATCH_SCHEMA["properties"]

Z_AXIS = [0.0, 0.0, 1.0]


def finite_or_none(v):
    """Nested lists of floats with every non-finite number replaced by None."""
    if isinstance(v, list):
        return [finite_or_none(x) for x in v]
    return v if (v is None or isinstance(v, bool) or math.isfinite(v)) else None


def compact(msg: dict) -> dict:
    """``msg`` without the fields whose value is None or a list holding None (not reported, or not finite)."""
    return {k: v for k, v in msg.items() if v is not None and not (isinstance(v, list) and None in v)}


class Side:
    """One side of a block: ``pos``, ``tgt``, ``cur``, ``dist``, ``oor`` always; ``axis``, ``quat``, ``field``,
    ``fmag``, ``observed`` (the tracker's ``mr_pos_observed``), ``true`` (a rig's true MR, ``mr_pos_true``) or None
    when the env does not report them."""

    def __init__(self, F: np.ndarray, B: np.ndarray, cols, prefix: str, roi, finite: bool) -> None:
        f, b = cols.f, cols.b
        L = (lambda a: a.tolist()) if finite else (lambda a: finite_or_none(a.tolist()))

        def col(name):
            s = f.get(prefix + name)
            return F[..., s] if s is not None else None

        self.pos_raw, self.tgt_raw, self.cur_raw = col("mr_pos"), col("target_pos"), col("currents")
        axis, field, observed = col("mr_axis"), col("field"), col("mr_pos_observed")
        if prefix + "out_of_roi" in b:
            oor = B[..., b[prefix + "out_of_roi"]]
        else:  # recomputed from the position: one key less to gather per step
            half, centre = np.asarray(roi.size) / 2, np.asarray(roi.centre)
            oor = (np.abs(self.pos_raw - centre) > half).any(-1)
        T, k = F.shape[:2]
        self.pos, self.tgt, self.cur = L(self.pos_raw), L(self.tgt_raw), L(self.cur_raw)
        self.dist = L(col("distance")[..., 0])
        self.oor = oor.reshape(T, k).tolist()
        self.axis = L(axis) if axis is not None else None
        self.quat = S.quat_z_to(axis).tolist() if axis is not None else None
        self.field = L(field) if field is not None else None
        self.fmag = L(np.linalg.norm(field, axis=-1) * 1e3) if field is not None else None
        self.observed = L(observed) if observed is not None else None
        true = col("mr_pos_true")
        self.true = L(true) if true is not None else None

    def state(self) -> np.ndarray:
        """(T, k, 6): MR position and target position, m (raw floats, NaN kept)."""
        return np.concatenate([self.pos_raw, self.tgt_raw], -1)


class NextSide(Side):
    """The ``next`` side plus what only a step has: reward, action, done flags, step count and alerts."""

    def __init__(self, F: np.ndarray, B: np.ndarray, I: np.ndarray, cols, roi, finite: bool,  # noqa: E741
                 i_max: float) -> None:
        super().__init__(F, B, cols, "n.", roi, finite)
        f, b, ii = cols.f, cols.b, cols.i
        L = (lambda a: a.tolist()) if finite else (lambda a: finite_or_none(a.tolist()))
        self.reward = L(F[..., f["n.reward"]][..., 0])
        self.action = L(F[..., f["action"]]) if "action" in f else None
        done = B[..., b["n.done"]]
        self.done_raw = done
        self.done = done.tolist()
        self.terminated = B[..., b["n.terminated"]].tolist() if "n.terminated" in b else self.done
        self.truncated = (B[..., b["n.truncated"]] if "n.truncated" in b else np.zeros_like(done)).tolist()
        self.step_count = I[..., ii["next_step_count"]] if "next_step_count" in ii else None  # (T, k) or None
        self.step_count_l = self.step_count.tolist() if self.step_count is not None else None
        self.over = np.abs(self.cur_raw).max(-1) > i_max * (1 + 1e-6)  # (T, k) current above the limit
        self.bad = ~np.isfinite(F).all(-1) if not finite else np.zeros(done.shape, bool)  # non-finite values
        self.alert = (self.over | self.bad).tolist()


def plot_row(world: int, episode: int, step: int, time_s: float, side: Side, t: int, j: int, *,
             reward=None, action=None, done: bool = False, terminated: bool = False,
             truncated: bool = False) -> dict:
    """One ``microbot.StepPlot`` message: world ``j``'s state at step ``t`` of ``side`` (see ``schemas``)."""
    d = side.dist[t][j]
    row = {
        "world": world, "episode": episode, "step": step, "time_s": time_s,
        "distance_m": d, "distance_mm": None if d is None else d * 1e3, "reward": reward,
        "currents_A": side.cur[t][j], "action": action, "mr_pos_m": side.pos[t][j], "target_pos_m": side.tgt[t][j],
        "mr_axis": side.axis[t][j] if side.axis is not None else Z_AXIS,
        "field_T": side.field[t][j] if side.field is not None else None,
        "field_magnitude_mT": side.fmag[t][j] if side.fmag is not None else None,
        "out_of_roi": bool(side.oor[t][j]), "done": done, "terminated": terminated, "truncated": truncated,
    }
    if side.observed is not None:
        row["mr_pos_observed_m"] = side.observed[t][j]
    return compact(row)


def start_row(world: int, episode: int, time_s: float, side: Side, t: int, j: int, step0: int) -> dict:
    """The plot row of an episode's first state (no reward or action yet)."""
    return plot_row(world, episode, max(int(step0), 0), time_s, side, t, j)


def step_row(world: int, episode: int, step: int, time_s: float, nxt: NextSide, t: int, j: int) -> dict:
    """The plot row after control step ``t`` of world slot ``j``."""
    return plot_row(world, episode, step, time_s, nxt, t, j, reward=nxt.reward[t][j],
                    action=nxt.action[t][j] if nxt.action is not None else None, done=bool(nxt.done[t][j]),
                    terminated=bool(nxt.terminated[t][j]), truncated=bool(nxt.truncated[t][j]))


def _finite(x) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def episode_event(world: int, episode: int, event: str, time_s: float, distance_m, steps=None, ret=None, *,
                  terminated: bool = False, truncated: bool = False, out_of_roi: bool = False,
                  interrupted: bool = False, outcome: str | None = None) -> dict:
    """One ``microbot.EpisodeEvent`` message (``event`` is ``"start"`` or ``"end"``); values not known are left out."""
    return compact({"world": world, "episode": int(episode), "event": event, "time_s": time_s,
                    "distance_m": _finite(distance_m), "steps": None if steps is None else int(steps),
                    "return": _finite(ret), "terminated": terminated, "truncated": truncated,
                    "out_of_roi": out_of_roi, "interrupted": interrupted, "outcome": outcome})


def training_row(scalars: dict, time_s: float) -> dict:
    """The ``/training`` message of a batch: the fields of ``scalars`` its schema names (integers as int), at
    ``time_s``; one not finite, or not a number, is left out."""
    msg: dict = {}
    for k, v in scalars.items():
        kind = _TRAINING_FIELDS.get(k, {}).get("type")
        if kind is None or isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            continue
        msg[k] = int(v) if kind == "integer" else float(v)
    return {**msg, "time_s": float(time_s)}


def start_text(world: int, episode: int, dist, target) -> str:
    """The ``/log`` line of an episode's start (``dist`` m or None, ``target`` (3,) m with None entries)."""
    dmm = "n/a" if dist is None else f"{dist * 1e3:.3f} mm"
    where = "" if None in target else " to target ({:.2f}, {:.2f}, {:.2f}) mm".format(*(1e3 * x for x in target))
    return f"env{world} episode {episode} started{where}: distance {dmm}"


def end_text(world: int, episode: int, steps: int, ret: float, dist: float, *, terminated: bool, truncated: bool,
             interrupted: bool, outcome: str | None = None) -> str:
    """The ``/log`` line of an episode's end (``outcome``: the app's own word on it, e.g. the follower's)."""
    how = outcome or ("interrupted (new rollout)" if interrupted else ("terminated" if terminated else
                                                                       "truncated" if truncated else "done"))
    dmm = "nan" if not math.isfinite(dist) else f"{dist * 1e3:.3f}"
    return f"env{world} episode {episode} {how} after {steps} steps: final distance {dmm} mm, return {ret:.4g}"


def left_roi_text(world: int, episode: int, pos) -> str:
    """The warning when the MR leaves the ROI (``pos`` in m, None entries for non-finite)."""
    where = "" if None in pos else " at ({:.2f}, {:.2f}, {:.2f}) mm".format(*(1e3 * x for x in pos))
    return f"env{world} episode {episode}: MR left the ROI{where}"


def alert_text(world: int, episode: int, nxt: NextSide, t: int, j: int, i_max: float) -> str:
    """The once-per-episode warning for non-finite step data or a current above ``i_max`` (A)."""
    if nxt.bad[t, j]:
        msg = f"env{world} episode {episode}: non-finite values in the step data (logged as null)"
    else:
        msg = (f"env{world} episode {episode}: coil current {np.abs(nxt.cur_raw[t, j]).max():.3f} A "
               f"exceeds i_max = {i_max:g} A")
    return msg + " (further warnings of this kind this episode suppressed)"
