"""One policy loader for every app: a run folder, a ``.pt`` checkpoint, or ``pid`` -> a TensorDict policy.

``load_policy(source)`` returns a :class:`PolicySource`: what the policy needs of an env (its observation terms and
the field model it was trained on) and ``make(env)``, the TensorDictModule that acts on that env (the trained actor,
or the paper's PID on the env's own actuation model). Apps build their env from ``observation`` and
``field_model`` so a policy always runs in the world it was trained in, with the inputs it was trained on.

``load_widened`` maps a checkpoint's first layer onto a wider observation by term name (``init_from``).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase

from microbot.control import make_actor, pid_policy
from microbot.control.deploy import deterministic_actor
from microbot.curriculum import ObservationConfig
from microbot.errors import CheckpointError
from microbot.recipes import TrainConfig
from microbot.runs.checkpoints import checkpoint_config, checkpoint_file, load_checkpoint

PID = "pid"


@dataclass
class PolicySource:
    """A loaded policy: ``name`` (the source as given), the run's ``config`` (None for the PID), the
    ``observation`` terms it reads, the ``field_model`` it was trained on (None: any) and ``make(env)``."""

    name: str
    config: TrainConfig | None
    observation: ObservationConfig
    field_model: str | None
    make: Callable[[EnvBase], TensorDictModule]

    @property
    def is_pid(self) -> bool:
        return self.config is None


def base_of(env: EnvBase) -> EnvBase:
    """The SimEAS or RealEAS under any transforms."""
    return getattr(env, "base_env", env)


def make_pid(env: EnvBase, **gains: float) -> TensorDictModule:
    """The paper's PID for ``env``: its actuation model, current bound and control period."""
    base = base_of(env)
    return pid_policy(base.actuation_model, i_max=base.cfg.i_max, dt=base.cfg.control_period, **gains)


def actor_from(cfg: TrainConfig, state: dict, device: torch.device | str = "cpu") -> TensorDictModule:
    """The PPO actor of ``cfg``'s networks and observation width, with the weights ``state``."""
    actor = make_actor(cfg.ppo, device, in_features=cfg.env.obs.width)
    try:
        actor.load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(f"the actor's weights do not fit its config: {str(e).splitlines()[0]}") from None
    return actor


def load_policy(source: str | Path, device: torch.device | str = "cpu") -> PolicySource:
    """``pid``, a run folder or a ``.pt`` checkpoint as a :class:`PolicySource` (weights read as data only)."""
    if str(source) == PID:
        return PolicySource(PID, None, ObservationConfig(), None, make_pid)
    path = checkpoint_file(source)
    ck = load_checkpoint(path, map_location=device)
    cfg = checkpoint_config(ck, str(path))
    actor = deterministic_actor(actor_from(cfg, ck["actor"], device))  # apps act deterministically

    def make(env: EnvBase) -> TensorDictModule:
        """The actor; if ``env`` already builds an observation, its width must be the policy's."""
        spec = env.observation_spec
        built = "observation" in spec.keys()  # noqa: SIM118 - Composite defines no __contains__
        width = spec["observation"].shape[-1] if built else cfg.env.obs.width
        if width != cfg.env.obs.width:
            raise ValueError(f"{source}: the policy reads {cfg.env.obs.layout()} ({cfg.env.obs.width} floats), the "
                             f"env gives {width}: build the env with the policy's observation terms")
        return actor

    # the actor's own observation: what its critic saw in training (``critic_terms``) no app builds
    return PolicySource(str(source), cfg, cfg.env.obs.policy(), cfg.env.field_model, make)


# --- init_from: a checkpoint's weights on a wider observation ---------------------------------------------------
def _input_columns(src: list[tuple[str, int]], dst: list[tuple[str, int]]) -> list[int | None]:
    """For each input of layout ``dst``, its column in layout ``src`` (None: a term the source lacks)."""
    start, offset = {}, 0
    for name, n in src:
        start[name], offset = (offset, n), offset + n
    missing = [name for name, _ in src if name not in dict(dst)]
    if missing:
        raise ValueError(f"init_from: the checkpoint's observation has {', '.join(missing)}, which this run's lacks "
                         "(a policy cannot drop inputs it was trained on)")
    cols: list[int | None] = []
    for name, n in dst:
        if name in start and start[name][1] != n:
            raise ValueError(f"init_from: observation term {name!r} has {start[name][1]} floats in the checkpoint, "
                             f"{n} here")
        cols += [start[name][0] + i for i in range(n)] if name in start else [None] * n
    return cols


def load_widened(module: torch.nn.Module, state: dict, src: list[tuple[str, int]],
                 dst: list[tuple[str, int]]) -> None:
    """``load_state_dict``, except that the first layer of a checkpoint trained on layout ``src`` is mapped onto this
    net's layout ``dst`` term by term: each term keeps its weights, terms the checkpoint lacks get zero columns, so
    the widened net computes exactly what the checkpoint's did."""
    own = module.state_dict()
    fixed = dict(state)
    first = next((k for k, v in state.items() if v.ndim == 2), None)  # the first Linear's weight: (out, inputs)
    if first is not None and first in own:
        value, width = state[first], own[first].shape[1]
        if sum(n for _, n in src) != value.shape[1] or sum(n for _, n in dst) != width:
            raise ValueError(f"init_from: observation layouts {src} -> {dst} do not match the first layer's "
                             f"{value.shape[1]} -> {width} inputs")
        if src != dst:
            cols = _input_columns(src, dst)
            wide = value.new_zeros(value.shape[0], len(cols))
            for j, c in enumerate(cols):
                if c is not None:
                    wide[:, j] = value[:, c]
            fixed[first] = wide
    module.load_state_dict(fixed)
