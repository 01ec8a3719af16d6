"""Navigation among moving virtual obstacles in sim: D* Lite replans every control step while the MR moves.

The paper moved virtual obstacles (drawn, not physical) across the MR's path and replanned with D* on its 2D
map. Here each 50 ms control step reads the MR's measured position from the env, maps it to a cell of the 2D
grid (the plane ``z_mm`` of the ROI), lets :class:`~microbot.planning.dynamic.OnlineReplanner` update its plan
(D* Lite on the cells the obstacles sweep over the next ``horizon_s``), and sets as the policy's target the
point ``lookahead_mm`` ahead along the new path (z held on the plane). The env is the plain ``workspace`` scene:
the obstacles have no collision geometry, as in the paper.

Two margins: the *check* margin dilates the obstacles into the cells the MR must never be in (checked every
step at the obstacles' actual poses, on the MR's true position), and the planner plans around obstacles
dilated further by the *tracking* margin (the policy's tracking error; see ``recipes/navigation/nav_dynamic.yaml``
for the PID's, measured) plus half a cell diagonal (so every point of a free cell keeps the margin).

When the replanner has no path (the MR lagged into the dilated sweep, or an obstacle is about to reach it), the
target is put a full lookahead towards the cell the replanner dodges to, or towards the nearest cell outside the
dilated sweep: a target one cell away would move the PID at a quarter of its speed (v ~ a Kp distance), too
slow to get out of the way of a 2 mm/s obstacle (measured: without this, 3 of 6 phases of nav_dynamic ran into
an obstacle; with it, none of 12).

With ``replan: false`` the same loop follows one plan made at the start (``t0_s``, on the obstacles' sweep over
the first horizon) and never updates it: the baseline that shows why the replanning matters.
SI inside (m, s); ``*_mm`` only at the edges (the recipe, the JSON result).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from microbot.planning.dynamic import DynamicScene, OnlineReplanner, paper_dynamic_scene
from microbot.planning.grid import Cell, GridFrame
from microbot.yamlfiles import find_yaml, load_dataclass_yaml

NAV_RECIPES_DIR = Path(__file__).resolve().parents[1] / "recipes" / "navigation"
SCENES = ("paper_dynamic",)  # dynamic scenes a recipe can name (microbot.planning.dynamic)


@dataclass
class DynamicNavConfig:
    """A dynamic navigation recipe (``recipes/navigation/*.yaml`` with ``kind: dynamic``; lengths in mm there).

    ``scene: paper_dynamic`` is :func:`paper_dynamic_scene` (two cylinders of ``obstacle_radius_mm`` shuttling
    12 mm across the ROI in antiphase every ``period_s``, one static) on a ``grid`` over the ROI's x, y.
    """

    name: str
    kind: str = "dynamic"
    scene: str = "paper_dynamic"
    grid: list[int] = field(default_factory=lambda: [80, 80])
    z_mm: float = 0.0
    start_mm: list[float] = field(default_factory=lambda: [-9.0, 0.5])
    goal_mm: list[float] = field(default_factory=lambda: [9.0, 0.5])
    period_s: float = 20.0
    t0_s: float = 0.0
    obstacle_radius_mm: float = 1.5
    check_margin_mm: float = 0.5
    track_margin_mm: float = 0.75
    horizon_s: float = 0.5
    lookahead_mm: float = 1.0
    replan: bool = True
    max_steps: int = 600
    goal_radius_mm: float = 0.5
    field_model: str = "paper_centre"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind != "dynamic":
            raise ValueError(f"kind must be 'dynamic' for a dynamic navigation recipe, got {self.kind!r}")
        if self.scene not in SCENES:
            raise ValueError(f"scene must be one of {SCENES}, got {self.scene!r}")
        if len(self.grid) != 2 or any(int(g) < 2 for g in self.grid):
            raise ValueError(f"grid must be 2 sizes >= 2 (x, y cells over the ROI), got {self.grid!r}")
        for key in ("start_mm", "goal_mm"):
            v = np.asarray(getattr(self, key), float)
            if v.shape != (2,) or not np.all(np.isfinite(v)) or np.any(np.abs(v) >= 10.0):
                raise ValueError(f"{key} must be 2 finite mm inside the ROI (|x|, |y| < 10), got {getattr(self, key)!r}")
        if not (math.isfinite(self.z_mm) and abs(self.z_mm) < 5.0):
            raise ValueError(f"z_mm must be inside the ROI (|z| < 5 mm), got {self.z_mm!r}")
        for key in ("period_s", "obstacle_radius_mm", "horizon_s", "lookahead_mm", "goal_radius_mm"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{key} must be > 0, got {v!r}")
        for key in ("check_margin_mm", "track_margin_mm"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{key} must be >= 0, got {v!r}")
        if not (isinstance(self.t0_s, (int, float)) and math.isfinite(self.t0_s)):
            raise ValueError(f"t0_s must be a finite time (s), got {self.t0_s!r}")
        if not isinstance(self.replan, bool):
            raise TypeError(f"replan must be true or false, got {self.replan!r}")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"max_steps must be an integer >= 1, got {self.max_steps!r}")

    @property
    def frame(self) -> GridFrame:
        return GridFrame.roi(tuple(int(g) for g in self.grid))

    def scene_with_margin(self, margin_m: float) -> DynamicScene:
        """The recipe's dynamic scene with every obstacle dilated by ``margin_m`` (m)."""
        ds = paper_dynamic_scene(self.frame, period_s=self.period_s, radius_m=self.obstacle_radius_mm * 1e-3,
                                 margin_m=margin_m)
        return DynamicScene(ds.static, ds.moving, ds.frame, z_m=self.z_mm * 1e-3)

    @property
    def check_margin_m(self) -> float:
        return self.check_margin_mm * 1e-3

    @property
    def plan_margin_m(self) -> float:
        """Check + tracking margin + half a cell diagonal (conservative rasterisation, as navigation.plan)."""
        return (self.check_margin_mm + self.track_margin_mm) * 1e-3 + 0.5 * float(np.linalg.norm(self.frame.cell_m))

    def point_m(self, xy_mm) -> np.ndarray:
        return np.array([xy_mm[0] * 1e-3, xy_mm[1] * 1e-3, self.z_mm * 1e-3])


def is_dynamic_recipe(name_or_path: str | Path) -> bool:
    """Whether a navigation recipe (name in recipes/navigation or a path) says ``kind: dynamic``."""
    import yaml

    data = yaml.safe_load(find_yaml(name_or_path, NAV_RECIPES_DIR, "navigation recipe").read_text())
    return isinstance(data, dict) and data.get("kind") == "dynamic"


def load_dynamic_recipe(name_or_path: str | Path) -> DynamicNavConfig:
    """A ``kind: dynamic`` navigation recipe; errors name the file and the bad key."""
    return load_dataclass_yaml(find_yaml(name_or_path, NAV_RECIPES_DIR, "navigation recipe"), DynamicNavConfig)


# --- targets: where the policy is sent each step -------------------------------------------------------------------
def lookahead_point(path_m: np.ndarray, distance_m: float) -> np.ndarray:
    """The point ``distance_m`` along the polyline ``path_m`` (K, d) from its first point (its end if shorter)."""
    path_m = np.asarray(path_m, float)
    seg = np.linalg.norm(np.diff(path_m, axis=0), axis=1)
    left = float(distance_m)
    for a, b, s in zip(path_m[:-1], path_m[1:], seg):
        if s >= left and s > 0:
            return a + (b - a) * (left / s)
        left -= s
    return path_m[-1].copy()


class OnlineTargets:
    """D* Lite replanning every step: the target is ``lookahead_m`` along the latest path (goal at its end)."""

    def __init__(self, scene: DynamicScene, start: Cell, goal_xy: np.ndarray, horizon_s: float, lookahead_m: float):
        self.frame, self.goal_xy, self.lookahead_m = scene.frame, np.asarray(goal_xy, float), lookahead_m
        self.replanner = OnlineReplanner(scene, start, scene.frame.m_to_cell(self.goal_xy), horizon_s)
        self.blocked = 0  # steps on which the new map cut the previous path (a replan around an obstacle)
        self.escapes = 0  # steps without a path on which the MR was sent out of an obstacle's way
        self._prev: list[Cell] = []

    @property
    def replans(self) -> int:
        return self.replanner.replans

    def target(self, xy: np.ndarray, t_s: float) -> tuple[np.ndarray, list[Cell]]:
        cell = self.frame.m_to_cell(xy)
        nxt = self.replanner.next_cell(cell, t_s)
        occ = self.replanner.planner.occupancy  # the swept map, the MR's own cell counted free
        if self._prev and any(occ[c] for c in self._prev[1:]):
            self.blocked += 1
        path = list(self.replanner.path)
        self._prev = path
        if len(path) >= 2:
            return lookahead_point(self._polyline(path), self.lookahead_m), path
        if nxt == self.replanner.goal:
            return self.goal_xy.copy(), path
        if nxt == cell and not self._boxed_in(occ, cell):
            return self.frame.cell_to_m(cell), path  # no path yet, but the MR's cell stays clear: wait
        # no path, and an obstacle is about to reach the MR: head for the cell the replanner dodges to, or (boxed
        # in by the dilated sweep) for the nearest cell outside it, at the full lookahead so the MR moves at speed
        away = self.frame.cell_to_m(nxt if nxt != cell else self._nearest_free(occ, cell))
        d = away - xy
        n = float(np.linalg.norm(d))
        self.escapes += 1
        return (xy + d * (max(self.lookahead_m, n) / n) if n > 0 else away), path

    @staticmethod
    def _boxed_in(occ: np.ndarray, cell: Cell) -> bool:
        """Whether every neighbour of ``cell`` is occupied (the MR is inside the dilated sweep)."""
        lo = [max(c - 1, 0) for c in cell]
        window = occ[tuple(slice(a, c + 2) for a, c in zip(lo, cell))]
        return int((~window).sum()) <= 1  # only the MR's own cell is free

    def _nearest_free(self, occ: np.ndarray, cell: Cell) -> Cell:
        from scipy.ndimage import distance_transform_edt

        blocked = occ.copy()
        blocked[cell] = True
        if blocked.all():
            return cell
        _, idx = distance_transform_edt(blocked, sampling=self.frame.cell_m, return_indices=True)
        return tuple(int(i[cell]) for i in idx)

    def _polyline(self, path: list[Cell]) -> np.ndarray:
        pts = self.frame.cell_to_m(path)
        pts[-1] = self.goal_xy  # the exact goal (its cell is free)
        return pts


class StaticTargets:
    """The baseline without replanning: one D* Lite plan at ``t0_s`` (obstacles' sweep over the first horizon),
    followed with the same lookahead from the path point nearest the MR (progress never goes back)."""

    replans = 0
    blocked = 0
    escapes = 0

    def __init__(self, scene: DynamicScene, start: Cell, goal_xy: np.ndarray, horizon_s: float, lookahead_m: float,
                 t0_s: float = 0.0):
        from microbot.planning import DStarLite

        self.frame, self.goal_xy, self.lookahead_m = scene.frame, np.asarray(goal_xy, float), lookahead_m
        occ = scene.swept_occupancy(t0_s, t0_s + horizon_s)
        occ[start] = False
        self.path = DStarLite(occ, start, self.frame.m_to_cell(self.goal_xy), spacing=self.frame.cell_m).plan()
        if not self.path:
            raise RuntimeError(f"no path from {start} at t0_s = {t0_s} s on the planning map")
        self._pts = self.frame.cell_to_m(self.path)
        self._pts[-1] = self.goal_xy
        self._i = 0

    def target(self, xy: np.ndarray, t_s: float) -> tuple[np.ndarray, list[Cell]]:
        near = self._i + int(np.argmin(np.linalg.norm(self._pts[self._i:] - xy, axis=1)))
        self._i = near
        return lookahead_point(np.vstack([xy, self._pts[near:]]), self.lookahead_m), self.path[near:]


# --- the closed loop -----------------------------------------------------------------------------------------------
def make_env(field_model: str = "paper_centre", seed: int = 0):
    """One SimEAS world in the empty workspace (the obstacles are virtual)."""
    from microbot.envs import SimEAS, SimEASConfig

    return SimEAS(1, config=SimEASConfig(field_model=field_model, scene="workspace"), seed=seed)


def navigate_dynamic(cfg: DynamicNavConfig, policy=None, checkpoint: str | Path | None = None,
                     mcap: str | Path | None = None, env=None) -> dict:
    """Run the closed loop of the module docstring on one sim world; returns a JSON-ready result.

    Result: ``success`` (within ``goal_radius_mm`` of the goal, 3D), ``time_s`` (first step there), ``replans``
    (steps whose planning map changed), ``blocked_replans`` (steps on which it cut the previous path),
    ``escapes`` (steps without a path on which the MR was sent out of an obstacle's way), ``clearance_mm_min``
    (MR centre to the nearest obstacle surface, obstacles at their poses at each step; 0 = collided),
    ``entered_occupied_cells`` (steps with the MR's true position in a cell occupied at the check margin at that
    time), ``first_entry_s``, ``z_error_mm_max``, ``positions_mm`` / ``targets_mm`` per step. ``policy``
    defaults to the PID (or the actor of ``checkpoint``); ``env`` to a fresh one-world SimEAS (workspace).
    """
    from tensordict.nn import TensorDictModule
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    from microbot.control.follower import place_mr, reset_policy_state
    from microbot.control.pid import PIDController
    from microbot.curriculum._target import write_targets

    field_model = cfg.field_model
    if policy is None and checkpoint is not None:  # the run's own field model: the policy was trained on it
        from microbot.control.compare import load_rl, require_spec_observation

        run_cfg, policy = load_rl(checkpoint)
        require_spec_observation(run_cfg, "dynamic navigation")
        field_model = run_cfg.env.field_model
    check = cfg.scene_with_margin(cfg.check_margin_m)
    planning = cfg.scene_with_margin(cfg.plan_margin_m)
    geometry = cfg.scene_with_margin(0.0)
    frame = cfg.frame
    start, goal = cfg.point_m(cfg.start_mm), cfg.point_m(cfg.goal_mm)
    start_cell = frame.m_to_cell(start[:2])
    _require_free_endpoints(cfg, planning, start, goal)
    env = make_env(field_model, cfg.seed) if env is None else env
    if env.batch_size[0] != 1:
        raise ValueError(f"dynamic navigation runs one world, the env has {env.batch_size[0]}")
    if policy is None:
        policy = TensorDictModule(PIDController(env.sim.grid, dt=env.cfg.control_period),
                                  in_keys=["observation"], out_keys=["action"])
    dt = float(env.cfg.control_period)
    lookahead = cfg.lookahead_mm * 1e-3
    targets = (OnlineTargets(planning, start_cell, goal[:2], cfg.horizon_s, lookahead) if cfg.replan
               else StaticTargets(planning, start_cell, goal[:2], cfg.horizon_s, lookahead, cfg.t0_s))

    reset_policy_state(policy)
    td = env.reset()
    place_mr(env, td, torch.as_tensor(start, dtype=torch.float32))
    log = None if mcap is None else _open_log(mcap, cfg, env, geometry)
    from microbot.navigation import obstacle_dicts
    positions, tgts, clear, entered = [], [], [], []
    arrive = None
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for k in range(cfg.max_steps + 1):
                t = cfg.t0_s + k * dt  # the scene clock
                true = td.get("mr_pos")[0].double().numpy()
                positions.append(true)
                clear.append(_clearance(geometry, true, t))
                entered.append(_entered(check, frame, true, t))
                if np.linalg.norm(true - goal) < cfg.goal_radius_mm * 1e-3:
                    arrive = round(k * dt, 9)
                    break
                if k == cfg.max_steps:
                    break
                measured = env.roi.denormalise(td.get("observation")[0, :3]).double().numpy()
                xy = np.clip(measured[:2], np.asarray(frame.lower_m) + 1e-9, np.asarray(frame.upper_m) - 1e-9)
                target_xy, path = targets.target(xy, t)
                target = np.array([target_xy[0], target_xy[1], goal[2]])
                tgts.append(target)
                write_targets(td, env.roi, None, torch.as_tensor(target, dtype=torch.float32)[None])
                td = env.step(policy(td))
                if log is not None:
                    if len(path) >= 2:
                        cells = frame.cell_to_m(path)
                        log.set_path(np.column_stack([cells, np.full(len(cells), goal[2])]))
                    log.log(td)
                    log.set_obstacles(obstacle_dicts(geometry.scene_at(t + dt)))
                td = step_mdp(td)
    finally:
        if log is not None:
            log.close()
    result = _result(cfg, field_model, targets, positions, tgts, clear, entered, arrive, goal, dt)
    if mcap is not None:
        result["mcap"] = str(mcap)
    return result


def _require_free_endpoints(cfg: DynamicNavConfig, planning: DynamicScene, start: np.ndarray, goal: np.ndarray) -> None:
    """Start and goal must be free at the start time at the planning margin (clear error otherwise)."""
    frame = cfg.frame
    for what, p in (("start", start), ("goal", goal)):
        if planning.occupancy_at(cfg.t0_s)[frame.m_to_cell(p[:2])]:
            raise ValueError(f"{cfg.name}: the {what} {(p[:2] * 1e3).tolist()} mm is occupied at the start "
                             f"(t0_s = {cfg.t0_s} s) at the planning margin {cfg.plan_margin_m * 1e3:.3f} mm "
                             "(check + track margin + half a cell diagonal); move it or lower the margins")


def _open_log(mcap: str | Path, cfg: DynamicNavConfig, env, geometry: DynamicScene):
    from microbot.logging import RolloutLogger
    from microbot.navigation import obstacle_dicts

    return RolloutLogger(mcap, mode="eval", control_period_s=float(env.cfg.control_period), roi=env.roi,
                         floor_z=env.cfg.floor_z, coil_poses=env.field_model.coil_poses(),
                         obstacles=obstacle_dicts(geometry.scene_at(cfg.t0_s)), overwrite=True,
                         metadata={"navigation": cfg.name, "replan": str(cfg.replan)})


def _result(cfg: DynamicNavConfig, field_model: str, targets, positions, tgts, clear, entered, arrive,
            goal: np.ndarray, dt: float) -> dict:
    """The JSON-ready result of :func:`navigate_dynamic` from its per-step records (m, s)."""
    pos = np.array(positions)
    entered = np.array(entered, bool)
    clear = np.array(clear)
    final = float(np.linalg.norm(pos[-1] - goal))
    result = {
        "name": cfg.name, "scene": cfg.scene, "replan": cfg.replan, "field_model": field_model,
        "grid": list(cfg.grid), "check_margin_mm": cfg.check_margin_mm, "plan_margin_mm": cfg.plan_margin_m * 1e3,
        "horizon_s": cfg.horizon_s, "lookahead_mm": cfg.lookahead_mm, "period_s": cfg.period_s,
        "success": arrive is not None, "time_s": arrive, "steps": len(tgts),
        "final_distance_mm": final * 1e3,
        "replans": targets.replans, "blocked_replans": targets.blocked, "escapes": targets.escapes,
        "clearance_mm_min": float(clear.min()) * 1e3,
        "entered_occupied_cells": int(entered.sum()),
        "first_entry_s": float(np.argmax(entered) * dt) if entered.any() else None,
        "collided": bool((clear <= 0).any()),
        "z_error_mm_max": float(np.abs(pos[:, 2] - goal[2]).max()) * 1e3,
        "positions_mm": (pos * 1e3).round(4).tolist(), "targets_mm": (np.array(tgts).reshape(-1, 3) * 1e3).round(4).tolist(),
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


def run_recipe(recipe: str | Path, out: str | Path = ".", checkpoint: str | None = None,
               replan: bool | None = None) -> dict:
    """Run a dynamic recipe; writes ``<out>/<name>.json`` and ``<name>.mcap``; returns the result."""
    cfg = load_dynamic_recipe(recipe)
    if replan is not None:
        cfg = DynamicNavConfig(**{**cfg.__dict__, "replan": replan})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = navigate_dynamic(cfg, checkpoint=checkpoint, mcap=out / f"{cfg.name}.mcap")
    (out / f"{cfg.name}.json").write_text(json.dumps(res, indent=1))
    return res


SUMMARY_KEYS = ("name", "replan", "success", "time_s", "replans", "blocked_replans", "escapes", "clearance_mm_min",
                "entered_occupied_cells", "final_distance_mm")


def main(argv: list[str] | None = None) -> int:
    """``python -m microbot.dynamic_navigation RECIPE [--checkpoint RUN] [--out DIR] [--no-replan]``."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m microbot.dynamic_navigation", description=main.__doc__)
    ap.add_argument("recipe", help="recipes/navigation/<name>.yaml with kind: dynamic (or a path)")
    ap.add_argument("--checkpoint", help="an RL run dir or checkpoint to drive instead of the PID")
    ap.add_argument("--out", default=".", help="directory for <name>.json and <name>.mcap")
    ap.add_argument("--no-replan", action="store_true", help="follow the t = 0 plan only (the baseline)")
    args = ap.parse_args(argv)
    res = run_recipe(args.recipe, args.out, args.checkpoint, False if args.no_replan else None)
    print(json.dumps({k: res[k] for k in SUMMARY_KEYS}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
