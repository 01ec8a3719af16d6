"""PPO for the microbot spec with TorchRL's own pieces (ClipPPOLoss, GAE, Collector).

Networks follow the paper: separate actor and critic MLPs 6 -> 128 -> 256 -> 256 -> 128 -> out with ReLU.
The actor outputs the mean of a TanhNormal (actions bounded in [-1, 1]) with a state-independent log-std
(SB3's default, init 0). Defaults equal the paper's Stable-Baselines3 settings where they carry over to
batched envs (lr 3e-4, 10 epochs, γ 0.99, λ 0.95, clip 0.2, max grad norm 0.5, advantage normalisation,
no entropy bonus, value coefficient 0.5).

With ``env.obs.critic_terms`` the critic reads ``critic_observation`` (the policy's observation and what only the
critic may see, e.g. the plant's true parameters: ``microbot.curriculum.observations``), the actor ``observation``
as always; GAE and the update read the critic's key from the batch (``learn_keys``).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict.nn import CudaGraphModule, TensorDictModule
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from microbot import config
from microbot import spec as S

OBS_DIM = 6  # the microbot observation; observation extensions (microbot.curriculum.observations) make it larger


@dataclass
class PPOConfig:
    lr: float = config.bounded(3e-4, gt=0)  # Adam's step size
    epochs: int = config.bounded(10, gt=0)  # passes over each batch
    gamma: float = config.bounded(0.99, ge=0, le=1)  # discount per control step
    lmbda: float = config.bounded(0.95, ge=0, le=1)  # GAE's lambda
    clip_epsilon: float = config.bounded(0.2, gt=0)
    max_grad_norm: float = config.bounded(0.5, gt=0)
    entropy_coef: float = 0.0
    critic_coef: float = 0.5
    log_std_init: float = 0.0
    rollout_steps: int = config.bounded(64, gt=0)  # steps per world per batch (frames_per_batch: × num_worlds)
    minibatch_size: int = config.bounded(4096, gt=0)  # frames
    total_frames: int = config.bounded(1_000_000, gt=0)
    hidden: list[int] = field(default_factory=lambda: [128, 256, 256, 128])
    cudagraph: bool = True  # on CUDA, replay each minibatch update (loss, backward, clip, Adam) as one CUDA graph
    anneal_lr: bool = False  # lr falls linearly from ``lr`` to 0 over ``total_frames`` (CleanRL's anneal_lr)
    # frames collected with the actor held fixed to fit a critic that starts afresh (``init_from`` a policy without
    # one, e.g. a zoo entry), before PPO updates the actor: a random critic's advantages would first undo what the
    # actor knows. On the rig they are collected in the policy's own simulated world, costing no rig time.
    critic_warmup_frames: int = config.bounded(0, ge=0)
    # PPO with ``init_from``: the policy's log-std (natural log of the action std, per coil, in units of I_max) set to
    # this before training; None keeps the start's. A precise policy ends near std 0.02, which explores too little
    # for PPO to learn what a new plant (delays, a weaker MR) asks of it.
    init_log_std: float | None = None
    tf32: bool = True  # on CUDA, float32 matmuls in TF32 (10-bit mantissa) on the tensor cores

    def __post_init__(self) -> None:
        config.check_bounds(self)
        if any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden sizes must be >= 1, got {self.hidden}")


class GaussianHead(nn.Module):
    """Mean from the network, std from a learned state-independent log-std (one per action)."""

    def __init__(self, net: nn.Module, action_dim: int, log_std_init: float):
        super().__init__()
        self.net = net
        self.log_std = nn.Parameter(torch.full((action_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.net(obs)
        return loc, self.log_std.exp().expand_as(loc)


def _mlp(out: int, hidden: list[int], device, in_features: int = OBS_DIM) -> MLP:
    if int(in_features) != in_features or in_features < 1:
        raise ValueError(f"in_features (observation size) must be a positive integer, got {in_features}")
    return MLP(in_features=int(in_features), out_features=out, num_cells=list(hidden), activation_class=nn.ReLU,
               device=device)


def make_actor(cfg: PPOConfig, device: torch.device | str = "cpu", in_features: int = OBS_DIM) -> ProbabilisticActor:
    """The actor; ``in_features`` = the env's ``observation_spec["observation"].shape[-1]``."""
    net = _mlp(S.NUM_COILS, cfg.hidden, device, in_features)
    head = TensorDictModule(GaussianHead(net, S.NUM_COILS, cfg.log_std_init).to(device),
                            in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        head, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
        # bounds as tensors on the actor's device: a CUDA-graph capture cannot copy Python floats to the GPU.
        # ``.to()`` does not move them: build the actor on its device (make_actor(cfg, device)) instead.
        distribution_kwargs={"low": torch.tensor(-1.0, device=device), "high": torch.tensor(1.0, device=device)},
        return_log_prob=True,
        spec=S.action_spec(torch.Size([]), device),
    )


