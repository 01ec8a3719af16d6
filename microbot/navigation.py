"""Obstacle scenes for sim and planner from one description, and planner + smoothing + follower navigation.

A scene description (``assets/scenes/<name>.yaml``, millimetres at that edge) holds a
:func:`microbot.planning.scene_from_dict` spec (obstacles, channels, margin) plus the start, the goal and the
wall thickness. From it come both the planner's occupancy (:class:`microbot.planning.Scene`) and the MJCF
collision geometry (:func:`scene_mjcf`, written to ``assets/scenes/<name>.xml``):

- cylinders and boxes become MJCF ``cylinder`` / ``box`` geoms (clipped to the container's height);
- a channel (:class:`~microbot.planning.Tube`, a polyline with a radius) becomes a wall swept along it: rings of
  ``sides`` vertices at every (resampled) polyline node, mitred at the joints with parallel-transported frames,
  and between two rings ``sides`` wall panels, each one *convex* mesh (8 vertices: the inner quad, placed at
  R / cos(pi / sides) so the flat panels are tangent to the lumen circle, and the same quad ``wall`` further
  out). MuJoCo collides meshes as convex hulls, so a tube must be many convex pieces, not one mesh;
- a channel shorter than its radius is a *pocket* (an aneurysm-like sphere) and becomes a latitude-longitude
  shell of convex panels;
- where channels meet, a panel whose inner face reaches more than 0.1 mm into another channel's lumen is left
  out (openings; the seams may keep gaps smaller than a panel).

Container planes are those of ``workspace.xml`` (floor at z = -5 mm), so ``BatchedSim._bake_grid`` sizes the
field grid as for the empty workspace. Navigation: A* (or D* Lite) on the occupancy grid dilated by the
*planning* margin, line-of-sight smoothing, waypoints resampled every ``spacing``, :func:`follow` with any policy
(PID by default), a rollout MCAP with the obstacles and the planned path, and success / time / clearance.
SI inside (m, s); ``*_mm`` / ``*_um`` only at the edges.
"""
from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from microbot.planning.grid import GridFrame, OccupancyGrid
from microbot.planning.scene import Box, Cylinder, Scene, Tube, scene_from_dict
from microbot.yamlfiles import find_yaml, load_dataclass_yaml

SCENES_DIR = Path(__file__).resolve().parents[1] / "assets" / "scenes"
NAV_RECIPES_DIR = Path(__file__).resolve().parents[1] / "recipes" / "navigation"
FLOOR_Z, SURFACE_Z, HALF_XY = -0.005, 0.008, 0.0125  # container of workspace.xml (m)
MR_RADIUS, MR_HALF_LENGTH = 0.0002, 0.0004  # m, the MR cylinder of workspace.xml
SEAM_TOLERANCE = 0.1e-3  # m, how far a kept wall panel may reach into another channel's lumen


# --- scene descriptions -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SceneSpec:
    """One obstacle scene: geometry (``scene``), MR ``start_m`` and ``goal_m`` (m), channel ``wall_m`` (m)."""

    name: str
    scene: Scene
    start_m: tuple[float, float, float]
    goal_m: tuple[float, float, float]
    wall_m: float = 0.5e-3
    sides: int = 12
    panel_m: float = 1.0e-3
    description: str = ""

    def __post_init__(self) -> None:
        for key in ("start_m", "goal_m"):
            v = np.asarray(getattr(self, key), float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"scene {self.name!r}: {key} must be 3 finite metres, got {getattr(self, key)!r}")
            object.__setattr__(self, key, tuple(float(x) for x in v))
        if not (self.wall_m > 0 and self.panel_m > 0) or self.sides < 6:
            raise ValueError(f"scene {self.name!r}: wall_m and panel_m must be > 0 (m) and sides >= 6")
        for key in ("start_m", "goal_m"):
            if self.scene.occupied_at(np.asarray(getattr(self, key))):
                raise ValueError(f"scene {self.name!r}: {key} {getattr(self, key)} m is not in free space "
                                 f"(margin {self.scene.margin_m} m)")

    def with_margin(self, margin_m: float) -> Scene:
        return Scene(self.scene.obstacles, self.scene.channels, margin_m)


