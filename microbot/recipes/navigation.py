"""Navigation recipes (``recipes/navigation/*.yaml``): a static obstacle scene to plan through once, or moving
virtual obstacles replanned every step (``kind: dynamic``). Lengths are mm (or um) in the files, as their keys say.

``load_navigation(name_or_path, overrides)`` reads either kind with the project's one config loader
(``microbot.config``: one-line errors naming the key and the file, dotted ``key=value`` overrides).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from microbot import config
from microbot.errors import ConfigError
from microbot.files.resources import data_dir, find_named
from microbot.planning.dynamic import DYNAMIC_SCENES, DynamicScene
from microbot.planning.grid import GridFrame
from microbot.planning.scene_spec import SceneSpec, load_scene_spec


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
    z_mm: float = config.bounded(0.0, gt=-5.0, lt=5.0)  # mm, inside the ROI's z range
    start_mm: list[float] = field(default_factory=lambda: [-9.0, 0.5])
    goal_mm: list[float] = field(default_factory=lambda: [9.0, 0.5])
    period_s: float = config.bounded(20.0, gt=0)
    t0_s: float = 0.0
    obstacle_radius_mm: float = config.bounded(1.5, gt=0)
    check_margin_mm: float = config.bounded(0.5, ge=0)
    track_margin_mm: float = config.bounded(0.75, ge=0)
    horizon_s: float = config.bounded(0.5, gt=0)
    lookahead_mm: float = config.bounded(1.0, gt=0)
    replan: bool = True
    max_steps: int = config.bounded(600, ge=1)  # control steps
    goal_radius_mm: float = config.bounded(0.5, gt=0)
    field_model: str = "paper"  # the PID's world; a trained policy runs in its own run's
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind != "dynamic":
            raise ValueError(f"kind must be 'dynamic' for a dynamic navigation recipe, got {self.kind!r}")
        if self.scene not in DYNAMIC_SCENES:
            raise ValueError(f"scene must be one of {', '.join(DYNAMIC_SCENES)}, got {self.scene!r}")
        if len(self.grid) != 2 or any(int(g) < 2 for g in self.grid):
            raise ValueError(f"grid must be 2 sizes >= 2 (x, y cells over the ROI), got {self.grid!r}")
        for key in ("start_mm", "goal_mm"):
            v = np.asarray(getattr(self, key), float)
            if v.shape != (2,) or not np.all(np.isfinite(v)) or np.any(np.abs(v) >= 10.0):
                raise ValueError(f"{key} must be 2 finite mm inside the ROI (|x|, |y| < 10), "
                                 f"got {getattr(self, key)!r}")
        config.check_bounds(self)
        for key in ("period_s", "obstacle_radius_mm", "horizon_s", "lookahead_mm", "goal_radius_mm", "check_margin_mm",
                    "track_margin_mm"):
            if not math.isfinite(getattr(self, key)):
                raise ValueError(f"{key} must be finite, got {getattr(self, key)!r}")
        if not (isinstance(self.t0_s, (int, float)) and math.isfinite(self.t0_s)):
            raise ValueError(f"t0_s must be a finite time (s), got {self.t0_s!r}")
        if not isinstance(self.replan, bool):
            raise TypeError(f"replan must be true or false, got {self.replan!r}")

    @property
    def frame(self) -> GridFrame:
        return GridFrame.roi(tuple(int(g) for g in self.grid))

    def scene_with_margin(self, margin_m: float) -> DynamicScene:
        """The recipe's dynamic scene with every obstacle dilated by ``margin_m`` (m)."""
        ds = DYNAMIC_SCENES[self.scene](self.frame, period_s=self.period_s, radius_m=self.obstacle_radius_mm * 1e-3,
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



@dataclass
class NavConfig:
    """A navigation recipe (``recipes/navigation/*.yaml``; lengths there in mm/um as named).

    The path is planned on ``grid`` cells over the ROI with obstacles dilated by ``plan_margin_mm`` (safety
    margin plus the policy's tracking error); success is ending within ``goal_radius_mm`` of the goal.
    """

    name: str
    scene: str
    kind: str = "static"
    planner: str = "astar"  # astar | dstar
    grid: list[int] = field(default_factory=lambda: [40, 40, 20])
    plan_margin_mm: float = config.bounded(1.0, gt=0)
    spacing_mm: float = config.bounded(1.5, gt=0)  # waypoint spacing along the smoothed path
    reach_radius_um: float = config.bounded(50.0, gt=0)
    max_steps: int = config.bounded(100, ge=1)  # control steps
    goal_radius_mm: float = config.bounded(0.5, gt=0)
    field_model: str = "paper"  # the PID's world; a trained policy runs in its own run's
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind != "static":
            raise ValueError(f"kind must be 'static' for a static navigation recipe, got {self.kind!r}")
        if self.planner not in ("astar", "dstar"):
            raise ValueError(f"planner must be astar or dstar, got {self.planner!r}")
        if len(self.grid) != 3 or any(int(g) < 2 for g in self.grid):
            raise ValueError(f"grid must be 3 sizes >= 2, got {self.grid!r}")
        config.check_bounds(self)
        try:
            load_scene_spec(self.scene)
        except ConfigError as e:
            raise ValueError(f"scene: {e}") from None

    @property
    def scene_spec(self) -> SceneSpec:
        return load_scene_spec(self.scene)




def navigation_dir() -> Path:
    return data_dir("recipes") / "navigation"


def load_navigation(name_or_path: str | Path, overrides: list[str] | None = None) -> NavConfig | DynamicNavConfig:
    """A navigation recipe by name (``recipes/navigation``) or path: ``kind: dynamic`` gives a
    ``DynamicNavConfig``, anything else a ``NavConfig``."""
    try:
        path = find_named(name_or_path, navigation_dir(), "navigation recipe")
    except FileNotFoundError as e:
        raise ConfigError(str(e)) from None
    data = config.read_yaml(path)
    cls = DynamicNavConfig if data.get("kind") == "dynamic" else NavConfig
    return config.load(cls, data, list(overrides or []), where=str(path))
