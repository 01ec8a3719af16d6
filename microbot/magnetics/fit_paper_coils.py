"""Fit a physical 8-coil geometry (finite air-core solenoids) to the paper's centre-of-workspace tables.

    python -m microbot.magnetics.fit_paper_coils [--out assets/fields/paper_coils.yaml] [--max-tilt-deg 0]

What the table says (assets/fields/paper_centre.yaml, from the authors' code release):
- it is exactly 4-fold symmetric: coil k+1 is coil k turned by -90 deg about z, in each group of four;
- coils 1-4 point their centre field at azimuths 240/150/60/-30 deg, 3.5 deg above horizontal; coils 5-8 at
  azimuths 199/109/19/-71 deg, 52 deg up;
- for every coil the derivative of the field along its own direction is negative (n.G.n < 0): the field grows
  towards -n, so each coil sits on the far side of the field it makes, i.e. at the centre the field points away
  from the coil. Coils 1-4 sit at 3.5 deg below the horizontal, coils 5-8 at 52 deg *below* (a tilted ring under
  the workspace, which leaves the top camera's view free).

Model: per group a leader coil at distance d, elevation el, azimuth az (its centre position), its axis pointing at
the workspace centre (optionally tilted off that line by at most --max-tilt-deg), radius a, length L and
ampere-turns per amp N; the other three are its -90 deg turns about z. The fit is least squares over all 8 coils:
field vector relative to |B_table| (weight W_FIELD, so it is matched closely) and gradient against the table's
symmetric traceless part (the part a curl- and divergence-free field can have), relative Frobenius, plus
penalties that keep the coils physical (outside the 25 mm container, not overlapping each other) and two weak
priors for the directions the table leaves free: length = diameter, and the fewest ampere-turns (the most
efficient coils that fit). Bounds: d 30-150 mm, a 5-40 mm, L 5-100 mm, N 10-5000.

Limit: a coil whose axis passes through the centre has there the axisymmetric gradient g (n n^T - (I - n n^T)/2);
the table's symmetric traceless gradients are mostly not of that form, so the gradient residual cannot go below
that floor (printed as "coaxial floor"). Tilting the axes lowers it only a little (see --max-tilt-deg).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import least_squares

from microbot.files.resources import data_dir
from microbot.magnetics.coils import Coil, CoilSystem
from microbot.magnetics.constant import ConstantActuation

DEFAULT_TABLE = data_dir("assets") / "fields" / "paper_centre.yaml"
DEFAULT_OUT = data_dir("assets") / "fields" / "paper_coils.yaml"

W_FIELD = 100.0  # field residual weight relative to the gradient's
W_PRIOR = 1e-2  # weak priors: only act where the table leaves the geometry free
W_PENALTY = 100.0  # per mm of violated clearance
CONTAINER_CLEARANCE = 0.022  # m, coil body outside the sphere around the 25 mm container (half-diagonal 21.7 mm)
COIL_GAP = 0.002  # m, minimum gap between two coils' bodies (approximated by their axis segments)
BOUNDS = {  # per group: name -> (low, high), SI
    "d": (0.030, 0.150),
    "el": (-math.pi / 2, math.pi / 2),
    "az": (-2 * math.pi, 2 * math.pi),
    "radius": (0.005, 0.040),
    "length": (0.005, 0.100),
    "log_turns": (math.log(10.0), math.log(5000.0)),
}
GROUPS = ((0, 1, 2, 3), (4, 5, 6, 7))


# ---------------------------------------------------------------------------------------------- the table
def load_table(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The paper's centre table: field (3, C) T/A and gradient (C, 3, 3) T/(m A), gradient[c, i, j] = dB_i/dx_j."""
    field, gradient = ConstantActuation.from_yaml(path).field_and_gradient(torch.zeros(1, 3, dtype=torch.float64))
    return field[0].numpy().copy(), gradient[0].permute(2, 0, 1).numpy().copy()


def sym_traceless(g: np.ndarray) -> np.ndarray:
    """Orthogonal projection of a (3, 3) gradient onto symmetric traceless matrices (curl- and div-free fields)."""
    s = 0.5 * (g + g.T)
    return s - np.trace(s) / 3.0 * np.eye(3)


