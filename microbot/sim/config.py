"""Physics settings of the simulated workspace (SI): time steps, scene, contacts, the MR and the fluid flow.

``SimConfig`` is the root of the env's config tree: ``SimEASConfig`` (the simulated EAS) and the recipes' ``env``
section extend it, so each physics field is declared and validated once, here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from microbot import config
from microbot.files.resources import data_dir
from microbot.sim.flow import FlowConfig
from microbot.sim.physics import MRParams

MAX_PHYSICS_DT = 0.02  # s: implicitfast + the exact alignment torque are checked stable up to here
BACKENDS = ("auto", "warp", "mujoco")  # auto: MuJoCo-Warp on CUDA, MuJoCo's C engine on the CPU


def scenes_dir() -> Path:
    return data_dir("assets") / "scenes"


def scene_path(scene: str) -> Path:
    """A scene name in the packaged ``assets/scenes`` (``workspace``, ``channel``, ...) or a path to an MJCF file."""
    p = Path(scene)
    if p.suffix == ".xml":
        if not p.is_file():
            raise ValueError(f"scene MJCF {str(p)!r} not found")
        return p
    candidate = scenes_dir() / f"{scene}.xml"
    if not candidate.is_file():
        known = ", ".join(sorted(q.stem for q in scenes_dir().glob("*.xml")))
        raise ValueError(f"scene {scene!r} is neither an .xml path nor one of: {known}")
    return candidate


@dataclass
class SimConfig:
    """Physics of one batched workspace simulation (SI)."""

    physics_dt: float = config.bounded(0.01, gt=0, le=MAX_PHYSICS_DT)  # s, MuJoCo step (stability checked up to max)
    control_period: float = config.bounded(0.05, gt=0)  # s, one env step = control_period / physics_dt physics steps
    scene: str = "workspace"  # assets/scenes/<name>.xml or a path to an MJCF file; its "floor" geom is the floor
    friction: float = config.bounded(0.3, ge=0)  # sliding friction of every contact (no measured MR-container value)
    # False: only upward-facing planes (floors) collide, not the walls or the oil surface (see BatchedSim._drop_walls)
    wall_contacts: bool = True
    mr: MRParams = field(default_factory=MRParams)  # the microrobot (size, magnetisation, fluid)
    flow: FlowConfig = field(default_factory=FlowConfig)  # mean_velocity 0 (default) = still fluid
    grid_spacing: float = config.bounded(1e-3, gt=0)  # m, node spacing of the baked field grid
    grid_margin: float = config.bounded(1e-3, ge=0)  # m, the grid extends this far beyond the container planes
    # MuJoCo's constraint solver: Newton iterations and line-search iterations per physics step (None: the
    # scene's MJCF <option>, MuJoCo's defaults 100 / 50; the solver stops early once it converges)
    solver_iterations: int | None = config.bounded(None, ge=1)
    ls_iterations: int | None = config.bounded(None, ge=1)
    # the physics engine: warp (MuJoCo-Warp, batched kernels; the GPU path), mujoco (MuJoCo's C engine on a thread
    # pool; CPU only, several times faster there) or auto (warp on CUDA, mujoco on the CPU). Same scene, field grid
    # and wrench kernel on both (tests/test_backends.py)
    backend: str = "auto"

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        for name in ("solver_iterations", "ls_iterations"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
                raise ValueError(f"{name} must be a whole number >= 1 (or None: the scene's value), got {v!r}")
        config.check_bounds(self)
        n = self.control_period / self.physics_dt
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(f"control_period ({self.control_period} s) must be a positive multiple of physics_dt "
                             f"({self.physics_dt} s)")
        scene_path(self.scene)

    def engine(self, device_type: str) -> str:
        """The backend that runs on a device of type ``device_type`` (``cpu`` or ``cuda``)."""
        if self.backend == "auto":
            return "warp" if device_type == "cuda" else "mujoco"
        if self.backend == "mujoco" and device_type != "cpu":
            raise ValueError("backend mujoco runs on the CPU: use device cpu with it, or backend warp (or auto) on "
                             "a GPU")
        return self.backend

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return int(round(self.control_period / self.physics_dt))

    @property
    def scene_file(self) -> Path:
        return scene_path(self.scene)
