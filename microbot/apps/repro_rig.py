"""Reproduction items that need more than a recipe: a PID tuned to be stable at this control period, navigation
on a map taken from a rendered top-camera image (paper Fig. 6d-f), and the trained policy on the whole real stack
against the virtual rig (paper Fig. 2b analogue)."""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.apps import plots
from microbot.apps.follow import follow
from microbot.apps.repro_base import Context
from microbot.apps.rig_link import VirtualRigProcess
from microbot.control import reset_policy_state
from microbot.curriculum import FixedDistanceTarget, FixedTargets, StageConfig, make_stage
from microbot.envs import RealEASConfig
from microbot.planning import astar, occupancy_from_image, shortcut
from microbot.planning.scene import Cylinder, Scene
from microbot.recipes import load_recipe
from microbot.runs import load_policy, make_pid
from microbot.task import build_env, evaluation_config, open_rig, sim_for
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


def image_map_navigation(ctx: Context, policy: str, margin_m: float = 1.0e-3) -> dict:
    """A* on the 80 x 80 map of the painted image (obstacles dilated by ``margin_m``), line-of-sight smoothing,
    then the policy follows the path at z = 0 in the open workspace (the obstacles are virtual, as in the paper)."""
    calibration = RigCalibration.ideal()
    grid = occupancy_from_image(roi_crop(painted_top_view(calibration), calibration), shape=(80, 80), margin_m=margin_m)
    frame = grid.frame
    start, goal = frame.m_to_cell(np.array(START_MM) * 1e-3), frame.m_to_cell(np.array(GOAL_MM) * 1e-3)
    cells = astar(grid, start, goal)
    if not cells:
        raise ValueError("image map: no path from start to goal at the painted map's margin")
    pts = frame.cell_to_m(shortcut(cells, grid.occupancy))
    pts[0], pts[-1] = np.array(START_MM) * 1e-3, np.array(GOAL_MM) * 1e-3
    wps = np.column_stack([_resample(pts, 1.5e-3), np.zeros(len(_resample(pts, 1.5e-3)))])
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


# --- Fig. 2b analogue: the whole real stack ----------------------------------------------------------------------
def sim_to_real(ctx: Context, folder: Path) -> dict:
    """The trained policy through RealEAS on the virtual rig (serial link to the firmware emulator, two rendered
    MJPEG cameras, OpenCV tracking, the 50 ms loop) to ``sim2real_targets`` 4-mm targets, then SimEAS from the same
    starts to the same targets; final errors (µm) and the loop's latency (ms)."""
    source = load_policy(folder, "cpu")
    n, steps = ctx.scale.sim2real_targets, ctx.scale.sim2real_steps
    starts, targets, rig_err = [], [], []
    with VirtualRigProcess() as rig:
        env = open_rig(rig.port, rig.cameras, "auto", config=RealEASConfig(field_model=source.field_model,
                                                                          lost_wait_s=0.5, max_frame_age_s=1.0),
                       seed=0)
        try:
            staged = make_stage(env, StageConfig(max_steps=steps, target="fixed_distance", target_distance=4e-3),
                                source.observation, target=FixedDistanceTarget(4e-3))
            actor = source.make(env)
            for _ in range(n):
                rig.command("place 0 0 -0.0048 1 0 0")
                td = staged.reset()
                starts.append(td["mr_pos"][0].clone()), targets.append(td["target_pos"][0].clone())
                with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                    r = staged.rollout(steps, actor, tensordict=td, auto_reset=False, break_when_any_done=True)
                rig_err.append(float(r["next", "distance"][0, -1, 0]))
            lat = env.stats.percentiles((50, 99))["latency"]
        finally:
            env.close()
    sim_err = _same_targets_in_sim(source, torch.stack(starts), torch.stack(targets), steps)
    path = ctx.figures / "sim2real.png"
    rig_um, sim_um = float(np.mean(rig_err)) * 1e6, float(sim_err.mean()) * 1e6
    plots.bars(path, ["virtual rig", "SimEAS"], [rig_um, sim_um], "final error (µm)",
               f"same {n} targets, 4 mm away, {steps} steps")
    return {"n": n, "rig_um": rig_um, "sim_um": sim_um, "latency_ms_p50": lat["p50"] * 1e3,
            "latency_ms_p99": lat["p99"] * 1e3, "figures": [path.name]}


def _same_targets_in_sim(source, starts: torch.Tensor, targets: torch.Tensor, steps: int) -> torch.Tensor:
    base = sim_for(source.config, num_worlds=starts.shape[0], seed=0)
    env = make_stage(base, StageConfig(max_steps=steps, target="uniform"), source.observation,
                     target=FixedTargets(targets))
    actor = source.make(base)
    reset_policy_state(actor)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset(start_pos=starts)
        r = env.rollout(steps, actor, tensordict=td, auto_reset=False, break_when_any_done=False)
    return r["next", "distance"][:, -1, 0]
