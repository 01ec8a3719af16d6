"""Waypoint following: feeds a series of targets to any policy (a TensorDictModule ``observation`` -> ``action``).

The target switching is :class:`microbot.curriculum.WaypointTargets` (paper: a waypoint counts as reached within
50 um, or is given up after 100 steps; then the next one). :func:`follow` wraps a base env (``SimEAS`` or the
rig's env, anything with the microbot spec) with that transform and the policy's observation, rolls the policy out
until every world is done with the last waypoint, and returns per-waypoint steps, reach flags and errors
(:class:`FollowResult`). :func:`run_trajectory` follows a trajectory recipe in sim with a policy loaded from a run,
a checkpoint or ``pid`` (``microbot follow``), logging each step as it happens (MCAP, and a live view with
``live``, paced at real time) and ending each world's episode with its outcome (``outcomes``). All lengths are
metres, times seconds.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from microbot.apps import results
from microbot.apps.navigation.run_log import check_live_log, open_run_log, step_logger
from microbot.control import reset_policy_state
from microbot.curriculum import ObservationConfig, WaypointTargets
from microbot.files.jsonio import write_json
from microbot.recipes import TrajectoryConfig, load_trajectory
from microbot.runs import PolicySource, load_policy, output_dir, source_label
from microbot.task import sim_for, with_observation


def start_at(env: EnvBase, start) -> dict:
    """The reset arguments that start every world's MR at ``start`` ((3,) or (W, 3) m); none for the env's own."""
    if start is None:
        return {}
    W = env.batch_size[0]
    pos = torch.as_tensor(np.asarray(start), dtype=torch.float32, device=env.device).expand(W, 3).clone()
    base = getattr(env, "base_env", env)
    if not bool(base.roi.contains(pos).all()):
        raise ValueError(f"start position {pos[0].tolist()} m is outside the ROI")
    return {"start_pos": pos}


@dataclass
class FollowResult:
    """What :func:`follow` measured, per world ``w`` and waypoint ``k`` (tensors on the CPU).

    ``steps[w, k]``: control steps spent on waypoint k (0 if never started); ``reached[w, k]``: left it (or
    ended on it) within ``reach_radius``; ``error[w, k]``: distance (m) to it on the step it was left (or the
    last step); ``min_distance[w, k]``: closest approach (m). ``positions`` (W, T + 1, 3) m includes the start;
    ``index`` (W, T) is the waypoint in effect during each step; ``rollout`` is the [W, T] TorchRL rollout.
    """

    waypoints: torch.Tensor
    reach_radius: float
    max_steps: int
    control_period: float
    steps: torch.Tensor
    reached: torch.Tensor
    error: torch.Tensor
    min_distance: torch.Tensor
    finished: torch.Tensor
    positions: torch.Tensor
    index: torch.Tensor
    rollout: TensorDictBase
    live: dict | None = None  # the live view's counts (LiveServer.stats), where the run was served live

    @property
    def reach_time_s(self) -> torch.Tensor:
        """(W, K) s spent on each waypoint."""
        return self.steps.to(torch.float32) * self.control_period

    def summary(self) -> dict:
        """JSON-ready numbers (µm, s; keys in RESULTS.md): worlds that finished the last waypoint, waypoints reached
        of those started, mean/max error, mean time per waypoint, total time."""
        done = self.steps > 0
        err = self.error[done].double() * 1e6
        return {
            "worlds": int(self.steps.shape[0]), "waypoints": int(self.waypoints.shape[0]),
            "reach_radius_um": results.um(self.reach_radius * 1e6), "max_steps_per_waypoint": self.max_steps,
            "finished": results.rate(int(self.finished.sum()), int(self.finished.numel())),
            "reached": results.rate(int(self.reached[done].sum()), int(done.sum())),
            "error_um_mean": results.um(float(err.mean())) if err.numel() else None,
            "error_um_max": results.um(float(err.max())) if err.numel() else None,
            "time_per_waypoint_s_mean": results.seconds(float(self.reach_time_s[done].mean())) if done.any() else None,
            "total_time_s_mean": results.seconds(float(self.reach_time_s.sum(1).mean())),
        }


def follow(base: EnvBase, policy: torch.nn.Module, waypoints, reach_radius: float = 50e-6, max_steps: int = 100,
           start=None, max_total_steps: int | None = None, control_period: float | None = None,
           deterministic: bool = True, observation: ObservationConfig | None = None,
           on_step: Callable[[TensorDictBase], None] | None = None) -> FollowResult:
    """Drive ``policy`` through ``waypoints`` (K, 3) m on every world of ``base`` (SimEAS or RealEAS), the policy
    seeing ``observation``'s terms (default MR and target position).

    ``start`` (3,) m starts the MR there (the reset's ``start_pos``: placed in sim, homed there on the rig). The
    rollout stops when every world is done with the last waypoint, or after ``max_total_steps`` (default
    K * max_steps, the most the switching rule can take). ``control_period`` (s) defaults to
    ``base.cfg.control_period``. ``on_step(td)`` sees each step's tensordict (root and ``next``) as it happens,
    e.g. ``RolloutLogger.log``.
    """
    wps = torch.as_tensor(np.asarray(waypoints), dtype=torch.float32)
    env = with_observation(base, observation, [WaypointTargets(wps, reach_radius=reach_radius, max_steps=max_steps)])
    K = wps.shape[0]
    limit = K * max_steps if max_total_steps is None else int(max_total_steps)
    if limit < 1:
        raise ValueError(f"max_total_steps must be >= 1, got {max_total_steps}")
    dt = float(control_period if control_period is not None else base.cfg.control_period)
    reset_policy_state(policy)
    td = env.reset(**start_at(env, start))
    W, dev = td.batch_size[0], td.device
    wps_d = wps.to(dev)
    rows = torch.arange(W, device=dev)
    steps = torch.zeros(W, K, dtype=torch.long, device=dev)
    reached = torch.zeros(W, K, dtype=torch.bool, device=dev)
    error = torch.full((W, K), float("nan"), device=dev)
    min_d = torch.full((W, K), float("inf"), device=dev)
    finished = torch.zeros(W, dtype=torch.bool, device=dev)
    positions, indices, frames = [td.get("mr_pos").clone()], [], []
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with torch.no_grad(), set_exploration_type(mode):
        for _ in range(limit):
            k = td.get("waypoint_index")[:, 0].clone()
            td = env.step(policy(td))
            nxt = td.get("next")
            pos = nxt.get("mr_pos")
            d = (pos - wps_d[k]).norm(dim=-1)
            live = ~finished
            steps[rows[live], k[live]] += 1
            min_d[rows, k] = torch.where(live, torch.minimum(min_d[rows, k], d), min_d[rows, k])
            left = live & (nxt.get("waypoint_index")[:, 0] != k)
            last_done = live & (k == K - 1) & ((d < reach_radius) | (steps[rows, k] >= max_steps))
            ends = left | last_done
            reached[rows[ends], k[ends]] = d[ends] < reach_radius
            error[rows[ends], k[ends]] = d[ends]
            finished |= last_done
            positions.append(pos.clone())
            indices.append(k)
            frames.append(td.clone())
            if on_step is not None:
                on_step(td)
            td = step_mdp(td)
            if bool(finished.all()):
                break
    open_ = ~finished  # ran out of steps: the current waypoint's error is its last distance
    if open_.any():
        k = td.get("waypoint_index")[:, 0]
        d = (td.get("mr_pos") - wps_d[k]).norm(dim=-1)
        error[rows[open_], k[open_]] = d[open_]
        reached[rows[open_], k[open_]] = d[open_] < reach_radius
    rollout = torch.stack(frames, dim=1)
    return FollowResult(wps, reach_radius, max_steps, dt, steps.cpu(), reached.cpu(), error.cpu(),
                        torch.where(steps > 0, min_d, torch.full_like(min_d, float("nan"))).cpu(), finished.cpu(),
                        torch.stack(positions, 1).cpu(), torch.stack(indices, 1).cpu(), rollout)


def outcomes(r: FollowResult) -> dict[int, str]:
    """Each world's outcome in words, for the log: finished (every waypoint done) or stopped, and how many reached."""
    K = int(r.waypoints.shape[0])
    out = {}
    for w in range(int(r.steps.shape[0])):
        got = f"{int(r.reached[w].sum())} of {K} waypoints reached within {r.reach_radius * 1e6:.0f} um"
        if bool(r.finished[w]):
            out[w] = f"finished the trajectory ({got})"
        else:
            k = int((r.steps[w] > 0).nonzero().max()) + 1 if bool((r.steps[w] > 0).any()) else 0
            out[w] = f"stopped on waypoint {k} of {K} at the step limit ({got})"
    return out


def run_trajectory(traj: TrajectoryConfig | str, policy: str | Path | PolicySource = "pid", num_worlds: int = 1,
                   field_model: str = "paper", seed: int = 0, mcap: str | Path | None = None,
                   device: str = "cpu", live: str | None = None) -> FollowResult:
    """Follow a trajectory recipe (a :class:`TrajectoryConfig`, or its name/path) in sim from its first waypoint.

    ``policy``: ``pid`` (the paper's PID, in a world of ``field_model``), a run folder or a checkpoint (its own
    world: field model, camera, observation terms). With ``mcap`` each step is logged as it happens, with the path
    drawn, and each world's episode ends with its outcome; ``live`` (``"[HOST:]PORT"``) also serves it live.
    """
    cfg = traj if isinstance(traj, TrajectoryConfig) else load_trajectory(traj)
    check_live_log(live, mcap)
    source = policy if isinstance(policy, PolicySource) else load_policy(policy, device)
    base = sim_for(source.config, field_model=field_model, num_worlds=num_worlds, seed=seed, device=device)
    env_policy = source.make(base)
    wps = cfg.waypoints(base.roi)
    log = open_run_log(mcap, base, {"trajectory": cfg.name, "policy": source.name}, live, planned_path=wps)
    try:
        r = follow(base, env_policy, wps, reach_radius=cfg.reach_radius, max_steps=cfg.max_steps, start=wps[0],
                   observation=source.observation, on_step=step_logger(log, live, base.cfg.control_period))
        if log is not None:
            log.end_episodes(outcomes(r))
    finally:
        if log is not None:
            log.close()
    r.live = log.live_stats if log is not None else None
    return r


def outputs(name: str) -> tuple[str, str]:
    """What ``microbot follow`` writes for the trajectory ``name``."""
    return f"{name}.json", f"{name}.mcap"


def follow_recipe(trajectory: str, policy: str | PolicySource = "pid", out: Path | None = None,
                  field_model: str = "paper", overrides: list[str] | None = None, device: str = "cpu",
                  live: str | None = None) -> dict:
    """``microbot follow``: run a trajectory recipe, write ``<out>/<name>.json`` and ``<name>.mcap`` (``out``: a new
    ``follow-<name>-<policy>-<time>`` folder under the logs root by default; the log is also served live on
    ``live``, ``"[HOST:]PORT"``)."""
    cfg = load_trajectory(trajectory, overrides)
    name = policy.name if isinstance(policy, PolicySource) else str(policy)
    out = output_dir(f"follow-{cfg.name}", source_label(name), out)
    r = run_trajectory(cfg, policy, field_model=field_model, mcap=out / f"{cfg.name}.mcap", device=device, live=live)
    summary = {"trajectory": cfg.name, "policy": name, **r.summary(),
               "error_um": results.ums((r.error[0].double() * 1e6).tolist()), "steps": r.steps[0].tolist()}
    if r.live is not None:
        summary["live"] = r.live
    write_json(out / f"{cfg.name}.json", summary)
    return summary
