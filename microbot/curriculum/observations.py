"""The policy's observation, built in one place from named terms computed from the spec's SI keys.

``ObservationBuilder`` is the last transform of every env a policy acts on (training, evaluation, the follower,
navigation, the rig): each reset and step it computes ``observation`` = the concatenation of its terms, in order,
from ``mr_pos_observed`` (what the cameras reported, noise included) and ``target_pos``. Whatever changes the target
(samplers, waypoint followers, planners) writes ``target_pos`` only; nothing else writes ``observation``.

Terms (floats; all in [-1, 1]):

- ``mr_pos`` (3): the observed MR position scaled over the ROI (clamped at its faces);
- ``target_pos`` (3): the target scaled over the ROI;
- ``velocity`` (3): least-squares velocity over the last ``history`` observed positions, in units of
  ``velocity_scale`` m/s (clamped); 0 right after a reset;
- ``history`` (3 (history - 1)): the previous ``history - 1`` observed positions, ROI-scaled, newest first;
- ``actions`` (8 ``action_history``): the last ``action_history`` actions sent (coil currents / I_max, clamped to
  [-1, 1], NaN as 0), newest first; 0 after a reset (an episode starts with the coils off). With a loop delay of
  ``D`` control periods the currents acting over the next steps are these commands: a policy that sees them can act
  on a delay it cannot observe otherwise (set ``action_history`` >= the longest delay, in periods, rounded up);
- ``target_error`` (3): target - observed MR position, log-compressed per axis,
  sign(e) ln(1 + |e| / error_scale) / ln(1 + span / error_scale) with span the ROI's size along that axis, so
  tens of µm are visible (20 µm scale, 20-mm ROI: 30 µm -> 0.13, 0.3 mm -> 0.40, 4 mm -> 0.77). It carries no
  information the first two lack, only a usable scale.

The critic (PPO's value network) may see more than the policy: ``critic_terms`` (default none) are appended after the
policy's own terms in ``critic_observation`` = cat(``observation``, the critic terms), written at every reset and
step only when ``critic_terms`` is set (otherwise the env has no such key). Besides any of the terms above, the critic
may read a privileged term, which a rig cannot observe and the policy therefore never sees (refused in ``terms``):

- ``plant`` (11): the world's true plant parameters as the base env holds them now (``plant_state()``; in the sim
  ``DomainRandomization`` draws them at every reset), dimensionless, 0 at the nominal plant:
  [0] the total loop delay (``latency`` + ``action_delay``, control periods) / (``max_latency`` + 1), in [0, 1];
  [1] MR moment / nominal moment - 1; [2] ``drag_scale`` - 1; [3:11] each coil's field gain - 1 (coils 0..7).
  An env without randomisable parameters (RealEAS, the rig) gives its nominal values, zeros, with the same spec.

The observation's layout (``ObservationConfig.layout()``: (term, floats) in order) is stored with every checkpoint;
``microbot.runs`` maps a checkpoint's inputs onto a wider layout by name (the critic's, ``critic_layout()``, too).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import Transform

from microbot import config
from microbot import spec as S
from microbot.curriculum.targets import reset_mask

TERMS = ("mr_pos", "target_pos", "velocity", "history", "target_error", "actions")
PRIVILEGED = ("plant",)  # the critic's only: what a rig cannot observe
CRITIC_TERMS = (*TERMS, *PRIVILEGED)
PLANT_SIZE = S.PLANT_SIZE  # delay, moment, drag, one gain per coil


@dataclass
class ObservationConfig:
    """Which terms make the policy's observation, in order, and their scales (SI)."""

    terms: list[str] = field(default_factory=lambda: ["mr_pos", "target_pos"])
    history: int = config.bounded(3, ge=2)  # observed positions the velocity and history terms use
    velocity_scale: float = config.bounded(2e-3, gt=0)  # m/s that maps to 1.0 in the velocity term
    error_scale: float = config.bounded(2e-5, gt=0)  # m, the target_error term's scale
    action_history: int = config.bounded(3, ge=1)  # past actions (control steps) the actions term holds
    # terms the critic sees after the policy's own (``critic_observation``; PPO only): any term, or ``plant``
    critic_terms: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        privileged = [t for t in self.terms if t in PRIVILEGED]
        if privileged:
            raise ValueError(f"terms: {', '.join(privileged)} is the plant's true parameters, which a rig cannot "
                             "observe: only the critic may see it (env.obs.critic_terms)")
        unknown = [t for t in self.terms if t not in TERMS]
        if unknown or not self.terms:
            raise ValueError(f"terms must be a non-empty list of {', '.join(TERMS)}, got {list(self.terms)}")
        if len(set(self.terms)) != len(self.terms):
            raise ValueError(f"terms must not repeat, got {list(self.terms)}")
        unknown = [t for t in self.critic_terms if t not in CRITIC_TERMS]
        if unknown:
            raise ValueError(f"critic_terms must be a list of {', '.join(CRITIC_TERMS)}, got {list(self.critic_terms)}")
        both = [*self.terms, *self.critic_terms]
        if len(set(both)) != len(both):
            raise ValueError(f"critic_terms must not repeat each other or the policy's terms (the critic sees those "
                             f"already), got {list(self.critic_terms)}")
        config.check_bounds(self)
        if int(self.history) != self.history:
            raise ValueError(f"history must be an integer >= 2 (positions), got {self.history}")
        if int(self.action_history) != self.action_history:
            raise ValueError(f"action_history must be an integer >= 1 (control steps), got {self.action_history}")

    def size(self, term: str) -> int:
        """Floats of one term."""
        if term == "actions":
            return S.NUM_COILS * self.action_history
        if term == "plant":
            return PLANT_SIZE
        return 3 * (self.history - 1) if term == "history" else 3

    def layout(self) -> list[tuple[str, int]]:
        """(term, floats) in observation order."""
        return [(t, self.size(t)) for t in self.terms]

    @property
    def width(self) -> int:
        """Floats in the observation."""
        return sum(n for _, n in self.layout())

    def critic_layout(self) -> list[tuple[str, int]]:
        """(term, floats) of what the critic reads: the policy's layout, then the critic terms."""
        return [*self.layout(), *((t, self.size(t)) for t in self.critic_terms)]

    @property
    def critic_width(self) -> int:
        """Floats the critic reads (``width`` without critic terms)."""
        return sum(n for _, n in self.critic_layout())

    @property
    def critic_key(self) -> str:
        """The key the critic reads: ``critic_observation`` with critic terms, else ``observation``."""
        return S.CRITIC_OBS_KEY if self.critic_terms else S.OBS_KEY

    def policy(self) -> ObservationConfig:
        """This config without critic terms: what a policy acting alone (evaluation, the apps) needs built."""
        return replace(self, critic_terms=[]) if self.critic_terms else self