def set_log_std(actor: ProbabilisticActor, value: float) -> None:
    """Set the actor's log-std (the natural log of the pre-tanh action std, every coil) to ``value``."""
    heads = [m for m in actor.modules() if isinstance(m, GaussianHead)]
    if len(heads) != 1:
        raise ValueError(f"set_log_std: the actor has {len(heads)} Gaussian heads, not one")
    with torch.no_grad():
        heads[0].log_std.fill_(float(value))


def make_critic(cfg: PPOConfig, device: torch.device | str = "cpu", in_features: int = OBS_DIM,
                in_key: str = S.OBS_KEY) -> ValueOperator:
    """The critic over ``in_key``, ``in_features`` floats: the policy's ``observation``, or (an asymmetric
    actor-critic, ``env.obs.critic_terms``) ``critic_observation``, which adds what only the critic may see."""
    return ValueOperator(_mlp(1, cfg.hidden, device, in_features), in_keys=[in_key])


LEARN_KEYS = ("observation", "action", "action_log_prob", "advantage", "value_target")  # what the loss reads


def learn_keys(critic: ValueOperator | None) -> tuple:
    """``LEARN_KEYS`` and whatever else ``critic`` reads (``critic_observation``); None: ``LEARN_KEYS``."""
    return tuple(dict.fromkeys((*LEARN_KEYS, *(critic.in_keys if critic is not None else ()))))


def make_optimizer(loss: ClipPPOLoss, cfg: PPOConfig, device: torch.device | str) -> torch.optim.Adam:
    """Adam over the loss's parameters; on CUDA the fused kernel (and capturable when ``cfg.cudagraph``)."""
    cuda = torch.device(device).type == "cuda"
    extra = {"fused": True, "capturable": cfg.cudagraph} if cuda else {}
    # A CUDA graph bakes a float lr into the recorded kernels; a tensor lr can still be changed (set_lr).
    lr = torch.tensor(cfg.lr, device=device) if cuda and cfg.cudagraph else cfg.lr
    return torch.optim.Adam(loss.parameters(), lr=lr, **extra)


def annealed_lr(cfg: PPOConfig, frames: int) -> float:
    """The learning rate after ``frames`` of ``cfg.total_frames``: ``cfg.lr``, or linear to 0 with ``anneal_lr``."""
    if not cfg.anneal_lr:
        return cfg.lr
    return cfg.lr * max(1.0 - frames / cfg.total_frames, 0.0)


def set_lr(optim: torch.optim.Optimizer, lr: float) -> None:
    """Set every parameter group's learning rate, in place when it is a tensor (CUDA-graph optimiser)."""
    for group in optim.param_groups:
        if torch.is_tensor(group["lr"]):
            group["lr"].fill_(lr)
        else:
            group["lr"] = lr


def load_optimizer_state(optim: torch.optim.Optimizer, state: dict) -> None:
    """Load a checkpoint's optimiser state but keep this optimiser's own kernel options (fused, capturable) and
    tensor learning rates: a checkpoint from an eager or CPU run would otherwise switch them off, and a CUDA
    graph recorded afterwards would bake a float lr or fail on host-side step counters."""
    keep = [{k: g[k] for k in ("fused", "capturable", "foreach") if k in g} for g in optim.param_groups]
    lrs = [g["lr"] if torch.is_tensor(g["lr"]) else None for g in optim.param_groups]
    optim.load_state_dict(state)
    for group, options, lr in zip(optim.param_groups, keep, lrs):
        group.update(options)
        if lr is not None:
            group["lr"] = lr.fill_(float(group["lr"]))
        elif torch.is_tensor(group["lr"]):  # a graph run's checkpoint in an eager optimiser
            group["lr"] = float(group["lr"])
        if group.get("capturable") or group.get("fused"):
            for p in group["params"]:
                st = optim.state.get(p, {})
                if torch.is_tensor(st.get("step")):
                    st["step"] = st["step"].to(p.device, torch.float32)


