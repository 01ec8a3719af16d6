"""A policy on the rig: held-out 4-mm targets through ``RealEAS`` (homing before each episode), the final error, and
where a virtual rig knows the truth, where the gap to the sim comes from.

Each episode: recovery (homing) brings the MR into the start region, a target ``distance`` from where it rests,
``steps`` control periods of the policy (deterministic), then the final distance. Reported (µm): the final error
as the tracker sees it and, on a virtual rig, on the **true** position (the headline there); the tracker's own
error (tracked vs true at each frame's capture time, per axis, at rest and moving); the observation latency (the
age of the frames a step acts on); rig time in control periods, homing included. ``same_in_sim`` replays the same
starts and targets in SimEAS, the world the policy was trained in, for the sim error beside the rig's.
"""
from __future__ import annotations

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.control import reset_policy_state
from microbot.curriculum import FixedDistanceTarget, FixedTargets, StageConfig, make_stage
from microbot.envs import RealEAS
from microbot.task import sim_for


def evaluate_on_rig(source, env: RealEAS, n: int = 50, steps: int = 20, distance: float = 4e-3,
                    log=None, mcap=None, before=()) -> dict:
    """``n`` episodes of ``source`` (a ``microbot.runs.policy.PolicySource``) on ``env``; see the module docstring.
    ``log(msg)`` is told each episode's result; ``mcap`` (a ``RolloutLogger``) logs every episode (the input of
    ``microbot sysid``); ``before``: transforms ahead of the stage's (e.g. ``DelayCompensation``)."""
    if n < 1 or steps < 1:
        raise ValueError(f"evaluate_on_rig: n and steps must be >= 1, got {n}, {steps}")
    staged = make_stage(env, StageConfig(max_steps=steps, target="fixed_distance", target_distance=distance),
                        source.observation, target=FixedDistanceTarget(distance), before=list(before))
    actor = source.make(env)
    periods0, homing0, track0 = env.periods, env.homing_periods, len(env.track.error)
    ages0 = len(env.stats.frame_age)
    starts, targets, tracked, true = [], [], [], []
    for i in range(n):
        reset_policy_state(actor)
        td = staged.reset()
        starts.append(td["mr_pos"][0].clone()), targets.append(td["target_pos"][0].clone())
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            r = staged.rollout(steps, actor, tensordict=td, auto_reset=False, break_when_any_done=True)
        if mcap is not None:
            mcap.log(r)
        tracked.append(float(r["next", "distance"][0, -1, 0]))
        if env.truth_position is not None:
            true.append(float(np.linalg.norm(env.truth_position - targets[-1].numpy())))
        if log is not None:
            log(f"rig episode {i + 1}/{n}: {tracked[-1] * 1e6:.0f} um tracked"
                + (f", {true[-1] * 1e6:.0f} um true" if true else ""))
    out = {"n": n, "steps": steps, "distance_m": distance,
           "final_tracked_um": _stats(tracked), "final_true_um": _stats(true) if true else None,
           "rig_periods": env.periods - periods0, "homing_periods": env.homing_periods - homing0,
           "frame_age_ms": _stats(env.stats.frame_age[ages0:], 1e3)}
    if true:
        part = type(env.track)(env.track.error[track0:], env.track.speed[track0:])
        out["tracker"] = part.summary()
    out["starts"] = torch.stack(starts).tolist()
    out["targets"] = torch.stack(targets).tolist()
    return out


def same_in_sim(source, starts, targets, steps: int = 20) -> dict:
    """The same starts and targets (m, (n, 3) each) in SimEAS (the policy's own world): the final errors (µm)."""
    starts, targets = torch.as_tensor(starts), torch.as_tensor(targets)
    base = sim_for(source.config, num_worlds=starts.shape[0], seed=0)
    env = make_stage(base, StageConfig(max_steps=steps, target="uniform"), source.observation,
                     target=FixedTargets(targets))
    actor = source.make(base)
    reset_policy_state(actor)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset(start_pos=starts)
        r = env.rollout(steps, actor, tensordict=td, auto_reset=False, break_when_any_done=False)
    return _stats(r["next", "distance"][:, -1, 0].tolist())


def _stats(values, scale: float = 1e6) -> dict:
    v = np.asarray(values, float) * scale
    if not len(v):
        return {"n": 0}
    return {"n": len(v), "mean": round(float(v.mean()), 1), "std": round(float(v.std()), 1),
            "median": round(float(np.median(v)), 1), "p95": round(float(np.percentile(v, 95)), 1),
            "max": round(float(v.max()), 1)}
