"""Navigation among moving virtual obstacles in sim: D* Lite replans every control step while the MR moves.

The paper moved virtual obstacles (drawn, not physical) across the MR's path and replanned with D* on its 2D
map. Here each 50 ms control step, inside the env (a :class:`~microbot.curriculum.PlannedTargets` transform, so the
policy's observation always has the target in effect), the MR's measured position is mapped to a cell of the 2D
grid (the plane ``z_mm`` of the ROI), :class:`~microbot.planning.OnlineTargets` updates its plan (D* Lite on the
cells the obstacles sweep over the next ``horizon_s``), and the target becomes the point ``lookahead_mm`` ahead
along the new path (z held on the plane). Any policy drives (a run, a checkpoint or ``pid``), in its own world.
The env is the plain ``workspace`` scene: the obstacles have no collision geometry, as in the paper.

Two margins: the *check* margin dilates the obstacles into the cells the MR must never be in (checked every
step at the obstacles' actual poses, on the MR's true position), and the planner plans around obstacles
dilated further by the *tracking* margin (the policy's tracking error; see ``recipes/navigation/nav_dynamic.yaml``
for the PID's, measured) plus half a cell diagonal (so every point of a free cell keeps the margin).

With ``replan: false`` the same loop follows one plan made at the start (``t0_s``, on the obstacles' sweep over
the first horizon) and never updates it: the baseline that shows why the replanning matters.
SI inside (m, s); ``*_mm`` only at the edges (the recipe, the JSON result).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from microbot.apps import plots, results
from microbot.apps.navigation.follow import start_at
from microbot.apps.navigation.run_log import RealTime, check_live_log, open_run_log
from microbot.control import reset_policy_state
from microbot.curriculum import PlannedTargets
from microbot.files.jsonio import write_json
from microbot.planning import DynamicScene, GridFrame, OnlineTargets, StaticTargets, obstacle_dicts
from microbot.recipes import DynamicNavConfig
from microbot.recording import RolloutLogger
from microbot.runs import PolicySource, load_policy, output_dir, source_label
from microbot.task import sim_for, with_observation

SUMMARY_KEYS = ("name", "policy", "replan", "success", "time_s", "replans", "blocked_replans", "escapes",
                "clearance_mm_min", "entered_occupied_cells", "final_distance_mm")


class ScenePlanner:
    """The env's target every control step: ``targets`` (online or static) at the scene clock t0 + k dt, from the
    measured MR position (x, y clipped into the grid), z held on the plane of the goal."""

    def __init__(self, cfg: DynamicNavConfig, targets, goal: np.ndarray, dt: float):
        self.cfg, self.targets, self.goal, self.dt = cfg, targets, goal, dt
        self.frame = cfg.frame
        self.k = 0  # control steps since the reset
        self.path: list = []
        self.history: list[np.ndarray] = []

    @property
    def time_s(self) -> float:
        return self.cfg.t0_s + self.k * self.dt

    def __call__(self, td: TensorDictBase) -> torch.Tensor:
        measured = td.get("mr_pos_observed")[0].double().cpu().numpy()
        lo, hi = np.asarray(self.frame.lower_m), np.asarray(self.frame.upper_m)
        xy = np.clip(measured[:2], lo + 1e-9, hi - 1e-9)
        target_xy, self.path = self.targets.target(xy, self.time_s)
        target = np.array([target_xy[0], target_xy[1], self.goal[2]])
        self.history.append(target)
        self.k += 1
        return torch.as_tensor(target, dtype=torch.float32, device=td.device)[None]


def navigate_dynamic(cfg: DynamicNavConfig, policy: str | Path | PolicySource = "pid",
                     mcap: str | Path | None = None, device: str = "cpu", live: str | None = None) -> dict:
    """Run the closed loop of the module docstring on one sim world; returns a JSON-ready result.

    Result: ``success`` (within ``goal_radius_mm`` of the goal, 3D), ``time_s`` (first step there), ``replans``
    (steps whose planning map changed), ``blocked_replans`` (steps on which it cut the previous path),
    ``escapes`` (steps without a path on which the MR was sent out of an obstacle's way), ``clearance_mm_min``
    (MR centre to the nearest obstacle surface, obstacles at their poses at each step; 0 = collided),
    ``entered_occupied_cells`` (steps with the MR's true position in a cell occupied at the check margin at that
    time), ``first_entry_s``, ``z_error_mm_max``, ``positions_mm`` / ``targets_mm`` per step. With ``mcap`` each
    step is logged as it happens (``live``, ``"[HOST:]PORT"``: also served live) and the episode ends with its
    outcome (goal reached or not).
    """
    check_live_log(live, mcap)
    source = policy if isinstance(policy, PolicySource) else load_policy(policy, device)
    check, planning, geometry = (cfg.scene_with_margin(m) for m in (cfg.check_margin_m, cfg.plan_margin_m, 0.0))
    frame = cfg.frame
    start, goal = cfg.point_m(cfg.start_mm), cfg.point_m(cfg.goal_mm)
    _require_free_endpoints(cfg, planning, start, goal)
    base = sim_for(source.config, field_model=cfg.field_model, scene="workspace", num_worlds=1, seed=cfg.seed,
                   device=device)
    dt = float(base.cfg.control_period)
    start_cell, lookahead = frame.m_to_cell(start[:2]), cfg.lookahead_mm * 1e-3
    targets = (OnlineTargets(planning, start_cell, goal[:2], cfg.horizon_s, lookahead) if cfg.replan
               else StaticTargets(planning, start_cell, goal[:2], cfg.horizon_s, lookahead, cfg.t0_s))
    planner = ScenePlanner(cfg, targets, goal, dt)
    env = with_observation(base, source.observation, [PlannedTargets(planner)])
    actor = source.make(base)
    reset_policy_state(actor)
    log = open_run_log(mcap, base, {"navigation": cfg.name, "replan": str(cfg.replan)}, live,
                       obstacles=obstacle_dicts(geometry.scene_at(cfg.t0_s)))
    pace = RealTime(dt) if log is not None and live is not None else None
    positions, clear, entered = [], [], []
    arrive = None
    try:
        td = env.reset(**start_at(env, start))
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for k in range(cfg.max_steps + 1):
                t = cfg.t0_s + k * dt  # the scene clock
                true = td.get("mr_pos")[0].double().cpu().numpy()
                positions.append(true)
                clear.append(_clearance(geometry, true, t))
                entered.append(_entered(check, frame, true, t))
                if np.linalg.norm(true - goal) < cfg.goal_radius_mm * 1e-3:
                    arrive = round(k * dt, 9)
                    break
                if k == cfg.max_steps:
                    break
                path = planner.path
                td = env.step(actor(td))
                if log is not None:
                    _log_step(log, td, frame, path, goal, geometry, t + dt)
                if pace is not None:
                    pace.wait()
                td = step_mdp(td)
        if log is not None:
            log.end_episodes({0: _outcome(arrive, positions[-1], goal, cfg.goal_radius_mm)})
    finally:
        if log is not None:
            log.close()
    tgts = planner.history[: max(len(positions) - 1, 0)]
    result = _result(cfg, base.cfg.field_model, targets, positions, tgts, clear, entered, arrive, goal, dt, source.name)
    if mcap is not None:
        result["mcap"] = str(mcap)
        if log.live_stats is not None:
            result["live"] = log.live_stats
    return result


def _outcome(arrive: float | None, last: np.ndarray, goal: np.ndarray, goal_radius_mm: float) -> str:
    """The episode's outcome in words, for the log (``arrive`` s or None, positions m)."""
    if arrive is not None:
        return f"reached the goal (within {goal_radius_mm:g} mm at {arrive:.2f} s)"
    return f"did not reach the goal (final distance {np.linalg.norm(last - goal) * 1e3:.3f} mm)"


def _log_step(log: RolloutLogger, td, frame: GridFrame, path: list, goal: np.ndarray, geometry: DynamicScene,
              t_next: float) -> None:
    """One step into the MCAP: the plan the step followed, the step, the obstacles where they move next."""
    if len(path) >= 2:
        cells = frame.cell_to_m(path)
        log.set_path(np.column_stack([cells, np.full(len(cells), goal[2])]))
    log.log(td)
    log.set_obstacles(obstacle_dicts(geometry.scene_at(t_next)))


def _require_free_endpoints(cfg: DynamicNavConfig, planning: DynamicScene, start: np.ndarray, goal: np.ndarray) -> None:
    """Start and goal must be free at the start time at the planning margin (clear error otherwise)."""
    frame = cfg.frame
    for what, p in (("start", start), ("goal", goal)):
        if planning.occupancy_at(cfg.t0_s)[frame.m_to_cell(p[:2])]:
            raise ValueError(f"{cfg.name}: the {what} {(p[:2] * 1e3).tolist()} mm is occupied at the start "
                             f"(t0_s = {cfg.t0_s} s) at the planning margin {cfg.plan_margin_m * 1e3:.3f} mm "
                             "(check + track margin + half a cell diagonal); move it or lower the margins")


def _result(cfg: DynamicNavConfig, field_model: str, targets, positions, tgts, clear, entered, arrive,
            goal: np.ndarray, dt: float, policy: str) -> dict:
    """The JSON-ready result of :func:`navigate_dynamic` from its per-step records (m, s)."""
    pos = np.array(positions)
    entered = np.array(entered, bool)
    clear = np.array(clear)
    final = float(np.linalg.norm(pos[-1] - goal))
    result = {
        "name": cfg.name, "policy": policy, "scene": cfg.scene, "replan": cfg.replan, "field_model": field_model,
        "grid": list(cfg.grid), "check_margin_mm": cfg.check_margin_mm,
        "plan_margin_mm": results.mm(cfg.plan_margin_m * 1e3),
        "horizon_s": cfg.horizon_s, "lookahead_mm": cfg.lookahead_mm, "period_s": cfg.period_s,
        "control_period_s": dt,
        "success": arrive is not None, "time_s": results.seconds(arrive), "steps": len(tgts),
        "final_distance_mm": results.mm(final * 1e3),
        "replans": targets.replans, "blocked_replans": targets.blocked, "escapes": targets.escapes,
        "clearance_mm_min": results.mm(float(clear.min()) * 1e3),
        "entered_occupied_cells": int(entered.sum()),
        "first_entry_s": results.seconds(float(np.argmax(entered) * dt)) if entered.any() else None,
        "collided": bool((clear <= 0).any()),
        "z_error_mm_max": results.mm(float(np.abs(pos[:, 2] - goal[2]).max()) * 1e3),
        "positions_mm": (pos * 1e3).round(4).tolist(),
        "targets_mm": (np.array(tgts).reshape(-1, 3) * 1e3).round(4).tolist(),
    }
    return result


def _clearance(scene: DynamicScene, point: np.ndarray, t_s: float) -> float:
    """Distance (m) from ``point`` (3,) to the nearest obstacle surface at time ``t_s`` (<= 0 inside)."""
    return float(min(ob.distance(point[None])[0] for ob in scene.scene_at(t_s).obstacles))


def _entered(scene: DynamicScene, frame: GridFrame, point: np.ndarray, t_s: float) -> bool:
    """Whether ``point``'s cell (x, y) is occupied in ``scene`` at ``t_s`` (outside the grid counts as not)."""
    lo, hi = np.asarray(frame.lower_m), np.asarray(frame.upper_m)
    if np.any(point[:2] < lo) or np.any(point[:2] >= hi):
        return False
    return bool(scene.occupancy_at(t_s)[frame.m_to_cell(point[:2])])


def run_recipe(cfg: DynamicNavConfig, policy: str | PolicySource = "pid", out: Path | None = None,
               replan: bool | None = None, device: str = "cpu", live: str | None = None,
               figures: bool = True) -> dict:
    """``microbot navigate`` for a dynamic recipe: writes ``<out>/<name>.json``, ``<name>.mcap`` and (``figures``)
    ``<name>.png`` (``out``: a new ``navigate-<name>-<policy>-<time>`` folder under the logs root by default;
    served live on ``live``)."""
    if replan is not None:
        cfg = replace(cfg, replan=replan)
    name = policy.name if isinstance(policy, PolicySource) else str(policy)
    out = output_dir(f"navigate-{cfg.name}", source_label(name), out)
    res = navigate_dynamic(cfg, policy, mcap=out / f"{cfg.name}.mcap", device=device, live=live)
    write_json(out / f"{cfg.name}.json", res)
    if figures:
        figure(out / f"{cfg.name}.png", cfg, res)
    return res


def figure(path: Path, cfg: DynamicNavConfig, res: dict) -> None:
    """``res`` (of :func:`navigate_dynamic`) from the top: where the obstacles swept, where they were when the MR
    came closest, the MR's track and the planner's targets (``plots.moving_navigation``)."""
    geometry = cfg.scene_with_margin(0.0)
    pos = np.asarray(res["positions_mm"]) * 1e-3
    dt = res["control_period_s"]
    times = [cfg.t0_s + k * dt for k in range(len(pos))]
    closest = int(np.argmin([_clearance(geometry, p, t) for p, t in zip(pos, times)]))
    outcome = (f"reached the goal at {res['time_s']:.2f} s" if res["success"]
               else f"did not reach the goal ({res['final_distance_mm']:.2f} mm off)")
    plots.moving_navigation(path, res["positions_mm"], res["targets_mm"], geometry.scene_at, times, closest,
                            f"{cfg.name} ({'D* Lite replanning every step' if cfg.replan else 'the t = 0 plan only'}, "
                            f"{res['policy']}): {outcome}; closest clearance {res['clearance_mm_min']:.2f} mm",
                            cfg.z_mm)
