"""The virtual rig's plant: how its world differs from the simulation a policy was trained in.

A real EAS never matches its model. ``PlantConfig`` gives the virtual rig the same kinds of difference, each a
number with a unit, read from ``microbot rig virtual`` flags or a YAML file (``--plant FILE``; keys are the field
names below). The defaults are the **realistic mismatch** (``REALISTIC``), chosen as the size a lab would find
between a careful model and its rig, not as a worst case:

============================  =========  ==========================================================================
moment_scale                  0.85       the MR's moment / the model's (a cut NdFeB fragment's remanence is
                                         10-20 % below the bulk value the model assumes)
drag_scale                    1.3        drag / the Tirado cylinder drag (a rough body, the floor and walls within
                                         a few diameters raise it by 20-50 %)
coil_gain_std                 0.05       each coil's field per amp ~ N(1, 0.05) (driver gain and calibration)
coil_tau_s                    0.015 s    first-order lag of each coil's current (L/R with the driver's loop)
command_delay_s               0.010 s    dead time before a new set-point acts (tracking, policy, serial)
camera_delay_s                0.020 s    a frame reaches the host this long after its capture (exposure, readout,
                                         JPEG, transfer)
coil_shift_m / coil_tilt_deg  0.5 mm/0.5°  each coil's position / axis off the model's (assembly tolerance): a
                                         different field *shape*, not only a scale (coil-geometry models only)
noise_std / blur_sigma_px     5 / 1.2    camera sensor noise (grey levels) and optical blur (px); the training
                                         sim's camera model assumes 3 / 1.2 (a blur of 1.5 px already hides the
                                         ROI's 2.5-px corner marks from the calibration)
field_model                   paper      the field model of the plant (``paper_centre``, ``octomag`` or a YAML
                                         file make a different EAS altogether)
============================  =========  ==========================================================================

``MATRIX`` names four plants a policy is compared on (``microbot reproduce --only rig_plants``): the realistic
mismatch, ``slow`` (its delays 1.5x, a weaker MR in more viscous oil), ``laggy`` (delays of 2.2 control periods in
all) and ``strong`` (a stronger MR, short delays, coil gains +-10 %); ``loop_delay_periods`` gives each its delay.

``IDEAL`` is the training sim itself (every scale 1, no lags, the renderer's defaults): the virtual rig as it was
before plants, where only the tracker and the loop's timing differ from SimEAS. Random draws (gains, coil
offsets) come from ``seed``, so a plant is one fixed rig.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import yaml

from microbot.magnetics import CoilSystem, load_field_model

NUM_COILS = 8


@dataclass(frozen=True)
class PlantConfig:
    """The virtual rig's physics and cameras relative to the training sim (SI; see the module docstring)."""

    moment_scale: float = 0.85
    drag_scale: float = 1.3
    coil_gain_std: float = 0.05
    coil_gains: tuple[float, ...] | None = None  # explicit per-coil gains (replace coil_gain_std's draw)
    coil_tau_s: float = 0.015
    command_delay_s: float = 0.010
    camera_delay_s: float = 0.020
    coil_shift_m: float = 0.5e-3
    coil_tilt_deg: float = 0.5
    noise_std: float = 5.0
    blur_sigma_px: float = 1.2
    field_model: str = "paper"
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("moment_scale", "drag_scale"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"plant {name} must be a positive factor, got {getattr(self, name)}")
        for name in ("coil_gain_std", "coil_tau_s", "command_delay_s", "camera_delay_s", "coil_shift_m",
                     "coil_tilt_deg", "noise_std", "blur_sigma_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"plant {name} must be a finite number >= 0, got {v!r}")
        if self.command_delay_s > 0.05 or self.camera_delay_s > 0.2:
            raise ValueError("plant command_delay_s must be <= 0.05 s and camera_delay_s <= 0.2 s (one control "
                             "period, four periods)")
        if self.coil_gains is not None:
            g = tuple(float(x) for x in self.coil_gains)
            if len(g) != NUM_COILS or not all(math.isfinite(x) and x > 0 for x in g):
                raise ValueError(f"plant coil_gains must be {NUM_COILS} positive factors, got {self.coil_gains}")
            object.__setattr__(self, "coil_gains", g)

    def gains(self) -> np.ndarray:
        """(8,) field gain of each coil: ``coil_gains``, else a draw of N(1, coil_gain_std) (clipped at 0.5)."""
        if self.coil_gains is not None:
            return np.asarray(self.coil_gains)
        rng = np.random.default_rng(self.seed)
        return np.clip(1.0 + self.coil_gain_std * rng.standard_normal(NUM_COILS), 0.5, None)

    def summary(self) -> dict:
        """The plant as plain data, with the drawn gains (for summaries and figures)."""
        return {**asdict(self), "coil_gains": [round(float(g), 4) for g in self.gains()]}


# the plant's numbers that ``microbot rig virtual`` and ``train --rig virtual`` take as flags (--moment-scale ...)
PLANT_FLAGS = ("moment_scale", "drag_scale", "coil_gain_std", "coil_tau_s", "command_delay_s", "camera_delay_s",
               "coil_shift_m", "coil_tilt_deg", "noise_std", "blur_sigma_px")

REALISTIC = PlantConfig()
IDEAL = PlantConfig(moment_scale=1.0, drag_scale=1.0, coil_gain_std=0.0, coil_tau_s=0.0, command_delay_s=0.0,
                    camera_delay_s=0.0, coil_shift_m=0.0, coil_tilt_deg=0.0, noise_std=3.0, blur_sigma_px=1.2)
# the plant matrix (issue 40): rigs a policy was not tuned on, each one lab's plausible EAS. Loop delay in control
# periods (50 ms) = (command delay + camera delay + coil lag) / 50 ms: realistic 0.9, slow 1.35, laggy 2.2, strong 0.46
SLOW = replace(REALISTIC, moment_scale=0.7, drag_scale=1.6, coil_tau_s=0.0225, command_delay_s=0.015,
               camera_delay_s=0.030)  # the loop's delays 1.5x longer, a weaker MR in a more viscous oil
LAGGY = replace(REALISTIC, coil_tau_s=0.030, command_delay_s=0.020, camera_delay_s=0.060)  # a slow camera link
STRONG = replace(REALISTIC, moment_scale=1.05, drag_scale=1.0, coil_gain_std=0.10, coil_tau_s=0.008,
                 command_delay_s=0.005, camera_delay_s=0.010, seed=1)  # a strong MR, short delays, gains +-10 %
MATRIX = {"realistic": REALISTIC, "slow": SLOW, "laggy": LAGGY, "strong": STRONG}
NAMED = {**MATRIX, "ideal": IDEAL}


def loop_delay_periods(plant: PlantConfig, period_s: float = 0.05) -> float:
    """The plant's loop delay in control periods: its command dead time, camera delay and coil lag over ``period_s``
    (s), summed (a first-order lag of time constant tau delays a step's response by about tau)."""
    return (plant.command_delay_s + plant.camera_delay_s + plant.coil_tau_s) / period_s


def load_plant(spec: str | Path | None = None, **overrides) -> PlantConfig:
    """A plant by name (``realistic``, the default; ``slow``, ``laggy``, ``strong``: ``MATRIX``; ``ideal``) or from
    a YAML file of PlantConfig keys (the others keep the realistic values), then ``overrides`` (keyword: value;
    None values are ignored)."""
    base = REALISTIC
    if spec is not None and str(spec) in NAMED:
        base = NAMED[str(spec)]
    elif spec is not None:
        base = replace(REALISTIC, **_read_yaml(Path(spec)))
    extra = {k: v for k, v in overrides.items() if v is not None}
    return replace(base, **extra) if extra else base


def _read_yaml(path: Path) -> dict:
    if not path.is_file():
        raise ValueError(f"--plant {path}: no such file (or use one of: {', '.join(NAMED)})")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"--plant {path}: expected a mapping of plant keys")
    known = {f.name for f in fields(PlantConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"--plant {path}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    if isinstance(data.get("coil_gains"), list):
        data["coil_gains"] = tuple(data["coil_gains"])
    return data


def plant_field_model(plant: PlantConfig):
    """The plant's field model: ``plant.field_model``, with each coil moved by ~N(0, coil_shift_m) per axis and
    tilted by ~N(0, coil_tilt_deg) (coil-geometry models; other models are used as they are)."""
    model = load_field_model(plant.field_model)
    if not isinstance(model, CoilSystem) or (plant.coil_shift_m == 0 and plant.coil_tilt_deg == 0):
        return model
    rng = np.random.default_rng(plant.seed + 1)
    coils = []
    for c in model.coils:
        shift = rng.standard_normal(3) * plant.coil_shift_m
        tilt = np.deg2rad(plant.coil_tilt_deg) * rng.standard_normal(3)
        axis = np.asarray(c.axis, float)
        axis = axis + np.cross(tilt, axis)  # a small rotation by the vector tilt (rad)
        axis = tuple(axis / np.linalg.norm(axis))
        coils.append(replace(c, position=tuple(np.asarray(c.position) + shift), axis=axis))
    return CoilSystem(coils, loops_per_coil=model.loops_per_coil, fd_step=model.fd_step, name=f"{model.name}-plant")


class CoilLag:
    """The plant's coil currents (8,) A: the driver's output delayed by ``command_delay_s`` and lagged by
    ``coil_tau_s``, in physics steps of ``dt`` (s). (The per-coil gains act on the field: the sim's ``gain``.)"""

    def __init__(self, plant: PlantConfig, dt: float):
        self.delay = max(0, int(round(plant.command_delay_s / dt)))
        self.alpha = 1.0 if plant.coil_tau_s == 0 else 1.0 - math.exp(-dt / plant.coil_tau_s)
        self._line = [np.zeros(NUM_COILS) for _ in range(self.delay)]
        self.current = np.zeros(NUM_COILS)

    def step(self, driven: np.ndarray) -> np.ndarray:
        """One physics step with the driver's currents ``driven`` (8,) A; returns the coils' currents now (A)."""
        self._line.append(np.asarray(driven, float).copy())
        acting = self._line.pop(0)
        self.current = self.current + self.alpha * (acting - self.current)
        return self.current

    def clear(self) -> None:
        self._line = [np.zeros(NUM_COILS) for _ in self._line]
        self.current = np.zeros(NUM_COILS)