def make_update(loss: ClipPPOLoss, optim: torch.optim.Optimizer, cfg: PPOConfig, device: torch.device | str,
                average_grads: Callable[[torch.Tensor], object] | None = None):
    """``update(minibatch) -> (loss_objective, loss_critic)``: one clipped-PPO gradient step (detached losses).

    With ``cfg.cudagraph`` on a CUDA device the step is recorded once as a CUDA graph (tensordict's
    ``CudaGraphModule``) and replayed, which removes the per-kernel launch cost that bounds small minibatches;
    the minibatch shape must then stay constant (``train`` drops the remainder of each epoch).

    ``average_grads(flat)`` (several ranks: an all-reduce that averages ``flat`` in place) runs between the backward
    pass and the gradient clipping, on one buffer that holds every gradient (each ``p.grad`` is a view of it, as
    DDP's ``gradient_as_bucket_view``). It runs eagerly, outside the CUDA graphs: the step is then two graphs, the
    loss and backward pass, and the clipping and Adam step, so the collective keeps its timeout and error handling.
    """
    params = list(loss.parameters())
    if average_grads is not None:
        return _sharded_update(loss, optim, cfg, device, params, average_grads)

    def update(sample):
        optim.zero_grad(set_to_none=True)
        losses = _backward(loss, sample)
        torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
        optim.step()
        return losses

    if cfg.cudagraph and torch.device(device).type == "cuda":
        return CudaGraphModule(update, warmup=3, device=torch.device(device))
    return update


def _backward(loss: ClipPPOLoss, sample) -> tuple[torch.Tensor, torch.Tensor]:
    """The backward pass of the summed PPO losses; returns (loss_objective, loss_critic), detached."""
    out = loss(sample)
    total = out["loss_objective"] + out["loss_critic"]
    if "loss_entropy" in out.keys():  # noqa: SIM118 - a TensorDict's key check
        total = total + out["loss_entropy"]
    total.backward()
    return out["loss_objective"].detach(), out["loss_critic"].detach()


def _sharded_update(loss, optim, cfg: PPOConfig, device, params: list[nn.Parameter], average_grads):
    """``make_update`` with ``average_grads`` between backward and clipping (see there)."""
    flat = torch.zeros(sum(p.numel() for p in params), device=device)
    offset = 0
    for p in params:
        p.grad = flat[offset : offset + p.numel()].view_as(p)  # backward accumulates into these views in place
        offset += p.numel()

    def backward(sample):
        flat.zero_()
        return _backward(loss, sample)

    def step():
        torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
        optim.step()

    if cfg.cudagraph and torch.device(device).type == "cuda":
        backward = CudaGraphModule(backward, warmup=3, device=torch.device(device))
        step = CudaGraphModule(step, warmup=3, device=torch.device(device))

    def update(sample):
        objective, critic = backward(sample)
        average_grads(flat)
        step()
        return objective, critic

    update.grads = flat  # the buffer the all-reduce averages
    return update


def make_loss(actor: ProbabilisticActor, critic: ValueOperator, cfg: PPOConfig,
              normalize_advantage: bool = True) -> tuple[ClipPPOLoss, GAE]:
    """ClipPPOLoss (advantages standardised per minibatch unless ``normalize_advantage`` is False: several ranks
    standardise them with the whole minibatch's statistics in ``learn`` instead) and GAE."""
    loss = ClipPPOLoss(
        actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_bonus=cfg.entropy_coef > 0,
        entropy_coeff=cfg.entropy_coef if cfg.entropy_coef > 0 else None, critic_coeff=cfg.critic_coef,
        loss_critic_type="l2", normalize_advantage=normalize_advantage,
    ).to(next(actor.parameters()).device)  # its coefficient buffers too, so a CUDA graph reads no host memory
    gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=critic, average_gae=False)
    return loss, gae


