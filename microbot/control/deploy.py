"""The trained actor for deployment: its deterministic action, tanh of the network's mean, without building a
distribution (with the observation builder, ~2x less time per call on one CPU core, benchmarks/inference.py: the
rig loop's budget is one 50-ms period)."""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor

from microbot import spec as S


class MeanAction(nn.Module):
    """``tanh(net(observation))``: the deterministic sample of the actor's TanhNormal on [-1, 1]."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(observation))


def deterministic_actor(actor: ProbabilisticActor) -> TensorDictModule:
    """``observation`` -> ``action``: what ``actor`` does under ``ExplorationType.DETERMINISTIC``, computed directly
    (the actor's bounds are the spec's [-1, 1]; tests/test_ppo_learner.py checks the two agree)."""
    head = actor.module[0].module  # the GaussianHead: its .net gives the TanhNormal's loc
    return TensorDictModule(MeanAction(head.net), in_keys=[S.OBS_KEY], out_keys=[S.ACTION_KEY])