def load_scene_spec(name_or_path: str | Path) -> SceneSpec:
    """A scene description YAML (``assets/scenes/<name>.yaml`` or a path); errors name the file."""
    import yaml

    path = find_yaml(name_or_path, SCENES_DIR, "scene description")
    data = yaml.safe_load(path.read_text())
    allowed = {"name", "description", "scene", "start_mm", "goal_mm", "wall_mm", "sides", "panel_mm"}
    if not isinstance(data, dict) or set(data) - allowed or not {"name", "scene", "start_mm", "goal_mm"} <= set(data):
        raise ValueError(f"{path}: a scene description needs name, scene, start_mm, goal_mm "
                         f"(optional: description, wall_mm, sides, panel_mm); got {sorted(data) if isinstance(data, dict) else data!r}")
    mm = 1e-3
    try:
        return SceneSpec(name=data["name"], scene=scene_from_dict(data["scene"]),
                         start_m=tuple(np.asarray(data["start_mm"], float) * mm),
                         goal_m=tuple(np.asarray(data["goal_mm"], float) * mm),
                         wall_m=float(data.get("wall_mm", 0.5)) * mm, sides=int(data.get("sides", 12)),
                         panel_m=float(data.get("panel_mm", 1.0)) * mm, description=str(data.get("description", "")))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from None


# --- MJCF generation ----------------------------------------------------------------------------------------------
def _resample(points: np.ndarray, step: float) -> np.ndarray:
    """Insert nodes on each straight segment so no segment is longer than ``step`` (joints kept)."""
    out = [points[0]]
    for a, b in itertools.pairwise(points):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.extend(a + (b - a) * (k / n) for k in range(1, n + 1))
    return np.asarray(out)


