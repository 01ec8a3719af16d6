"""``BatchedSim``: W independent worlds of the workspace on MuJoCo-Warp, with the magnetic wrench kernel.

One control step = ``substeps`` x (wrench kernel, ``mujoco_warp.step``); on CUDA the whole control step is
captured once as a CUDA graph and replayed. With a flow (``SimConfig.flow``) the flow velocity at each MR is
evaluated in torch on the device before each control step (held over its substeps) and read by the kernel.
All state is exposed as zero-copy torch views of the Warp arrays, so an env on the same device never copies
to the host. What the backends share (scene, contacts, grid, parameters, resets) is ``microbot.sim.base``.
"""
from __future__ import annotations

import mujoco
import mujoco_warp as mjw
import torch
import warp as wp

from microbot.magnetics.base import FieldModel
from microbot.sim.base import SimBase, axis_from_quat, quat_from_z_axis
from microbot.sim.config import SimConfig

__all__ = ["BatchedSim", "axis_from_quat", "quat_from_z_axis"]

# MuJoCo-Warp's per-world buffers: contacts and constraint rows (microbot.task.memory sizes the worlds with them)
NCONMAX, NJMAX = 16, 64


class BatchedSim(SimBase):
    """W worlds of one MR in the container on MuJoCo-Warp (CUDA, or Warp's CPU device for tests)."""

    backend = "warp"

    def __init__(self, num_worlds: int, field_model: FieldModel, config: SimConfig | None = None,
                 device: str | torch.device = "cpu", cuda_graph: bool = True):
        """``cuda_graph``: on CUDA, replay each control step as one captured graph (False: launch every kernel,
        e.g. to profile them one by one)."""
        self._graph = None
        self._use_graph = cuda_graph
        super().__init__(num_worlds, field_model, config, device)

    def _build(self) -> None:
        W = self.num_worlds
        self.mjw = mjw
        self.m = mjw.put_model(self.mjm, batch_sizes={"dof_damping": W, "geom_friction": W})
        self.d = mjw.put_data(self.mjm, mujoco.MjData(self.mjm), nworld=W, nconmax=NCONMAX, njmax=NJMAX)
        t = wp.to_torch  # zero-copy views
        self.qpos, self.qvel = t(self.d.qpos), t(self.d.qvel)
        self.xfrc = t(self.d.xfrc_applied)
        self.dof_damping = t(self.m.dof_damping)
        self.geom_friction = t(self.m.geom_friction)
        if self.device.type == "cuda" and self._use_graph:
            self._capture()

    def _set_engine_params(self, damping: torch.Tensor, friction: torch.Tensor) -> None:
        self.dof_damping.copy_(damping)
        self.geom_friction[:, :, 0] = friction[:, None]

    def _wrench_now(self) -> None:
        self.launch_wrench(self.d.qpos, self.d.qvel, self.d.xfrc_applied)

    def _physics_steps(self) -> None:
        for _ in range(self.cfg.substeps):
            self._wrench_now()
            self.mjw.step(self.m, self.d)
        self._wrench_now()  # leave field/force/torque (and xfrc) consistent with the final state

    def _capture(self) -> None:
        """CUDA only: compile and allocate with one uncaptured control step, undo it, then capture the graph."""
        self._physics_steps()
        self.mjw.reset_data(self.m, self.d)
        self._currents.zero_()
        with wp.ScopedCapture() as capture:
            self._physics_steps()
        self._graph = capture.graph

    def _control_step(self) -> None:
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            self._physics_steps()

    def _reset_engine(self, mask: torch.Tensor) -> None:
        self.mjw.reset_data(self.m, self.d, reset=wp.from_torch(mask.contiguous()))
