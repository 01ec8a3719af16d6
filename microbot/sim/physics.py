"""Physical constants of the microrobot in silicone oil, and the closed forms the simulation is tested against.

Values and formulas: shared reference ``physics.md`` (Tirado & García de la Torre drag for a cylinder of aspect
ratio p = L/Φ; point-dipole wrench). SI units throughout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from microbot import config

G = 9.81  # m/s^2
MU0 = 4e-7 * math.pi  # T m / A


@dataclass
class MRParams:
    """An axially magnetised NdFeB cylinder in a Newtonian fluid (defaults: the paper's MR in 350 cSt oil)."""

    length: float = config.bounded(800e-6, gt=0)  # m (L, along the magnetisation axis)
    diameter: float = config.bounded(400e-6, gt=0)  # m (Φ)
    density: float = config.bounded(7500.0, gt=0)  # kg/m^3, NdFeB
    # A/m. The paper states |m| = 11.1e-5 A m^2 for this 800 x 400 um magnet: M = |m| / V = 1.104e6 A/m, i.e.
    # Br = mu0 M = 1.39 T, inside the N35-N52 range (1.2-1.45 T); earlier versions used a mid-range 1.05e6
    magnetisation: float = config.bounded(1.104e6, gt=0)
    fluid_density: float = config.bounded(970.0, ge=0)  # kg/m^3, KF96-350CS
    fluid_viscosity: float = config.bounded(0.34, gt=0)  # Pa s (dynamic), 3.5e-4 m^2/s × 970 kg/m^3

    def __post_init__(self) -> None:
        config.check_bounds(self)
        if not self.length > self.diameter:
            raise ValueError(f"length ({self.length} m) must exceed diameter ({self.diameter} m): the drag formulas "
                             "are for a rod magnetised along its length (aspect ratio > 1)")

    @property
    def radius(self) -> float:
        return self.diameter / 2

    @property
    def volume(self) -> float:
        return math.pi * self.radius**2 * self.length

    @property
    def mass(self) -> float:
        return self.density * self.volume

    @property
    def moment(self) -> float:
        """|m| in A m^2 (M V)."""
        return self.magnetisation * self.volume

    @property
    def weight(self) -> float:
        return self.mass * G

    @property
    def buoyancy(self) -> float:
        return self.fluid_density * self.volume * G

    @property
    def aspect(self) -> float:
        return self.length / self.diameter

    @property
    def drag_mean(self) -> float:
        """Orientation-averaged translational friction f_t (N s/m)."""
        p = self.aspect
        nu = 0.312 + 0.565 / p - 0.100 / p**2
        return 3 * math.pi * self.fluid_viscosity * self.length / (math.log(p) + nu)

    @property
    def drag_parallel(self) -> float:
        """Friction for motion along the axis f∥ (N s/m)."""
        p = self.aspect
        return 2 * math.pi * self.fluid_viscosity * self.length / (math.log(p) - 0.207 + 0.980 / p - 0.133 / p**2)

    @property
    def drag_perpendicular(self) -> float:
        """Friction for motion across the axis f⊥ (N s/m)."""
        p = self.aspect
        return 4 * math.pi * self.fluid_viscosity * self.length / (math.log(p) + 0.839 + 0.185 / p + 0.233 / p**2)

    @property
    def drag_rotation(self) -> float:
        """Rotational friction about a perpendicular axis f_r (N m s)."""
        p = self.aspect
        return math.pi * self.fluid_viscosity * self.length**3 / (3 * (math.log(p) - 0.662 + 0.917 / p - 0.050 / p**2))

    @property
    def drag_spin(self) -> float:
        """Rotational friction about the symmetry axis (N m s): 4πηL r^2, the long-cylinder limit.

        Only damps spin, on which a dipole's torque m × B has no component; kept for a complete damping model.
        """
        return 4 * math.pi * self.fluid_viscosity * self.length * self.radius**2

    @property
    def inertia_perpendicular(self) -> float:
        return self.mass * (3 * self.radius**2 + self.length**2) / 12

    @property
    def inertia_axial(self) -> float:
        return self.mass * self.radius**2 / 2

    def sinking_speed(self, drag: float | None = None) -> float:
        """Terminal sinking speed (m/s) = (weight - buoyancy) / drag (default: mean drag)."""
        return (self.weight - self.buoyancy) / (drag if drag is not None else self.drag_mean)

    @property
    def levitation_gradient(self) -> float:
        """Field gradient along the moment that balances net weight: (ρ - ρ_f) g / M (T/m)."""
        return (self.density - self.fluid_density) * G / self.magnetisation