def coaxial_floor(b: np.ndarray, g: np.ndarray) -> float:
    """Smallest relative residual vs sym_traceless(g) reachable by a coil whose axis passes through the point."""
    s = sym_traceless(g)
    n = b / np.linalg.norm(b)
    t = np.outer(n, n) - 0.5 * (np.eye(3) - np.outer(n, n))
    coef = np.sum(s * t) / np.sum(t * t)
    return float(np.linalg.norm(s - coef * t) / np.linalg.norm(s))


# ---------------------------------------------------------------------------------------------- geometry
def _unit(el: float, az: float) -> np.ndarray:
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def _rot_z(k: int) -> np.ndarray:
    """Rotation by -90 deg * k about z (the table's step from one coil of a group to the next)."""
    th = -0.5 * math.pi * k
    return np.array([[math.cos(th), -math.sin(th), 0.0], [math.sin(th), math.cos(th), 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Group:
    """One ring of four coils: the leader's pose and winding; the others are its -90 deg turns about z."""

    d: float  # m, centre of the leader's winding from the workspace centre
    el: float  # rad, its elevation
    az: float  # rad, its azimuth
    tilt_el: float  # tan of the axis tilt off the line to the centre, along elevation
    tilt_az: float  # and along azimuth
    radius: float  # m
    length: float  # m
    turns: float  # ampere-turns per A

    def leader(self) -> tuple[np.ndarray, np.ndarray]:
        s = _unit(self.el, self.az)
        e_el = np.array([-math.sin(self.el) * math.cos(self.az), -math.sin(self.el) * math.sin(self.az),
                         math.cos(self.el)])
        e_az = np.array([-math.sin(self.az), math.cos(self.az), 0.0])
        axis = -s + self.tilt_el * e_el + self.tilt_az * e_az  # points at the centre (field at centre along it)
        return self.d * s, axis / np.linalg.norm(axis)

    def coils(self, first_index: int) -> list[Coil]:
        pos, axis = self.leader()
        return [
            Coil(tuple(_rot_z(k) @ pos), tuple(_rot_z(k) @ axis), self.radius, self.length, self.turns,
                 name=f"coil{first_index + k + 1}")
            for k in range(4)
        ]


def build_system(groups: list[Group]) -> CoilSystem:
    coils = groups[0].coils(0) + groups[1].coils(4)
    return CoilSystem(coils, name="paper-coils")


def container_clearance(coil: Coil) -> float:
    """Distance (m) from the workspace centre to the coil's body (a solid cylinder)."""
    c, n = np.array(coil.position), np.array(coil.axis)
    z0 = float(-c @ n)
    rho = float(np.linalg.norm(-c - z0 * n))
    return math.hypot(max(rho - coil.radius, 0.0), max(abs(z0) - 0.5 * coil.length, 0.0))


def coil_gaps(coils: list[Coil]) -> np.ndarray:
    """Per pair: distance between the axis segments minus both radii (> 0 is sufficient for no overlap), m."""
    s = np.linspace(-0.5, 0.5, 21)
    segs = [np.array(c.position)[None] + (s * c.length)[:, None] * np.array(c.axis)[None] for c in coils]
    gaps = []
    for i in range(len(coils)):
        for j in range(i + 1, len(coils)):
            dmin = np.min(np.linalg.norm(segs[i][:, None] - segs[j][None], axis=-1))
            gaps.append(dmin - coils[i].radius - coils[j].radius)
    return np.array(gaps)


# ---------------------------------------------------------------------------------------------- the fit
class Fit:
    """Least-squares fit of two groups to the table; ``max_tilt`` (tan) bounds the axis tilt (0: coaxial)."""

    def __init__(self, field: np.ndarray, gradient: np.ndarray, max_tilt: float = 0.0):
        self.field, self.gradient, self.max_tilt = field, gradient, max_tilt
        self.target = np.stack([sym_traceless(g) for g in gradient])
        self.names = ["d", "el", "az"] + (["tilt_el", "tilt_az"] if max_tilt > 0 else []) + [
            "radius", "length", "log_turns"]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = [], []
        for _ in GROUPS:
            for name in self.names:
                a, b = (-self.max_tilt, self.max_tilt) if name.startswith("tilt") else BOUNDS[name]
                lo.append(a)
                hi.append(b)
        return np.array(lo), np.array(hi)

    def groups(self, x: np.ndarray) -> list[Group]:
        out = []
        for k in range(len(GROUPS)):
            p = dict(zip(self.names, x[k * len(self.names) : (k + 1) * len(self.names)]))
            out.append(Group(p["d"], p["el"], p["az"], p.get("tilt_el", 0.0), p.get("tilt_az", 0.0),
                             p["radius"], p["length"], math.exp(p["log_turns"])))
        return out

    def residuals(self, x: np.ndarray) -> np.ndarray:
        groups = self.groups(x)
        system = build_system(groups)
        b, g = system.field_and_gradient_numpy(np.zeros((1, 3)))
        b, g = b[0].T, g[0].transpose(2, 0, 1)  # (C, 3), (C, 3, 3)
        tb = self.field.T
        r_field = W_FIELD * (b - tb) / np.linalg.norm(tb, axis=1, keepdims=True)
        r_grad = (g - self.target) / np.linalg.norm(self.target, axis=(1, 2), keepdims=True)
        priors = [W_PRIOR * math.log(gr.length / (2 * gr.radius)) for gr in groups]
        priors += [W_PRIOR * math.log(gr.turns / 10.0) for gr in groups]
        clear = [max(CONTAINER_CLEARANCE - container_clearance(c), 0.0) for c in system.coils]
        overlap = np.maximum(COIL_GAP - coil_gaps(system.coils), 0.0)
        pen = W_PENALTY * 1e3 * np.concatenate([clear, overlap])  # 1e3: per mm
        return np.concatenate([r_field.ravel(), r_grad.ravel(), priors, pen])

    def initial(self, rng: np.random.Generator, jitter: float) -> np.ndarray:
        """Start from the table: each leader opposite its field direction, d from the loop's g/|B|."""
        x = []
        for grp in GROUPS:
            c = grp[0]
            b = self.field[:, c]
            n = b / np.linalg.norm(b)
            g_axial = abs(float(n @ self.target[c] @ n))
            k = g_axial / np.linalg.norm(b)  # on a loop's axis: 3 d / (a^2 + d^2)
            a0 = rng.uniform(0.015, 0.035) if jitter else 0.025
            disc = max(9.0 / k**2 - 4 * a0**2, 0.0)
            d0 = 0.5 * (3.0 / k + math.sqrt(disc)) + a0  # far root, moved out by ~half a coil length
            p = {"d": d0, "el": math.asin(-n[2]), "az": math.atan2(-n[1], -n[0]), "tilt_el": 0.0, "tilt_az": 0.0,
                 "radius": a0, "length": 2 * a0, "log_turns": math.log(500.0)}
            if jitter:
                p["d"] *= math.exp(rng.normal(0, 0.15))
                p["el"] += rng.normal(0, 0.05)
                p["az"] += rng.normal(0, 0.05)
                for t in ("tilt_el", "tilt_az"):
                    p[t] = rng.uniform(-self.max_tilt, self.max_tilt)
                p["log_turns"] += rng.normal(0, 0.5)
            x += [p[name] for name in self.names]
        lo, hi = self.bounds()
        return np.clip(np.array(x), lo + 1e-9, hi - 1e-9)

    def run(self, starts: int, seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        lo, hi = self.bounds()
        scale = {"d": 0.01, "el": 0.05, "az": 0.05, "tilt_el": 0.05, "tilt_az": 0.05, "radius": 0.005,
                 "length": 0.01, "log_turns": 0.2}
        x_scale = np.array([scale[n] for n in self.names] * len(GROUPS))
        best = None
        for s in range(starts):
            x0 = self.initial(rng, jitter=s > 0)
            r = least_squares(self.residuals, x0, bounds=(lo, hi), x_scale=x_scale, max_nfev=2000)
            if best is None or r.cost < best.cost:
                best = r
        return best.x


# ---------------------------------------------------------------------------------------------- report
def residual_table(system: CoilSystem, field: np.ndarray, gradient: np.ndarray) -> list[dict]:
    """Per coil: field direction error (deg), magnitude error (%), gradient residual vs the raw table and vs its
    symmetric traceless projection (relative Frobenius), and the coaxial floor of the latter."""
    b, g = system.field_and_gradient_numpy(np.zeros((1, 3)))
    rows = []
    for c in range(system.num_coils):
        bm, gm, bt, gt = b[0, :, c], g[0, :, :, c], field[:, c], gradient[c]
        cosang = float(bm @ bt / (np.linalg.norm(bm) * np.linalg.norm(bt)))
        st = sym_traceless(gt)
        rows.append({
            "coil": c + 1,
            "dir_err_deg": math.degrees(math.acos(min(1.0, max(-1.0, cosang)))),
            "mag_err_pct": 100.0 * (np.linalg.norm(bm) / np.linalg.norm(bt) - 1.0),
            "grad_res_raw": float(np.linalg.norm(gm - gt) / np.linalg.norm(gt)),
            "grad_res_proj": float(np.linalg.norm(gm - st) / np.linalg.norm(st)),
            "coaxial_floor": coaxial_floor(bt, gt),
            "table_unphysical": float(np.linalg.norm(gt - st) / np.linalg.norm(gt)),
        })
    return rows


def format_report(rows: list[dict], groups: list[Group], system: CoilSystem) -> str:
    lines = ["coil  dir err  |B| err  grad res vs raw  vs sym-traceless  (coaxial floor)  table's non-physical part"]
    for r in rows:
        lines.append(
            f"{r['coil']:>4}  {r['dir_err_deg']:6.3f}°  {r['mag_err_pct']:+6.3f}%  {r['grad_res_raw']:15.3f}"
            f"  {r['grad_res_proj']:16.3f}  {r['coaxial_floor']:15.3f}  {r['table_unphysical']:25.3f}"
        )
    for k, gr in enumerate(groups):
        tilt = math.degrees(math.atan(math.hypot(gr.tilt_el, gr.tilt_az)))
        lines.append(
            f"coils {4 * k + 1}-{4 * k + 4}: d {gr.d * 1e3:.1f} mm, elevation {math.degrees(gr.el):.2f}°, "
            f"azimuth {math.degrees(gr.az):.2f}° (coil {4 * k + 1}), axis tilt {tilt:.1f}°, radius "
            f"{gr.radius * 1e3:.1f} mm, length {gr.length * 1e3:.1f} mm, {gr.turns:.0f} ampere-turns/A"
        )
    clear = min(container_clearance(c) for c in system.coils)
    gap = float(np.min(coil_gaps(system.coils)))
    lines.append(f"closest coil body to the centre {clear * 1e3:.1f} mm; "
                 f"smallest coil-coil axis gap - radii {gap * 1e3:.1f} mm")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--table", type=Path, default=DEFAULT_TABLE, help="centre table (paper_centre.yaml layout)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="geometry file to write")
    parser.add_argument("--max-tilt-deg", type=float, default=0.0,
                        help="largest axis tilt off the line to the centre per direction (0: coaxial coils)")
    parser.add_argument("--starts", type=int, default=6, help="multi-start count")
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    if not 0.0 <= args.max_tilt_deg < 60.0:
        raise ValueError(f"--max-tilt-deg must be in [0, 60), got {args.max_tilt_deg}")
    field, gradient = load_table(args.table)
    if field.shape != (3, 8):
        raise ValueError(f"{args.table}: expected an 8-coil table, got field shape {field.shape}")
    t0 = time.perf_counter()
    fit = Fit(field, gradient, max_tilt=math.tan(math.radians(args.max_tilt_deg)))
    x = fit.run(args.starts, args.seed)
    groups = fit.groups(x)
    system = build_system(groups)
    rows = residual_table(system, field, gradient)
    report = format_report(rows, groups, system)
    print(report)
    print(f"fit took {time.perf_counter() - t0:.1f} s")
    cmd = "python -m microbot.magnetics.fit_paper_coils" + "".join(
        f" --{k.replace('_', '-')} {v}" for k, v in (("max_tilt_deg", args.max_tilt_deg), ("starts", args.starts),
                                                     ("seed", args.seed)))
    header = (
        "The paper's 8-coil EAS (Abbasi et al., Nat. Mach. Intell. 2024) rebuilt from air-core finite solenoids,\n"
        "fitted to its centre-of-workspace table (assets/fields/paper_centre.yaml) by "
        "microbot/magnetics/fit_paper_coils.py:\n"
        f"  {cmd}\n"
        "Field matched in direction and magnitude; gradient fitted in least squares to the table's symmetric "
        "traceless\n"
        "part (the table itself is neither divergence- nor curl-free). Coils 5-8 sit *below* the workspace "
        "(the table's\n"
        "n.G.n < 0 says each coil lies opposite the field it makes at the centre). Residuals at the centre:\n"
        + report
        + "\nUnits SI: m, turns = ampere-turns per A of coil current; positive current -> field along +axis."
    )
    system.to_yaml(args.out, header=header)
    print(f"wrote {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m microbot.magnetics.fit_paper_coils",
                                     description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
