"""Trajectory recipes (``recipes/trajectories/*.yaml``): the paper's waypoint paths for the follower (Fig. 3).

Lengths are mm in the files (``*_mm`` keys); ``TrajectoryConfig.waypoints()`` gives metres. Loaded with the same
loader as training recipes (``microbot.config``): one-line errors, dotted ``key=value`` overrides.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from microbot import config
from microbot import spec as S
from microbot.errors import ConfigError
from microbot.files.resources import data_dir, find_named
from microbot.planning.trajectories import circle, s_curve, spiral

KINDS = ("spiral", "s_curve", "circle")


def trajectories_dir() -> Path:
    return data_dir("recipes") / "trajectories"


@dataclass
class TrajectoryConfig:
    """A trajectory recipe (lengths in mm, as in the YAML files); ``waypoints()`` gives metres.

    ``kind``: spiral (uses radius_mm, turns, z_start_mm, z_end_mm), s_curve (length_mm, amplitude_mm,
    periods, z_mm) or circle (radius_mm, turns, plane ``xy`` at z_mm: hovering, or ``xz`` at y = centre_mm[1]:
    against gravity). ``reach_radius_um`` / ``max_steps`` are the follower's switching rule (paper: 50 um, 100).
    """

    name: str
    kind: str
    n: int = config.bounded(40, ge=2)  # waypoints
    centre_mm: list[float] = field(default_factory=lambda: [0.0, 0.0])
    radius_mm: float = config.bounded(4.0, gt=0)
    turns: float = config.bounded(2.0, gt=0)
    z_start_mm: float = -3.0
    z_end_mm: float = 3.0
    length_mm: float = config.bounded(14.0, gt=0)
    amplitude_mm: float = config.bounded(4.0, gt=0)
    periods: float = config.bounded(1.0, gt=0)
    z_mm: float = -4.0
    plane: str = "xy"  # circle: xy (z fixed at z_mm) or xz (y fixed at centre_mm[1])
    reach_radius_um: float = config.bounded(50.0, gt=0)
    max_steps: int = config.bounded(100, ge=1)

    def __post_init__(self) -> None:
        config.check_bounds(self)
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if len(self.centre_mm) != 2:
            raise ValueError(f"centre_mm must be (x, y) in mm, got {self.centre_mm!r}")
        self.waypoints()  # range checks (inside the ROI, positive sizes) with the generators' messages

    def waypoints(self, roi: S.ROI | None = None) -> np.ndarray:
        """(n, 3) waypoints in m."""
        mm, c = 1e-3, (self.centre_mm[0] * 1e-3, self.centre_mm[1] * 1e-3)
        if self.kind == "spiral":
            return spiral(self.n, self.radius_mm * mm, self.turns, self.z_start_mm * mm, self.z_end_mm * mm, c, roi)
        if self.kind == "circle":
            centre = (c[0], c[1], self.z_mm * mm if self.plane == "xy" else 0.0)
            return circle(self.n, self.radius_mm * mm, self.plane, centre, self.turns, roi)
        return s_curve(self.n, self.length_mm * mm, self.amplitude_mm * mm, self.periods, self.z_mm * mm, c, roi)

    @property
    def reach_radius(self) -> float:
        """m."""
        return self.reach_radius_um * 1e-6


def load_trajectory(name_or_path: str | Path, overrides: list[str] | None = None) -> TrajectoryConfig:
    """A trajectory recipe by name (``recipes/trajectories``) or path, with dotted overrides."""
    try:
        path = find_named(name_or_path, trajectories_dir(), "trajectory recipe")
    except FileNotFoundError as e:
        raise ConfigError(str(e)) from None
    return config.load(TrajectoryConfig, path, list(overrides or []))
