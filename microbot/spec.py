"""The one TorchRL spec of the task: put a magnet at a target by choosing 8 coil currents.

Both worlds (``SimEAS`` and ``RealEAS``) build their specs here, so keys, shapes, dtypes and bounds are equal
by construction. Everything an env emits is SI (metres, amperes, tesla); the policy's ``observation`` is built
from these keys by one transform (``microbot.curriculum.observations.ObservationBuilder``), so any policy runs on
either world.

Keys an env emits
-----------------
mr_pos           (3,)  float32, m     MR position (sim: ground truth; rig: tracked)
mr_pos_observed  (3,)  float32, m     MR position as the cameras report it (sim: with the modelled camera noise
                                      and pixel quantum; rig: the fused two-view track) -- what a policy may see
target_pos       (3,)  float32, m     target position (a state key: transforms may change it)
currents         (8,)  float32, A     currents applied during the last control period
distance         (1,)  float32, m     |mr_pos - target_pos|
out_of_roi       (1,)  bool           MR outside the ROI (curriculum transforms decide what follows)
mr_axis          (3,)  float32, unit  MR magnetisation axis (sim: ground truth; rig: along the modelled field,
                                      which the MR follows within milliseconds)
field            (3,)  float32, T     field at the MR (sim: the wrench kernel's; rig: the field model's)

Keys a policy reads and writes
------------------------------
action           (8,)  float32 in [-1, 1]   coil currents as a fraction of ``i_max`` (bipolar)
observation      (n,)  float32 in [-1, 1]   the observation terms of the run, in order (default: MR position and
                                            target position, each scaled over the ROI: 6 floats)
critic_observation (m,) float32             only with ``env.obs.critic_terms``: the observation, then the critic's
                                            own terms (e.g. the plant's true parameters), which PPO's critic reads
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.data import Binary, Bounded, Composite, Unbounded

NUM_COILS = 8
PLANT_SIZE = 3 + NUM_COILS  # a plant's parameters as the critic sees them: delay, moment, drag, one gain per coil
I_MAX_DEFAULT = 8.0  # A, the paper's coil-driver limit (and the project's firmware clamp)

ACTION_KEY = "action"
OBS_KEY = "observation"
CRITIC_OBS_KEY = "critic_observation"


@dataclass(frozen=True)
class ROI:
    """Region of interest: an axis-aligned box centred on ``centre`` (m) with full size ``size`` (m).

    The paper's ROI is 20 x 20 x 10 mm centred on the workspace origin (the coils' common centre); the workspace
    scene's container floor is its bottom face, z = -5 mm.
    """

    size: tuple[float, float, float] = (0.020, 0.020, 0.010)
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if len(self.size) != 3 or any(not (s > 0) for s in self.size):
            raise ValueError(f"ROI size must be three positive lengths in m, got {self.size}")
        if len(self.centre) != 3:
            raise ValueError(f"ROI centre must be three coordinates in m, got {self.centre}")

    def half(self, device=None) -> torch.Tensor:
        return torch.tensor(self.size, dtype=torch.float32, device=device) / 2

    def centre_t(self, device=None) -> torch.Tensor:
        return torch.tensor(self.centre, dtype=torch.float32, device=device)

    def low(self, device=None) -> torch.Tensor:
        return self.centre_t(device) - self.half(device)

    def high(self, device=None) -> torch.Tensor:
        return self.centre_t(device) + self.half(device)

    def normalise(self, pos: torch.Tensor) -> torch.Tensor:
        """Positions (..., 3) in m -> (..., 3) in [-1, 1] over the ROI (clamped at its faces)."""
        return ((pos - self.centre_t(pos.device)) / self.half(pos.device)).clamp(-1.0, 1.0)

    def denormalise(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised (..., 3) in [-1, 1] -> positions in m."""
        return x * self.half(x.device) + self.centre_t(x.device)

    def above(self, z: float) -> ROI:
        """This box with its bottom face raised to height ``z`` (m) where ``z`` is above it (unchanged below): e.g.
        where an MR's centre can be, the floor plus its radius. ``z`` at or above the top face is an error."""
        low, top = self.centre[2] - self.size[2] / 2, self.centre[2] + self.size[2] / 2
        if not z < top:
            raise ValueError(f"height {z} m is at or above the ROI's top face ({top} m): nothing of it is left")
        if z <= low:
            return self
        centre = (self.centre[0], self.centre[1], (z + top) / 2)
        return ROI(size=(self.size[0], self.size[1], top - z), centre=centre)

    def contains(self, pos: torch.Tensor) -> torch.Tensor:
        """(..., 3) m -> (..., 1) bool, True inside the closed box."""
        lo, hi = self.low(pos.device), self.high(pos.device)
        return ((pos >= lo) & (pos <= hi)).all(-1, keepdim=True)


