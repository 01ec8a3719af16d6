"""System identification of the sim's physical parameters from logged trajectories (``microbot sysid``).

Model (overdamped: the MR's inertial time M / f ≈ 0.4 ms is far below a 50-ms control step), per control step n
with the currents I held, the MR axis a and the mid-step position p:

    s D(a) v = |m| Σ_c g_c I_c G_c(p)^T a  +  (B - W) z,       D(a) = f⊥ (1 - a aᵀ) + f∥ a aᵀ  (nominal Tirado drag)

where v is the finite-difference velocity, G_c the per-amp gradient of coil c (the field model), s the drag scale,
|m| the moment, g_c the field gain of coil c, B - W the buoyancy-corrected weight (up). Dividing by s it is *linear*:

1. Field gain: where the log has the field at the MR (``field_T``; the sim reports it), least squares of
   B_logged = Σ_c g_c I_c B_c(p) gives every g_c. Without it the gains are taken as 1.
2. Velocity regression: D(a) v = α Σ_c g_c I_c G_c^T a + β z, least squares in (α, β) = (|m| / s, (B - W) / s).

Identifiability: from kinematics, force and drag only appear as ratios, so (|m|, s, B - W) -> k (|m|, s, B - W)
leaves every trajectory unchanged: exactly one absolute anchor is needed. ``anchor`` picks it: ``net_weight``
(default; W - B from the MR's volume and the NdFeB / oil densities, the best-known quantity on a rig), ``moment``
(the magnet's datasheet) or ``drag_scale`` (the oil's viscosity). The fit residual is reported in velocity units
(RMS of D⁻¹ (y - X θ)) and relative to the RMS speed: it is what the model cannot explain (noise, contact, model
error), i.e. the part of the sim-to-real gap that no parameter value closes.

Samples with the MR within ``margin`` of the floor or outside the ROI (contacts), and steps over which the MR
turned by more than ``max_turn`` (a field jump: see ``usable``) are left out, so the excitation should hold each
current set for a few control steps.
"""
from __future__ import annotations

import itertools
import json
import math
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict

from microbot import spec as S
from microbot.apps.choices import ANCHORS
from microbot.errors import UserError
from microbot.logging.replay import iter_messages
from microbot.sim.physics import MRParams


@dataclass
class Samples:
    """Transitions (N,): start/end positions (m), dt (s), currents (A) held over the step, end axis, end field (T),
    start axis, and the currents of the two steps before (N, 2, C) A: [t-1, t-2], 0 before an episode's start."""

    p0: torch.Tensor
    p1: torch.Tensor
    dt: torch.Tensor
    currents: torch.Tensor
    axis: torch.Tensor
    field: torch.Tensor | None = None
    axis0: torch.Tensor | None = None
    currents_prev: torch.Tensor | None = None

    OPTIONAL = ("field", "axis0", "currents_prev")

    def __len__(self) -> int:
        return int(self.p0.shape[0])

    def select(self, keep: torch.Tensor) -> Samples:
        return Samples(self.p0[keep], self.p1[keep], self.dt[keep], self.currents[keep], self.axis[keep],
                       **{k: None if getattr(self, k) is None else getattr(self, k)[keep] for k in self.OPTIONAL})

    @staticmethod
    def cat(parts: list[Samples]) -> Samples:
        if not parts:
            raise ValueError("no transitions to fit")
        opt = {k: torch.cat([getattr(p, k) for p in parts]) if all(getattr(p, k) is not None for p in parts) else None
               for k in Samples.OPTIONAL}
        return Samples(*(torch.cat([getattr(p, k) for p in parts]) for k in ("p0", "p1", "dt", "currents", "axis")),
                       **opt)


@dataclass
class SysIdResult:
    moment: float  # A m^2
    drag_scale: float
    buoyancy: float  # N (up)
    net_weight: float  # N, W - B (down)
    field_gain: list[float]  # per coil
    anchor: str
    samples: int
    residual_rms: float  # m/s
    residual_rel: float  # residual RMS / RMS speed
    field_residual_rel: float | None  # field fit residual RMS / RMS |B| (None without a field channel)
    alpha: float  # |m| / s  (A m^2)
    beta: float  # (B - W) / s  (N)
    extra: dict = field(default_factory=dict)


