"""Shared helper: write new targets into a tensordict and keep observation and distance consistent."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from microbot import spec as S


def write_targets(td: TensorDictBase, roi: S.ROI, mask: torch.Tensor | None, targets: torch.Tensor) -> None:
    """Set ``target_pos`` (m) where ``mask`` (W,) is True and refresh ``observation[..., 3:6]`` and ``distance``."""
    old = td.get("target_pos")
    new = targets.to(old) if mask is None else torch.where(mask[..., None], targets.to(old), old)
    td.set("target_pos", new)
    obs = td.get("observation").clone()
    obs[..., 3:6] = roi.normalise(new)  # the target part; PositionHistory's block does not depend on it
    # (TargetError's does: it is recomputed in the env's next step, or by the caller, see evaluate._rollout)
    td.set("observation", obs)
    td.set("distance", S.distance(td.get("mr_pos"), new))


def reset_mask(tensordict: TensorDictBase | None, batch_size: torch.Size, device) -> torch.Tensor:
    """The worlds a reset concerns: ``_reset`` if the caller gave one, else all."""
    mask = None if tensordict is None else tensordict.get("_reset", None)
    if mask is None:
        return torch.ones(batch_size, dtype=torch.bool, device=device)
    return mask.reshape(batch_size).to(device)