def distance(mr_pos: torch.Tensor, target_pos: torch.Tensor) -> torch.Tensor:
    """Euclidean distance (..., 1) in m."""
    return (mr_pos - target_pos).norm(dim=-1, keepdim=True)


def observation_spec(batch_size: torch.Size, device: torch.device | str) -> Composite:
    """What an env emits (the SI keys above); the policy's ``observation`` is added by the observation builder."""
    bs = tuple(batch_size)
    f32 = torch.float32

    def vec(n: int) -> Unbounded:
        return Unbounded(shape=(*bs, n), dtype=f32, device=device)

    return Composite(
        {
            "mr_pos": vec(3), "mr_pos_observed": vec(3), "target_pos": vec(3), "currents": vec(NUM_COILS),
            "distance": vec(1), "field": vec(3),
            "out_of_roi": Binary(n=1, shape=(*bs, 1), dtype=torch.bool, device=device),
            "mr_axis": Bounded(-1.0, 1.0, shape=(*bs, 3), dtype=f32, device=device),
        },
        shape=bs,
        device=device,
    )


def policy_observation_spec(batch_size: torch.Size, size: int, device: torch.device | str) -> Bounded:
    """The policy's ``observation``: ``size`` floats in [-1, 1]."""
    return Bounded(-1.0, 1.0, shape=(*tuple(batch_size), int(size)), dtype=torch.float32, device=device)


def critic_observation_spec(batch_size: torch.Size, size: int, device: torch.device | str) -> Unbounded:
    """The critic's ``critic_observation``: ``size`` floats (its privileged terms are only roughly in [-1, 1])."""
    return Unbounded(shape=(*tuple(batch_size), int(size)), dtype=torch.float32, device=device)


def action_spec(batch_size: torch.Size, device: torch.device | str) -> Bounded:
    return Bounded(-1.0, 1.0, shape=(*tuple(batch_size), NUM_COILS), dtype=torch.float32, device=device)


def reward_spec(batch_size: torch.Size, device: torch.device | str) -> Unbounded:
    return Unbounded(shape=(*tuple(batch_size), 1), dtype=torch.float32, device=device)


def done_spec(batch_size: torch.Size, device: torch.device | str) -> Composite:
    bs = tuple(batch_size)
    flags = {k: Binary(n=1, shape=(*bs, 1), dtype=torch.bool, device=device)
             for k in ("done", "terminated", "truncated")}
    return Composite(flags, shape=bs, device=device)


def set_specs(env) -> None:
    """Install the microbot spec on a TorchRL ``EnvBase`` (used by SimEAS and RealEAS alike)."""
    env.observation_spec = observation_spec(env.batch_size, env.device)
    env.action_spec = action_spec(env.batch_size, env.device)
    env.reward_spec = reward_spec(env.batch_size, env.device)
    env.full_done_spec = done_spec(env.batch_size, env.device)


def state(mr_pos: torch.Tensor, observed: torch.Tensor, target: torch.Tensor, roi: ROI) -> dict[str, torch.Tensor]:
    """The position keys every env emits, derived the same way in both worlds: MR (true and observed), target,
    distance and ROI exit."""
    return {"mr_pos": mr_pos, "mr_pos_observed": observed, "target_pos": target,
            "distance": distance(mr_pos, target), "out_of_roi": ~roi.contains(mr_pos)}
