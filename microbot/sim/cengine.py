"""``MujocoSim``: W worlds of the workspace on MuJoCo's C engine (``mujoco.batch.Batch``, a thread pool over the
worlds), the CPU backend.

MuJoCo-Warp on a CPU launches each of its many kernels from the host, so a control step costs tens of
milliseconds almost whatever the number of worlds; the C engine steps this scene (one free body, six planes) in
microseconds per world. Each physics step here is: the worlds' float64 state copied into float32 Warp arrays, the
same magnetic wrench kernel as on MuJoCo-Warp (``microbot.sim.kernels``, on Warp's CPU device), its force and
torque written to the worlds' ``xfrc_applied``, then one ``mj_step`` of every world on the batch's threads. The
per-world drag (joint damping) and friction are per-simulation model fields of the batch. ``qpos``/``qvel`` are
float64 torch views of the batch's state rows (MuJoCo-Warp's are float32).
"""
from __future__ import annotations

import os

import mujoco
import numpy as np
import torch
import warp as wp
from mujoco.batch import Batch

from microbot.magnetics.base import FieldModel
from microbot.sim.base import SimBase
from microbot.sim.config import SimConfig

THREADS_ENV = "MICROBOT_MUJOCO_THREADS"


def default_threads() -> int:
    """Threads of the batch: ``$MICROBOT_MUJOCO_THREADS``, else the CPUs this process may run on."""
    if os.environ.get(THREADS_ENV):
        return max(1, int(os.environ[THREADS_ENV]))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class MujocoSim(SimBase):
    """W worlds of one MR in the container on MuJoCo's C engine (CPU only)."""

    backend = "mujoco"

    def __init__(self, num_worlds: int, field_model: FieldModel, config: SimConfig | None = None,
                 device: str | torch.device = "cpu", threads: int | None = None):
        if torch.device(device).type != "cpu":
            raise ValueError(f"the mujoco backend runs on the CPU, not {device}: use env.device=cpu, or the warp "
                             "backend on a GPU")
        self.threads = threads or default_threads()
        super().__init__(num_worlds, field_model, config, device)

    def _build(self) -> None:
        W, m = self.num_worlds, self.mjm
        self.batch = Batch(m, W, nthread=min(self.threads, W))
        self.qpos = torch.from_numpy(self.batch.bind("qpos"))  # (W, nq) float64, live views of the state rows
        self.qvel = torch.from_numpy(self.batch.bind("qvel"))
        self.xfrc = torch.from_numpy(self.batch.bind("xfrc_applied"))  # (W, nbody, 6): force N, torque N m
        self.dof_damping = torch.from_numpy(self.batch.expand("dof_damping"))  # (W, nv) per-world model fields
        self.geom_friction = torch.from_numpy(self.batch.expand("geom_friction"))  # (W, ngeom, 3)
        self._qpos32 = wp.zeros((W, m.nq), dtype=wp.float32)
        self._qvel32 = wp.zeros((W, m.nv), dtype=wp.float32)
        self._xfrc32 = wp.zeros((W, m.nbody), dtype=wp.spatial_vector)
        self._qpos32_t, self._qvel32_t = wp.to_torch(self._qpos32), wp.to_torch(self._qvel32)
        self._xfrc32_t = wp.to_torch(self._xfrc32)  # (W, nbody, 6)

    def _set_engine_params(self, damping: torch.Tensor, friction: torch.Tensor) -> None:
        self.dof_damping.copy_(damping)
        self.geom_friction[:, :, 0] = friction[:, None].to(self.geom_friction.dtype)

    def _wrench_now(self) -> None:
        self._qpos32_t.copy_(self.qpos)
        self._qvel32_t.copy_(self.qvel)
        self.launch_wrench(self._qpos32, self._qvel32, self._xfrc32)
        self.xfrc.copy_(self._xfrc32_t)

    def _control_step(self) -> None:
        for _ in range(self.cfg.substeps):
            self._wrench_now()
            self.batch.step()
        self._wrench_now()  # field/force/torque (and xfrc) at the final state, as MuJoCo-Warp's step leaves them

    def _reset_engine(self, mask: torch.Tensor) -> None:
        ids = np.flatnonzero(mask.cpu().numpy())
        if ids.size:
            self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
