"""``SimEAS``: the batched simulated EAS as a TorchRL ``EnvBase`` with the microbot spec.

The target is a state key: the env reads ``target_pos`` from the tensordict it is stepped with, so curriculum
transforms (target samplers) and waypoint followers change it without the env knowing about them. Leaving the
ROI is reported as ``out_of_roi`` and never ends an episode here; the base reward is -distance (m), which
curriculum reward transforms replace.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from microbot import config
from microbot import spec as S
from microbot.files.field_files import check_i_max
from microbot.magnetics import FieldModel, load_field_model
from microbot.sim import SimConfig, make_batched_sim

STARTS = ("roi", "floor")


@dataclass
class SimEASConfig(SimConfig):
    """The simulated EAS (SI units): the physics of ``SimConfig`` plus the coils, the start and the camera."""

    field_model: str = "paper"  # a named model of microbot.magnetics or a field-model YAML file
    i_max: float = S.I_MAX_DEFAULT  # A; action 1.0 = i_max (bipolar); at most the field model's rated current
    start: str = "roi"  # MR start: "roi" (uniform in the ROI, in the fluid) or "floor" (lying on the scene's floor)
    obs_noise_std: float = config.bounded(0.0, ge=0)  # m, Gaussian noise on the observed MR position
    obs_quantum: float = config.bounded(0.0, ge=0)  # m, quantisation of the observed position (25e-6: 800 px, 20 mm)
    max_latency: int = config.bounded(0, ge=0)  # control steps of action latency the per-world buffer can hold
    # of "roi" starts, the share drawn in a corner cube of the ROI (training)
    start_corner_fraction: float = config.bounded(0.0, ge=0, le=1)
    start_corner_size: float = config.bounded(2e-3, gt=0)  # m, the corner cubes' edge

    def __post_init__(self) -> None:
        super().__post_init__()
        check_i_max(self.i_max, self.field_model)
        if self.start not in STARTS:
            raise ValueError(f"start must be one of {', '.join(STARTS)}, got {self.start!r}")
        config.check_bounds(self)


class SimEAS(EnvBase):
    """W simulated worlds of the 8-coil EAS; ``batch_size = [num_worlds]``.

    A reset draws the MR's start (``cfg.start``) and a uniform target; ``env.reset(start_pos=..., start_axis=...)``
    ((W, 3) or (3,) m, unit axis; default vertical) puts the MR of the worlds being reset there instead, at rest.

    Per-world parameters for randomisation are plain tensors, changed in place (``set_params``):
    ``moment`` (A m^2), ``drag_scale``, ``buoyancy`` (N), ``field_gain`` (per coil), ``obs_noise`` (m), ``latency``
    (control steps, <= ``max_latency``), ``action_delay`` (a further fraction 0..1 of a control period: over a period
    the coils carry the time-weighted mean of the command before and the current one, as a rig's dead time and coil
    lag make them), ``friction`` (sliding, every contact); with a flow also ``flow_mean`` (m/s)
    and ``flow_phase`` (pump phase in periods; drawn uniformly at every reset).
    """

    batch_locked = True

    def __init__(self, num_worlds: int = 1, device: str | torch.device = "cpu", config: SimEASConfig | None = None,
                 field_model: FieldModel | None = None, seed: int | None = None, roi: S.ROI | None = None):
        device = torch.device(device)
        super().__init__(device=device, batch_size=torch.Size([num_worlds]))
        self.cfg = config or SimEASConfig()
        self.roi = roi or S.ROI()
        self.field_model = field_model or load_field_model(self.cfg.field_model)
        self.sim = make_batched_sim(num_worlds, self.field_model, self.cfg, device=device)
        W = num_worlds
        self.obs_noise = torch.full((W, 1), self.cfg.obs_noise_std, device=device)
        self._noisy = self.cfg.obs_noise_std > 0  # host-side flag: no device sync per step to test it
        self.latency = torch.zeros(W, dtype=torch.long, device=device)
        self.action_delay = torch.zeros(W, device=device)  # control periods (0..1) on top of the whole ``latency``
        self._history = torch.zeros(W, self.cfg.max_latency + 2, S.NUM_COILS, device=device)
        self._target = torch.zeros(W, 3, device=device)
        self._currents = torch.zeros(W, S.NUM_COILS, device=device)
        self._rng = torch.Generator(device=device)
        self._make_specs()
        self.set_seed(seed if seed is not None else int(torch.seed() % (2**31)))

    # --- specs ----------------------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        S.set_specs(self)

    @property
    def floor_z(self) -> float:
        """m, the scene's floor."""
        return self.sim.floor_z

    @property
    def target_region(self) -> S.ROI:
        """Where the MR's centre can be, so where starts and targets are drawn: the ROI above the floor plus the
        MR's radius (a target below that height is an error no policy can remove)."""
        return self.roi.above(self.floor_z + self.cfg.mr.radius)

    @property
    def actuation_model(self) -> FieldModel:
        """The field model the physics uses (the grid baked from ``field_model``): what a model-based controller
        should allocate with."""
        return self.sim.grid

    # --- per-world parameters -------------------------------------------------------------------------------
    def set_params(self, mask: torch.Tensor | None = None, **values: torch.Tensor | float) -> None:
        """Set per-world parameters for the worlds in ``mask`` (default: all). Keys: see the class docstring."""
        mask = torch.ones(self.batch_size, dtype=torch.bool, device=self.device) if mask is None else mask
        sim = self.sim
        targets = {"moment": sim.moment, "drag_scale": sim.drag_scale, "buoyancy": sim.buoyancy,
                   "field_gain": sim.gain, "obs_noise": self.obs_noise[:, 0], "latency": self.latency,
                   "action_delay": self.action_delay, "friction": sim.friction}
        if sim.flow is not None:
            targets.update(flow_mean=sim.flow.mean_velocity, flow_phase=sim.flow.phase)
        for key, value in values.items():
            if key not in targets:
                raise KeyError(f"unknown world parameter {key!r}; choose from {', '.join(targets)}")
            dst = targets[key]
            value = torch.as_tensor(value, dtype=dst.dtype, device=self.device)
            if key == "latency" and (value < 0).any() | (value > self.cfg.max_latency).any():
                raise ValueError(f"latency must be in [0, max_latency={self.cfg.max_latency}] control steps")
            if key == "action_delay" and ((value < 0).any() | (value > 1).any()):
                raise ValueError("action_delay must be in [0, 1] control periods")
            if not torch.isfinite(value.float()).all():
                raise ValueError(f"world parameter {key!r} must be finite")
            dst[mask] = value.expand_as(dst)[mask] if value.ndim else value
        if "obs_noise" in values:
            self._noisy = bool((self.obs_noise > 0).any())
        sim.apply_params()

    def plant_state(self) -> torch.Tensor:
        """(W, 3 + 8) the worlds' plant parameters as they stand, dimensionless, 0 at the nominal plant (the critic's
        ``plant`` term, ``microbot.curriculum.observations``): [0] the loop delay (``latency`` + ``action_delay``,
        control periods) / (``max_latency`` + 1); [1] moment / the MR's nominal moment - 1; [2] ``drag_scale`` - 1;
        [3:] each coil's ``field_gain`` - 1."""
        sim = self.sim
        delay = (self.latency.to(torch.float32) + self.action_delay.to(torch.float32)) / (self.cfg.max_latency + 1)
        moment = sim.moment.to(torch.float32) / float(sim.cfg.mr.moment) - 1.0
        drag = sim.drag_scale.to(torch.float32) - 1.0
        return torch.cat([delay[:, None], moment[:, None], drag[:, None], sim.gain.to(torch.float32) - 1.0], -1)

    # --- TorchRL hooks --------------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(int(seed) if seed is not None else 0)

    def _uniform(self, n: int, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        u = torch.rand(n, 3, generator=self._rng, device=self.device)
        return low + u * (high - low)

    def _draw(self, n: int, p: float) -> torch.Tensor:
        """(n,) booleans, each True with probability ``p``."""
        return torch.rand(n, generator=self._rng, device=self.device) < p

    def _corner(self, n: int, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        """(n, 3) m uniform in a random one of the ROI's 8 corner cubes of edge ``start_corner_size`` (clipped to the
        ROI): the starts near two or three faces at once, where a policy trained on uniform starts misses most."""
        edge = torch.minimum(torch.full_like(low, self.cfg.start_corner_size), high - low)
        inside = self._uniform(n, torch.zeros_like(low), edge)
        at_high = self._draw(3 * n, 0.5).reshape(n, 3)
        return torch.where(at_high, high - inside, low + inside)

    def _start_state(self, n: int, start_pos: torch.Tensor | None = None,
                     start_axis: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        region = self.target_region
        lo, hi = region.low(self.device), region.high(self.device)
        pos = self._uniform(n, lo, hi)
        if self.cfg.start_corner_fraction > 0:
            pos = torch.where(self._draw(n, self.cfg.start_corner_fraction)[:, None], self._corner(n, lo, hi), pos)
        axis = torch.zeros(n, 3, device=self.device)
        if self.cfg.start == "floor":  # lying on the floor with a random heading
            phi = 2 * torch.pi * torch.rand(n, generator=self._rng, device=self.device)
            axis[:, 0], axis[:, 1] = phi.cos(), phi.sin()
            pos[:, 2] = self.floor_z + self.cfg.mr.radius
        else:
            axis[:, 2] = 1.0
        if start_pos is not None:
            pos = torch.as_tensor(start_pos, dtype=torch.float32, device=self.device).expand(n, 3)
            up = torch.tensor([0.0, 0.0, 1.0]) if start_axis is None else start_axis
            axis = torch.as_tensor(up, dtype=torch.float32, device=self.device).expand(n, 3)
        return pos, axis

    def _reset(self, tensordict: TensorDictBase | None = None, start_pos: torch.Tensor | None = None,
               start_axis: torch.Tensor | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = (torch.ones(self.batch_size, dtype=torch.bool, device=self.device) if mask is None
                else mask.reshape(self.batch_size))
        # Draw for every world and keep the masked ones: no device->host sync, no data-dependent shapes.
        W, m = self.batch_size[0], mask[:, None]
        pos, axis = self._start_state(W, start_pos, start_axis)
        pos, axis = torch.where(m, pos, 0.0), torch.where(m, axis, 0.0)
        region = self.target_region
        target = self._uniform(W, region.low(self.device), region.high(self.device))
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
        # NaN never reaches a coil
        action = torch.nan_to_num(action.detach().to(torch.float32), nan=0.0).clamp(-1.0, 1.0)
        self._history = torch.roll(self._history, 1, dims=1)
        self._history[:, 0] = action
        rows = torch.arange(self.batch_size[0], device=self.device)
        now, before = self._history[rows, self.latency], self._history[rows, self.latency + 1]
        # a delay of a fraction r of the period: the command before acts for r of it (the period's mean current)
        r = self.action_delay[:, None]
        applied = now + r * (before - now)
        self._currents = applied * self.cfg.i_max
        self.sim.currents.copy_(self._currents)
        self.sim.step()
        done = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out = self._observe(done)
        out.set("reward", -out.get("distance"))
        return out

    def _camera(self, pos: torch.Tensor) -> torch.Tensor:
        """The position the cameras report (m): Gaussian noise of ``obs_noise`` per world, then the pixel quantum."""
        measured = pos
        if self._noisy:
            measured = pos + self.obs_noise * torch.randn(pos.shape, generator=self._rng, device=self.device)
        if self.cfg.obs_quantum > 0:
            q = self.cfg.obs_quantum
            measured = torch.round(measured / q) * q
        return measured

    def _observe(self, done: torch.Tensor) -> TensorDictBase:
        pos = self.sim.position.to(torch.float32).clone()
        return TensorDict(
            {
                **S.state(pos, self._camera(pos), self._target.clone(), self.roi),
                "mr_axis": self.sim.axis.to(torch.float32).clone(),
                "currents": self._currents.clone(),
                "field": self.sim.field.to(torch.float32).clone(),
                "done": done, "terminated": done.clone(), "truncated": done.clone(),
            },
            batch_size=self.batch_size, device=self.device,
        )