def standardize_across(adv: torch.Tensor, all_sum: Callable[[torch.Tensor], object]) -> torch.Tensor:
    """Each row of ``adv`` (minibatches, frames, 1), this rank's shard of a minibatch, standardised with the mean and
    (unbiased) std of the whole minibatch, every rank's shard together, as ClipPPOLoss standardises one minibatch
    (``all_sum`` sums a tensor over the ranks in place; two passes, so no precision is lost to cancellation)."""
    k = adv.shape[0]
    stats = torch.stack([adv.reshape(k, -1).sum(1), torch.full((k,), adv[0].numel(), dtype=adv.dtype,
                                                                   device=adv.device)])
    all_sum(stats)
    mean = (stats[0] / stats[1]).reshape(k, 1, 1)
    square = (adv - mean).pow(2).reshape(k, -1).sum(1)
    all_sum(square)
    std = (square / (stats[1] - 1)).sqrt().clamp_min(torch.finfo(torch.float).resolution).reshape(k, 1, 1)
    return (adv - mean) / std


def learn(batch, gae: GAE, update, p: PPOConfig, all_sum: Callable[[torch.Tensor], object] | None = None) -> dict:
    """GAE over the batch, then ``p.epochs`` passes of shuffled minibatches of ``p.minibatch_size`` frames.

    Only the keys the loss reads are gathered per minibatch (``learn_keys``: ``LEARN_KEYS`` and the critic's input),
    and every minibatch has the same
    size (the remainder of each shuffle is left for the next epoch's), so a CUDA-graph ``update`` can replay it.
    Returns the mean losses and the policy's mean action std (``action_std``).

    With ``all_sum`` (several ranks; it sums a tensor over them in place) ``batch`` is this rank's share and
    ``p.minibatch_size`` its shard of each minibatch: the advantages are standardised with the statistics of the
    whole minibatch (:func:`standardize_across`; the loss must not standardise again) and the returned numbers are
    the ranks' means.
    """
    with torch.no_grad():
        gae(batch)
    flat = batch.select(*learn_keys(getattr(gae, "value_network", None))).reshape(-1)
    n = flat.shape[0]
    mb = min(p.minibatch_size, n)
    objective = critic = 0.0
    count = 0
    for _ in range(p.epochs):
        perm = torch.randperm(n, device=flat.device)
        k = n // mb
        if all_sum is not None:
            with torch.no_grad():
                adv = standardize_across(flat["advantage"][perm[: k * mb].reshape(k, mb)], all_sum)
        for j in range(k):
            sample = flat[perm[j * mb : (j + 1) * mb]]
            if all_sum is not None:
                sample.set("advantage", adv[j])
            lo, lc = update(sample)
            objective, critic = objective + lo, critic + lc
            count += 1
    has_scale = "scale" in batch.keys()  # noqa: SIM118 - a TensorDict's key check
    means = [objective / count, critic / count, batch["scale"].mean() if has_scale else float("nan")]
    if all_sum is not None:
        ranks = torch.stack([torch.as_tensor(v, dtype=torch.float32, device=flat.device) for v in [*means, 1.0]])
        all_sum(ranks)
        means = list(ranks[:3] / ranks[3])
    return {"loss_objective": float(means[0]), "loss_critic": float(means[1]), "action_std": float(means[2])}


def fit_critic(batch, gae: GAE, critic: ValueOperator, optim: torch.optim.Optimizer, p: PPOConfig) -> float:
    """``p.epochs`` passes of the critic alone over ``batch`` (collected by a fixed actor): each pass recomputes the
    GAE value targets with the current critic, then shuffled minibatches of ``p.minibatch_size`` frames take one
    Adam step each on the squared error. ``optim`` holds the critic's parameters only. Returns the last pass's mean
    squared error."""
    params = list(critic.parameters())
    mse = float("nan")
    for _ in range(p.epochs):
        with torch.no_grad():
            gae(batch)
        flat = batch.select(*critic.in_keys, "value_target").reshape(-1)
        n = flat.shape[0]
        mb = min(p.minibatch_size, n)
        perm = torch.randperm(n, device=flat.device)
        total = 0.0
        for j in range(n // mb):
            sample = flat[perm[j * mb:(j + 1) * mb]].clone()
            optim.zero_grad(set_to_none=True)
            err = (critic(sample)["state_value"] - sample["value_target"]).pow(2).mean()
            err.backward()
            torch.nn.utils.clip_grad_norm_(params, p.max_grad_norm)
            optim.step()
            total += float(err.detach())
        mse = total / max(n // mb, 1)
    return mse
