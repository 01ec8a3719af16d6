"""Pulsing laminar flow in a rectangular duct: the flow velocity the MR feels (SI units).

Space: fully developed Poiseuille flow in a rectangular duct of half-width ``a`` and half-height ``b`` (the series
solution, e.g. White, *Viscous Fluid Flow*, eq. 3-48):

    u(y, z) ∝ Σ_{n odd} (-1)^((n-1)/2) / n^3 [1 - cosh(nπz/2a) / cosh(nπb/2a)] cos(nπy/2a),   |y| <= a, |z| <= b,

truncated after ``n_terms`` odd terms and divided by its cross-section mean (computed in closed form from the same
truncated series), so the mean over the cross-section is exactly the set mean velocity. Truncation error: every
omitted term is bounded by 1/n^3, so the remainder is below Σ_{n odd > N} n^-3 <= 1/(4 N^2) with N the last odd n
kept (``truncation_bound``); 20 terms (N = 39) give < 1.7e-4, i.e. < 0.03 % of the centre value (0.5737 for a
square). The centre/mean ratio of a square duct is 2.0963.

Time: a peristaltic pump with ``rollers`` rollers at ``rpm`` pushes one pulse per roller passage, frequency
f = rollers rpm / 60. Over one period (phase φ in [0, 1)) the waveform is a sin² push during the first ``duty``
fraction and a half-sine backflow of peak ``backflow`` (a fraction of the mean) during the rest, scaled so its
period mean is exactly 1 (see ``pulse_shape``).

Per world: mean velocity (m/s) and pump phase. Evaluated in torch on the sim's device, once per control step
(``DuctFlow.velocity``): a few dozen elementwise ops on (W, n_terms) tensors, no host round trip.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from microbot import config

AXES = {"x": 0, "y": 1, "z": 2}
SQUARE_CENTRE_TO_MEAN = 2.0963  # u_max / u_mean of a square duct (Shah & London 1978: 2.0962)


@dataclass
class FlowConfig:
    """A channel flow: duct along ``axis`` through ``centre`` (m), cross-section ``width`` x ``height`` (m).

    ``width`` is along the first of the two other axes in x, y, z order, ``height`` along the second (for axis x:
    width along y, height along z). ``mean_velocity`` = 0 means no flow.
    """

    mean_velocity: float = 0.0  # m/s, cross-section and period mean (a per-world default)
    axis: str = "x"
    centre: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m
    width: float = config.bounded(8e-3, gt=0)  # m
    height: float = config.bounded(8e-3, gt=0)  # m
    rollers: int = config.bounded(3, ge=1)
    rpm: float = config.bounded(20.0, ge=0)  # pump head speed (rev/min); 0 = steady flow
    duty: float = config.bounded(0.6, gt=0, le=1)  # fraction of a period pushing forward
    backflow: float = config.bounded(0.1, ge=0)  # peak backward velocity / mean velocity (0 when duty = 1)
    n_terms: int = config.bounded(20, ge=1)  # odd terms of the duct series

    def __post_init__(self) -> None:
        if self.axis not in AXES:
            raise ValueError(f"axis must be one of x, y, z, got {self.axis!r}")
        if len(self.centre) != 3:
            raise ValueError(f"centre must be three coordinates (m), got {self.centre}")
        config.check_bounds(self)
        if not math.isfinite(self.mean_velocity):
            raise ValueError(f"mean_velocity must be finite (m/s), got {self.mean_velocity}")
        if self.duty == 1 and self.backflow > 0:
            raise ValueError(f"backflow must be 0 when duty = 1, got {self.backflow}")

    @property
    def active(self) -> bool:
        """Whether there is a flow at all (``mean_velocity`` != 0)."""
        return self.mean_velocity != 0

    @property
    def frequency(self) -> float:
        """Pulse frequency (Hz) = rollers x rpm / 60."""
        return self.rollers * self.rpm / 60.0

    @property
    def cross_axes(self) -> tuple[int, int]:
        k = AXES[self.axis]
        others = [i for i in range(3) if i != k]
        return others[0], others[1]


def truncation_bound(n_terms: int) -> float:
    """Upper bound on |series remainder| after ``n_terms`` odd terms (same units as the shape function)."""
    last = 2 * n_terms - 1
    return 1.0 / (4.0 * last**2)


def _odd(n_terms: int, like: torch.Tensor) -> torch.Tensor:
    return torch.arange(1, 2 * n_terms, 2, dtype=like.dtype, device=like.device)


def duct_shape(y: torch.Tensor, z: torch.Tensor, a: float, b: float, n_terms: int = 20) -> torch.Tensor:
    """The unnormalised series shape at (y, z) (m, from the duct axis); 0 outside the cross-section."""
    n = _odd(n_terms, y)
    k = n * math.pi / (2 * a)
    sign = torch.where(((n - 1) / 2) % 2 == 0, 1.0, -1.0).to(y.dtype)
    yy, zz = y[..., None], z[..., None]
    # cosh(k z)/cosh(k b) written with exponentials of non-positive arguments (no overflow for large k b)
    ratio = (torch.exp(k * (zz.abs() - b)) + torch.exp(-k * (zz.abs() + b))) / (1 + torch.exp(-2 * k * b))
    terms = sign / n**3 * (1 - ratio) * torch.cos(k * yy)
    inside = (y.abs() <= a) & (z.abs() <= b)
    return torch.where(inside, terms.sum(-1), torch.zeros_like(y))


def duct_shape_mean(a: float, b: float, n_terms: int = 20) -> float:
    """Cross-section mean of ``duct_shape`` (same truncation), in closed form.

    Per term: (1/4ab) ∫cos(ky)dy ∫[1 - cosh(kz)/cosh(kb)]dz = 2/(π n^4) - 4a/(π^2 n^5 b) tanh(nπb/2a).
    """
    total = 0.0
    for j in range(n_terms):
        n = 2 * j + 1
        total += 2 / (math.pi * n**4) - 4 * a / (math.pi**2 * n**5 * b) * math.tanh(n * math.pi * b / (2 * a))
    return total


def pulse_shape(phase: torch.Tensor, duty: float, backflow: float) -> torch.Tensor:
    """Peristaltic waveform over one period (phase in [0, 1), wrapped), period mean exactly 1.

    g = A sin²(π φ / duty) for φ < duty, else -backflow sin(π (φ - duty) / (1 - duty)), with
    A = 2 (1 + 2 backflow (1 - duty) / π) / duty (the push mean is A duty / 2, the backflow mean 2 backflow (1-duty)/π).
    """
    phi = torch.remainder(phase, 1.0)
    amp = 2 * (1 + 2 * backflow * (1 - duty) / math.pi) / duty
    push = amp * torch.sin(math.pi * phi / duty) ** 2
    if duty >= 1:
        return push
    back = -backflow * torch.sin(math.pi * (phi - duty) / (1 - duty))
    return torch.where(phi < duty, push, back)


class DuctFlow:
    """Per-world pulsing duct flow; ``velocity(pos, time)`` -> (W, 3) m/s on the tensors' device."""

    def __init__(self, cfg: FlowConfig, num_worlds: int, device: torch.device | str = "cpu"):
        self.cfg = cfg
        self.device = torch.device(device)
        self.mean_velocity = torch.full((num_worlds,), float(cfg.mean_velocity), device=self.device)  # m/s
        self.phase = torch.zeros(num_worlds, device=self.device)  # pump phase in periods
        self._a, self._b = cfg.width / 2, cfg.height / 2
        self._norm = 1.0 / duct_shape_mean(self._a, self._b, cfg.n_terms)
        self._centre = torch.tensor(list(cfg.centre), dtype=torch.float32, device=self.device)
        self._along = AXES[cfg.axis]
        self._cross = cfg.cross_axes

    def profile(self, pos: torch.Tensor) -> torch.Tensor:
        """Spatial profile (..., ) for positions (..., 3) m: local speed / mean speed (0 outside the duct)."""
        r = pos.to(torch.float32) - self._centre
        i, j = self._cross
        return self._norm * duct_shape(r[..., i], r[..., j], self._a, self._b, self.cfg.n_terms)

    def modulation(self, time: torch.Tensor) -> torch.Tensor:
        """Time factor (W,) at per-world times (s), including each world's pump phase; mean 1 over a period."""
        if self.cfg.rpm == 0:
            return torch.ones_like(time)
        return pulse_shape(self.cfg.frequency * time + self.phase, self.cfg.duty, self.cfg.backflow)

    def velocity(self, pos: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        """Flow velocity (W, 3) m/s at the MR positions (W, 3) m and per-world times (W,) s."""
        speed = self.mean_velocity * self.modulation(time) * self.profile(pos)
        out = torch.zeros(pos.shape[0], 3, dtype=torch.float32, device=pos.device)
        out[:, self._along] = speed
        return out