# --- data ------------------------------------------------------------------------------------------------------
def samples_from_rollout(td, control_period: float = 0.05) -> Samples:
    """Transitions of a TorchRL rollout ``[W, T]`` (or ``[T]``) of a microbot env (keys of the microbot spec)."""
    if not control_period > 0:
        raise ValueError(f"control_period must be positive (s), got {control_period}")
    for key in ("mr_pos", ("next", "mr_pos"), ("next", "currents"), ("next", "mr_axis")):
        if key not in td.keys(include_nested=True):
            raise KeyError(f"rollout has no {key!r}: not a microbot-spec rollout")
    flat = td.reshape(-1)
    nxt = flat["next"]
    fld = nxt.get("field", None)
    n = flat.shape[0]
    keys = flat.keys()
    return Samples(flat["mr_pos"].double(), nxt["mr_pos"].double(),
                   torch.full((n,), float(control_period), dtype=torch.float64),
                   nxt["currents"].double(), nxt["mr_axis"].double(), None if fld is None else fld.double(),
                   flat["mr_axis"].double() if "mr_axis" in keys else None,
                   _before(td) if "currents" in keys else None)


def _before(td) -> torch.Tensor:
    """(N, 2, C) A: the currents of the two steps before each step of a rollout ``[W, T]`` (0 before its start)."""
    cur = td["currents"].double()
    if cur.ndim == 2:
        cur = cur[None]
    prev2 = torch.cat([torch.zeros_like(cur[:, :1]), cur[:, :-1]], 1)
    return torch.stack([cur, prev2], -2).reshape(-1, 2, cur.shape[-1])


def _earlier(seq: list[dict], a: dict) -> list | None:
    """The currents of row ``a`` and of the row before it in the episode ``seq`` (0 A before its start)."""
    k = seq.index(a)
    rows = [a, seq[k - 1] if k > 0 and seq[k - 1]["step"] == a["step"] - 1 else None]
    out = [r.get("currents_A") if r is not None else [0.0] * len(a["currents_A"]) for r in rows]
    return None if any(c is None or None in c for c in out) else out


def samples_from_mcap(paths: list[Path]) -> Samples:
    """Transitions from the ``/env<w>/plot`` channels of RolloutLogger MCAP files (consecutive steps of an episode)."""
    rows: dict[tuple[int, int], list[dict]] = {}
    for path in paths:
        for _, channel, msg in iter_messages(Path(path)):
            if channel.topic.startswith("/env") and channel.topic.endswith("/plot"):
                d = json.loads(msg.data)
                rows.setdefault((d["world"], d["episode"]), []).append(d)
    parts = []
    for seq in rows.values():
        seq.sort(key=lambda d: d["step"])
        for a, b in itertools.pairwise(seq):
            if b["step"] != a["step"] + 1 or None in (*a["mr_pos_m"], *b["mr_pos_m"], *b["currents_A"], *b["mr_axis"]):
                continue
            f, before = b.get("field_T"), _earlier(seq, a)
            parts.append((a["mr_pos_m"], b["mr_pos_m"], b["time_s"] - a["time_s"], b["currents_A"], b["mr_axis"],
                          None if f is None or None in f else f, None if None in a["mr_axis"] else a["mr_axis"],
                          before))
    if not parts:
        raise ValueError(f"no consecutive logged steps in {', '.join(map(str, paths))}: nothing to fit")
    t = lambda i: torch.tensor([p[i] for p in parts], dtype=torch.float64)
    opt = [t(i) if all(p[i] is not None for p in parts) else None for i in (5, 6, 7)]
    return Samples(t(0), t(1), t(2), t(3), t(4), *opt)


