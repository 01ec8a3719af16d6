"""Obstacle scenes for the planner and the simulator from one description (``assets/scenes/<name>.yaml``).

A scene description (millimetres at that edge) holds a :func:`microbot.planning.scene_from_dict` spec (obstacles,
channels, margin) plus the MR's start and goal and the channel wall's build settings; it is read with the project's
one config loader (``microbot.config``). From it come the planner's occupancy (:class:`microbot.planning.Scene`),
the clearance of a path to the solids, the obstacles as the rollout logger draws them, and the MJCF collision
geometry (:mod:`microbot.planning.scene_mjcf`). SI inside (m).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from microbot import config
from microbot.errors import ConfigError
from microbot.files.resources import data_dir, find_named
from microbot.planning.scene import Cylinder, Scene, Tube, scene_from_dict

FLOOR_Z, SURFACE_Z, HALF_XY = -0.005, 0.008, 0.0125  # container of workspace.xml (m)


def scenes_dir() -> Path:
    return data_dir("assets") / "scenes"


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



@dataclass
class SceneDescription:
    """A scene description file as written (mm); :meth:`spec` gives the :class:`SceneSpec` (m)."""

    name: str
    scene: dict[str, Any]
    start_mm: list[float]
    goal_mm: list[float]
    description: str = ""
    wall_mm: float = 0.5
    sides: int = 12
    panel_mm: float = 1.0

    def spec(self) -> SceneSpec:
        mm = 1e-3
        return SceneSpec(name=self.name, scene=scene_from_dict(self.scene),
                         start_m=tuple(np.asarray(self.start_mm) * mm),
                         goal_m=tuple(np.asarray(self.goal_mm) * mm), wall_m=self.wall_mm * mm, sides=self.sides,
                         panel_m=self.panel_mm * mm, description=self.description)


def load_scene_spec(name_or_path: str | Path) -> SceneSpec:
    """A scene description (``assets/scenes/<name>.yaml`` or a path); errors name the file."""
    try:
        path = find_named(name_or_path, scenes_dir(), "scene description")
    except FileNotFoundError as e:
        raise ConfigError(str(e)) from None
    desc = config.load(SceneDescription, path)
    try:
        return desc.spec()
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{path}: {e}") from None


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



def is_pocket(tube: Tube) -> bool:
    """A channel shorter than its radius: a pocket (an aneurysm-like sphere), not a tube."""
    pts = np.asarray(tube.points_m)
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))) < tube.radius_m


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