def log_error(error: torch.Tensor, scale: float, span: torch.Tensor) -> torch.Tensor:
    """The ``target_error`` compression of an error (..., 3) m: dimensionless, in [-1, 1] for |e| <= span."""
    return torch.sign(error) * torch.log1p(error.abs() / scale) / torch.log1p(span / scale)


def plant_state(base) -> torch.Tensor:
    """The ``plant`` term of base env ``base`` (W, PLANT_SIZE): its ``plant_state()`` (SimEAS: the worlds' drawn
    parameters; RealEAS: zeros, the rig is what it is). An env without one cannot feed the term: an error."""
    if not hasattr(base, "plant_state"):
        raise TypeError(f"the critic's plant term needs a base env with plant_state() (SimEAS, RealEAS); "
                        f"{type(base).__name__} has none")
    return base.plant_state()


def slope_weights(k: int, device=None) -> torch.Tensor:
    """w_i with Σ w_i x_i = least-squares slope (per control step) of samples x_0 (newest) .. x_{k-1}."""
    t = -torch.arange(k, dtype=torch.float32, device=device)
    c = t - t.mean()
    return c / (c * c).sum()


class ObservationBuilder(Transform):
    """Builds ``observation`` from the terms of ``cfg`` (see the module docstring); put it last.

    ``roi`` and ``control_period`` (s) default to the base env's. The buffer of observed positions (velocity and
    history terms) is per world; a reset fills the reset worlds' buffers with their new position.
    """

    def __init__(self, cfg: ObservationConfig | None = None, roi: S.ROI | None = None,
                 control_period: float | None = None):
        cfg = cfg or ObservationConfig()
        critic = [S.CRITIC_OBS_KEY] if cfg.critic_terms else []
        super().__init__(in_keys=["mr_pos_observed", "target_pos"], out_keys=[S.OBS_KEY, *critic])
        self.cfg = cfg
        if control_period is not None and not control_period > 0:
            raise ValueError(f"control_period must be positive (s), got {control_period}")
        self._roi, self._period = roi, control_period
        every = [*self.cfg.terms, *self.cfg.critic_terms]
        self._needs_buffer = any(t in ("velocity", "history") for t in every)
        self._buf: torch.Tensor | None = None  # (W, k, 3) ROI-scaled observed positions, newest first
        self._needs_actions = "actions" in every
        self._acts: torch.Tensor | None = None  # (W, action_history, 8) actions sent, newest first
        self._consts: dict[str, torch.Tensor] = {}

    @property
    def roi(self) -> S.ROI:
        if self._roi is None:
            self._roi = self.parent.base_env.roi
        return self._roi

    @property
    def control_period(self) -> float:
        if self._period is None:
            self._period = float(self.parent.base_env.cfg.control_period)
        return self._period

    def layout(self) -> list[tuple[str, int]]:
        return self.cfg.layout()

    # --- terms ------------------------------------------------------------------------------------------------
    def _const(self, name: str, like: torch.Tensor) -> torch.Tensor:
        """ROI constants on ``like``'s device, built once (no host copy per step)."""
        c = self._consts.get(name)
        if c is None or c.device != like.device:
            half = self.roi.half(like.device)
            self._consts = {"half": half, "span": 2 * half,
                            "slope": slope_weights(self.cfg.history, like.device)}
            c = self._consts[name]
        return c

    def _term(self, name: str, td: TensorDictBase) -> torch.Tensor:
        observed, target = td.get("mr_pos_observed"), td.get("target_pos")
        if name == "mr_pos":
            return self.roi.normalise(observed)
        if name == "target_pos":
            return self.roi.normalise(target)
        if name == "target_error":
            return log_error(target - observed, self.cfg.error_scale, self._const("span", observed))
        if name == "actions":
            return self._acts.reshape(self._acts.shape[0], -1)
        if name == "plant":
            return plant_state(self.parent.base_env).to(observed.device).reshape(observed.shape[0], PLANT_SIZE)
        buf = self._buf
        if name == "history":
            return buf[:, 1:].reshape(buf.shape[0], -1)
        slope = torch.einsum("k,wkj->wj", self._const("slope", buf), buf)  # ROI units per control step
        return (slope * self._const("half", buf) / self.control_period / self.cfg.velocity_scale).clamp(-1.0, 1.0)

    def build(self, td: TensorDictBase) -> torch.Tensor:
        """The observation (W, width) for the state in ``td`` (the position buffer as it stands)."""
        return torch.cat([self._term(t, td).to(torch.float32) for t in self.cfg.terms], -1)

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        """Set ``observation`` (and, with critic terms, ``critic_observation``) in ``td``."""
        obs = self.build(td)
        td.set(S.OBS_KEY, obs)
        if self.cfg.critic_terms:
            extra = [self._term(t, td).to(torch.float32) for t in self.cfg.critic_terms]
            td.set(S.CRITIC_OBS_KEY, torch.cat([obs, *extra], -1))
        return td

    # --- TorchRL hooks ----------------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self._needs_buffer:
            pos = self.roi.normalise(tensordict_reset.get("mr_pos_observed")).reshape(-1, 3)
            mask = reset_mask(tensordict, tensordict_reset.batch_size, tensordict_reset.device).reshape(-1)
            fresh = pos[:, None].expand(-1, self.cfg.history, 3)
            if self._buf is None or self._buf.shape[0] != pos.shape[0] or self._buf.device != pos.device:
                self._buf = fresh.clone()
            self._buf = torch.where(mask[:, None, None], fresh, self._buf)
        if self._needs_actions:
            self._reset_actions(tensordict, tensordict_reset)
        return self._write(tensordict_reset)

    def _reset_actions(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> None:
        """Zero the reset worlds' past actions (every world at the first reset)."""
        W, dev = tensordict_reset.batch_size.numel(), tensordict_reset.device
        mask = reset_mask(tensordict, tensordict_reset.batch_size, dev).reshape(-1)
        if self._acts is None or self._acts.shape[0] != W or self._acts.device != dev:
            self._acts = torch.zeros(W, self.cfg.action_history, S.NUM_COILS, device=dev)
        self._acts = torch.where(mask[:, None, None], torch.zeros_like(self._acts), self._acts)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._needs_buffer:
            if self._buf is None:
                raise RuntimeError("ObservationBuilder: step before reset")
            pos = self.roi.normalise(next_tensordict.get("mr_pos_observed")).reshape(-1, 3)
            self._buf = torch.cat([pos[:, None], self._buf[:, :-1]], 1)
        if self._needs_actions:
            if self._acts is None:
                raise RuntimeError("ObservationBuilder: step before reset")
            sent = torch.nan_to_num(tensordict.get(S.ACTION_KEY).detach().float(), nan=0.0).clamp(-1.0, 1.0)
            self._acts = torch.cat([sent.reshape(-1, 1, S.NUM_COILS).to(self._acts.device), self._acts[:, :-1]], 1)
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in ("mr_pos_observed", "target_pos"):
            if key not in observation_spec.keys():  # noqa: SIM118 - Composite defines no __contains__
                raise KeyError(f"ObservationBuilder needs the microbot spec key {key!r}")
        if S.OBS_KEY in observation_spec.keys():  # noqa: SIM118 - Composite defines no __contains__
            raise ValueError("ObservationBuilder: the env already has an 'observation' (is the builder applied twice?)")
        observation_spec[S.OBS_KEY] = S.policy_observation_spec(observation_spec.shape, self.cfg.width,
                                                                observation_spec.device)
        if self.cfg.critic_terms:
            observation_spec[S.CRITIC_OBS_KEY] = S.critic_observation_spec(observation_spec.shape,
                                                                           self.cfg.critic_width,
                                                                           observation_spec.device)
        return observation_spec
