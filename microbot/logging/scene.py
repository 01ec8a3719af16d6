"""Foxglove SceneUpdate content for the workspace: ROI box, container floor, coils, MR, target, obstacles, path.

All geometry is in m in the frame of one world (``env<w>``, origin at the ROI centre). The MR and the target are
drawn once, frame-locked to their own frames (``env<w>/mr``, ``env<w>/target``); each step only moves those
frames with a FrameTransform, which keeps the per-step messages small. A rig's log also draws the MR where its
tracker placed it (``tracked``: a yellow marker on ``env<w>/mr_tracked``) beside the MR itself.
"""
from __future__ import annotations

import functools
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from microbot.magnetics import CoilSystem, field_model_path
from microbot.spec import ROI

from .schemas import env_frame, mr_frame, mr_tracked_frame, target_frame

MR_LENGTH = 800e-6  # m, the paper's cylindrical NdFeB magnet
MR_DIAMETER = 400e-6  # m
TARGET_DIAMETER = 300e-6  # m, display size of the target marker
FLOOR_THICKNESS = 0.5e-3  # m, display only
HALO_DIAMETER = 2.0e-3  # m, faint sphere around the MR so it stays visible from a workspace-wide view
CROSSHAIR_HALF = 1.0e-3  # m, half length of the target's crosshair lines (drawn in pixels wide)
LABEL_FRACTION = 0.04  # world label height as a fraction of the largest ROI side (world units: scales with zoom)
# coil i is drawn in the colour of its line in the layout's coil-current plot (no text labels: at a workspace-wide
# view they covered the panel)
TRACKED_RGB = (1.0, 0.84, 0.0)  # the tracked MR's marker: yellow, unlike every world's colour and the coils'
COIL_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]

# one colour per logged world (tab10), RGB 0..1
PALETTE = [
    (0.12, 0.47, 0.71), (1.00, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.40, 0.74),
    (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81),
]
IDENTITY = (0.0, 0.0, 0.0, 1.0)


def color(rgb: Sequence[float], a: float = 1.0) -> Color:
    return Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


def hex_rgb(code: str) -> tuple[float, float, float]:
    """``"#rrggbb"`` -> (r, g, b) in 0..1."""
    return tuple(int(code[i:i + 2], 16) / 255 for i in (1, 3, 5))


