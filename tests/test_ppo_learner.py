"""The PPO learner: a clipped-PPO step raises the probability of actions with positive advantage, epochs use
fixed-size minibatches, the learning rate anneals linearly when asked, and the CUDA-graph update equals the eager
one and follows a changed learning rate (on a GPU)."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from microbot.control.ppo import (
    PPOConfig,
    annealed_lr,
    learn,
    load_optimizer_state,
    make_actor,
    make_critic,
    make_loss,
    make_optimizer,
    make_update,
    set_lr,
)


def _batch(n: int, actor, device="cpu") -> TensorDict:
    g = torch.Generator().manual_seed(0)
    obs = (torch.rand(n, 6, generator=g) * 2 - 1).to(device)
    td = TensorDict({"observation": obs}, [n], device=device)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):  # sampled, as the collector does
        actor(td)
    adv = torch.where(td["action"][:, 0:1] > 0, 1.0, -1.0)  # reward pushing coil 1 positive
    td.set("advantage", adv)
    td.set("value_target", torch.zeros(n, 1, device=device))
    return td


def _log_prob(actor, td) -> torch.Tensor:
    return actor.get_dist(td.select("observation").clone()).log_prob(td["action"])


def test_update_raises_probability_of_advantaged_actions():
    cfg = PPOConfig(lr=1e-3, minibatch_size=256)
    actor, critic = make_actor(cfg), make_critic(cfg)
    loss = make_loss(actor, critic, cfg)[0]
    update = make_update(loss, make_optimizer(loss, cfg, "cpu"), cfg, "cpu")
    td = _batch(256, actor)
    before = _log_prob(actor, td).detach()
    for _ in range(5):
        lo, lc = update(td)
        assert torch.isfinite(lo) and torch.isfinite(lc) and not lo.requires_grad
    change = _log_prob(actor, td).detach() - before
    good = td["advantage"][:, 0] > 0
    assert change[good].mean() > 0 > change[~good].mean()


def test_learn_uses_fixed_size_minibatches():
    cfg = PPOConfig(minibatch_size=96, epochs=3)
    actor = make_actor(cfg)
    td = _batch(250, actor)
    sizes = []

    def update(sample):
        sizes.append(sample.shape[0])
        assert set(sample.keys()) == {"observation", "action", "action_log_prob", "advantage", "value_target"}
        return torch.tensor(0.0), torch.tensor(0.0)

    out = learn(td, lambda b: b, update, cfg)
    assert sizes == [96] * 6  # 2 full minibatches of 96 per epoch (the 58-frame remainder is dropped), 3 epochs
    assert out["loss_objective"] == 0.0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cudagraph_update_equals_eager():
    results = []
    for graph in (False, True):
        torch.manual_seed(0)
        cfg = PPOConfig(minibatch_size=512, cudagraph=graph)
        actor, critic = make_actor(cfg, "cuda"), make_critic(cfg, "cuda")
        loss = make_loss(actor, critic, cfg)[0]
        update = make_update(loss, make_optimizer(loss, cfg, "cuda"), cfg, "cuda")
        td = _batch(512, actor, "cuda")
        for _ in range(6):  # warm-up, capture, replays
            update(td)
        results.append(torch.cat([p.detach().flatten() for p in loss.parameters()]))
    assert torch.allclose(results[0], results[1], rtol=1e-4, atol=1e-6)


def test_annealed_lr_is_linear_to_zero_and_constant_without_annealing():
    on = PPOConfig(lr=1e-3, total_frames=1000, anneal_lr=True)
    assert [annealed_lr(on, f) for f in (0, 250, 1000, 1500)] == pytest.approx([1e-3, 7.5e-4, 0.0, 0.0])
    assert annealed_lr(PPOConfig(lr=1e-3, total_frames=1000), 900) == 1e-3


def _params_after_zero_lr_step(device: str, graph: bool) -> tuple[torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    cfg = PPOConfig(minibatch_size=256, cudagraph=graph)
    actor, critic = make_actor(cfg, device), make_critic(cfg, device)
    loss = make_loss(actor, critic, cfg)[0]
    optim = make_optimizer(loss, cfg, device)
    update = make_update(loss, optim, cfg, device)
    td = _batch(256, actor, device)
    for _ in range(4):  # with a CUDA graph: warm-up, capture and replay before the lr changes
        update(td)
    flat = lambda: torch.cat([p.detach().flatten() for p in loss.parameters()])
    before = flat().clone()
    set_lr(optim, 0.0)
    update(td)
    return before, flat()


def test_loading_an_eager_checkpoint_keeps_the_graph_optimisers_options():
    """A CUDA-graph optimiser (capturable, tensor lr) resumed from an eager run's state stays capturable and keeps
    its tensor lr, now holding the checkpoint's value, so annealing still reaches a graph recorded later."""
    p = [torch.nn.Parameter(torch.zeros(3))]
    eager = torch.optim.Adam(p, lr=7e-4)
    p[0].grad = torch.ones(3)
    eager.step()
    optim = torch.optim.Adam(p, lr=torch.tensor(1e-3), capturable=True)
    lr_tensor = optim.param_groups[0]["lr"]
    load_optimizer_state(optim, eager.state_dict())
    group = optim.param_groups[0]
    assert group["capturable"] and group["lr"] is lr_tensor and float(lr_tensor) == pytest.approx(7e-4)
    assert torch.equal(optim.state[p[0]]["exp_avg"], eager.state[p[0]]["exp_avg"])
    set_lr(optim, 2e-4)
    assert float(lr_tensor) == pytest.approx(2e-4)
    back = torch.optim.Adam(p, lr=1e-3)  # and a graph run's state in an eager optimiser gets a float lr
    load_optimizer_state(back, optim.state_dict())
    assert not torch.is_tensor(back.param_groups[0]["lr"]) and back.param_groups[0]["lr"] == pytest.approx(2e-4)


