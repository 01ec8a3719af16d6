"""Opt-in observation extensions for any env with the microbot spec (SimEAS, RealEAS alike).

``PositionHistory`` keeps each world's last ``k`` *observed* MR positions (``observation[..., :3]``, i.e. what the
camera reported, noise included) and appends to the 6-float observation either

- ``mode="velocity"``: a least-squares velocity estimate over those k positions (3 floats), in units of
  ``velocity_scale`` m/s, clamped to [-1, 1]; or
- ``mode="history"``: the k - 1 previous observed positions (3 (k - 1) floats, ROI-normalised like the first 3).

The first 6 entries stay [MR position, target]; the spec's ``observation`` grows accordingly, so a policy's input
size must follow ``env.observation_spec["observation"].shape[-1]`` (``microbot.control.ppo.make_actor``).
Append it after the curriculum transforms (they rewrite ``observation[..., 3:6]`` when targets change).
At a reset the buffer of the reset worlds is filled with the new position (velocity 0).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

from microbot import spec as S
from microbot.curriculum._target import reset_mask

MODES = ("velocity", "history")


class PositionHistory(Transform):
    """Extend ``observation`` with a velocity estimate or a stack of past positions (see the module docstring)."""

    def __init__(self, k: int = 3, mode: str = "velocity", velocity_scale: float = 2e-3, roi: S.ROI | None = None,
                 control_period: float | None = None):
        super().__init__(in_keys=[], out_keys=[])
        if int(k) != k or k < 2:
            raise ValueError(f"PositionHistory k must be an integer >= 2 (positions), got {k}")
        if mode not in MODES:
            raise ValueError(f"PositionHistory mode must be one of {', '.join(MODES)}, got {mode!r}")
        if not velocity_scale > 0:
            raise ValueError(f"velocity_scale must be positive (m/s), got {velocity_scale}")
        if control_period is not None and not control_period > 0:
            raise ValueError(f"control_period must be positive (s), got {control_period}")
        self.k, self.mode, self.velocity_scale = int(k), mode, float(velocity_scale)
        self._roi, self._period = roi, control_period
        self._buf: torch.Tensor | None = None  # (W, k, 3) normalised positions, newest first

    @property
    def extra(self) -> int:
        """Floats appended to the observation."""
        return 3 if self.mode == "velocity" else 3 * (self.k - 1)

    @property
    def roi(self) -> S.ROI:
        if self._roi is None:
            self._roi = self.parent.base_env.roi
        return self._roi

    @property
    def control_period(self) -> float:
        if self._period is None:
            self._period = float(self.parent.base_env.cfg.control_period)
        return self._period

    def _slope_weights(self, device) -> torch.Tensor:
        """w_i with Σ w_i x_i = least-squares slope (per control step) of samples x_0 (newest) .. x_{k-1}."""
        t = -torch.arange(self.k, dtype=torch.float32, device=device)
        c = t - t.mean()
        return c / (c * c).sum()

    def _extension(self) -> torch.Tensor:
        buf = self._buf
        if self.mode == "history":
            return buf[:, 1:].reshape(buf.shape[0], -1)
        slope = torch.einsum("k,wkj->wj", self._slope_weights(buf.device), buf)  # normalised units per step
        v = slope * self.roi.half(buf.device) / self.control_period  # m/s
        return (v / self.velocity_scale).clamp(-1.0, 1.0)

    def _write(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get("observation")
        if obs.shape[-1] != 6:
            raise ValueError(f"PositionHistory expects the 6-float microbot observation, got {obs.shape[-1]} floats "
                             "(is it applied twice?)")
        td.set("observation", torch.cat([obs, self._extension().to(obs.dtype)], -1))
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        pos = tensordict_reset.get("observation")[..., :3].reshape(-1, 3)
        mask = reset_mask(tensordict, tensordict_reset.batch_size, tensordict_reset.device).reshape(-1)
        if self._buf is None or self._buf.shape[0] != pos.shape[0] or self._buf.device != pos.device:
            self._buf = pos[:, None].expand(-1, self.k, 3).clone()
        self._buf[mask] = pos[mask, None].expand(-1, self.k, 3)
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._buf is None:
            raise RuntimeError("PositionHistory: step before reset")
        pos = next_tensordict.get("observation")[..., :3].reshape(-1, 3)
        self._buf = torch.cat([pos[:, None], self._buf[:, :-1]], 1)
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if "observation" not in observation_spec.keys():  # noqa: SIM118 - Composite
            raise KeyError("PositionHistory needs the microbot spec key 'observation'")
        old = observation_spec["observation"]
        if old.shape[-1] != 6:
            raise ValueError(f"PositionHistory expects a 6-float observation spec, got {tuple(old.shape)}")
        observation_spec["observation"] = Bounded(-1.0, 1.0, shape=(*old.shape[:-1], 6 + self.extra),
                                                  dtype=old.dtype, device=old.device)
        return observation_spec


class TargetError(Transform):
    """Append the observed error to the target, ``target - MR position``, log-compressed per axis (3 floats).

    The first 6 observation entries are ROI-normalised positions, so an error of tens of µm is ~1e-3 of their
    range: a policy has to learn a very high gain to act on it. This extension gives the same information at a
    usable scale: per axis, e (m) -> sign(e) ln(1 + |e| / scale) / ln(1 + span / scale), where span is the ROI's
    full size along that axis (the largest |e| possible), so the output lies in [-1, 1] and every factor of
    ``1 + |e|/scale`` is worth the same step (``scale`` = 20 µm, 20-mm ROI: 30 µm -> 0.13, 0.3 mm -> 0.40,
    4 mm -> 0.77).
    It is computed from the observation itself (camera noise included), so it adds no information the policy
    lacks, only conditioning. Append it last: it reads ``observation[..., :6]`` and keeps any earlier extension.
    """

    def __init__(self, scale: float = 2e-5, roi: S.ROI | None = None):
        super().__init__(in_keys=[], out_keys=[])
        if not scale > 0:
            raise ValueError(f"TargetError scale must be positive (m), got {scale}")
        self.scale, self._roi = float(scale), roi
        self._consts: tuple[torch.Tensor, torch.Tensor] | None = None  # (half, norm) on the observation's device

    @property
    def roi(self) -> S.ROI:
        """The ROI that normalises the observation (the base env's unless given)."""
        if self._roi is None:
            self._roi = self.parent.base_env.roi
        return self._roi

    def error(self, obs: torch.Tensor) -> torch.Tensor:
        """The compressed error (..., 3), dimensionless in [-1, 1], for observations (..., >= 6)."""
        if self._consts is None or self._consts[0].device != obs.device or self._consts[0].dtype != obs.dtype:
            half = self.roi.half(obs.device).to(obs.dtype)  # built once, not on every step
            self._consts = half, torch.log1p(2.0 * half / self.scale)
        half, norm = self._consts
        e = (obs[..., 3:6] - obs[..., :3]) * half  # m
        return torch.sign(e) * torch.log1p(e.abs() / self.scale) / norm

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs = next_tensordict.get("observation")
        next_tensordict.set("observation", torch.cat([obs, self.error(obs)], -1))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if "observation" not in observation_spec.keys():  # noqa: SIM118 - Composite
            raise KeyError("TargetError needs the microbot spec key 'observation'")
        old = observation_spec["observation"]
        if old.shape[-1] < 6:
            raise ValueError(f"TargetError expects an observation of at least 6 floats, got {tuple(old.shape)}")
        observation_spec["observation"] = Bounded(-1.0, 1.0, shape=(*old.shape[:-1], old.shape[-1] + 3),
                                                  dtype=old.dtype, device=old.device)
        return observation_spec
