"""What both physics backends share: the scene compiled for the configured MR, its contacts, the baked field grid,
the per-world parameters, the magnetic wrench kernel's inputs, resets and the state views.

A backend (``microbot.sim.batched.BatchedSim`` on MuJoCo-Warp, ``microbot.sim.cengine.MujocoSim`` on MuJoCo's C
engine) adds the engine: its worlds, how their parameters are written, and a control step of ``substeps`` x
(wrench kernel, physics step). The wrench is the same Warp kernel (``microbot.sim.kernels``) on both, launched on
the backend's device before every physics step, so both apply the same force and torque at the same point.
"""
from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path

import mujoco
import numpy as np
import torch
import warp as wp

from microbot.magnetics.base import FieldModel
from microbot.magnetics.grid import FieldGrid
from microbot.sim import kernels
from microbot.sim.config import SimConfig
from microbot.sim.flow import DuctFlow

CONTACT_MARGIN = 1e-6  # m, see SimBase._set_contact_softness


def has_cuda_driver() -> bool:
    """Whether this machine has an NVIDIA driver for Warp to load (``libcuda``; on other systems: assumed so)."""
    if not sys.platform.startswith("linux"):
        return True
    for name in ("libcuda.so.1", "libcuda.so"):
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def init_warp() -> None:
    """``wp.init()``; on a machine without an NVIDIA driver, without the line Warp prints there ("Warp CUDA
    warning: Could not find or load the NVIDIA CUDA driver"): Warp then runs on the CPU, as microbot asks it to.
    Warp writes that line from C to the process's stderr, so stderr is pointed at /dev/null while it starts."""
    wp.config.quiet = True  # no banner, no per-module load lines
    wp.config.log_level = max(wp.config.log_level, getattr(wp, "LOG_WARNING", wp.config.log_level))
    if has_cuda_driver():
        wp.init()
        return
    sys.stderr.flush()
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def warp_device(device: torch.device) -> str:
    return "cpu" if device.type == "cpu" else f"cuda:{device.index or 0}"


