"""Delay compensation (a Smith predictor): the observed MR position moved on to where the MR will be when the next
command starts to act, so that a policy trained without a loop delay acts on the position its command meets.

A rig's loop lags: a frame is tens of ms old when the policy sees it, and a new set-point acts only after the
driver's dead time and the coils' lag (``microbot sysid`` fits the total as ``D = k + r`` control periods: the
currents acting over a step are ``(1 - r) I_{t-k} + r I_{t-k-1}``). The commands already sent keep moving the MR over
those ``D`` periods; with the quasi-static model sysid fits,

    v(p, a, I) = D(a)^-1 (alpha sum_c g_c I_c G_c(p)^T a + beta z),    D(a) = f_perp (1 - a a^T) + f_par a a^T

(alpha = |m| / drag scale, beta = (buoyancy - weight) / drag scale, G_c the per-amp gradient of coil c, a the MR
axis), the predicted position is the observed one plus ``T`` times the velocity of each future step's known part of
the acting current, and ``D T`` of the gravity drift. Only ``mr_pos_observed`` changes (what a policy sees); the
true ``mr_pos``, the distance and the rewards are untouched. No training: the prediction uses the fitted model alone.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from microbot.curriculum.targets import reset_mask
from microbot.magnetics import FieldModel
from microbot.sim.physics import MRParams


@dataclass(frozen=True)
class LoopModel:
    """The fitted loop (SI): ``delay`` control periods of ``period`` s, ``alpha`` (A m^2), ``beta`` (N), per-coil
    field ``gains`` and the MR whose drag coefficients ``D(a)`` uses."""

    delay: float
    period: float
    alpha: float
    beta: float
    gains: tuple[float, ...]
    mr: MRParams = field(default_factory=MRParams)

    def __post_init__(self) -> None:
        if not (0 <= self.delay <= 2 and self.period > 0 and math.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"LoopModel: delay must be in [0, 2] periods, period and alpha positive, got "
                             f"{self.delay}, {self.period}, {self.alpha}")

    @classmethod
    def from_sysid(cls, fit: dict, period: float = 0.05, mr: MRParams | None = None) -> LoopModel:
        """From ``microbot sysid``'s ``sysid.json`` (``alpha``, ``beta``, ``field_gain``, the fitted delay)."""
        for key in ("alpha", "beta", "field_gain"):
            if key not in fit:
                raise ValueError(f"not a microbot sysid result: no {key!r}")
        return cls(float(fit.get("extra", {}).get("latency_steps", 0.0)), period, float(fit["alpha"]),
                   float(fit["beta"]), tuple(float(g) for g in fit["field_gain"]), mr or MRParams())


class DelayCompensation(Transform):
    """See the module docstring. ``model``: the fitted loop; ``field_model``: the rig's (per-amp field gradient);
    ``i_max``: A per unit of action; ``lowest_z``: m, the lowest the MR's centre gets (lying on the floor): the
    prediction stops there, as the MR does (the quasi-static model knows no contact)."""

    def __init__(self, model: LoopModel, field_model: FieldModel, i_max: float, lowest_z: float | None = None):
        super().__init__(in_keys=["mr_pos_observed", "mr_axis"], out_keys=["mr_pos_observed"])
        self.model, self.field_model, self.i_max, self.lowest_z = model, field_model, float(i_max), lowest_z
        self.k, self.r = int(model.delay + 1e-9), model.delay - int(model.delay + 1e-9)
        self._sent: torch.Tensor | None = None  # (W, k + 2, C) A, the commands sent, newest first

    def _velocity(self, pos: torch.Tensor, axis: torch.Tensor, currents: torch.Tensor) -> torch.Tensor:
        """(W, 3) m/s of the quasi-static model at ``pos`` with ``currents`` (W, C) A, without gravity."""
        m = self.model
        _, grad = self.field_model.field_and_gradient(pos.to(torch.float64))
        a = axis.to(torch.float64) / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12).to(torch.float64)
        g = torch.as_tensor(m.gains, dtype=torch.float64)
        force = m.alpha * torch.einsum("nijc,ni,nc,c->nj", grad.to(torch.float64), a, currents.double(), g)
        return self._mobility(a, force)

    def _mobility(self, a: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
        aa = a[:, :, None] * a[:, None, :]
        eye = torch.eye(3, dtype=torch.float64)
        drag = self.model.mr.drag_perpendicular * (eye - aa) + self.model.mr.drag_parallel * aa
        return torch.linalg.solve(drag, force[:, :, None])[:, :, 0]

    def predict(self, observed: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
        """(W, 3) m: ``observed`` moved on by the commands sent (``_sent``) over the delay, and gravity's drift."""
        m, T = self.model, self.model.period
        shift = torch.zeros(observed.shape, dtype=torch.float64)
        for step in range(1, self.k + 2):  # future steps; hist[j] = I_{t-j}, the newest command first
            j1, j2 = self.k - step, self.k + 1 - step
            known = sum(w * self._sent[:, j] for w, j in (((1 - self.r), j1), (self.r, j2)) if j >= 0 and w > 0)
            if isinstance(known, torch.Tensor):
                shift += T * self._velocity(observed, axis, known)
        a = axis.double() / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12).double()
        up = torch.zeros_like(shift)
        up[:, 2] = m.beta
        shift += m.delay * T * self._mobility(a, up)
        out = observed.double() + shift
        if self.lowest_z is not None:
            out[:, 2] = out[:, 2].clamp_min(min(self.lowest_z, float(observed[:, 2].min())))
        return out.to(observed.dtype)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        cmd = torch.nan_to_num(tensordict.get("action").detach().float(), nan=0.0).clamp(-1, 1) * self.i_max
        if self._sent is None:
            self._sent = torch.zeros(cmd.shape[0], self.k + 2, cmd.shape[-1])
        self._sent = torch.cat([cmd.cpu()[:, None], self._sent[:, :-1]], 1)
        obs = next_tensordict.get("mr_pos_observed")
        pred = self.predict(obs.cpu(), next_tensordict.get("mr_axis").cpu())
        next_tensordict.set("mr_pos_observed", pred.to(obs.device))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self._sent is not None:  # an episode starts with the coils off: nothing in flight
            mask = reset_mask(tensordict, tensordict_reset.batch_size, torch.device("cpu")).cpu()
            self._sent[mask] = 0.0
        return tensordict_reset
