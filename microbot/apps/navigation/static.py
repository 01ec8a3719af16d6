"""Navigation through a static obstacle scene: plan (A* or D* Lite), smooth, follow with any policy.

The scene description gives both the planner's occupancy and the simulator's MJCF (``assets/scenes/<name>``);
the path is planned on the grid dilated by the *planning* margin, shortcut by line of sight, resampled into
waypoints every ``spacing`` and followed (:func:`microbot.apps.navigation.follow.follow`) by the policy from a run, a
checkpoint or ``pid``, in the policy's own world (field model, camera, observation terms). Results: success, time,
clearance, cells entered, and a rollout MCAP with the obstacles and the planned path. SI inside (m, s); ``*_mm`` /
``*_um`` only at the edges.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from microbot.apps import plots, results
from microbot.apps.navigation.follow import follow
from microbot.apps.navigation.run_log import check_live_log, open_run_log, step_logger
from microbot.files.jsonio import write_json
from microbot.planning import SceneSpec, clearance, obstacle_dicts, plan_route
from microbot.recipes import NavConfig
from microbot.runs import PolicySource, load_policy, output_dir, source_label
from microbot.task import sim_for

SUMMARY_KEYS = ("scene", "policy", "succeeded", "time_s", "clearance_mm_min", "entered_occupied_cells",
                "final_distance_mm")


def entered_cells(pos: np.ndarray, check) -> tuple[np.ndarray, np.ndarray]:
    """For positions (W, T, 3) m: whether each lies in an occupied cell of the grid ``check`` (an OccupancyGrid),
    and whether it lies inside the grid at all."""
    frame = check.frame
    lo, hi = np.asarray(frame.lower_m), np.asarray(frame.upper_m)
    inside = np.all((pos >= lo) & (pos <= hi), axis=-1)
    idx = np.clip(np.floor((pos - lo) / np.asarray(frame.cell_m)).astype(int), 0, np.asarray(frame.shape) - 1)
    entered = np.zeros(pos.shape[:2], dtype=bool)
    entered[inside] = check.occupancy[tuple(idx[inside].T)]
    return entered, inside


def navigate(spec: SceneSpec, cfg: NavConfig, policy: str | Path | PolicySource = "pid",
             mcap: str | Path | None = None, num_worlds: int = 1, check_margin_m: float | None = None,
             device: str = "cpu", live: str | None = None) -> dict:
    """Plan, smooth and follow in sim; returns success, time (s), clearance (m) and the path (JSON-ready).

    ``check_margin_m`` (default: the scene's own margin) dilates the grid the MR's cells are checked against.
    With ``mcap`` each step is logged as it happens (``live``, ``"[HOST:]PORT"``: served live too) and each
    world's episode ends with its outcome (goal reached or not).
    """
    check_live_log(live, mcap)
    source = policy if isinstance(policy, PolicySource) else load_policy(policy, device)
    grid, cells, wps = plan_route(spec, tuple(cfg.grid), cfg.plan_margin_mm * 1e-3, cfg.spacing_mm * 1e-3, cfg.planner)
    base = sim_for(source.config, field_model=cfg.field_model, scene=spec.name, num_worlds=num_worlds, seed=cfg.seed,
                   device=device)
    field_model = base.cfg.field_model
    dt = base.cfg.control_period
    log = open_run_log(mcap, base, {"scene": spec.name, "policy": source.name}, live,
                       obstacles=obstacle_dicts(spec.scene), planned_path=wps)
    try:
        r = follow(base, source.make(base), wps, reach_radius=cfg.reach_radius_um * 1e-6, max_steps=cfg.max_steps,
                   start=spec.start_m, observation=source.observation, on_step=step_logger(log, live, dt))
        result = _result(spec, cfg, source, grid, cells, wps, r, field_model, check_margin_m, dt)
        if log is not None:
            log.end_episodes(goal_outcomes(result, cfg.goal_radius_mm))
    finally:
        if log is not None:
            log.close()
    if log is not None:
        result["mcap"] = str(mcap)
        if log.live_stats is not None:
            result["live"] = log.live_stats
    return result


def goal_outcomes(result: dict, goal_radius_mm: float) -> dict[int, str]:
    """Each world's navigation outcome in words, for the log."""
    out = {}
    for w, (ok, t, d) in enumerate(zip(result["success"], result["time_s"], result["final_distance_mm"])):
        out[w] = (f"reached the goal (within {goal_radius_mm:g} mm at {t:.2f} s)" if ok else
                  f"did not reach the goal (final distance {d:.3f} mm)")
    return out


def _result(spec: SceneSpec, cfg: NavConfig, source: PolicySource, grid, cells, wps, r, field_model: str,
            check_margin_m: float | None, dt: float) -> dict:
    """The JSON-ready result of :func:`navigate` from the follower's result ``r`` (m, s; mm at the edge)."""
    pos = r.positions.numpy().astype(float)  # (W, T + 1, 3)
    goal = np.asarray(spec.goal_m)
    final = np.linalg.norm(pos[:, -1] - goal, axis=-1)
    success = final < cfg.goal_radius_mm * 1e-3
    dist_goal = np.linalg.norm(pos - goal, axis=-1)
    arrive = [int(np.argmax(row < cfg.goal_radius_mm * 1e-3)) if ok else -1 for row, ok in zip(dist_goal, success)]
    clear = clearance(spec.with_margin(0.0), pos)  # (W, T + 1), centre to the nearest solid
    margin = spec.scene.margin_m if check_margin_m is None else check_margin_m
    entered, inside = entered_cells(pos, spec.with_margin(margin).occupancy(grid.frame))
    return {
        "scene": spec.name, "policy": source.name, "planner": cfg.planner, "field_model": field_model,
        "grid": list(cfg.grid), "plan_margin_mm": cfg.plan_margin_mm,
        "check_margin_mm": results.mm(margin * 1e3), "path_cells": len(cells), "waypoints": len(wps),
        "path_mm": (wps * 1e3).round(4).tolist(),
        "path_length_mm": results.mm(float(np.sum(np.linalg.norm(np.diff(wps, axis=0), axis=1)) * 1e3)),
        "success": success.tolist(), "succeeded": results.rate(int(success.sum()), int(success.size)),
        "final_distance_mm": [results.mm(x) for x in (final * 1e3).tolist()],
        "time_s": [results.seconds(a * dt) if a >= 0 else None for a in arrive], "steps": int(pos.shape[1] - 1),
        "clearance_mm_min": [results.mm(x) for x in (clear.min(1) * 1e3).tolist()],
        "entered_occupied_cells": int(entered.sum()), "left_roi_steps": int((~inside).sum()),
        "positions_mm": (pos[0] * 1e3).round(4).tolist(),
        "follower": r.summary(),
    }


def outputs(name: str) -> tuple[str, str, str]:
    """What ``microbot navigate`` writes for the recipe ``name`` (static or moving obstacles)."""
    return f"{name}.json", f"{name}.mcap", f"{name}.png"


def navigate_recipe(cfg: NavConfig, policy: str | PolicySource = "pid", out: Path | None = None,
                    device: str = "cpu", live: str | None = None, figures: bool = True) -> dict:
    """``microbot navigate`` for a static recipe: writes ``<out>/<name>.json``, ``<name>.mcap`` and (``figures``)
    ``<name>.png`` (``out``: a new ``navigate-<name>-<policy>-<time>`` folder under the logs root by default; the
    log is also served live on ``live``)."""
    name = policy.name if isinstance(policy, PolicySource) else str(policy)
    out = output_dir(f"navigate-{cfg.name}", source_label(name), out)
    res = navigate(cfg.scene_spec, cfg, policy, mcap=out / f"{cfg.name}.mcap", device=device, live=live)
    write_json(out / f"{cfg.name}.json", res)
    if figures:
        ok = res["succeeded"]
        plots.navigation(out / f"{cfg.name}.png", np.asarray(res["path_mm"]), np.asarray(res["positions_mm"]),
                         f"{cfg.name} ({cfg.planner}, {res['policy']}): reached the goal in {ok['count']} of "
                         f"{ok['n']} worlds; closest clearance {min(res['clearance_mm_min']):.2f} mm",
                         cfg.scene_spec.with_margin(0.0))
    return res
