"""Target samplers: transforms that choose ``target_pos`` at reset (or along a trajectory, or every step from a
planner), for any env with the microbot spec. They run after the base env's reset, so they see the MR's new
position, and before the observation builder, so the policy always sees the target in effect. They write
``target_pos`` (and the ``distance`` that derives from it) and nothing else."""
from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from microbot import spec as S


def write_targets(td: TensorDictBase, mask: torch.Tensor | None, targets: torch.Tensor) -> None:
    """Set ``target_pos`` (m) where ``mask`` (W,) is True (all worlds if None) and the ``distance`` to it."""
    old = td.get("target_pos")
    new = targets.to(old).expand_as(old) if mask is None else torch.where(mask[..., None], targets.to(old), old)
    td.set("target_pos", new)
    td.set("distance", S.distance(td.get("mr_pos"), new))


def reset_mask(tensordict: TensorDictBase | None, batch_size: torch.Size, device) -> torch.Tensor:
    """The worlds a reset concerns: ``_reset`` if the caller gave one, else all."""
    mask = None if tensordict is None else tensordict.get("_reset", None)
    if mask is None:
        return torch.ones(batch_size, dtype=torch.bool, device=device)
    return mask.reshape(batch_size).to(device)


class TargetSampler(Transform):
    """Base: samples targets for the worlds being reset. Subclasses implement ``sample(td, n_mask) -> (N, 3) m``.

    Targets lie in ``roi`` (m), by default the base env's ``target_region``: the ROI where the MR's centre can be
    (above the floor by the MR's radius), not the whole ROI, whose bottom millimetre's lowest 0.2 mm no MR reaches.
    """

    def __init__(self, roi: S.ROI | None = None):
        super().__init__(in_keys=[], out_keys=[])
        self._roi = roi

    @property
    def roi(self) -> S.ROI:
        if self._roi is None:
            self._roi = self.parent.base_env.target_region
        return self._roi

    def sample(self, td: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        mask = reset_mask(tensordict, tensordict_reset.batch_size, tensordict_reset.device)
        write_targets(tensordict_reset, mask, self.sample(tensordict_reset, mask))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in ("target_pos", "mr_pos", "distance"):
            if key not in observation_spec.keys():  # noqa: SIM118 - Composite defines no __contains__
                raise KeyError(f"{type(self).__name__} needs the microbot spec key {key!r} in the observation spec")
        return observation_spec  # keys, shapes and bounds unchanged: only values are replaced


class UniformTarget(TargetSampler):
    """Targets uniform in the target region shrunk by ``margin`` (m); with ``z`` (m) set, in that plane (2D)."""

    def __init__(self, roi: S.ROI | None = None, z: float | None = None, margin: float = 0.0):
        super().__init__(roi)
        if margin < 0:
            raise ValueError(f"margin must be >= 0 (m), got {margin}")
        self.z, self.margin = z, margin

    def sample(self, td: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        dev = td.device
        lo, hi = self.roi.low(dev) + self.margin, self.roi.high(dev) - self.margin
        if self.z is not None and not (self.roi.low()[2] <= self.z <= self.roi.high()[2]):
            raise ValueError(f"target plane z={self.z} m is outside the target region's z range "
                             f"[{float(self.roi.low()[2]):.4g}, {float(self.roi.high()[2]):.4g}] m")
        t = lo + torch.rand(*td.batch_size, 3, device=dev) * (hi - lo)
        if self.z is not None:
            t[..., 2] = self.z
        return t


class FixedDistanceTarget(TargetSampler):
    """Targets at ``distance`` (m) from the MR's reset position in a random direction, inside the ROI.

    Directions are drawn uniformly on the sphere; for each world the first of ``tries`` candidates inside the
    ROI is used. Where none fits (an MR in a corner leaves 1/8 of the sphere: 64 tries all miss with probability
    2e-4, which 131 k worlds meet every few resets) the target lies towards the ROI corner farthest from the MR:
    that corner is at least the ROI's half-diagonal away and the segment to it stays in the box, so the target
    fits whenever ``distance`` <= half-diagonal (checked). No device-to-host sync.

    ``floor_fraction`` of the worlds (drawn per reset) take the first candidate within ``floor_band`` (m) of the
    region's bottom instead, where one of the tries is (an MR within ``distance + floor_band`` of it): a training
    weight on the targets by the floor, where the misses gather; the others, and evaluation, are uniform.
    """

    def __init__(self, distance: float = 4e-3, roi: S.ROI | None = None, tries: int = 64,
                 floor_fraction: float = 0.0, floor_band: float = 1e-3):
        super().__init__(roi)
        if not distance > 0:
            raise ValueError(f"distance must be positive (m), got {distance}")
        if tries < 1:
            raise ValueError(f"tries must be >= 1, got {tries}")
        if not 0 <= floor_fraction <= 1 or not floor_band > 0:
            raise ValueError(f"floor_fraction must be in [0, 1] and floor_band > 0 (m), got {floor_fraction}, "
                             f"{floor_band}")
        self.distance, self.tries = distance, tries
        self.floor_fraction, self.floor_band = floor_fraction, floor_band

    def sample(self, td: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        mr = td.get("mr_pos")
        W, dev = mr.shape[0], mr.device
        half_diagonal = float(self.roi.half().norm())
        if self.distance > half_diagonal:
            raise ValueError(f"target distance {self.distance} m exceeds the ROI half-diagonal {half_diagonal:.4g} m")
        dirs = torch.nn.functional.normalize(torch.randn(W, self.tries, 3, device=dev), dim=-1)
        cand = mr[:, None] + self.distance * dirs
        ok = self.roi.contains(cand)[..., 0]
        if self.floor_fraction > 0:
            ok = self._by_the_floor(cand, ok)
        first = cand[torch.arange(W, device=dev), ok.to(torch.int8).argmax(-1)]
        lo, hi = self.roi.low(dev), self.roi.high(dev)
        corner = torch.where(mr - lo > hi - mr, lo, hi)  # the farthest corner, per axis
        towards = mr + self.distance * torch.nn.functional.normalize(corner - mr, dim=-1)
        return torch.where(ok.any(-1, keepdim=True), first, towards)

    def _by_the_floor(self, cand: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        """``ok`` (W, tries) narrowed to the candidates within the floor band, for the drawn share of the worlds
        that have one."""
        near = ok & (cand[..., 2] <= float(self.roi.low()[2]) + self.floor_band)
        want = torch.rand(ok.shape[0], 1, device=ok.device) < self.floor_fraction
        return torch.where(want & near.any(-1, keepdim=True), near, ok)


class WaypointTargets(TargetSampler):
    """Feeds a list of waypoints (K, 3) m as targets; the next one comes when the MR is within ``reach_radius``
    (m) of the current one or after ``max_steps`` steps on it (paper: 50 um or 100 steps). Adds
    ``waypoint_index`` (1,) int64 to the observation spec."""

    def __init__(self, waypoints: torch.Tensor, reach_radius: float = 50e-6, max_steps: int = 100,
                 roi: S.ROI | None = None):
        super().__init__(roi)
        waypoints = torch.as_tensor(waypoints, dtype=torch.float32)
        if waypoints.ndim != 2 or waypoints.shape[-1] != 3 or waypoints.shape[0] < 1:
            raise ValueError(f"waypoints must be (K >= 1, 3) in m, got {tuple(waypoints.shape)}")
        if not reach_radius > 0 or max_steps < 1:
            raise ValueError("reach_radius must be > 0 (m) and max_steps >= 1")
        self.register_buffer("waypoints", waypoints)
        self.reach_radius, self.max_steps = reach_radius, max_steps
        self._index: torch.Tensor | None = None
        self._steps: torch.Tensor | None = None

    def sample(self, td: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        W, dev = td.batch_size[0], td.device
        if self._index is None or self._index.shape[0] != W:
            self._index = torch.zeros(W, dtype=torch.long, device=dev)
            self._steps = torch.zeros(W, dtype=torch.long, device=dev)
        self._index[mask] = 0
        self._steps[mask] = 0
        td.set("waypoint_index", self._index[:, None].clone())
        return self.waypoints.to(dev)[self._index]

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._steps += 1
        advance = (next_tensordict.get("distance")[:, 0] < self.reach_radius) | (self._steps >= self.max_steps)
        last = self.waypoints.shape[0] - 1
        advance &= self._index < last
        self._index = torch.where(advance, self._index + 1, self._index)
        self._steps = torch.where(advance, torch.zeros_like(self._steps), self._steps)
        write_targets(next_tensordict, advance, self.waypoints.to(next_tensordict.device)[self._index])
        next_tensordict.set("waypoint_index", self._index[:, None].clone())
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec = super().transform_observation_spec(observation_spec)
        observation_spec["waypoint_index"] = Unbounded(
            shape=(*observation_spec.shape, 1), dtype=torch.int64, device=observation_spec.device
        )
        return observation_spec


class FixedTargets(TargetSampler):
    """The given targets (W, 3) m at every reset (e.g. a grid of targets for a heat map)."""

    def __init__(self, targets: torch.Tensor, roi: S.ROI | None = None):
        super().__init__(roi)
        targets = torch.as_tensor(targets, dtype=torch.float32)
        if targets.ndim != 2 or targets.shape[-1] != 3 or not torch.isfinite(targets).all():
            raise ValueError(f"targets must be a finite (W, 3) array in m, got shape {tuple(targets.shape)}")
        self.register_buffer("targets", targets)

    def sample(self, td: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        if self.targets.shape[0] != td.batch_size[0]:
            raise ValueError(f"FixedTargets has {self.targets.shape[0]} targets for {td.batch_size[0]} worlds")
        return self.targets.to(td.device)


class PlannedTargets(TargetSampler):
    """Targets from a planner at every reset and step: ``plan(td) -> (W, 3)`` m, given the new state (``td`` holds
    the SI keys: ``mr_pos_observed`` is what the planner may see). Used by navigation among moving obstacles, where
    the target is a point ahead on a path replanned every control step."""

    def __init__(self, plan: Callable[[TensorDictBase], torch.Tensor], roi: S.ROI | None = None):
        super().__init__(roi)
        self.plan = plan

    def sample(self, td: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        return self.plan(td)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        write_targets(next_tensordict, None, self.plan(next_tensordict))
        return next_tensordict