def _frames(nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mitre tangents and parallel-transported normals/binormals at each node."""
    seg = np.diff(nodes, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    tang = np.vstack([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(tang[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = np.cross(tang[0], ref)
    normals = []
    for t in tang:
        n = n - (n @ t) * t  # parallel transport: remove the tangential part, renormalise
        n /= np.linalg.norm(n)
        normals.append(n)
    normals = np.asarray(normals)
    return tang, normals, np.cross(tang, normals)


def tube_panels(tube: Tube, wall: float, sides: int, step: float) -> list[np.ndarray]:
    """Convex wall panels (each (8, 3) m) of a swept tube; their inner faces are tangent to the lumen."""
    nodes = _resample(np.asarray(tube.points_m, float), step)
    _, nrm, bin_ = _frames(nodes)
    r_in = tube.radius_m / np.cos(np.pi / sides)
    ang = 2 * np.pi * (np.arange(sides + 1) + 0.5) / sides
    dirs = np.cos(ang)[None, :, None] * nrm[:, None] + np.sin(ang)[None, :, None] * bin_[:, None]  # (N, S+1, 3)
    panels = []
    for i in range(len(nodes) - 1):
        for j in range(sides):
            d = dirs[[i, i, i + 1, i + 1], [j, j + 1, j, j + 1]]
            c = nodes[[i, i, i + 1, i + 1]]
            panels.append(np.vstack([c + r_in * d, c + (r_in + wall) * d]))
    return panels


def pocket_panels(centre: np.ndarray, radius: float, wall: float, sides: int) -> list[np.ndarray]:
    """Convex panels of a spherical shell (inner radius ``radius`` up to the faceting, m)."""
    bands = max(4, sides // 2)
    r_in = radius / (np.cos(np.pi / sides) * np.cos(np.pi / (2 * bands)))
    th = np.linspace(0, np.pi, bands + 1)
    ph = 2 * np.pi * np.arange(sides + 1) / sides
    panels = []
    for i in range(bands):
        for j in range(sides):
            d = np.array([[np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)]
                          for t in th[i:i + 2] for p in ph[j:j + 2]])
            panels.append(np.vstack([centre + r_in * d, centre + (r_in + wall) * d]))
    return panels


def is_pocket(tube: Tube) -> bool:
    pts = np.asarray(tube.points_m)
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) < tube.radius_m


def channel_panels(spec: SceneSpec) -> list[np.ndarray]:
    """All channel wall panels of ``spec``, without those opening into another channel's lumen."""
    tubes = spec.scene.channels
    out = []
    for k, tube in enumerate(tubes):
        if is_pocket(tube):
            panels = pocket_panels(np.mean(tube.points_m, axis=0), tube.radius_m, spec.wall_m, spec.sides)
        else:
            panels = tube_panels(tube, spec.wall_m, spec.sides, spec.panel_m)
        others = [t for i, t in enumerate(tubes) if i != k]
        for p in panels:  # leave out a panel that reaches into another lumen (by more than the MR's radius)
            probe = np.vstack([p[:4].mean(0), p[:4]])
            if not any(np.any(t.axis_distance(probe) < t.radius_m - SEAM_TOLERANCE) for t in others):
                out.append(p)
    return out


def _f(v) -> str:
    return " ".join(f"{x:.7g}" for x in np.ravel(v))


def scene_mjcf(spec: SceneSpec) -> str:
    """The MJCF text of ``spec``: workspace container planes, obstacle geoms, channel wall meshes and the MR."""
    assets, geoms = [], []
    for i, ob in enumerate(spec.scene.obstacles):
        if isinstance(ob, Cylinder):
            p0, p1 = np.asarray(ob.p0_m), np.asarray(ob.p1_m)
            if p0[0] == p1[0] and p0[1] == p1[1]:  # vertical: clip to the container's height
                lo, hi = sorted((p0[2], p1[2]))
                p0 = np.array([p0[0], p0[1], max(lo, FLOOR_Z)])
                p1 = np.array([p1[0], p1[1], min(hi, SURFACE_Z)])
            geoms.append(f'<geom name="obstacle{i}" type="cylinder" fromto="{_f(p0)} {_f(p1)}" '
                         f'size="{ob.radius_m:.7g}" rgba="1 0.55 0.1 0.6"/>')
        elif isinstance(ob, Box):
            lo, hi = np.asarray(ob.lower_m), np.asarray(ob.upper_m)
            lo[2], hi[2] = max(lo[2], FLOOR_Z), min(hi[2], SURFACE_Z)
            geoms.append(f'<geom name="obstacle{i}" type="box" pos="{_f((lo + hi) / 2)}" size="{_f((hi - lo) / 2)}" '
                         f'rgba="1 0.55 0.1 0.6"/>')
    for i, panel in enumerate(channel_panels(spec)):
        assets.append(f'<mesh name="wall{i}" vertex="{_f(panel)}"/>')
        geoms.append(f'<geom name="wall{i}" type="mesh" mesh="wall{i}" rgba="0.6 0.1 0.1 0.35"/>')
    planes = [
        ("floor", f"0 0 {FLOOR_Z}", "0 0 1", f"{HALF_XY} {HALF_XY} 0.001"),
        ("wall_px", f"{HALF_XY} 0 0.0015", "-1 0 0", f"0.0065 {HALF_XY} 0.001"),
        ("wall_nx", f"-{HALF_XY} 0 0.0015", "1 0 0", f"0.0065 {HALF_XY} 0.001"),
        ("wall_py", f"0 {HALF_XY} 0.0015", "0 -1 0", f"{HALF_XY} 0.0065 0.001"),
        ("wall_ny", f"0 -{HALF_XY} 0.0015", "0 1 0", f"{HALF_XY} 0.0065 0.001"),
        ("oil_surface", f"0 0 {SURFACE_Z}", "0 0 -1", f"{HALF_XY} {HALF_XY} 0.001"),
    ]
    plane_xml = "\n    ".join(f'<geom name="{n}" type="plane" pos="{p}" zaxis="{z}" size="{s}" rgba="0.8 0.9 1 0.15"/>'
                               for n, p, z, s in planes)
    note = spec.description.strip().replace("--", "-")
    body = "\n    ".join(geoms)
    asset = ("  <asset>\n    " + "\n    ".join(assets) + "\n  </asset>\n") if assets else ""
    return f"""<!-- microbot scene {spec.name}: {note}
     GENERATED by microbot.navigation.scene_mjcf from assets/scenes/{spec.name}.yaml (do not edit; run
     `python -m microbot.navigation --write-scenes`). Same conventions as workspace.xml: SI units, coils' centre
     at the origin, container planes (floor z = -5 mm), MR body "mr". Channel walls are convex mesh panels. -->
<mujoco model="microbot_{spec.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="implicitfast" gravity="0 0 -9.81" density="0" viscosity="0"
          cone="pyramidal" jacobian="dense">
    <flag warmstart="enable"/>
  </option>
  <default>
    <geom solref="0.02 1" solimp="0.99 0.99 0.000001" condim="3" friction="0.3 0.005 0.0001"/>
  </default>
{asset}  <worldbody>
    {plane_xml}
    {body}
    <body name="mr" pos="{_f(spec.start_m)}">
      <joint name="mr_free" type="free"/>
      <geom name="mr" type="cylinder" size="{MR_RADIUS} {MR_HALF_LENGTH}" density="7500" rgba="0.2 0.2 0.25 1"/>
    </body>
  </worldbody>
</mujoco>
"""


def write_scenes(names: list[str] | None = None) -> list[Path]:
    """(Re)generate ``assets/scenes/<name>.xml`` from each description (default: every ``*.yaml`` there)."""
    out = []
    for name in names or sorted(p.stem for p in SCENES_DIR.glob("*.yaml")):
        spec = load_scene_spec(name)
        path = SCENES_DIR / f"{spec.name}.xml"
        path.write_text(scene_mjcf(spec))
        out.append(path)
    return out


# --- clearance ----------------------------------------------------------------------------------------------------
def clearance(scene: Scene, points_m: np.ndarray) -> np.ndarray:
    """Distance (m) of each point (..., 3) to the nearest solid (obstacle surface or channel wall); <= 0 inside."""
    pts = np.asarray(points_m, float)
    c = np.full(pts.shape[:-1], np.inf)
    for ob in scene.obstacles:
        c = np.minimum(c, ob.distance(pts))
    if scene.channels:
        inside = np.max([t.radius_m - t.axis_distance(pts) for t in scene.channels], axis=0)
        c = np.minimum(c, inside)
    return c


# --- navigation -----------------------------------------------------------------------------------------------------
@dataclass
class NavConfig:
    """A navigation recipe (``recipes/navigation/*.yaml``; lengths there in mm/um as named).

    The path is planned on ``grid`` cells over the ROI with obstacles dilated by ``plan_margin_mm`` (safety
    margin plus the policy's tracking error); success is ending within ``goal_radius_mm`` of the goal.
    """

    name: str
    scene: str
    planner: str = "astar"  # astar | dstar
    grid: list[int] = field(default_factory=lambda: [40, 40, 20])
    plan_margin_mm: float = 1.0
    spacing_mm: float = 1.5  # waypoint spacing along the smoothed path
    reach_radius_um: float = 50.0
    max_steps: int = 100
    goal_radius_mm: float = 0.5
    field_model: str = "paper_centre"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.planner not in ("astar", "dstar"):
            raise ValueError(f"planner must be astar or dstar, got {self.planner!r}")
        if len(self.grid) != 3 or any(int(g) < 2 for g in self.grid):
            raise ValueError(f"grid must be 3 sizes >= 2, got {self.grid!r}")
        for key in ("plan_margin_mm", "spacing_mm", "reach_radius_um", "goal_radius_mm"):
            if not getattr(self, key) > 0:
                raise ValueError(f"{key} must be > 0, got {getattr(self, key)!r}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")


def load_nav_recipe(name_or_path: str | Path) -> NavConfig:
    import yaml

    path = find_yaml(name_or_path, NAV_RECIPES_DIR, "navigation recipe")
    data = yaml.safe_load(path.read_text())
    if isinstance(data, dict) and data.get("kind") == "dynamic":
        raise ValueError(f"{path} is a dynamic navigation recipe (kind: dynamic): load it with "
                         "microbot.dynamic_navigation.load_dynamic_recipe")
    return load_dataclass_yaml(path, NavConfig, data)


def plan(spec: SceneSpec, cfg: NavConfig) -> tuple[OccupancyGrid, list, np.ndarray]:
    """Occupancy (dilated by the planning margin + half a cell diagonal), the cell path and the smoothed,
    resampled waypoints (K, 3) m: every point of the smoothed path is at least ``plan_margin_mm`` from a solid."""
    from microbot.planning import DStarLite, astar
    from microbot.planning.smoothing import shortcut

    frame = GridFrame.roi(tuple(int(g) for g in cfg.grid))
    # conservative rasterisation: a cell is free only if its centre clears the margin plus half the cell's
    # diagonal, so (distances being 1-Lipschitz) every point of a free cell, and so every smoothed segment
    # (supercover-free), keeps at least the planning margin from the solids
    half_diag = 0.5 * float(np.linalg.norm(frame.cell_m))
    grid = spec.with_margin(cfg.plan_margin_mm * 1e-3 + half_diag).occupancy(frame)
    start, goal = frame.m_to_cell(spec.start_m), frame.m_to_cell(spec.goal_m)
    for what, cell in (("start", start), ("goal", goal)):
        if grid.occupancy[cell]:
            raise ValueError(f"scene {spec.name!r}: the {what} cell {cell} is occupied at plan margin "
                             f"{cfg.plan_margin_mm} mm; lower plan_margin_mm or refine the grid")
    if cfg.planner == "astar":
        cells = astar(grid, start, goal)
    else:
        cells = DStarLite(grid.occupancy, start, goal, spacing=grid.spacing).plan()
    if not cells:
        raise RuntimeError(f"scene {spec.name!r}: no path from {start} to {goal} at plan margin {cfg.plan_margin_mm} mm")
    corners = frame.cell_to_m(shortcut(cells, grid.occupancy))
    corners[0], corners[-1] = spec.start_m, spec.goal_m  # exact ends (their cells are free)
    return grid, cells, resample_path(corners, cfg.spacing_mm * 1e-3)


def resample_path(corners: np.ndarray, spacing: float) -> np.ndarray:
    """Points every <= ``spacing`` (m) along the polyline ``corners`` (K, 3), corners kept."""
    return _resample(np.asarray(corners, float), spacing)


def obstacle_dicts(scene: Scene) -> list[dict]:
    """Scene obstacles for ``RolloutLogger.set_obstacles`` (cylinders, boxes; channel axes as thin cylinders)."""
    out = []
    for ob in scene.obstacles:
        if isinstance(ob, Cylinder):
            p0, p1 = np.asarray(ob.p0_m), np.asarray(ob.p1_m)
            if p0[0] == p1[0] and p0[1] == p1[1]:
                p0[2], p1[2] = max(min(p0[2], p1[2]), FLOOR_Z), min(max(p0[2], p1[2]), SURFACE_Z)
            out.append({"type": "cylinder", "center": ((p0 + p1) / 2).tolist(), "axis": (p1 - p0).tolist(),
                        "radius": ob.radius_m, "length": float(np.linalg.norm(p1 - p0))})
        else:
            lo, hi = np.asarray(ob.lower_m), np.asarray(ob.upper_m)
            out.append({"type": "box", "center": ((lo + hi) / 2).tolist(), "size": (hi - lo).tolist()})
    for tube in scene.channels:
        if is_pocket(tube):
            out.append({"type": "sphere", "center": np.mean(tube.points_m, axis=0).tolist(), "radius": tube.radius_m})
            continue
        for a, b in zip(tube.points_m[:-1], tube.points_m[1:]):
            a, b = np.asarray(a), np.asarray(b)
            out.append({"type": "cylinder", "center": ((a + b) / 2).tolist(), "axis": (b - a).tolist(),
                        "radius": tube.radius_m, "length": float(np.linalg.norm(b - a))})
    return out


def make_scene_env(spec: SceneSpec, num_worlds: int = 1, field_model: str = "paper_centre", seed: int = 0):
    """A SimEAS whose MuJoCo scene is ``assets/scenes/<spec.name>.xml``."""
    from microbot.envs import SimEAS, SimEASConfig

    xml = SCENES_DIR / f"{spec.name}.xml"
    if not xml.is_file():
        raise FileNotFoundError(f"{xml} missing: run `python -m microbot.navigation --write-scenes`")
    return SimEAS(num_worlds, config=SimEASConfig(field_model=field_model, scene=str(xml)), seed=seed)


def navigate(spec: SceneSpec, cfg: NavConfig, policy=None, checkpoint: str | Path | None = None,
             mcap: str | Path | None = None, num_worlds: int = 1, check_margin_m: float | None = None) -> dict:
    """Plan, smooth and follow in sim; returns success, time (s), clearance (m) and the path (JSON-ready).

    ``policy``: a TensorDictModule ``observation -> action``; default the PID, or the actor of ``checkpoint``.
    ``check_margin_m`` (default: the scene's own margin) dilates the grid the MR's cells are checked against.
    """
    from tensordict.nn import TensorDictModule

    from microbot.control.follower import follow
    from microbot.control.pid import PIDController

    grid, cells, wps = plan(spec, cfg)
    field_model = cfg.field_model
    if policy is None and checkpoint is not None:  # the run's own field model: the policy was trained on it
        from microbot.control.compare import load_rl, require_spec_observation

        run_cfg, policy = load_rl(checkpoint)
        require_spec_observation(run_cfg, "navigation")
        field_model = run_cfg.env.field_model
    base = make_scene_env(spec, num_worlds, field_model, cfg.seed)
    if policy is None:
        policy = TensorDictModule(PIDController(base.sim.grid, dt=base.cfg.control_period),
                                  in_keys=["observation"], out_keys=["action"])
    r = follow(base, policy, wps, reach_radius=cfg.reach_radius_um * 1e-6, max_steps=cfg.max_steps,
               start=spec.start_m)
    pos = r.positions.numpy().astype(float)  # (W, T + 1, 3)
    goal = np.asarray(spec.goal_m)
    final = np.linalg.norm(pos[:, -1] - goal, axis=-1)
    success = final < cfg.goal_radius_mm * 1e-3
    dist_goal = np.linalg.norm(pos - goal, axis=-1)
    arrive = [int(np.argmax(row < cfg.goal_radius_mm * 1e-3)) if ok else -1 for row, ok in zip(dist_goal, success)]
    clear = clearance(spec.with_margin(0.0), pos)  # (W, T + 1), centre to the nearest solid
    margin = spec.scene.margin_m if check_margin_m is None else check_margin_m
    check = spec.with_margin(margin).occupancy(grid.frame)
    entered = np.zeros(pos.shape[:2], dtype=bool)
    lo, hi = np.asarray(grid.frame.lower_m), np.asarray(grid.frame.upper_m)
    inside = np.all((pos >= lo) & (pos <= hi), axis=-1)
    idx = np.clip(np.floor((pos - lo) / np.asarray(grid.frame.cell_m)).astype(int), 0, np.asarray(grid.frame.shape) - 1)
    entered[inside] = check.occupancy[tuple(idx[inside].T)]
    dt = base.cfg.control_period
    result = {
        "scene": spec.name, "planner": cfg.planner, "field_model": field_model, "grid": list(cfg.grid), "plan_margin_mm": cfg.plan_margin_mm,
        "check_margin_mm": margin * 1e3, "path_cells": len(cells), "waypoints": len(wps),
        "path_mm": (wps * 1e3).tolist(), "path_length_mm": float(np.sum(np.linalg.norm(np.diff(wps, axis=0), axis=1)) * 1e3),
        "success": success.tolist(), "success_fraction": float(success.mean()),
        "final_distance_mm": (final * 1e3).tolist(),
        "time_s": [a * dt if a >= 0 else None for a in arrive], "steps": int(pos.shape[1] - 1),
        "clearance_mm_min": (clear.min(1) * 1e3).tolist(),
        "entered_occupied_cells": int(entered.sum()), "left_roi_steps": int((~inside).sum()),
        "follower": r.summary(),
    }
    if mcap is not None:
        from microbot.logging import RolloutLogger

        with RolloutLogger(mcap, mode="eval", control_period_s=dt, roi=base.roi, floor_z=base.cfg.floor_z,
                           coil_poses=base.field_model.coil_poses(), obstacles=obstacle_dicts(spec.scene),
                           planned_path=wps, overwrite=True, metadata={"scene": spec.name}) as log:
            log.log(r.rollout)
        result["mcap"] = str(mcap)
    return result


def main(argv: list[str] | None = None) -> int:
    """``python -m microbot.navigation RECIPE [--checkpoint RUN] [--out DIR] [--no-replan]`` or ``--write-scenes``
    (a ``kind: dynamic`` recipe runs :func:`microbot.dynamic_navigation.navigate_dynamic`)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m microbot.navigation", description=main.__doc__)
    ap.add_argument("recipe", nargs="?", help="recipes/navigation/<name>.yaml (or a path)")
    ap.add_argument("--checkpoint", help="an RL run dir or checkpoint to drive instead of the PID")
    ap.add_argument("--out", default=".", help="directory for navigation.json and navigation.mcap")
    ap.add_argument("--write-scenes", action="store_true", help="regenerate assets/scenes/*.xml from *.yaml")
    ap.add_argument("--no-replan", action="store_true", help="dynamic recipes: follow the t = 0 plan only")
    args = ap.parse_args(argv)
    if args.write_scenes:
        for p in write_scenes():
            print(p)
        return 0
    if not args.recipe:
        ap.error("a navigation recipe is needed (or --write-scenes)")
    from microbot.dynamic_navigation import SUMMARY_KEYS, is_dynamic_recipe, run_recipe

    if is_dynamic_recipe(args.recipe):  # moving obstacles, D* Lite replanning online (microbot.dynamic_navigation)
        res = run_recipe(args.recipe, args.out, args.checkpoint, False if args.no_replan else None)
        print(json.dumps({k: res[k] for k in SUMMARY_KEYS}, indent=1))
        return 0
    cfg = load_nav_recipe(args.recipe)
    spec = load_scene_spec(cfg.scene)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = navigate(spec, cfg, checkpoint=args.checkpoint, mcap=out / f"{cfg.name}.mcap")
    (out / f"{cfg.name}.json").write_text(json.dumps(res, indent=1))
    print(json.dumps({k: res[k] for k in ("scene", "success", "time_s", "clearance_mm_min",
                                          "entered_occupied_cells", "final_distance_mm")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