def ns_to_timestamp(t_ns: int) -> Timestamp:
    return Timestamp(int(t_ns) // 1_000_000_000, int(t_ns) % 1_000_000_000)


def quat_z_to(axis: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (x, y, z, w) rotating +z onto the unit vectors ``axis`` (..., 3).

    Shortest-arc rotation q = normalise(z x a, 1 + z . a); for a = -z (no unique arc) a half turn about x.
    A zero or non-finite axis gives the identity.
    """
    a = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    ok = np.isfinite(n) & (n > 0)
    a = np.where(ok, a / np.where(ok, n, 1.0), np.array([0.0, 0.0, 1.0]))
    q = np.stack([-a[..., 1], a[..., 0], np.zeros_like(a[..., 0]), 1.0 + a[..., 2]], axis=-1)
    qn = np.linalg.norm(q, axis=-1, keepdims=True)
    flip = qn[..., 0] < 1e-9
    q = np.where(flip[..., None], np.array([1.0, 0.0, 0.0, 0.0]), q / np.where(qn < 1e-9, 1.0, qn))
    return q


def pose(position: Sequence[float] = (0.0, 0.0, 0.0), quat: Sequence[float] = IDENTITY) -> Pose:
    return Pose(
        position=Vector3(x=float(position[0]), y=float(position[1]), z=float(position[2])),
        orientation=Quaternion(x=float(quat[0]), y=float(quat[1]), z=float(quat[2]), w=float(quat[3])),
    )


def _box_edges(centre: np.ndarray, size: np.ndarray) -> list[Point3]:
    h = size / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + centre
    pts = []
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") == 1:  # corners differing in one coordinate share an edge
                pts += [corners[i], corners[j]]
    return [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts]


@dataclass(frozen=True)
class CoilPose:
    """One coil for display: centre (3,) m, unit axis (3,), mean winding radius m."""

    position: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float


@functools.lru_cache(maxsize=1)
def _paper_coil_poses() -> tuple[dict, ...]:
    return tuple(CoilSystem.from_yaml(field_model_path("paper")).coil_poses())


def default_coil_poses() -> list[dict]:
    """The paper EAS's 8 coils (``assets/fields/paper_coils.yaml``) for display, when a field model has no coil
    geometry of its own (``FieldModel.coil_poses()`` gives None); ``[]`` if that file cannot be read."""
    try:
        return list(_paper_coil_poses())
    except (OSError, ValueError, KeyError) as e:
        logging.getLogger("microbot.logging").warning("cannot draw the paper EAS's coils: %s", e)
        return []


def check_coil_poses(coils: Sequence[Mapping] | None) -> list[CoilPose]:
    """Validate ``FieldModel.coil_poses()``-style dicts; raises ``ValueError`` naming the bad coil."""
    out: list[CoilPose] = []
    for i, c in enumerate(coils or []):
        try:
            p = np.asarray(c["position"], dtype=float).reshape(3)
            a = np.asarray(c["axis"], dtype=float).reshape(3)
            r = float(c["radius"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"coil {i}: need position (3,) m, axis (3,) and radius m, got {c!r}") from e
        n = np.linalg.norm(a)
        if not (np.all(np.isfinite(p)) and np.isfinite(n) and n > 0 and np.isfinite(r) and r > 0):
            raise ValueError(f"coil {i}: position and axis must be finite, axis non-zero, radius > 0; got {c!r}")
        out.append(CoilPose(tuple(p), tuple(a / n), r))
    return out


def _vec3(x, what: str) -> np.ndarray:
    try:
        v = np.asarray(x, dtype=float).reshape(3)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be 3 numbers in m, got {x!r}") from e
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be finite, got {x!r}")
    return v


def obstacle_primitives(obstacles: Sequence[Mapping], rgba=(1.0, 0.55, 0.1, 0.45)) -> dict[str, list]:
    """Obstacle dicts -> primitive lists for a SceneEntity.

    Accepted (all in m, in the world's frame):
    ``{"type": "sphere", "center": (3,), "radius": r}``,
    ``{"type": "box", "center": (3,), "size": (3,)}`` (axis-aligned),
    ``{"type": "cylinder", "center": (3,), "axis": (3,), "radius": r, "length": l}``.
    """
    spheres, cubes, cylinders = [], [], []
    col = color(rgba[:3], rgba[3])
    for i, ob in enumerate(obstacles):
        kind = ob.get("type") if isinstance(ob, Mapping) else None
        c = _vec3(ob.get("center"), f"obstacle {i} center") if kind else None
        if kind == "sphere":
            r = float(ob.get("radius", float("nan")))
            if not r > 0:
                raise ValueError(f"obstacle {i}: sphere radius must be > 0 m, got {ob.get('radius')!r}")
            spheres.append(SpherePrimitive(pose=pose(c), size=Vector3(x=2 * r, y=2 * r, z=2 * r), color=col))
        elif kind == "box":
            s = _vec3(ob.get("size"), f"obstacle {i} size")
            if not np.all(s > 0):
                raise ValueError(f"obstacle {i}: box size must be positive, got {ob.get('size')!r}")
            cubes.append(CubePrimitive(pose=pose(c), size=Vector3(x=s[0], y=s[1], z=s[2]), color=col))
        elif kind == "cylinder":
            a = _vec3(ob.get("axis"), f"obstacle {i} axis")
            r, ln = float(ob.get("radius", float("nan"))), float(ob.get("length", float("nan")))
            if not (r > 0 and ln > 0 and np.linalg.norm(a) > 0):
                raise ValueError(f"obstacle {i}: cylinder needs radius > 0, length > 0 and a non-zero axis")
            q = quat_z_to(a)
            cylinders.append(CylinderPrimitive(pose=pose(c, q), size=Vector3(x=2 * r, y=2 * r, z=ln),
                                               bottom_scale=1.0, top_scale=1.0, color=col))
        else:
            raise ValueError(f"obstacle {i}: type must be 'sphere', 'box' or 'cylinder', got {ob!r}")
    return {"spheres": spheres, "cubes": cubes, "cylinders": cylinders}


def check_path(path) -> np.ndarray:
    """A planned path as a (K, 3) float array in m (K >= 2), finite."""
    p = np.asarray(path, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
        raise ValueError(f"planned path must be a finite (K, 3) array in m with K >= 2, got shape {p.shape}")
    return p


def world_entities(world: int, slot: int, roi: ROI, floor_z: float, coils: list[CoilPose],
                   t_ns: int, target: bool = True, label: bool = True) -> list[SceneEntity]:
    """The static entities of one world: workspace (named ``env<w>`` where ``label``), floor, coils (frame
    env<w>), MR and (``target``) target bodies."""
    ts = ns_to_timestamp(t_ns)
    rgb = PALETTE[slot % len(PALETTE)]
    centre, size = np.asarray(roi.centre, float), np.asarray(roi.size, float)
    f = env_frame(world)
    ents = [
        SceneEntity(
            timestamp=ts, frame_id=f, id=f"env{world}/workspace", frame_locked=True,
            cubes=[CubePrimitive(pose=pose(centre), size=Vector3(x=size[0], y=size[1], z=size[2]),
                                 color=color((0.55, 0.75, 1.0), 0.06))],
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=1.5, scale_invariant=True,
                                 points=_box_edges(centre, size), color=color((0.55, 0.75, 1.0), 0.9))],
            texts=[TextPrimitive(pose=pose(centre + [size[0] / 2, size[1] / 2, size[2] / 2]), billboard=True,
                                 font_size=LABEL_FRACTION * float(size.max()), scale_invariant=False,
                                 color=color(rgb), text=f)] if label else [],
        ),
        SceneEntity(
            timestamp=ts, frame_id=f, id=f"env{world}/floor", frame_locked=True,
            cubes=[CubePrimitive(
                pose=pose((centre[0], centre[1], floor_z - FLOOR_THICKNESS / 2)),
                size=Vector3(x=1.5 * size[0], y=1.5 * size[1], z=FLOOR_THICKNESS),
                color=color((0.6, 0.6, 0.6), 0.5))],
        ),
    ]
    for i, c in enumerate(coils):
        q = quat_z_to(np.asarray(c.axis))
        n = 64
        ang = np.linspace(0, 2 * math.pi, n, endpoint=False)
        ring = np.stack([c.radius * np.cos(ang), c.radius * np.sin(ang), np.zeros(n)], -1)
        rgb_c = hex_rgb(COIL_COLOURS[i % len(COIL_COLOURS)])
        ents.append(SceneEntity(  # a ring only: filled discs this close to the camera hid the workspace
            timestamp=ts, frame_id=f, id=f"env{world}/coil{i}", frame_locked=True,
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineLoop, pose=pose(c.position, q), thickness=2,
                                 scale_invariant=True, color=color(rgb_c, 1.0),
                                 points=[Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in ring])],
        ))
    half = MR_LENGTH / 2
    ents.append(SceneEntity(
        timestamp=ts, frame_id=mr_frame(world), id=f"env{world}/mr", frame_locked=True,
        cylinders=[  # north half in the world's colour, south half grey: the axis points north
            CylinderPrimitive(pose=pose((0, 0, half / 2)), size=Vector3(x=MR_DIAMETER, y=MR_DIAMETER, z=half),
                              bottom_scale=1.0, top_scale=1.0, color=color(rgb)),
            CylinderPrimitive(pose=pose((0, 0, -half / 2)), size=Vector3(x=MR_DIAMETER, y=MR_DIAMETER, z=half),
                              bottom_scale=1.0, top_scale=1.0, color=color((0.8, 0.8, 0.8))),
        ],
        arrows=[ArrowPrimitive(pose=pose((0, 0, half), (0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5))),
                               shaft_length=0.6 * MR_LENGTH, shaft_diameter=0.15 * MR_DIAMETER,
                               head_length=0.3 * MR_LENGTH, head_diameter=0.4 * MR_DIAMETER, color=color(rgb))],
        spheres=[SpherePrimitive(pose=pose(), size=Vector3(x=HALO_DIAMETER, y=HALO_DIAMETER, z=HALO_DIAMETER),
                                 color=color(rgb, 0.3))],
    ))
    if not target:
        return ents
    ents.append(SceneEntity(
        timestamp=ts, frame_id=target_frame(world), id=f"env{world}/target", frame_locked=True,
        spheres=[SpherePrimitive(pose=pose(), size=Vector3(x=TARGET_DIAMETER, y=TARGET_DIAMETER,
                                                          z=TARGET_DIAMETER), color=color(rgb, 0.45))],
        lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=2, scale_invariant=True,
                             points=_crosshair(CROSSHAIR_HALF), color=color(rgb, 0.9))],
    ))
    return ents


def _crosshair(half: float) -> list[Point3]:
    """Three line segments through the origin along x, y and z, each ``2 * half`` m long (a LineList)."""
    pts = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            v = [0.0, 0.0, 0.0]
            v[axis] = sign * half
            pts.append(Point3(x=v[0], y=v[1], z=v[2]))
    return pts


def static_scene(worlds: Sequence[int], roi: ROI, floor_z: float, coils: list[CoilPose], t_ns: int,
                 target: bool = True, tiled: bool = False, tracked: bool = False) -> SceneUpdate:
    """Every logged world's static entities (``world_entities``) in one update; worlds drawn in one workspace
    (not ``tiled``) share one label, the first world's, instead of stacking theirs on one corner. ``tracked``: also
    each world's tracked-MR marker (``tracked_entity``)."""
    ents = []
    for slot, w in enumerate(worlds):
        ents += world_entities(w, slot, roi, floor_z, coils, t_ns, target, label=tiled or slot == 0)
        if tracked:
            ents.append(tracked_entity(w, t_ns))
    return SceneUpdate(entities=ents)


def tracked_entity(world: int, t_ns: int) -> SceneEntity:
    """The MR where a rig's tracker placed it: a yellow crosshair (scale-invariant lines, 1 mm across) and a
    translucent sphere of the MR's length (0.8 mm), frame-locked to ``env<w>/mr_tracked``."""
    return SceneEntity(
        timestamp=ns_to_timestamp(t_ns), frame_id=mr_tracked_frame(world), id=f"env{world}/mr_tracked",
        frame_locked=True,
        spheres=[SpherePrimitive(pose=pose(), size=Vector3(x=MR_LENGTH, y=MR_LENGTH, z=MR_LENGTH),
                                 color=color(TRACKED_RGB, 0.35))],
        lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=2, scale_invariant=True,
                             points=_crosshair(CROSSHAIR_HALF / 2), color=color(TRACKED_RGB, 0.95))])


def obstacles_update(per_world: Mapping[int, Sequence[Mapping]], t_ns: int) -> SceneUpdate:
    """Replace all obstacle entities with the given per-world obstacle lists."""
    ts = ns_to_timestamp(t_ns)
    ents = [SceneEntity(timestamp=ts, frame_id=env_frame(w), id=f"env{w}/obstacles", frame_locked=True,
                        **obstacle_primitives(obs)) for w, obs in per_world.items()]
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
                       entities=ents)


def path_update(per_world: Mapping[int, np.ndarray], t_ns: int, rgba=(0.2, 0.9, 0.3, 0.9)) -> SceneUpdate:
    """Replace all planned-path entities with the given per-world (K, 3) paths in m."""
    ts = ns_to_timestamp(t_ns)
    ents = []
    for w, p in per_world.items():
        pts = [Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in p]
        ents.append(SceneEntity(timestamp=ts, frame_id=env_frame(w), id=f"env{w}/path", frame_locked=True,
                                lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=2,
                                                     scale_invariant=True, points=pts,
                                                     color=color(rgba[:3], rgba[3]))]))
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
                       entities=ents)
