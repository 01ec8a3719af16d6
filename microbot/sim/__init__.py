"""Batched simulation of the MR in the workspace, with the magnetic wrench kernel, on two engines behind one
interface: MuJoCo-Warp (``BatchedSim``, the GPU path) and MuJoCo's C engine (``MujocoSim``, the CPU path);
``make_batched_sim`` picks one from ``SimConfig.backend`` and the device."""
from __future__ import annotations

import torch

from microbot.magnetics.base import FieldModel
from microbot.sim.base import SimBase
from microbot.sim.batched import BatchedSim
from microbot.sim.cengine import MujocoSim
from microbot.sim.config import BACKENDS, SimConfig, scene_path
from microbot.sim.flow import FlowConfig
from microbot.sim.physics import MRParams


def make_batched_sim(num_worlds: int, field_model: FieldModel, config: SimConfig | None = None,
                     device: str | torch.device = "cpu") -> SimBase:
    """The batched sim of ``config.backend`` on ``device`` (auto: MuJoCo-Warp on CUDA, the C engine on the CPU)."""
    config = config or SimConfig()
    engine = config.engine(torch.device(device).type)
    cls = MujocoSim if engine == "mujoco" else BatchedSim
    return cls(num_worlds, field_model, config, device=device)


__all__ = ["BACKENDS", "BatchedSim", "FlowConfig", "MRParams", "MujocoSim", "SimBase", "SimConfig",
           "make_batched_sim", "scene_path"]
