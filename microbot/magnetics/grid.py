"""A field model baked onto a regular grid: the one evaluation path the simulation uses for every model.

``FieldGrid`` samples any ``FieldModel`` (per-amp field and gradient, 12 x C numbers per node) on a box and
interpolates trilinearly. Positions outside the box are clamped to its faces. The same table is handed to the
Warp wrench kernel (``microbot.sim.kernels``), so torch and the sim see the same field.
"""
from __future__ import annotations

import torch

from microbot.magnetics.base import FieldModel, check_positions


class FieldGrid(FieldModel):
    """Trilinear grid of per-amp field (3, C) and gradient (3, 3, C) over ``[low, high]`` (m)."""

    def __init__(self, table: torch.Tensor, low: torch.Tensor, spacing: torch.Tensor, name: str = "grid"):
        """``table`` (nx, ny, nz, 12, C): rows 0-2 field T/A, rows 3-11 gradient (row-major i, j) T/(m A)."""
        if table.ndim != 5 or table.shape[3] != 12 or min(table.shape[:3]) < 2:
            raise ValueError(f"grid table must be (nx>=2, ny>=2, nz>=2, 12, C), got {tuple(table.shape)}")
        self.table = table.to(torch.float32).contiguous()
        self.low = torch.as_tensor(low, dtype=torch.float64)
        self.spacing = torch.as_tensor(spacing, dtype=torch.float64)
        if (self.spacing <= 0).any():
            raise ValueError(f"grid spacing must be positive (m), got {self.spacing.tolist()}")
        self.shape = tuple(table.shape[:3])
        self.num_coils = table.shape[4]
        self.name = name
        self._poses = None

    @staticmethod
    def node_counts(low, high, spacing: float) -> torch.Tensor:
        """Nodes per axis (3,) of a grid over the box [low, high] (m), at most ``spacing`` (m) apart, two at least."""
        extent = torch.as_tensor(high, dtype=torch.float64) - torch.as_tensor(low, dtype=torch.float64)
        return torch.clamp(torch.ceil(extent / spacing).long() + 1, min=2)

    @classmethod
    def from_model(cls, model: FieldModel, low, high, spacing: float = 1e-3, chunk: int = 20000) -> FieldGrid:
        """Sample ``model`` on a grid covering the box [low, high] (m) with nodes at most ``spacing`` (m) apart."""
        low = torch.as_tensor(low, dtype=torch.float64)
        high = torch.as_tensor(high, dtype=torch.float64)
        if not (high > low).all():
            raise ValueError(f"grid box must have high > low, got low={low.tolist()} high={high.tolist()}")
        if not spacing > 0:
            raise ValueError(f"grid spacing must be positive (m), got {spacing}")
        n = cls.node_counts(low, high, spacing)
        step = (high - low) / (n - 1)
        axes = [low[k] + step[k] * torch.arange(n[k], dtype=torch.float64) for k in range(3)]
        pts = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        rows = []
        for start in range(0, pts.shape[0], chunk):
            f, g = model.field_and_gradient(pts[start : start + chunk])
            rows.append(torch.cat([f, g.reshape(g.shape[0], 9, -1)], dim=1))
        table = torch.cat(rows).reshape(*n.tolist(), 12, model.num_coils)
        grid = cls(table, low, step, name=f"{model.name}@grid")
        grid._poses = model.coil_poses()
        return grid

    def coil_poses(self):
        return self._poses

    @property
    def high(self) -> torch.Tensor:
        return self.low + self.spacing * (torch.tensor(self.shape, dtype=torch.float64) - 1)

    def interpolate(self, positions: torch.Tensor) -> torch.Tensor:
        """(N, 3) m -> (N, 12, C) interpolated table rows (float32)."""
        positions = check_positions(positions)
        dev = positions.device
        table = self.table.to(dev)
        shape = torch.tensor(self.shape, device=dev)
        u = (positions.to(torch.float64) - self.low.to(dev)) / self.spacing.to(dev)
        u = torch.minimum(u.clamp_min(0), (shape - 1).to(u.dtype))
        i0 = torch.minimum(u.floor().long(), shape - 2)
        w = (u - i0).to(torch.float32)
        out = 0
        for corner in range(8):
            o = torch.tensor([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1], device=dev)
            idx = i0 + o
            wk = torch.where(o.bool(), w, 1 - w).prod(-1)
            out = out + wk[:, None, None] * table[idx[:, 0], idx[:, 1], idx[:, 2]]
        return out

    def field_and_gradient(self, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rows = self.interpolate(positions).to(check_positions(positions).dtype)
        return rows[:, :3], rows[:, 3:].reshape(rows.shape[0], 3, 3, -1)