def plane_box(mjm: mujoco.MjModel, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` (m): the box of the scene's planes (floor, walls, oil surface) widened by ``margin`` (m), which
    the field grid covers."""
    pos = mjm.geom_pos[mjm.geom_type == mujoco.mjtGeom.mjGEOM_PLANE]
    return pos.min(0) - margin, pos.max(0) + margin


class SimBase:
    """W worlds of one MR in the container, driven by 8 coil currents per world (a backend adds the engine)."""

    backend = ""

    def __init__(self, num_worlds: int, field_model: FieldModel, config: SimConfig | None = None,
                 device: str | torch.device = "cpu"):
        if num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {num_worlds}")
        self.cfg = config or SimConfig()
        self.num_worlds = int(num_worlds)
        self.device = torch.device(device)
        if self.device.type == "cuda" and self.device.index is None:
            self.device = torch.device("cuda", torch.cuda.current_device())
        self.wp_device = warp_device(self.device)
        init_warp()
        self.mjm = self._load_model()
        self.floor_z = self.floor_height(self.mjm)  # m
        self.body = mujoco.mj_name2id(self.mjm, mujoco.mjtObj.mjOBJ_BODY, "mr")
        self.geom = mujoco.mj_name2id(self.mjm, mujoco.mjtObj.mjOBJ_GEOM, "mr")
        self.grid = self._bake_grid(field_model)
        self.num_coils = self.grid.num_coils
        with wp.ScopedDevice(self.wp_device):
            self._allocate()
            self._build()
            self.apply_params()

    # --- construction -----------------------------------------------------------------------------------
    def _load_model(self) -> mujoco.MjModel:
        mjm = self._compile_scene(Path(self.cfg.scene_file))
        mjm.opt.timestep = self.cfg.physics_dt
        mjm.opt.density = 0.0
        mjm.opt.viscosity = 0.0
        mjm.opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        if self.cfg.solver_iterations is not None:
            mjm.opt.iterations = self.cfg.solver_iterations
        if self.cfg.ls_iterations is not None:
            mjm.opt.ls_iterations = self.cfg.ls_iterations
        self._set_contact_softness(mjm)
        if not self.cfg.wall_contacts:
            self._drop_walls(mjm)
        return mjm

    def _compile_scene(self, path: Path) -> mujoco.MjModel:
        """The scene with its ``mr`` cylinder sized and weighted as ``cfg.mr`` (the MJCF's own values are the
        default MR's; a recipe's ``env.mr`` changes them before MuJoCo compiles, so mass, inertia, bounding volumes
        and contacts all agree)."""
        mr = self.cfg.mr
        spec = mujoco.MjSpec.from_file(str(path))
        try:
            geom = spec.geom("mr")
        except Exception:
            geom = None
        if geom is None or geom.type != mujoco.mjtGeom.mjGEOM_CYLINDER:
            raise ValueError(f"scene {self.cfg.scene!r}: needs a body 'mr' with a cylinder geom 'mr'")
        geom.size = [mr.radius, mr.length / 2, 0.0]
        geom.density = mr.density
        return spec.compile()

    @staticmethod
    def floor_height(mjm: mujoco.MjModel) -> float:
        """z (m) of the scene's floor: its ``floor`` geom (every project scene has one)."""
        g = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        if g < 0:
            raise ValueError("the scene has no geom named 'floor'")
        data = mujoco.MjData(mjm)
        mujoco.mj_kinematics(mjm, data)
        return float(data.geom_xpos[g][2])

    @staticmethod
    def _drop_walls(mjm: mujoco.MjModel) -> None:
        """Switch off collisions of every plane that does not face up (walls, the oil surface); floors stay.

        The planes stay in the model (display, the field grid's extent). This is for tasks that end an episode
        when the MR leaves the ROI, when the walls are farther outside it than the MR can travel in one control
        step (``microbot.task.wall_contacts.check_wall_contacts_off``): each physics step then checks one
        collision pair instead of six (on one H100 that did not make training measurably faster: BENCHMARKS.md).
        """
        data = mujoco.MjData(mjm)
        mujoco.mj_kinematics(mjm, data)
        for g in range(mjm.ngeom):
            normal_z = data.geom_xmat[g].reshape(3, 3)[2, 2]  # world z of the geom's local z axis
            if mjm.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and normal_z < 0.5:
                mjm.geom_contype[g] = 0
                mjm.geom_conaffinity[g] = 0

    def _set_contact_softness(self, mjm: mujoco.MjModel) -> None:
        """Contact reference dynamics for a tiny, heavily damped body.

        MuJoCo's default contact (solref time constant >= 2 dt) penetrates about g dt^2 under gravity, i.e.
        millimetres at dt = 10 ms; and with implicit damping D the constraint's effect on the velocity is
        reduced by M / (M + dt D) (≈ 1/28 here). We therefore give contacts direct stiffness and damping
        (negative solref) scaled by that factor: the approach velocity is removed in one step and half the
        penetration per step after; at rest < 0.1 um. Under full currents a fast MR still overshoots into the floor
        by up to ~0.3 mm for a step or two (contacts are detected only once they penetrate).
        """
        mr, dt = self.cfg.mr, self.cfg.physics_dt
        slow = (mr.mass + dt * mr.drag_perpendicular) / mr.mass
        damping, stiffness = 1.0 * slow / dt, 0.5 * slow / dt**2
        mjm.geom_solref[:] = (-stiffness, -damping)
        mjm.geom_solimp[:] = (0.99, 0.99, 1e-6, 0.5, 2.0)
        # The MR's contacts are detected CONTACT_MARGIN before it touches (margin), with the same gap, so that a
        # resting MR keeps its contacts: without it, MuJoCo's C engine loses the three contacts of an upright
        # cylinder resting on its end face at ~40 nm of penetration and the MR drops ~30 um every ~10 steps
        # (MuJoCo-Warp keeps them). Both engines then rest the MR ~1 um above the floor (tests/test_wall_contacts.py).
        g = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_GEOM, "mr")
        mjm.geom_margin[g] = CONTACT_MARGIN
        mjm.geom_gap[g] = CONTACT_MARGIN

    def _bake_grid(self, model: FieldModel) -> FieldGrid:
        if isinstance(model, FieldGrid):
            return model
        low, high = plane_box(self.mjm, self.cfg.grid_margin)
        return FieldGrid.from_model(model, low, high, spacing=self.cfg.grid_spacing)

    def _allocate(self) -> None:
        """The wrench kernel's per-world inputs and outputs (Warp arrays on the backend's device, with zero-copy
        torch views), the friction, the per-world clock and the flow."""
        W, mr, f32 = self.num_worlds, self.cfg.mr, wp.float32
        self._currents = wp.zeros((W, self.num_coils), dtype=f32)
        self._gain = wp.ones((W, self.num_coils), dtype=f32)
        self._moment = wp.full(W, mr.moment, dtype=f32)
        self._buoyancy = wp.full(W, mr.buoyancy, dtype=f32)
        self._drag_scale = wp.ones(W, dtype=f32)
        self._flow = wp.zeros(W, dtype=wp.vec3)
        self._field = wp.zeros(W, dtype=wp.vec3)
        self._force = wp.zeros(W, dtype=wp.vec3)
        self._torque = wp.zeros(W, dtype=wp.vec3)
        self._table = wp.array(self.grid.table.reshape(-1).numpy(), dtype=f32)
        t = wp.to_torch
        self.currents, self.gain, self.moment = t(self._currents), t(self._gain), t(self._moment)
        self.buoyancy, self.drag_scale = t(self._buoyancy), t(self._drag_scale)
        self.field, self.force, self.torque = t(self._field), t(self._force), t(self._torque)
        self.flow_velocity = t(self._flow)  # (W, 3) m/s, the flow at the MR during the current control step
        self.friction = torch.full((W,), float(self.cfg.friction), device=self.device)  # sliding, all contacts
        self.time = torch.zeros(W, device=self.device)  # s since each world's reset (drives the pump phase)
        self.flow = DuctFlow(self.cfg.flow, W, self.device) if self.cfg.flow.active else None
        self._launches: dict = {}  # recorded wrench launches, by the arrays they read and write

    def _build(self) -> None:
        """The engine's worlds; sets ``qpos`` and ``qvel`` (torch views of the engine's state)."""
        raise NotImplementedError

    # --- parameters -------------------------------------------------------------------------------------
    def apply_params(self) -> None:
        """Push ``drag_scale`` and ``friction`` (per world) into the engine; call after changing them in place.

        Friction is set on every geom: MuJoCo takes the larger of the two geoms' coefficients per contact.
        """
        mr = self.cfg.mr
        base = torch.tensor([mr.drag_perpendicular] * 3 + [mr.drag_rotation] * 2 + [mr.drag_spin],
                            dtype=torch.float32, device=self.device)
        self._set_engine_params(self.drag_scale[:, None] * base, self.friction)

    def _set_engine_params(self, damping: torch.Tensor, friction: torch.Tensor) -> None:
        """Per-world joint damping (W, nv) (N s/m, N m s) and sliding friction (W,)."""
        raise NotImplementedError

    # --- stepping -----------------------------------------------------------------------------------------
    def launch_wrench(self, qpos: wp.array, qvel: wp.array, xfrc: wp.array) -> None:
        """The magnetic wrench kernel on the backend's device: reads ``qpos`` (W, nq) and ``qvel`` (W, nv)
        (float32), writes ``xfrc`` (W, nbody) (spatial vectors: force N, torque N m) and field/force/torque.

        On the CPU the launch is recorded once per set of arrays and replayed (its ~25 arguments are packed once:
        that packing cost more than the kernel itself at a hundred worlds); on CUDA the control step is a captured
        graph anyway."""
        key = (qpos.ptr, qvel.ptr, xfrc.ptr)
        cmd = self._launches.get(key)
        if cmd is None:
            mr, grid = self.cfg.mr, self.grid
            inv_h = (1.0 / grid.spacing).tolist()
            cmd = wp.launch(
                kernels.magnetic_wrench,
                dim=self.num_worlds,
                inputs=[
                    qpos, qvel, self._currents, self._gain, self._moment, self._buoyancy, self._drag_scale,
                    self._flow, self._table, wp.vec3(*grid.low.tolist()), wp.vec3(*inv_h), *grid.shape,
                    self.num_coils, mr.drag_perpendicular - mr.drag_parallel, mr.drag_perpendicular, mr.drag_rotation,
                    mr.inertia_perpendicular, mr.weight,
                    self.cfg.physics_dt, self.body,
                ],
                outputs=[xfrc, self._field, self._force, self._torque],
                record_cmd=self.device.type == "cpu",
            )
            if self.device.type != "cpu":
                return  # launched
            self._launches[key] = cmd
        cmd.launch()

    def step(self) -> None:
        """Advance every world by one control period with the currents in ``self.currents`` (A)."""
        self.update_flow()
        with wp.ScopedDevice(self.wp_device):
            self._control_step()
        self.time += self.cfg.control_period

    def _control_step(self) -> None:
        """``substeps`` x (wrench, physics step), then the wrench at the final state."""
        raise NotImplementedError

    def _wrench_now(self) -> None:
        """The wrench (and field, force, torque) at the current state, without stepping."""
        raise NotImplementedError

    def update_flow(self) -> None:
        """Evaluate the flow at the MR positions and per-world times into ``flow_velocity`` (no-op without flow)."""
        if self.flow is not None:
            self.flow_velocity.copy_(self.flow.velocity(self.position, self.time))

    def reset(self, mask: torch.Tensor, position: torch.Tensor, axis: torch.Tensor) -> None:
        """Reset worlds where ``mask`` (W,) is True to ``position`` (W, 3) m with magnetisation ``axis`` (W, 3)."""
        mask = mask.to(torch.bool)
        with wp.ScopedDevice(self.wp_device):
            self._reset_engine(mask)
        quat = quat_from_z_axis(axis)
        m = mask[:, None]
        self.qpos[:, :3] = torch.where(m, position.to(self.qpos.dtype), self.qpos[:, :3])
        self.qpos[:, 3:7] = torch.where(m, quat.to(self.qpos.dtype), self.qpos[:, 3:7])
        self.qvel.masked_fill_(m, 0.0)
        self.currents.masked_fill_(m, 0.0)
        self.time.masked_fill_(mask, 0.0)
        self.update_flow()
        with wp.ScopedDevice(self.wp_device):
            self._wrench_now()

    def _reset_engine(self, mask: torch.Tensor) -> None:
        """The engine's state of the worlds in ``mask`` back to the model's defaults."""
        raise NotImplementedError

    # --- state --------------------------------------------------------------------------------------------
    @property
    def position(self) -> torch.Tensor:
        """(W, 3) m."""
        return self.qpos[:, :3]

    @property
    def axis(self) -> torch.Tensor:
        """(W, 3) unit vector of the magnetisation (the MR's long axis)."""
        return axis_from_quat(self.qpos[:, 3:7])

    @property
    def velocity(self) -> torch.Tensor:
        return self.qvel[:, :3]


def axis_from_quat(q: torch.Tensor) -> torch.Tensor:
    """MuJoCo (w, x, y, z) quaternions (..., 4) -> world direction of the local z axis (..., 3)."""
    w, x, y, z = q.unbind(-1)
    a = torch.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)
    return a / a.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def quat_from_z_axis(axis: torch.Tensor) -> torch.Tensor:
    """Shortest-arc (w, x, y, z) quaternion (..., 4) that turns +z onto ``axis`` (..., 3)."""
    a = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    z = torch.zeros_like(a)
    z[..., 2] = 1
    w = 1 + a[..., 2:3]
    v = torch.linalg.cross(z, a, dim=-1)
    q = torch.cat([w, v], -1)
    flip = w[..., 0] < 1e-9  # axis = -z: rotate by π about x
    q = torch.where(flip[..., None], torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=a.dtype, device=a.device), q)
    return q / q.norm(dim=-1, keepdim=True)
