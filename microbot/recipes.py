"""Recipes: YAML files backed by typed config classes (OmegaConf structured configs), TorchRL-style.

``load_recipe(name_or_path, overrides)`` merges a recipe file and dotted ``key=value`` overrides into the
dataclasses below and validates them. An unknown key, a wrong type or an out-of-range value is a one-line
``RecipeError`` naming the key and the file (or ``command line`` for an override).
A recipe with a top-level ``chain:`` list is a chain of stage recipes (see ``ChainConfig``).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from microbot.control.ppo import PPOConfig
from microbot.curriculum.stage import StageConfig
from microbot.yamlfiles import find_yaml
from microbot.randomize import RandomizeConfig
from microbot.sim.flow import FlowConfig

RECIPES_DIR = Path(__file__).resolve().parents[1] / "recipes"


class RecipeError(ValueError):
    """A recipe or override is invalid; the message names the key and where it came from."""


@dataclass
class EnvConfig:
    num_worlds: int = 256
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    field_model: str = "paper"
    i_max: float = 8.0  # A
    control_period: float = 0.05  # s
    physics_dt: float = 0.01  # s
    start: str = "roi"
    obs_noise_std: float = 0.0  # m
    obs_quantum: float = 0.0  # m
    scene: str = "workspace"  # assets/scenes/<name>.xml (workspace | channel) or a path to an MJCF file
    floor_z: float = -0.005  # m, the scene's floor (start: floor); channel: -0.004
    roi_size: list[float] | None = None  # m, full size of the ROI box (default: the paper's 20 x 20 x 10 mm)
    roi_centre: list[float] | None = None  # m (default: the origin)
    friction: float = 0.3  # sliding friction of every contact
    # False: only floors collide, not the walls or the oil surface (2.5 / 3 mm outside the ROI, farther than the MR
    # travels in one control step); only in the tested case (train.check_wall_contacts_off). Training only:
    # evaluation always has walls.
    wall_contacts: bool = True
    max_latency: int = 0  # control steps the action-latency buffer holds (for randomize.latency)
    flow: FlowConfig = field(default_factory=FlowConfig)  # mean_velocity 0 (default) = still fluid
    obs_extension: str = "none"  # none | velocity | history (microbot.curriculum.observations.PositionHistory)
    obs_history: int = 3  # k observed positions the extension uses
    obs_velocity_scale: float = 2e-3  # m/s that maps to 1.0 in the velocity extension
    obs_target_error: bool = False  # append the log-compressed target error (observations.TargetError), 3 floats
    obs_error_scale: float = 2e-5  # m, the TargetError scale

    def __post_init__(self) -> None:
        if self.num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {self.num_worlds}")
        if not (self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:")):
            raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {self.device!r}")
        if not self.i_max > 0 or not self.control_period > 0 or not self.physics_dt > 0:
            raise ValueError("i_max, control_period and physics_dt must be positive")
        if self.obs_noise_std < 0 or self.obs_quantum < 0:
            raise ValueError("obs_noise_std and obs_quantum must be >= 0 (m)")
        for name in ("roi_size", "roi_centre"):
            v = getattr(self, name)
            if v is not None and len(v) != 3:
                raise ValueError(f"{name} must be three lengths in m, got {list(v)}")
        if self.roi_size is not None and any(not x > 0 for x in self.roi_size):
            raise ValueError(f"roi_size must be positive (m), got {list(self.roi_size)}")
        if not self.friction >= 0 or self.max_latency < 0:
            raise ValueError("friction and max_latency must be >= 0")
        if self.obs_extension not in ("none", "velocity", "history"):
            raise ValueError(f"obs_extension must be none, velocity or history, got {self.obs_extension!r}")
        if self.obs_history < 2 or not self.obs_velocity_scale > 0:
            raise ValueError("obs_history must be >= 2 and obs_velocity_scale > 0 (m/s)")
        if not self.obs_error_scale > 0:
            raise ValueError(f"obs_error_scale must be positive (m), got {self.obs_error_scale}")
        from microbot.envs.sim_eas import scene_path

        scene_path(self.scene)


@dataclass
class EvalConfig:
    n: int = 100  # held-out episodes
    target: str = "fixed_distance"  # fixed_distance | uniform
    distance: float = 4e-3  # m, for fixed_distance
    steps: int = 20  # control steps per evaluation episode (paper step 4: 20)
    seed: int = 12345  # held-out targets: a seed training never uses
    heatmap: bool = True
    heatmap_steps: int = 100
    reach_radius: float = 50e-6  # m, "reached" for the time-to-target figure
    after_train: bool = True

    def __post_init__(self) -> None:
        if self.n < 1 or self.steps < 1 or self.heatmap_steps < 1:
            raise ValueError("n, steps and heatmap_steps must be >= 1")
        if self.target not in ("fixed_distance", "uniform"):
            raise ValueError(f"target must be fixed_distance or uniform, got {self.target!r}")
        if not self.distance > 0 or not self.reach_radius > 0:
            raise ValueError("distance and reach_radius must be positive (m)")


@dataclass
class LogConfig:
    mcap: bool = True
    mcap_worlds: int = 4  # worlds sampled per logged batch
    mcap_every: int = 10  # log one batch in this many
    required: bool = False  # if False, a logging failure warns and training goes on
    tensorboard: bool = True
    checkpoint_every: int = 10  # batches

    def __post_init__(self) -> None:
        if self.mcap_worlds < 1 or self.mcap_every < 1 or self.checkpoint_every < 1:
            raise ValueError("mcap_worlds, mcap_every and checkpoint_every must be >= 1")


@dataclass
class TrainConfig:
    name: str = MISSING
    seed: int = 0
    init_from: str | None = None  # checkpoint (or run dir) whose weights start this run
    env: EnvConfig = field(default_factory=EnvConfig)
    stage: StageConfig = field(default_factory=StageConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    log: LogConfig = field(default_factory=LogConfig)
    randomize: RandomizeConfig = field(default_factory=RandomizeConfig)  # per-world ranges drawn at reset


@dataclass
class ChainConfig:
    """Stages trained one after another; each starts from the previous stage's final checkpoint.

    ``overrides`` (dotted ``key=value`` strings) apply to every stage, e.g. ``env.num_worlds=65536``;
    ``stage_overrides`` maps a stage name of ``chain`` to overrides for that stage only (applied after them).
    """

    name: str = MISSING
    chain: list[str] = MISSING
    overrides: list[str] = field(default_factory=list)
    stage_overrides: dict[str, list[str]] = field(default_factory=dict)


def recipe_path(name_or_path: str | Path) -> Path:
    try:
        return find_yaml(name_or_path, RECIPES_DIR, "recipe")
    except FileNotFoundError as e:
        raise RecipeError(str(e)) from None


def _merge(schema: Any, data: Any, where: str) -> DictConfig:
    try:
        return OmegaConf.merge(schema, data)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or "?"
        msg = str(e).splitlines()[0]
        raise RecipeError(f"{where}: key '{key}': {msg}") from None


def _validate(cfg: DictConfig, cls: type, where: str):
    """Instantiate the dataclasses (running their range checks) section by section, naming the section."""
    for f in fields(cls):
        node = cfg.get(f.name)
        if isinstance(node, DictConfig):
            try:
                OmegaConf.to_object(node)
            except ValueError as e:
                raise RecipeError(f"{where}: {f.name}.{e}") from None
            except OmegaConfBaseException as e:
                raise RecipeError(f"{where}: key '{f.name}.{getattr(e, 'full_key', '?')}': {str(e).splitlines()[0]}") from None
    try:
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as e:
        raise RecipeError(f"{where}: key '{getattr(e, 'full_key', '?')}': {str(e).splitlines()[0]}") from None


def load_recipe(name_or_path: str | Path, overrides: list[str] | None = None) -> TrainConfig | ChainConfig:
    """Load and validate a recipe (a ``TrainConfig`` or a ``ChainConfig``) with dotted overrides."""
    path = recipe_path(name_or_path)
    try:
        data = OmegaConf.load(path)
    except Exception as e:  # YAML syntax errors
        raise RecipeError(f"{path}: not valid YAML: {str(e).splitlines()[0]}") from None
    cls = ChainConfig if "chain" in data else TrainConfig
    cfg = _merge(OmegaConf.structured(cls), data, str(path))
    if overrides:
        for item in overrides:
            if "=" not in item:
                raise RecipeError(f"command line: override {item!r} is not key=value")
        if cls is ChainConfig:  # command-line overrides of a chain apply to every stage, after all others
            cfg.overrides = [*cfg.overrides, *overrides]
            for stage in cfg.stage_overrides:
                cfg.stage_overrides[stage] = [*cfg.stage_overrides[stage], *overrides]
        else:
            cfg = _merge(cfg, OmegaConf.from_dotlist(list(overrides)), "command line")
    return _validate(cfg, cls, str(path))


def stage_configs(chain: ChainConfig) -> list[TrainConfig]:
    """The TrainConfigs of a chain's stages, with the chain's overrides applied."""
    unknown = sorted(set(chain.stage_overrides) - set(chain.chain))
    if unknown:
        raise RecipeError(f"chain {chain.name!r}: stage_overrides names {unknown}, which are not in its chain")
    out = []
    for stage in chain.chain:
        cfg = load_recipe(stage, [*chain.overrides, *chain.stage_overrides.get(stage, [])])
        if not isinstance(cfg, TrainConfig):
            raise RecipeError(f"chain {chain.name!r}: stage {stage!r} is itself a chain")
        out.append(cfg)
    return out


def to_yaml(cfg: TrainConfig | ChainConfig) -> str:
    return OmegaConf.to_yaml(OmegaConf.structured(cfg))
