"""Off-policy learners for the microbot spec with TorchRL's own pieces: ``SACLoss``, ``TD3Loss``, ``CrossQLoss``,
``REDQLoss`` and ``SoftUpdate`` (the replay buffer and the collector are the training app's,
``microbot.apps.training.offpolicy``).

Every learner trains the project's one actor (:func:`microbot.control.ppo.make_actor`: an MLP of ``ppo.hidden`` giving
the mean of a TanhNormal with a state-independent log-std), so what it ends in is loaded, deployed and evaluated as a
PPO actor is (its deterministic action is tanh(net(observation))). SAC, CrossQ and REDQ train the whole TanhNormal
(the log-std too, under the entropy target; with ``state_std`` a std that depends on the observation, from a second
network used only while training); TD3 trains the deterministic action tanh(net(observation)) and explores
with Gaussian noise added to it (TorchRL's ``AdditiveGaussianModule``), so its log-std stays at ``ppo.log_std_init``.

The critics are MLPs of ``offpolicy.critic_hidden`` over the observation and the action (8 currents in [-1, 1]);
CrossQ's have TorchRL's ``BatchRenorm1d`` before every layer and no target networks (Bhatt et al., ICLR 2024).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MLP, AdditiveGaussianModule, BatchRenorm1d, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import CrossQLoss, LossModule, REDQLoss, SACLoss, SoftUpdate, TD3BCLoss, TD3Loss
from torchrl.objectives.utils import ValueEstimators

from microbot import config
from microbot import spec as S
from microbot.control.deploy import deterministic_actor
from microbot.control.ppo import _mlp

ALGOS = ("ppo", "sac", "td3", "td3bc", "crossq", "redq")
OFF_POLICY = ALGOS[1:]
ENTROPY_LEARNERS = ("sac", "crossq", "redq")  # the ones with an entropy coefficient (alpha)
TARGET_LEARNERS = ("sac", "td3", "td3bc", "redq")  # the ones with target critics, moved by SoftUpdate
DETERMINISTIC = ("td3", "td3bc")  # a deterministic actor that explores with added Gaussian noise


@dataclass
class OffPolicyConfig:
    """An off-policy learner (``algo: sac | td3 | crossq | redq``): its replay buffer, critics and update schedule.

    Each batch is ``steps_per_batch`` control steps of every world; after ``init_random_frames`` frames of uniformly
    random currents, every collected frame earns ``utd`` gradient steps (update-to-data ratio) on minibatches of
    ``batch_size`` transitions drawn uniformly from the last ``buffer_size``."""

    lr: float = config.bounded(1e-3, gt=0)  # Adam, actor and critics
    actor_lr: float | None = config.bounded(None, gt=0)  # Adam, the actor alone (None: lr); a fine-tune's is small
    actor_start_frames: int = config.bounded(0, ge=0)  # collected frames before the actor's first step (critics first)
    actor_anchor: float = config.bounded(0.0, ge=0)  # L2-SP: + this x sum((w - w_start)^2) over the actor's weights
    alpha_lr: float = config.bounded(3e-4, gt=0)  # Adam, the entropy coefficient (sac, crossq, redq)
    adam_beta1: float = config.bounded(0.9, ge=0, lt=1)  # Adam's first-moment decay (CrossQ's paper: 0.5)
    batch_size: int = config.bounded(256, gt=0)  # transitions per gradient step
    utd: float = config.bounded(1.0, gt=0)  # gradient steps per collected frame
    buffer_size: int = config.bounded(1_000_000, gt=0)  # transitions kept
    init_random_frames: int = config.bounded(2000, ge=0)  # frames of uniformly random currents before learning starts
    steps_per_batch: int = config.bounded(1, gt=0)  # control steps of every world per collected batch
    total_frames: int = config.bounded(100_000, gt=0)
    gamma: float = config.bounded(0.95, gt=0, le=1)  # discount per control step
    n_step: int = config.bounded(1, gt=0)  # n-step returns (TorchRL's MultiStepTransform on the buffer) when > 1
    tau: float = config.bounded(0.005, gt=0, le=1)  # soft target update per gradient step (sac, td3, redq)
    critic_hidden: list[int] = field(default_factory=lambda: [256, 256])
    num_critics: int = config.bounded(2, gt=0)  # the critic ensemble (redq: 10 is the paper's)
    redq_subsample: int = config.bounded(2, ge=1)  # redq: critics the target's minimum is taken over (<= num_critics)
    alpha_init: float = config.bounded(0.1, gt=0)  # initial entropy coefficient (sac, crossq, redq)
    target_entropy: float | None = None  # per step, nats; None: -8 (minus the action's dimension)
    policy_delay: int = config.bounded(1, gt=0)  # the actor steps once every this many critic steps (td3: 2, crossq: 3)
    exploration_noise: float = config.bounded(0.1, ge=0)  # td3, td3bc: std of the Gaussian noise added to the action
    bc_alpha: float = config.bounded(2.5, gt=0)  # td3bc: the Q term's weight against behaviour cloning (Fujimoto 2021)
    policy_noise: float = config.bounded(0.2, ge=0)  # td3: std of the target policy's smoothing noise
    noise_clip: float = config.bounded(0.5, ge=0)  # td3: bound of that noise
    batch_renorm_warmup: int = config.bounded(10_000, gt=0)  # crossq: gradient steps before BatchRenorm's running stats
    loss_function: str = "l2"  # the critics' regression loss: l2 | smooth_l1
    state_std: bool = False  # sac, crossq, redq: a state-dependent std while training (see training_actor)
    anneal_lr: bool = False  # lr falls linearly to 0 over total_frames
    critic_layer_norm: bool = False  # LayerNorm after every hidden layer of the critics (RLPD; not crossq)
    # RLPD-style fine-tuning from ``init_from`` (Ball et al., ICML 2023): ``prior_frames`` transitions of the starting
    # policy in its nominal simulation (``prior_worlds`` worlds, no randomisation; no rig time) kept in a second
    # buffer, ``prior_fraction`` of every minibatch drawn from it, and ``critic_pretrain_steps`` critic-only steps on
    # it before the first collected frame (the starting actor held fixed: a fresh critic learns its values first)
    prior_frames: int = config.bounded(0, ge=0)
    prior_worlds: int = config.bounded(64, ge=1)
    prior_fraction: float = config.bounded(0.5, ge=0, le=1)
    critic_pretrain_steps: int = config.bounded(0, ge=0)

    def __post_init__(self) -> None:
        config.check_bounds(self)
        if self.redq_subsample > self.num_critics:
            raise ValueError(f"redq_subsample must be in [1, num_critics], got {self.redq_subsample}")
        if self.loss_function not in ("l2", "smooth_l1"):
            raise ValueError(f"loss_function must be l2 or smooth_l1, got {self.loss_function!r}")
        if any(h < 1 for h in self.critic_hidden) or not self.critic_hidden:
            raise ValueError(f"critic_hidden must be layer sizes >= 1, got {list(self.critic_hidden)}")
        if self.buffer_size < self.batch_size:
            raise ValueError(f"buffer_size ({self.buffer_size}) must hold at least one batch ({self.batch_size})")
        if self.critic_pretrain_steps and not self.prior_frames:
            raise ValueError("critic_pretrain_steps needs prior_frames > 0 (the transitions it pretrains on)")


class QNet(nn.Module):
    """Q(observation, action): ``net`` over their concatenation (observation first, then the 8 currents)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], -1))


