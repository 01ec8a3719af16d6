"""Domain randomisation: per-world physical parameters drawn at every reset.

``RandomizeConfig`` (the recipe's ``randomize:`` section) holds ``[low, high]`` ranges; an unset (null) range means
that parameter keeps its nominal value. Ranges are uniform; moment, buoyancy and field gain are *factors* on the
nominal values (MRParams, gain 1), the others absolute:

- ``moment`` (factor on |m|), ``buoyancy`` (factor on the buoyant force), ``field_gain`` (factor, drawn per coil),
- ``drag_scale`` (the sim's drag multiplier), ``friction`` (sliding coefficient of every contact),
- ``latency`` (integer control steps, both ends included; needs ``env.max_latency`` >= high),
- ``action_delay`` (a further fraction of a control period, in [0, 1]: a rig's dead time and coil lag, e.g. the
  loop delay ``microbot sysid`` fits),
- ``obs_noise`` (m, std of the Gaussian position noise), ``flow_mean`` (m/s; only with a flow).

``field_gain_nominal`` (one factor per coil, e.g. from ``microbot sysid``) is not a range: it sets the per-coil gains
every reset, multiplied by the ``field_gain`` draw when that is set too.

``DomainRandomization`` applies them through ``SimEAS.set_params`` for the worlds being reset
(``microbot.apps.evaluation.robustness`` measures a trained policy's error against a parameter mismatch).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from microbot.curriculum.targets import reset_mask

FACTORS = ("moment", "buoyancy", "field_gain")  # relative to the nominal value
NON_NEGATIVE = ("moment", "buoyancy", "field_gain", "drag_scale", "friction", "latency", "obs_noise", "action_delay")


@dataclass
class RandomizeConfig:
    """Uniform ``[low, high]`` ranges per parameter (see the module docstring for units); null = not randomised."""

    moment: list[float] | None = None
    drag_scale: list[float] | None = None
    buoyancy: list[float] | None = None
    field_gain: list[float] | None = None
    latency: list[int] | None = None
    action_delay: list[float] | None = None
    obs_noise: list[float] | None = None
    friction: list[float] | None = None
    flow_mean: list[float] | None = None
    field_gain_nominal: list[float] | None = None  # per-coil factors (not a range)

    def __post_init__(self) -> None:
        g = self.field_gain_nominal
        if g is not None and (len(g) == 0 or any(not x > 0 for x in g)):
            raise ValueError(f"field_gain_nominal must be positive per-coil factors, got {list(g)}")
        for f in fields(self):
            r = getattr(self, f.name)
            if r is None or f.name == "field_gain_nominal":
                continue
            if len(r) != 2 or not r[0] <= r[1]:
                raise ValueError(f"{f.name} must be [low, high] with low <= high, got {list(r)}")
            if f.name in NON_NEGATIVE and r[0] < 0:
                raise ValueError(f"{f.name} must be >= 0, got {list(r)}")
            if f.name in ("moment", "drag_scale") and r[0] <= 0:
                raise ValueError(f"{f.name} must be > 0, got {list(r)}")
            if f.name == "action_delay" and r[1] > 1:
                raise ValueError(f"action_delay is a fraction of a control period in [0, 1], got {list(r)}")
            if f.name == "latency" and any(int(x) != x for x in r):
                raise ValueError(f"latency must be whole control steps, got {list(r)}")

    @property
    def active(self) -> dict[str, list]:
        """Set entries (ranges, and ``field_gain_nominal``)."""
        return {f.name: list(getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) is not None}


class DomainRandomization(Transform):
    """Draw the configured per-world parameters for the worlds being reset (a TorchRL transform on SimEAS)."""

    def __init__(self, cfg: RandomizeConfig, seed: int = 0):
        super().__init__(in_keys=[], out_keys=[])
        self.cfg, self.seed = cfg, int(seed)
        self._gen: torch.Generator | None = None
        self._nominal: dict[str, torch.Tensor] | None = None

    def _base(self):
        base = self.parent.base_env
        if not hasattr(base, "set_params"):
            raise TypeError(f"DomainRandomization needs an env with set_params (SimEAS), got {type(base).__name__}")
        return base

    def _check(self, base) -> None:
        lat = self.cfg.latency
        if lat is not None and lat[1] > base.cfg.max_latency:
            raise ValueError(f"randomize.latency high ({lat[1]}) exceeds env.max_latency ({base.cfg.max_latency})")
        if self.cfg.flow_mean is not None and base.sim.flow is None:
            raise ValueError("randomize.flow_mean needs a flow (env.flow.mean_velocity != 0)")
        g = self.cfg.field_gain_nominal
        if g is not None and len(g) != base.sim.num_coils:
            raise ValueError(f"randomize.field_gain_nominal has {len(g)} factors for {base.sim.num_coils} coils")

    def sample(self, base, n: int) -> dict[str, torch.Tensor]:
        """Draw the values for ``n`` worlds (full per-world shapes of the parameter tensors)."""
        dev = base.device
        if self._gen is None:
            self._check(base)
            self._gen = torch.Generator(device=dev)
            self._gen.manual_seed(self.seed)
            mr = base.sim.cfg.mr
            self._nominal = {"moment": torch.tensor(mr.moment), "buoyancy": torch.tensor(mr.buoyancy),
                             "field_gain": torch.tensor(1.0)}
        out = {}
        ranges = {k: v for k, v in self.cfg.active.items() if k != "field_gain_nominal"}
        for name, (lo, hi) in ranges.items():
            shape = (n, base.sim.num_coils) if name == "field_gain" else (n,)
            if name == "latency":
                out[name] = torch.randint(int(lo), int(hi) + 1, shape, generator=self._gen, device=dev)
                continue
            u = lo + (hi - lo) * torch.rand(shape, generator=self._gen, device=dev)
            out[name] = u * self._nominal[name].to(dev) if name in FACTORS else u
        if self.cfg.field_gain_nominal is not None:
            g = torch.tensor(self.cfg.field_gain_nominal, dtype=torch.float32, device=dev)
            out["field_gain"] = out.get("field_gain", torch.ones(n, base.sim.num_coils, device=dev)) * g
        return out

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        base = self._base()
        mask = reset_mask(tensordict, base.batch_size, base.device)
        values = self.sample(base, base.batch_size[0])
        if values:
            base.set_params(mask, **values)
        return tensordict_reset

    def transform_observation_spec(self, observation_spec):
        return observation_spec  # parameters only: the spec is unchanged
