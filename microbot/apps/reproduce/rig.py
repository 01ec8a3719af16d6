"""Reproduction items that need more than a recipe: a PID tuned to be stable at this control period and navigation
on a map taken from a rendered top-camera image (paper Fig. 6d-f). (The policy on the virtual rig, and training
there: ``microbot.apps.rig.compare``.)"""
from __future__ import annotations

import itertools

import numpy as np
import torch

from microbot.apps import plots
from microbot.apps.navigation.follow import follow
from microbot.apps.reproduce.base import Context
from microbot.curriculum import StageConfig
from microbot.planning import astar, occupancy_from_image, shortcut
from microbot.planning.scene import Cylinder, Scene
from microbot.recipes import load_recipe
from microbot.runs import load_policy, make_pid
from microbot.task import build_env, evaluation_config, sim_for
from microbot.vision.calibration import RigCalibration
from microbot.vision.render import rig_renderers

PID_GRID = {"kp": (25.0, 50.0, 100.0), "kd": (2.0, 5.0, 10.0)}  # Ki stays the paper's 10


def tune_stable_pid(ctx: Context) -> dict:
    """The PID gains (Ki 10) that leave the smallest mean distance over the last third of a 4-mm rise episode, over
    a grid of Kp and Kd, in the first trained run's world (or the quickstart's): a PID stable at 50 ms."""
    if "pid_gains" in ctx.trained:
        return ctx.trained["pid_gains"]
    folder = ctx.run("ours", ctx.scale.seeds[0])
    cfg = load_policy(folder).config if folder is not None else load_recipe("quickstart", ["env.device=cpu"])
    steps = ctx.scale.compare_steps
    stage = StageConfig(max_steps=steps, target="fixed_distance", target_distance=4e-3, reward="dense")
    best = None
    for kp, kd in itertools.product(PID_GRID["kp"], PID_GRID["kd"]):
        env = build_env(evaluation_config(cfg, stage), ctx.device, num_worlds=ctx.scale.compare_n, seed=777)
        policy = make_pid(env, kp=kp, ki=10.0, kd=kd)
        torch.manual_seed(777)
        with torch.no_grad():
            r = env.rollout(steps, policy, break_when_any_done=False)
        settled = float(r["next", "distance"][:, -max(1, steps // 3):].mean())
        if best is None or settled < best[0]:
            best = (settled, {"kp": kp, "ki": 10.0, "kd": kd})
    ctx.trained["pid_gains"] = best[1]
    ctx.log(f"stable PID: {best[1]} ({best[0] * 1e6:.0f} um settled)")
    return best[1]


# --- Fig. 6d-f: a 2D map from a top-camera image ------------------------------------------------------------------
OBSTACLES_MM = ((-3.0, -1.0, 2.0), (3.0, 1.5, 2.0))  # (x, y, radius) painted black on the image
START_MM, GOAL_MM = (-8.0, 0.0), (8.0, 0.0)


def painted_top_view(calibration: RigCalibration) -> np.ndarray:
    """The top camera's frame of the empty workspace with the obstacles painted black (as the paper did)."""
    import cv2  # optional: only this item draws on images

    img = rig_renderers(calibration)["top"].render(np.array([1.0, 1.0, 0.0]), noise=True)  # the MR out of view
    cam = calibration.views["top"]
    for x, y, r in OBSTACLES_MM:
        (u, v), = cam.to_pixel(np.array([[x * 1e-3, y * 1e-3]]))
        cv2.circle(img, (int(round(u)), int(round(v))), int(round(r * 1e-3 / cam.metres_per_pixel)), 0, -1)
    return img


def roi_crop(img: np.ndarray, calibration: RigCalibration) -> np.ndarray:
    """The ROI's x-y rectangle of a top-view frame (rows from +y down, as a picture)."""
    cam = calibration.views["top"]
    (u0, v0), (u1, v1) = cam.to_pixel(np.array([[-0.01, 0.01], [0.01, -0.01]]))
    return img[int(round(v0)):int(round(v1)), int(round(u0)):int(round(u1))]


def image_map_route(crop: np.ndarray, margin_m: float, tracking_m: float, spacing_m: float = 1.5e-3):
    """The 80 x 80 map of the painted image with the obstacles dilated by ``margin_m`` (what the MR must not enter),
    and the route through it (waypoints (K, 3) m at z = 0, every ``spacing_m``): A* and line-of-sight smoothing on the
    map dilated by ``margin_m + tracking_m``, so that the route keeps ``tracking_m`` (the follower's error) from the
    first map, as the navigation recipes plan with a larger margin than they check. Planned on the first map itself,
    the route threads the half-millimetre gap its two dilated discs leave, where any error enters occupied cells."""
    grid = occupancy_from_image(crop, shape=(80, 80), margin_m=margin_m)
    plan = occupancy_from_image(crop, shape=(80, 80), margin_m=margin_m + tracking_m)
    frame = plan.frame
    start, goal = frame.m_to_cell(np.array(START_MM) * 1e-3), frame.m_to_cell(np.array(GOAL_MM) * 1e-3)
    cells = astar(plan, start, goal)
    if not cells:
        raise ValueError("image map: no path from start to goal at the painted map's margin and tracking allowance")
    pts = frame.cell_to_m(shortcut(cells, plan.occupancy))
    pts[0], pts[-1] = np.array(START_MM) * 1e-3, np.array(GOAL_MM) * 1e-3
    xy = _resample(pts, spacing_m)
    return grid, np.column_stack([xy, np.zeros(len(xy))])


def image_map_navigation(ctx: Context, policy: str, margin_m: float = 1.0e-3, tracking_m: float = 0.5e-3) -> dict:
    """A* on the 80 x 80 map of the painted image (obstacles dilated by ``margin_m``; the route keeps ``tracking_m``
    more, :func:`image_map_route`), line-of-sight smoothing, then the policy follows the path at z = 0 in the open
    workspace (the obstacles are virtual, as in the paper). ``entered``: the steps that end in an occupied cell of
    the ``margin_m`` map."""
    calibration = RigCalibration.ideal()
    grid, wps = image_map_route(roi_crop(painted_top_view(calibration), calibration), margin_m, tracking_m)
    frame = grid.frame
    source = load_policy(policy, ctx.device)
    base = sim_for(source.config, field_model="paper", num_worlds=1, device=ctx.device)
    steps = 100 if not ctx.scale.tiny else 1
    r = follow(base, source.make(base), wps, reach_radius=100e-6, max_steps=steps, start=wps[0],
               observation=source.observation)
    track = r.positions[0].numpy().astype(float)
    walls = [Cylinder.vertical((x * 1e-3, y * 1e-3), rad * 1e-3) for x, y, rad in OBSTACLES_MM]
    clearance = float(min(c.distance(track).min() for c in walls))
    entered = int(grid.occupancy[tuple(np.clip(np.floor((track[:, :2] - np.asarray(frame.lower_m)) /
                                                         np.asarray(frame.cell_m)).astype(int), 0, 79).T)].sum())
    goal_m = np.array([*GOAL_MM, 0.0]) * 1e-3
    dist = np.linalg.norm(track - goal_m, axis=1)
    hit = np.flatnonzero(dist < 0.5e-3)
    path = ctx.figures / "image_map_navigation.png"
    plots.navigation(path, wps * 1e3, track * 1e3, "Fig. 6d-f: 2D map from the top image, A* (virtual obstacles)",
                     Scene(obstacles=tuple(walls)))
    return {"success": float(dist[-1] < 0.5e-3), "clearance_mm": clearance * 1e3, "entered": entered,
            "time_s": float(hit[0] * base.cfg.control_period) if hit.size else None, "figures": [path.name]}


def _resample(pts: np.ndarray, spacing: float) -> np.ndarray:
    out = [pts[0]]
    for a, b in itertools.pairwise(pts):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.asarray(out)