def test_set_lr_zero_stops_parameter_updates():
    before, after = _params_after_zero_lr_step("cpu", graph=False)
    assert torch.equal(before, after)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_set_lr_reaches_the_cudagraph_update():
    before, after = _params_after_zero_lr_step("cuda", graph=True)
    assert torch.equal(before, after)


def _weights_after_updates(device: str, graph: bool, average_grads=None, calls: int = 6) -> torch.Tensor:
    torch.manual_seed(0)
    cfg = PPOConfig(minibatch_size=256, cudagraph=graph)
    actor, critic = make_actor(cfg, device), make_critic(cfg, device)
    loss = make_loss(actor, critic, cfg)[0]
    update = make_update(loss, make_optimizer(loss, cfg, device), cfg, device, average_grads=average_grads)
    td = _batch(256, actor, device)
    for _ in range(calls):  # with a CUDA graph: warm-up, capture, replays
        update(td)
    return torch.cat([p.detach().flatten() for p in loss.parameters()])


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs CUDA"))])
def test_the_update_with_a_gradient_all_reduce_between_backward_and_step(device):
    """The update of several ranks (``average_grads`` runs eagerly between the backward pass and the clipped Adam
    step, two CUDA graphs on a GPU) equals the plain update when the all-reduce changes nothing, and the step reads
    what the all-reduce wrote: zeroed gradients leave every weight as it was."""
    plain = _weights_after_updates(device, graph=False)
    for graph in (False, True) if device == "cuda" else (False,):
        same = _weights_after_updates(device, graph, average_grads=lambda g: g)
        assert torch.allclose(same, plain, rtol=1e-4, atol=1e-6)
        torch.manual_seed(0)
        initial = torch.cat([p.detach().flatten() for p in (*make_actor(PPOConfig(), device).parameters(),
                                                             *make_critic(PPOConfig(), device).parameters())])
        zeroed = _weights_after_updates(device, graph, average_grads=lambda g: g.zero_())
        assert torch.equal(zeroed, initial)


def test_deterministic_actor_equals_the_actors_deterministic_action():
    from microbot.control.deploy import deterministic_actor

    actor = make_actor(PPOConfig(hidden=[32, 32]), in_features=9)
    with torch.no_grad():
        for p in actor.parameters():
            p.normal_(0, 0.5)  # large weights: actions near the bounds, where tanh saturates
    td = TensorDict({"observation": torch.rand(64, 9) * 2 - 1}, [64])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = actor(td.clone())["action"]
        got = deterministic_actor(actor)(td.clone())["action"]
    assert torch.allclose(got, want, atol=1e-6) and want.abs().max() > 0.9


def _asymmetric_batch(w: int, t: int, actor, device="cpu") -> TensorDict:
    """A collected-like batch [w, t] with a 6-float observation and a 17-float critic_observation (root and next)."""
    g = torch.Generator().manual_seed(1)
    obs = (torch.rand(w, t, 6, generator=g) * 2 - 1).to(device)
    plant = (torch.rand(w, 1, 11, generator=g) - 0.5).expand(w, t, 11).to(device)
    crit = torch.cat([obs, plant], -1)
    done = torch.zeros(w, t, 1, dtype=torch.bool, device=device)
    td = TensorDict({"observation": obs, "critic_observation": crit,
                     "next": {"observation": obs.roll(-1, 1), "critic_observation": crit.roll(-1, 1),
                              "reward": plant[..., :1].clone(), "done": done, "terminated": done.clone()}},
                    [w, t], device=device)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
    return td


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs CUDA"))])
def test_an_asymmetric_critic_reads_the_critic_observation_in_gae_and_the_update(device):
    """A critic over ``critic_observation`` (the policy's 6 floats and 11 privileged ones): GAE reads it at the step
    and in ``next``, every minibatch carries it (with a CUDA graph on the GPU), and the critic learns from it."""
    from microbot.control.ppo import learn_keys

    cfg = PPOConfig(minibatch_size=64, epochs=2, lr=1e-3)
    actor, critic = make_actor(cfg, device), make_critic(cfg, device, 17, "critic_observation")
    assert learn_keys(critic) == ("observation", "action", "action_log_prob", "advantage", "value_target",
                                  "critic_observation")
    loss, gae = make_loss(actor, critic, cfg)
    seen = []
    inner = make_update(loss, make_optimizer(loss, cfg, device), cfg, device)

    def update(sample):
        seen.append(set(sample.keys()))
        return inner(sample)

    first = critic.module[0].weight.detach().clone()
    batch = _asymmetric_batch(8, 16, actor, device)
    with torch.no_grad():
        gae(batch)
        assert torch.allclose(batch["state_value"], critic.module(batch["critic_observation"]))
    out = learn(batch, gae, update, cfg)
    assert all("critic_observation" in keys for keys in seen) and len(seen) == 4
    assert torch.isfinite(torch.tensor(out["loss_critic"]))
    assert not torch.equal(critic.module[0].weight[:, 6:], first[:, 6:])  # the privileged inputs carry gradient