def _renorm_mlp(in_features: int, hidden: list[int], warmup: int, device) -> nn.Sequential:
    """CrossQ's critic: BatchRenorm1d before every Linear layer (ReLU between the hidden ones)."""
    layers, width = [], in_features
    for h in hidden:
        layers += [BatchRenorm1d(width, warmup_steps=warmup), nn.Linear(width, h), nn.ReLU()]
        width = h
    layers += [BatchRenorm1d(width, warmup_steps=warmup), nn.Linear(width, 1)]
    return nn.Sequential(*layers).to(device)


class StateStdHead(nn.Module):
    """The TanhNormal's mean from ``net`` (the saved actor's own network) and its std from ``std_net``, a second
    network of the observation: exp of its output, clamped to [e^-10, e^2]."""

    def __init__(self, net: nn.Module, std_net: nn.Module):
        super().__init__()
        self.net, self.std_net = net, std_net

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(observation), self.std_net(observation).clamp(-10.0, 2.0).exp()


def training_actor(actor: ProbabilisticActor, cfg: OffPolicyConfig, hidden: list[int],
                   log_std_init: float) -> ProbabilisticActor:
    """What an entropy learner trains and collects with: ``actor`` itself, or (``state_std``) a TanhNormal whose
    mean is ``actor``'s network (the same tensors) and whose std comes from a network of ``hidden`` layers, started
    at exp(``log_std_init``) everywhere. Only the mean is deployed, so the saved actor keeps its layout; its
    state-independent log-std then holds the mean of the learned one (:func:`summarise_std`)."""
    if not cfg.state_std:
        return actor
    head = actor.module[0].module
    device = head.log_std.device
    in_features = next(m for m in head.net.modules() if isinstance(m, nn.Linear)).in_features
    std_net = _mlp(S.NUM_COILS, list(hidden), device, in_features)
    last = [m for m in std_net.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(0.01)
        last.bias.fill_(float(log_std_init))
    module = TensorDictModule(StateStdHead(head.net, std_net), in_keys=[S.OBS_KEY], out_keys=["loc", "scale"])
    return ProbabilisticActor(module, in_keys=["loc", "scale"], out_keys=[S.ACTION_KEY], distribution_class=TanhNormal,
                              distribution_kwargs={"low": torch.tensor(-1.0, device=device),
                                                   "high": torch.tensor(1.0, device=device)},
                              return_log_prob=True, spec=S.action_spec(torch.Size([]), device))


def summarise_std(actor: ProbabilisticActor, trained: ProbabilisticActor, observation: torch.Tensor) -> None:
    """Set ``actor``'s state-independent log-std to the log of ``trained``'s mean std over ``observation`` (a
    ``state_std`` learner's; a no-op when ``trained`` is ``actor``)."""
    if trained is actor:
        return
    with torch.no_grad():
        _, scale = trained.module[0].module(observation)
        actor.module[0].module.log_std.copy_(scale.mean(0).log())


def _layer_norm_mlp(in_features: int, hidden: list[int], device) -> nn.Module:
    """RLPD's critic: an MLP (ReLU) with LayerNorm after every hidden Linear layer."""
    return MLP(in_features=in_features, out_features=1, num_cells=hidden, activation_class=nn.ReLU,
               norm_class=nn.LayerNorm, norm_kwargs=[{"normalized_shape": h} for h in hidden], device=device)


def make_qvalue(cfg: OffPolicyConfig, algo: str, device: torch.device | str, in_features: int) -> ValueOperator:
    """One critic of ``algo`` (the loss copies it ``num_critics`` times); ``in_features``: the observation width."""
    width = int(in_features) + S.NUM_COILS
    if algo == "crossq":
        net = _renorm_mlp(width, list(cfg.critic_hidden), cfg.batch_renorm_warmup, device)
    elif cfg.critic_layer_norm:
        net = _layer_norm_mlp(width, list(cfg.critic_hidden), device)
    else:
        net = _mlp(1, list(cfg.critic_hidden), device, width)
    return ValueOperator(QNet(net), in_keys=[S.OBS_KEY, S.ACTION_KEY])


def _target_entropy(cfg: OffPolicyConfig) -> float | str:
    return "auto" if cfg.target_entropy is None else float(cfg.target_entropy)


def make_loss(algo: str, actor: ProbabilisticActor, qvalue: ValueOperator, cfg: OffPolicyConfig) -> LossModule:
    """TorchRL's loss of ``algo`` over ``actor`` and ``cfg.num_critics`` copies of ``qvalue``, with a TD(0) target
    (n-step returns come from the replay buffer, whose ``steps_to_next_obs`` the estimator reads)."""
    common = {"num_qvalue_nets": cfg.num_critics, "loss_function": cfg.loss_function}
    entropy = {"alpha_init": cfg.alpha_init, "target_entropy": _target_entropy(cfg)}
    if algo == "sac":
        loss = SACLoss(actor, qvalue, **common, **entropy, delay_qvalue=True)
    elif algo == "redq":
        loss = REDQLoss(actor, qvalue, **common, **entropy, sub_sample_len=cfg.redq_subsample, delay_qvalue=True)
    elif algo == "crossq":
        loss = CrossQLoss(actor, qvalue, **common, **entropy)
    elif algo in DETERMINISTIC:
        device = next(actor.parameters()).device
        kind, extra = (TD3Loss, {}) if algo == "td3" else (TD3BCLoss, {"alpha": cfg.bc_alpha})
        loss = kind(deterministic_actor(actor), qvalue, **common, action_spec=S.action_spec(torch.Size([]), device),
                    policy_noise=cfg.policy_noise, noise_clip=cfg.noise_clip, delay_actor=True, delay_qvalue=True,
                    **extra)
    else:
        raise ValueError(f"algo must be one of {', '.join(OFF_POLICY)} here, got {algo!r}")
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    return loss


def exploration_policy(algo: str, actor: ProbabilisticActor, cfg: OffPolicyConfig) -> TensorDictModule:
    """What collects: the stochastic actor (sac, crossq, redq), or TD3's deterministic action plus Gaussian noise of
    std ``exploration_noise``, clipped to the currents' bounds."""
    if algo not in DETERMINISTIC:
        return actor
    device = next(actor.parameters()).device
    noise = AdditiveGaussianModule(spec=S.action_spec(torch.Size([]), device), sigma_init=float(cfg.exploration_noise),
                                   sigma_end=float(cfg.exploration_noise), annealing_num_steps=1, device=device)
    return TensorDictSequential(deterministic_actor(actor), noise)


def target_updater(algo: str, loss: LossModule, cfg: OffPolicyConfig) -> SoftUpdate | None:
    """Polyak averaging of the target networks (None for CrossQ, which has none)."""
    return SoftUpdate(loss, tau=cfg.tau) if algo in TARGET_LEARNERS else None


def parameter_groups(algo: str, loss: LossModule) -> dict[str, list[nn.Parameter]]:
    """The loss's trainable tensors by role: ``actor``, ``critic`` and (sac, crossq, redq) ``alpha``."""
    groups = {"actor": list(loss.actor_network_params.values(True, True)),
              "critic": list(loss.qvalue_network_params.values(True, True))}
    if algo in ENTROPY_LEARNERS and isinstance(loss.log_alpha, nn.Parameter):
        groups["alpha"] = [loss.log_alpha]
    return groups


def make_optimizer(algo: str, loss: LossModule, cfg: OffPolicyConfig) -> torch.optim.Adam:
    """One Adam with a parameter group per role (the alpha group at ``alpha_lr``); groups keep their order, so a
    checkpoint's optimiser state loads back into a learner of the same ``algo``."""
    groups = parameter_groups(algo, loss)
    return torch.optim.Adam([{"params": ps, "lr": _group_lr(cfg, name), "name": name} for name, ps in groups.items()],
                            betas=(cfg.adam_beta1, 0.999))


def _group_lr(cfg: OffPolicyConfig, name: str) -> float:
    """The configured rate of a parameter group: ``alpha_lr``, ``actor_lr`` (when set) or ``lr``."""
    if name == "alpha":
        return cfg.alpha_lr
    return cfg.actor_lr if name == "actor" and cfg.actor_lr is not None else cfg.lr


def set_lr(optim: torch.optim.Optimizer, cfg: OffPolicyConfig, fraction: float) -> None:
    """Every group at ``fraction`` of its configured rate (``anneal_lr``: 1 - frames / total_frames)."""
    for group in optim.param_groups:
        group["lr"] = _group_lr(cfg, group.get("name")) * fraction


def make_update(algo: str, loss: LossModule, optim: torch.optim.Optimizer, cfg: OffPolicyConfig,
                anchor: list[tuple[torch.Tensor, torch.Tensor]] | None = None):
    """``update(sample, step, critic_only=False) -> dict``: one gradient step on a sampled minibatch. The critics
    step every time; the actor (and, for TD3, the targets) every ``policy_delay``-th step unless ``critic_only``; the
    entropy coefficient with the actor. ``anchor`` (pairs of an actor weight and its starting value, filled by the
    caller once the start is loaded): the actor's loss adds ``actor_anchor`` x their squared distance (L2-SP)."""
    updater = target_updater(algo, loss, cfg)

    def update(sample, step: int, critic_only: bool = False) -> dict:
        actor_step = step % cfg.policy_delay == 0 and not critic_only
        optim.zero_grad(set_to_none=True)
        if algo in DETERMINISTIC:
            out = _td3_losses(loss, sample, actor_step)
        else:
            out = loss(sample)
        total = out["loss_qvalue"]
        if actor_step:
            if anchor and cfg.actor_anchor:
                out["loss_anchor"] = cfg.actor_anchor * sum(((w - w0) ** 2).sum() for w, w0 in anchor)
                total = total + out["loss_anchor"]
            total = total + out["loss_actor"] + (out["loss_alpha"] if "loss_alpha" in out.keys() else 0.0)  # noqa: SIM118 - a TensorDict
        total.backward()  # the targets are computed without gradients: a critic step leaves the actor's grads None
        optim.step()  # and Adam leaves a tensor without a gradient as it is
        if updater is not None and (actor_step or critic_only or algo not in DETERMINISTIC):
            updater.step()
        return {k: out[k].item() for k in ("loss_qvalue", "loss_actor", "loss_anchor", "alpha", "entropy")
                if k in out.keys()}  # noqa: SIM118 - a TensorDict

    return update


def _td3_losses(loss: TD3Loss | TD3BCLoss, sample, actor_step: bool) -> dict:
    """TD3's (or TD3+BC's) critic loss, and its actor loss on the steps that train the actor."""
    critic = loss.value_loss if isinstance(loss, TD3Loss) else loss.qvalue_loss
    out = {"loss_qvalue": critic(sample)[0]}
    if actor_step:
        out["loss_actor"] = loss.actor_loss(sample)[0]
    return out
