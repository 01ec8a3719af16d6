"""``SimEAS``: the batched simulated EAS as a TorchRL ``EnvBase`` with the microbot spec.

The target is a state key: the env reads ``target_pos`` from the tensordict it is stepped with, so curriculum
transforms (target samplers) and waypoint followers change it without the env knowing about them. Leaving the
ROI is reported as ``out_of_roi`` and never ends an episode here; the base reward is -distance (m), which
curriculum reward transforms replace.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from microbot import spec as S
from microbot.magnetics import FieldModel, load_field_model
from microbot.sim import BatchedSim, MRParams, SimConfig
from microbot.sim.batched import ASSETS
from microbot.sim.flow import FlowConfig


def scene_path(scene: str) -> Path:
    """A scene name in assets/scenes (``workspace``, ``channel``) or a path to an MJCF file."""
    p = Path(scene)
    if p.suffix == ".xml":
        if not p.is_file():
            raise FileNotFoundError(f"scene MJCF not found: {p}")
        return p
    candidate = ASSETS / "scenes" / f"{scene}.xml"
    if not candidate.is_file():
        known = ", ".join(sorted(q.stem for q in (ASSETS / "scenes").glob("*.xml")))
        raise ValueError(f"scene {scene!r} is neither an .xml path nor one of: {known}")
    return candidate


@dataclass
class SimEASConfig:
    """Task-level settings of the simulated EAS (SI units)."""

    field_model: str = "paper"
    i_max: float = S.I_MAX_DEFAULT  # A; action 1.0 = i_max (bipolar)
    control_period: float = 0.05  # s
    physics_dt: float = 0.01  # s; control_period must be a whole number of physics steps
    start: str = "roi"  # MR start: "roi" (uniform in the ROI, in the fluid) or "floor" (lying on the floor)
    obs_noise_std: float = 0.0  # m, Gaussian noise on the observed MR position
    obs_quantum: float = 0.0  # m, quantisation of the observed position (e.g. 25e-6: 800 px over 20 mm)
    max_latency: int = 0  # control steps of action latency the per-world buffer can hold
    floor_z: float = -0.005  # m, container floor (the scene's floor plane)
    scene: str = "workspace"  # assets/scenes/<name>.xml or a path to an MJCF file
    flow: FlowConfig | None = None  # fluid flow (microbot.sim.flow); None = still fluid
    friction: float = 0.3  # sliding friction of every contact (per world: set_params(friction=...))
    wall_contacts: bool = True  # False: walls and the oil surface do not collide (only floors), for ROI-exit tasks

    def __post_init__(self) -> None:
        if not self.i_max > 0:
            raise ValueError(f"i_max must be positive (A), got {self.i_max}")
        n = self.control_period / self.physics_dt
        if self.physics_dt <= 0 or abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(
                f"control_period ({self.control_period} s) must be a positive multiple of physics_dt ({self.physics_dt} s)"
            )
        if self.start not in ("roi", "floor"):
            raise ValueError(f"start must be 'roi' or 'floor', got {self.start!r}")
        if self.obs_noise_std < 0 or self.obs_quantum < 0 or self.max_latency < 0:
            raise ValueError("obs_noise_std, obs_quantum and max_latency must be >= 0")
        if not self.friction >= 0:
            raise ValueError(f"friction must be >= 0, got {self.friction}")
        scene_path(self.scene)

    @property
    def substeps(self) -> int:
        return int(round(self.control_period / self.physics_dt))


class SimEAS(EnvBase):
    """W simulated worlds of the 8-coil EAS; ``batch_size = [num_worlds]``.

    Per-world parameters for randomisation are plain tensors, changed in place (``set_params``):
    ``moment`` (A m^2), ``drag_scale``, ``buoyancy`` (N), ``field_gain`` (per coil), ``obs_noise`` (m), ``latency``
    (control steps, <= ``max_latency``), ``friction`` (sliding, every contact); with a flow also ``flow_mean`` (m/s)
    and ``flow_phase`` (pump phase in periods; drawn uniformly at every reset).
    """

    batch_locked = True

    def __init__(self, num_worlds: int = 1, device: str | torch.device = "cpu", config: SimEASConfig | None = None,
                 field_model: FieldModel | None = None, mr: MRParams | None = None, seed: int | None = None,
                 roi: S.ROI | None = None):
        device = torch.device(device)
        super().__init__(device=device, batch_size=torch.Size([num_worlds]))
        self.cfg = config or SimEASConfig()
        self.roi = roi or S.ROI()
        self.field_model = field_model or load_field_model(self.cfg.field_model)
        sim_cfg = SimConfig(physics_dt=self.cfg.physics_dt, substeps=self.cfg.substeps, mr=mr or MRParams(),
                            scene=str(scene_path(self.cfg.scene)), flow=self.cfg.flow, friction=self.cfg.friction,
                            wall_contacts=self.cfg.wall_contacts)
        self.sim = BatchedSim(num_worlds, self.field_model, sim_cfg, device=device)
        W = num_worlds
        self.obs_noise = torch.full((W, 1), self.cfg.obs_noise_std, device=device)
        self._noisy = self.cfg.obs_noise_std > 0  # host-side flag: no device sync per step to test it
        self.latency = torch.zeros(W, dtype=torch.long, device=device)
        self._history = torch.zeros(W, self.cfg.max_latency + 1, S.NUM_COILS, device=device)
        self._target = torch.zeros(W, 3, device=device)
        self._currents = torch.zeros(W, S.NUM_COILS, device=device)
        self._rng = torch.Generator(device=device)
        self._make_specs()
        self.set_seed(seed if seed is not None else int(torch.seed() % (2**31)))

    # --- specs ----------------------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        S.set_specs(self, self.roi)

    # --- per-world parameters -------------------------------------------------------------------------------
    def set_params(self, mask: torch.Tensor | None = None, **values: torch.Tensor | float) -> None:
        """Set per-world parameters for the worlds in ``mask`` (default: all). Keys: see the class docstring."""
        mask = torch.ones(self.batch_size, dtype=torch.bool, device=self.device) if mask is None else mask
        sim = self.sim
        targets = {"moment": sim.moment, "drag_scale": sim.drag_scale, "buoyancy": sim.buoyancy,
                   "field_gain": sim.gain, "obs_noise": self.obs_noise[:, 0], "latency": self.latency,
                   "friction": sim.friction}
        if sim.flow is not None:
            targets.update(flow_mean=sim.flow.mean_velocity, flow_phase=sim.flow.phase)
        for key, value in values.items():
            if key not in targets:
                raise KeyError(f"unknown world parameter {key!r}; choose from {', '.join(targets)}")
            dst = targets[key]
            value = torch.as_tensor(value, dtype=dst.dtype, device=self.device)
            if key == "latency" and (value < 0).any() | (value > self.cfg.max_latency).any():
                raise ValueError(f"latency must be in [0, max_latency={self.cfg.max_latency}] control steps")
            if not torch.isfinite(value.float()).all():
                raise ValueError(f"world parameter {key!r} must be finite")
            dst[mask] = value.expand_as(dst)[mask] if value.ndim else value
        if "obs_noise" in values:
            self._noisy = bool((self.obs_noise > 0).any())
        sim.apply_params()

    # --- TorchRL hooks --------------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(int(seed) if seed is not None else 0)

    def _uniform(self, n: int, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        u = torch.rand(n, 3, generator=self._rng, device=self.device)
        return low + u * (high - low)

    def _start_state(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        lo, hi = self.roi.low(self.device), self.roi.high(self.device)
        pos = self._uniform(n, lo, hi)
        axis = torch.zeros(n, 3, device=self.device)
        if self.cfg.start == "floor":  # lying on the floor with a random heading
            phi = 2 * torch.pi * torch.rand(n, generator=self._rng, device=self.device)
            axis[:, 0], axis[:, 1] = phi.cos(), phi.sin()
            pos[:, 2] = self.cfg.floor_z + self.sim.cfg.mr.radius
        else:
            axis[:, 2] = 1.0
        return pos, axis

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = torch.ones(self.batch_size, dtype=torch.bool, device=self.device) if mask is None else mask.reshape(self.batch_size)
        # Draw for every world and keep the masked ones: no device->host sync, no data-dependent shapes.
        W, m = self.batch_size[0], mask[:, None]
        pos, axis = self._start_state(W)
        pos, axis = torch.where(m, pos, 0.0), torch.where(m, axis, 0.0)
        target = self._uniform(W, self.roi.low(self.device), self.roi.high(self.device))
        self._target = torch.where(m, target, self._target)
        if self.sim.flow is not None:  # the pump keeps running between episodes: a random phase
            phase = torch.rand(W, generator=self._rng, device=self.device)
            self.sim.flow.phase.copy_(torch.where(mask, phase.to(self.sim.flow.phase), self.sim.flow.phase))
        self.sim.reset(mask, pos, axis)
        self._history.masked_fill_(mask[:, None, None], 0.0)
        self._currents.masked_fill_(m, 0.0)
        done = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return self._observe(done)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        target = tensordict.get("target_pos", None)
        if target is not None:
            self._target = target.to(self.device, torch.float32).clone()
        action = tensordict.get("action")
        action = torch.nan_to_num(action.to(torch.float32), nan=0.0).clamp(-1.0, 1.0)  # NaN never reaches a coil
        self._history = torch.roll(self._history, 1, dims=1)
        self._history[:, 0] = action
        applied = self._history[torch.arange(self.batch_size[0], device=self.device), self.latency]
        self._currents = applied * self.cfg.i_max
        self.sim.currents.copy_(self._currents)
        self.sim.step()
        done = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out = self._observe(done)
        out.set("reward", -out.get("distance"))
        return out

    def _observe(self, done: torch.Tensor) -> TensorDictBase:
        pos = self.sim.position.to(torch.float32).clone()
        measured = pos
        if self._noisy:
            measured = pos + self.obs_noise * torch.randn(pos.shape, generator=self._rng, device=self.device)
        if self.cfg.obs_quantum > 0:
            q = self.cfg.obs_quantum
            measured = torch.round(measured / q) * q
        target = self._target.clone()
        return TensorDict(
            {
                "observation": S.make_observation(self.roi, measured, target),
                "mr_pos": pos,
                "mr_axis": self.sim.axis.to(torch.float32).clone(),
                "target_pos": target,
                "currents": self._currents.clone(),
                "distance": S.distance(pos, target),
                "out_of_roi": ~self.roi.contains(pos),
                "field": self.sim.field.to(torch.float32).clone(),
                "done": done, "terminated": done.clone(), "truncated": done.clone(),
            },
            batch_size=self.batch_size, device=self.device,
        )