def load_rollout(path: Path) -> TensorDict:
    """A rollout saved as ``torch.save(td.to_dict(), path)``, read as data only (``weights_only=True``: a crafted
    file cannot run code)."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, zipfile.BadZipFile, EOFError, RuntimeError, ValueError, OSError) as e:
        raise UserError(f"{path}: not a rollout saved as plain tensors ({str(e).splitlines()[0][:160]})") from None
    if isinstance(data, dict):
        return TensorDict.from_dict(data)
    raise UserError(f"{path}: not a rollout (expected a dict of tensors, got {type(data).__name__})")


def load_samples(inputs: list[str | Path], control_period: float = 0.05) -> Samples:
    """MCAP files, run directories (their rollouts/*.mcap) or saved rollouts (.pt tensordicts)."""
    mcaps, parts = [], []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted((p / "rollouts").glob("*.mcap")) or sorted(p.glob("*.mcap"))
            if not found:
                raise FileNotFoundError(f"{p}: no rollouts/*.mcap in this run directory")
            mcaps += found
        elif p.suffix == ".mcap" and p.is_file():
            mcaps.append(p)
        elif p.suffix == ".pt" and p.is_file():
            parts.append(samples_from_rollout(load_rollout(p), control_period))
        else:
            raise FileNotFoundError(f"{p}: not a run directory, .mcap or .pt rollout")
    if mcaps:
        parts.append(samples_from_mcap(mcaps))
    return Samples.cat(parts)


# --- the fit ---------------------------------------------------------------------------------------------------
def usable(s: Samples, roi: S.ROI, floor_z: float, margin: float, max_turn: float) -> torch.Tensor:
    """(N,) True where both ends of a step are inside the ROI, at least ``margin`` (m) above the floor, and the MR
    turned less than ``max_turn`` (rad) over the step (where the start axis is known).

    Why the turn filter: the model takes the axis as constant over the step. A real MR re-aligns within ~1 ms, but
    the sim's wrench kernel evaluates the force with the axis at the start of each physics substep, so after a field
    jump the first substep (1/substeps of the step) pushes along the old axis: up to ~30 % force error on such steps.
    """
    lo, hi = roi.low().double(), roi.high().double()
    ok = torch.ones(len(s), dtype=torch.bool)
    for p in (s.p0, s.p1):
        ok &= ((p >= lo) & (p <= hi)).all(-1) & (p[:, 2] >= floor_z + margin)
    if s.axis0 is not None:
        cos = (s.axis0 * s.axis).sum(-1) / (s.axis0.norm(dim=-1) * s.axis.norm(dim=-1)).clamp_min(1e-12)
        ok &= cos >= math.cos(max_turn)
    return ok & (s.dt > 0)


def fit(samples: Samples, field_model, mr: MRParams | None = None, anchor: str = "net_weight",
        anchor_value: float | None = None, roi: S.ROI | None = None, floor_z: float = -0.005,
        margin: float = 0.8e-3, max_turn: float = math.radians(5.0)) -> SysIdResult:
    """Fit (|m|, s, B, g_c) to ``samples`` with the per-amp ``field_model`` (see the module docstring)."""
    mr = mr or MRParams()
    if anchor not in ANCHORS:
        raise ValueError(f"anchor must be one of {', '.join(ANCHORS)}, got {anchor!r}")
    nominal = {"net_weight": mr.weight - mr.buoyancy, "moment": mr.moment, "drag_scale": 1.0}[anchor]
    value = nominal if anchor_value is None else float(anchor_value)
    if not value > 0:
        raise ValueError(f"anchor {anchor} must be positive, got {value}")
    s = samples.select(usable(samples, roi or S.ROI(), floor_z, margin, max_turn))
    if len(s) < 20:
        raise ValueError(f"only {len(s)} transitions with the MR free in the fluid and not turning: need at least 20 "
                         "(hold each excitation current for a few control steps)")
    mid = 0.5 * (s.p0 + s.p1)
    fb, grad = field_model.field_and_gradient(mid.to(torch.float64))
    fb, grad = fb.double(), grad.double()  # (N, 3, C), (N, 3, 3, C)
    C = fb.shape[-1]
    gain, field_rel = torch.ones(C, dtype=torch.float64), None
    if s.field is not None:  # the logged field is the one at the end of the step
        fb1 = field_model.field_and_gradient(s.p1.to(torch.float64))[0].double()
        X = (fb1 * s.currents[:, None, :]).reshape(-1, C)  # B_i = Σ_c g_c I_c b_ic
        y = s.field.reshape(-1)
        gain = torch.linalg.lstsq(X, y[:, None]).solution[:, 0]
        field_rel = float((y - X @ gain).pow(2).mean().sqrt() / y.pow(2).mean().sqrt())
    lags = LATENCY_GRID if s.currents_prev is not None else (0.0,)
    fits = {lag: _velocity_fit(s, _blend(s, lag), grad, gain, mr) for lag in lags}
    best = min(v[2] for v in fits.values())  # the loop delay that explains the motion best; the shortest of ties
    lag = min(k for k, v in fits.items() if v[2] <= best * (1 + 1e-3))
    alpha, beta, rms, speed = fits[lag]
    if not (alpha > 0 and beta < 0):
        raise ValueError(f"fit is unphysical (|m|/s = {alpha:.3g}, (B - W)/s = {beta:.3g}): too little excitation?")
    if anchor == "net_weight":
        scale = value / -beta
    elif anchor == "moment":
        scale = value / alpha
    else:
        scale = value
    moment, net = alpha * scale, -beta * scale
    return SysIdResult(moment=moment, drag_scale=scale, buoyancy=mr.weight - net, net_weight=net,
                       field_gain=gain.tolist(), anchor=anchor, samples=len(s), residual_rms=rms,
                       residual_rel=rms / max(speed, 1e-30), field_residual_rel=field_rel, alpha=alpha, beta=beta,
                       extra={"anchor_value": value, "speed_rms": speed, "transitions_total": len(samples),
                              "latency_steps": lag,
                              "latency_residual_rel": {f"{k:g}": round(v[2] / max(v[3], 1e-30), 5)
                                                       for k, v in fits.items()}})


# the loop delays tried, in control periods: with k + r of them (k whole, 0 <= r < 1) the currents acting over a step
# are (1 - r) I_{t-k} + r I_{t-k-1}, the time-weighted mean of the two commands in force during it
LATENCY_GRID = tuple(k / 10 for k in range(21))


def _blend(s: Samples, lag: float) -> torch.Tensor:
    """The currents (N, C) acting over each step when the loop lags by ``lag`` (0..2) control periods."""
    history = torch.cat([s.currents[:, None], s.currents_prev, torch.zeros_like(s.currents[:, None])], 1)
    k = min(int(lag), 2)
    r = lag - k
    return (1 - r) * history[:, k] + r * history[:, k + 1]


def _velocity_fit(s: Samples, currents: torch.Tensor, grad: torch.Tensor, gain: torch.Tensor, mr: MRParams):
    """Least squares of D(a) v = alpha sum_c g_c I_c G_c^T a + beta z: (alpha, beta, residual RMS m/s, RMS speed)."""
    a = s.axis / s.axis.norm(dim=-1, keepdim=True)
    v = (s.p1 - s.p0) / s.dt[:, None]
    aa = a[:, :, None] * a[:, None, :]
    eye = torch.eye(3, dtype=torch.float64)
    D = mr.drag_perpendicular * (eye - aa) + mr.drag_parallel * aa  # (N, 3, 3)
    y = (D @ v[:, :, None])[:, :, 0]
    fhat = torch.einsum("nijc,ni,nc,c->nj", grad, a, currents, gain)  # per unit moment, N / (A m^2)
    z = torch.zeros_like(fhat)
    z[:, 2] = 1.0
    X = torch.stack([fhat.reshape(-1), z.reshape(-1)], -1)
    alpha, beta = torch.linalg.lstsq(X, y.reshape(-1, 1)).solution[:, 0].tolist()
    res = (y.reshape(-1) - X @ torch.tensor([alpha, beta], dtype=torch.float64)).reshape(-1, 3)
    res_v = torch.linalg.solve(D, res[:, :, None])[:, :, 0]
    return alpha, beta, float(res_v.pow(2).sum(-1).mean().sqrt()), float(v.pow(2).sum(-1).mean().sqrt())


def to_recipe_yaml(r: SysIdResult, mr: MRParams | None = None, spread: float = 0.0) -> str:
    """A ``randomize:`` section (valid in any recipe) centred on the fit, ± ``spread`` (fraction), with the fit
    in comments. The per-coil gains go to ``field_gain_nominal``, times a ``field_gain`` factor in 1 ± spread."""
    mr = mr or MRParams()
    if not 0 <= spread < 1:
        raise ValueError(f"spread must be in [0, 1), got {spread}")

    def rng(x: float) -> str:
        return f"[{x * (1 - spread):.6g}, {x * (1 + spread):.6g}]"

    g = r.field_gain
    lines = [
        f"# microbot sysid: {r.samples} transitions, anchor {r.anchor} = {r.extra['anchor_value']:.6g}",
        (f"# moment {r.moment:.6g} A m^2, drag_scale {r.drag_scale:.6g}, buoyancy {r.buoyancy:.6g} N, "
         f"net weight {r.net_weight:.6g} N"),
        f"# field gain per coil: {', '.join(f'{x:.4f}' for x in g)}",
        f"# velocity residual {r.residual_rms * 1e6:.3g} um/s RMS ({100 * r.residual_rel:.2f} % of the RMS speed)",
        "randomize:",
        f"  moment: {rng(r.moment / mr.moment)}  # factor on the nominal {mr.moment:.6g} A m^2",
        f"  drag_scale: {rng(r.drag_scale)}",
        f"  buoyancy: {rng(r.buoyancy / mr.buoyancy)}  # factor on the nominal {mr.buoyancy:.6g} N",
        f"  field_gain: [{1 - spread:.6g}, {1 + spread:.6g}]",
        f"  field_gain_nominal: [{', '.join(f'{x:.6g}' for x in g)}]",
    ]
    lag = r.extra.get("latency_steps", 0.0)
    if lag > 0:  # the loop's delay: whole steps of the sim's latency, then its action_delay (a fraction of a period)
        whole = int(lag + 1e-9)
        part = round(lag - whole, 3)
        lines.append(f"  action_delay: [{part:g}, {part:g}]  # the loop lags {lag:g} control periods (commands, "
                     "coils, cameras)")
        if whole:
            lines += [f"  latency: [{whole}, {whole}]", "env:", f"  max_latency: {whole}"]
    return "\n".join(lines) + "\n"
