"""Training recipes: the config tree of a run (``algo``, ``env``, ``stage``, ``ppo``, ``offpolicy``, ``eval``, ``log``,
``randomize``).

``load_recipe(name_or_path, overrides)`` reads a recipe (a name in the packaged ``recipes/`` or a path) with
dotted ``key=value`` overrides and validates it (``microbot.config``): an unknown key, a wrong type or an
out-of-range value is one ConfigError line naming the key and the file, or ``command line`` for an override.
A recipe with a top-level ``chain:`` list is a chain of stage recipes (``ChainConfig``); ``stage_configs``
resolves and validates every stage of it.

Each field is declared and validated once, in the class that owns it: ``EnvConfig`` extends the simulated EAS's
``SimEASConfig``, which extends the physics' ``SimConfig``; the observation terms are
``microbot.curriculum.ObservationConfig``; checks that span sections (a target distance against the ROI, latency
against the env's buffer, the wall-contact guard) are ``TrainConfig``'s.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import MISSING

from microbot import config, preflight
from microbot import spec as S
from microbot.control.offpolicy import ALGOS, OffPolicyConfig
from microbot.control.ppo import PPOConfig
from microbot.curriculum.observations import ObservationConfig
from microbot.curriculum.randomize import RandomizeConfig
from microbot.curriculum.stage import StageConfig
from microbot.envs.sim_eas import SimEASConfig
from microbot.errors import ConfigError
from microbot.files.resources import data_dir

DEVICES = ("auto", "cpu", "cuda")


def recipes_dir() -> Path:
    return data_dir("recipes")


@dataclass
class EnvConfig(SimEASConfig):
    """The env of a run: the simulated EAS (``SimEASConfig``, ``SimConfig``: coils, camera, physics, MR, flow), how
    many worlds on which device, the ROI, and the policy's observation terms."""

    num_worlds: int = config.bounded(256, ge=1)
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    roi_size: list[float] | None = None  # m, full size of the ROI box (default: the paper's 20 x 20 x 10 mm)
    roi_centre: list[float] | None = None  # m (default: the origin)
    obs: ObservationConfig = field(default_factory=ObservationConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        config.check_bounds(self)
        if not (self.device in DEVICES or (self.device.startswith("cuda:") and self.device[5:].isdigit())):
            raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {self.device!r}")
        for name in ("roi_size", "roi_centre"):
            v = getattr(self, name)
            if v is not None and len(v) != 3:
                raise ValueError(f"{name} must be three lengths in m, got {list(v)}")
        if self.roi_size is not None and any(not x > 0 for x in self.roi_size):
            raise ValueError(f"roi_size must be positive (m), got {list(self.roi_size)}")

    @property
    def roi(self) -> S.ROI:
        default = S.ROI()
        size = tuple(self.roi_size) if self.roi_size is not None else default.size
        centre = tuple(self.roi_centre) if self.roi_centre is not None else default.centre
        return S.ROI(size, centre)


@dataclass
class EvalConfig:
    n: int = config.bounded(100, ge=1)  # held-out episodes
    target: str = "fixed_distance"  # fixed_distance | uniform
    distance: float = config.bounded(4e-3, gt=0)  # m, for fixed_distance
    steps: int = config.bounded(20, ge=1)  # control steps per evaluation episode (paper step 4: 20)
    seed: int = 12345  # held-out targets: a seed training never uses
    heatmap: bool = True
    heatmap_steps: int = config.bounded(100, ge=1)
    reach_radius: float = config.bounded(50e-6, gt=0)  # m, "reached" for the time-to-target figure
    after_train: bool = True

    def __post_init__(self) -> None:
        config.check_bounds(self)
        if self.target not in ("fixed_distance", "uniform"):
            raise ValueError(f"target must be fixed_distance or uniform, got {self.target!r}")


@dataclass
class LogConfig:
    mcap: bool = True
    mcap_worlds: int = config.bounded(4, ge=1)  # worlds sampled per logged batch
    mcap_every: int = config.bounded(10, ge=1)  # log one batch in this many
    required: bool = False  # if False, a logging failure warns and training goes on
    tensorboard: bool = True
    checkpoint_every: int = config.bounded(10, ge=1)  # batches
    # a rig run's logs: both camera views as the tracker saw them, every this many control periods (and at every
    # episode start; 0: none), as JPEG of this quality (1-100). 10 and 50: ~6 MB more for a 50-episode evaluation
    rig_camera_every: int = config.bounded(10, ge=0)
    rig_jpeg_quality: int = config.bounded(50, ge=1, le=100)

    def __post_init__(self) -> None:
        config.check_bounds(self)


@dataclass
class RigTrainConfig:
    """Training on the rig (``microbot train RECIPE --rig ...``; the recipes in ``recipes/rig/`` set ``enabled``).

    enabled: this recipe (or chain stage) trains on the rig, one world in real time, not in the simulation; the
    ``env`` section then describes the simulated world a fresh critic is first fitted in (``ppo.critic_warmup_frames``
    with ``warmup_worlds`` worlds: no rig time). eval_before: evaluate the starting policy on the rig first
    (``eval.n`` episodes), so the run holds its own before / after figures. start_half: m, half sizes of the start
    region every episode's homing brings the MR into. recovery_timeout_s: s a homing may take before the operator is
    asked (``--operator``)."""

    enabled: bool = False
    eval_before: bool = True
    warmup_worlds: int = config.bounded(64, ge=1)
    start_half: list[float] = field(default_factory=lambda: [0.002, 0.002, 0.003])
    recovery_timeout_s: float = config.bounded(10.0, gt=0)

    def __post_init__(self) -> None:
        config.check_bounds(self)
        if len(self.start_half) != 3 or any(not h > 0 for h in self.start_half):
            raise ValueError(f"start_half must be three positive half sizes (m), got {list(self.start_half)}")


@dataclass
class TrainConfig:
    name: str = MISSING
    seed: int = 0
    init_from: str | None = None  # checkpoint (or run dir) whose weights start this run
    algo: str = "ppo"  # ppo | sac | td3 | crossq | redq: the learner (every one trains the actor of ppo.hidden)
    # torch's intra-op threads while training (0: torch's own setting; 1 suits small nets on a CPU)
    threads: int = config.bounded(0, ge=0)
    env: EnvConfig = field(default_factory=EnvConfig)
    stage: StageConfig = field(default_factory=StageConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)  # PPO, and the actor's network for every algo
    offpolicy: OffPolicyConfig = field(default_factory=OffPolicyConfig)  # sac, td3, td3bc, crossq, redq
    eval: EvalConfig = field(default_factory=EvalConfig)
    log: LogConfig = field(default_factory=LogConfig)
    randomize: RandomizeConfig = field(default_factory=RandomizeConfig)  # per-world ranges drawn at reset
    rig: RigTrainConfig = field(default_factory=RigTrainConfig)  # training on the rig instead of the sim

    def __post_init__(self) -> None:
        config.check_bounds(self)
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {self.algo!r}")
        if self.offpolicy.state_std and self.algo not in ("sac", "crossq", "redq"):
            raise ValueError(f"offpolicy.state_std is for the entropy learners (sac, crossq, redq), not {self.algo}")
        if self.offpolicy.critic_layer_norm and self.algo == "crossq":
            raise ValueError("offpolicy.critic_layer_norm: crossq's critics have batch renormalisation instead")
        if self.env.obs.critic_terms and self.algo != "ppo":
            raise ValueError(f"env.obs.critic_terms ({list(self.env.obs.critic_terms)}) is PPO's asymmetric critic; "
                             f"algo {self.algo}'s critics read the policy's observation: remove it")
        if self.offpolicy.prior_frames and not self.init_from and self.algo != "ppo":
            raise ValueError("offpolicy.prior_frames are the starting policy's transitions: set init_from")
        roi = self.env.roi
        half_diagonal = float(roi.half().norm())
        for key, target, distance in (("stage.target_distance", self.stage.target, self.stage.target_distance),
                                      ("eval.distance", self.eval.target, self.eval.distance)):
            if target == "fixed_distance" and distance > half_diagonal:
                raise ValueError(f"{key} ({distance} m) exceeds the ROI's half-diagonal ({half_diagonal:.4g} m): "
                                 "no target that far fits in the ROI")
        lo, hi = roi.centre[2] - roi.size[2] / 2, roi.centre[2] + roi.size[2] / 2
        if self.stage.target == "plane" and not lo <= self.stage.target_z <= hi:
            raise ValueError(f"stage.target_z ({self.stage.target_z} m) is outside the ROI's z range [{lo}, {hi}] m")
        lat = self.randomize.latency
        if lat is not None and lat[1] > self.env.max_latency:
            raise ValueError(f"randomize.latency high ({lat[1]}) exceeds env.max_latency ({self.env.max_latency})")
        if self.randomize.flow_mean is not None and not self.env.flow.active:
            raise ValueError("randomize.flow_mean needs a flow (env.flow.mean_velocity != 0)")
        g = self.randomize.field_gain_nominal
        if g is not None and len(g) != S.NUM_COILS:
            raise ValueError(f"randomize.field_gain_nominal has {len(g)} factors for {S.NUM_COILS} coils")
        if not self.env.wall_contacts:
            check_wall_contacts_off(self)


def check_rig_stage(cfg: TrainConfig) -> None:
    """A stage trained on the rig: whole episodes per batch, no randomisation (the rig is what it is), no random
    currents (an off-policy learner's ``init_random_frames``). Checked when
    it trains (``microbot.apps.training.train``), not for the configs evaluation derives from it."""
    if cfg.randomize.active:
        raise ValueError("rig.enabled: randomize does not apply on the rig (its physics is what it is); remove it")
    steps, key = ((cfg.ppo.rollout_steps, "ppo.rollout_steps") if cfg.algo == "ppo"
                  else (cfg.offpolicy.steps_per_batch, "offpolicy.steps_per_batch"))
    if steps % cfg.stage.max_steps:
        raise ValueError(f"rig.enabled: {key} ({steps}) must be a multiple of stage.max_steps "
                         f"({cfg.stage.max_steps}): a rig batch holds whole episodes")
    if cfg.algo != "ppo" and cfg.offpolicy.init_random_frames:
        raise ValueError(f"rig.enabled: offpolicy.init_random_frames ({cfg.offpolicy.init_random_frames}) would "
                         "drive the rig with random currents: set it to 0 (the starting policy collects)")


def check_wall_contacts_off(cfg: TrainConfig) -> None:
    """``env.wall_contacts=false`` is safe only where tests/test_wall_contacts.py bounds it: episodes end on ROI exit,
    and the workspace scene, ROI, field model, current bound, control period and MR are the tested ones (no flow, no
    randomisation), so that one control step cannot carry the MR from inside the ROI to a wall."""
    e, problems = cfg.env, []
    if not cfg.stage.terminate_on_exit:
        problems.append("stage.terminate_on_exit=true")
    if e.scene != "workspace" or e.roi_size is not None or e.roi_centre is not None:
        problems.append("env.scene=workspace with the default ROI")
    if e.field_model != "paper" or e.i_max > S.I_MAX_DEFAULT or e.control_period > 0.05 + 1e-9:
        problems.append(f"env.field_model=paper, env.i_max <= {S.I_MAX_DEFAULT} A, env.control_period <= 0.05 s")
    if e.flow.active or cfg.randomize.active or e.mr != type(e.mr)():
        problems.append("no flow, no randomize and the default MR")
    if problems:
        raise ValueError(f"env.wall_contacts=false needs {'; '.join(problems)}: otherwise the MR could reach the "
                         "walls within a step, which would then not stop it (tests/test_wall_contacts.py)")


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
    command_line: list[str] = field(default_factory=list)  # the command line's overrides, applied to every stage last

    def __post_init__(self) -> None:
        if not self.chain:
            raise ValueError("chain must name at least one stage recipe")
        unknown = sorted(set(self.stage_overrides) - set(self.chain))
        if unknown:
            raise ValueError(f"stage_overrides names {unknown}, which are not in the chain")


def recipe_path(name_or_path: str | Path) -> Path:
    """A training recipe's file: a path, or a packaged name (``quickstart``, ``rig/rig_chain``); a ConfigError
    suggests the closest names and lists them all."""
    return preflight.recipe_file("train", name_or_path)


def load_recipe(name_or_path: str | Path, overrides: list[str] | None = None) -> TrainConfig | ChainConfig:
    """Load and validate a recipe (a ``TrainConfig`` or a ``ChainConfig``) with dotted overrides. A chain keeps the
    overrides for its stages (checked when they are resolved, see ``stage_configs``)."""
    path = recipe_path(name_or_path)
    data = config.read_yaml(path)
    if "chain" in data:
        chain = config.load(ChainConfig, data, where=str(path))
        config.dotlist(list(overrides or []))  # each is key=value
        chain.command_line = [*chain.command_line, *(overrides or [])]
        return chain
    return config.load(TrainConfig, data, list(overrides or []), where=str(path))


def stage_configs(chain: ChainConfig) -> list[TrainConfig]:
    """Every stage of a chain, resolved and validated: the stage's recipe, then the chain's overrides for it, then
    the command line's (an error names the layer and the stage)."""
    out = []
    for stage in chain.chain:
        where = f"chain {chain.name!r}, stage {stage!r}"
        path = recipe_path(stage)
        data = config.read_yaml(path)
        if "chain" in data:
            raise ConfigError(f"{where}: is itself a chain")
        out.append(config.load_layers(TrainConfig, [
            (data, f"{path} ({where})"),
            ([*chain.overrides, *chain.stage_overrides.get(stage, [])], f"{where}: overrides"),
            (list(chain.command_line), f"{config.COMMAND_LINE} ({where})"),
        ]))
    return out


def to_yaml(cfg: TrainConfig | ChainConfig) -> str:
    return config.to_yaml(cfg)
