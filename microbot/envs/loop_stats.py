"""Timing of the rig's fixed-rate control loop (s), kept per step for the latency figures."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class LoopStats:
    """Per-step timing of the control loop (s): lateness of the wake-up vs the deadline (jitter), deadline ->
    observation ready (latency), age of the frames used, and the actual period."""

    late: list[float] = field(default_factory=list)
    latency: list[float] = field(default_factory=list)
    frame_age: list[float] = field(default_factory=list)
    period: list[float] = field(default_factory=list)
    overruns: int = 0

    def percentiles(self, qs=(50, 90, 99, 100)) -> dict[str, dict[str, float]]:
        out = {}
        for name in ("late", "latency", "frame_age", "period"):
            v = np.asarray(getattr(self, name))
            out[name] = {f"p{q}": float(np.percentile(v, q)) for q in qs} if len(v) else {}
        return out


@dataclass
class TrackStats:
    """The tracker's own error where the truth is known (a virtual rig): tracked minus true position (m) at each
    frame's capture time, with the true speed then (m/s)."""

    error: list[np.ndarray] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)

    def add(self, error, speed: float) -> None:
        self.error.append(np.asarray(error, float).reshape(3))
        self.speed.append(float(speed))

    def summary(self, moving_m_s: float = 1e-3) -> dict:
        """Per axis (x, y, z), in µm: mean (bias), std and RMS of the error, at rest (true speed below
        ``moving_m_s``) and moving, with their counts; and the RMS of the 3D error."""
        if not self.error:
            return {"n": 0}
        e, v = np.stack(self.error) * 1e6, np.asarray(self.speed)
        out = {"n": len(e), "moving_above_mm_s": moving_m_s * 1e3}
        for name, mask in (("rest", v < moving_m_s), ("moving", v >= moving_m_s), ("all", np.ones(len(v), bool))):
            part = e[mask]
            out[name] = {"n": int(mask.sum())} | ({
                "mean_um": np.round(part.mean(0), 1).tolist(), "std_um": np.round(part.std(0), 1).tolist(),
                "rms_um": np.round(np.sqrt((part ** 2).mean(0)), 1).tolist(),
                "rms_3d_um": round(float(np.sqrt((part ** 2).sum(1).mean())), 1)} if mask.any() else {})
        return out
