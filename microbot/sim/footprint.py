"""The memory a ``BatchedSim`` of a scene takes, known before it is built: MuJoCo-Warp's model and data per world
and the baked field grid's nodes (``microbot.task.memory`` adds them up for a whole run).

The model and data are measured, not modelled: MuJoCo-Warp allocates them for one and for two worlds of the scene on
the CPU (a few kB, well under a second) and the difference is one world's bytes, whatever the version of MuJoCo-Warp.
"""
from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import mujoco
import mujoco_warp as mjw
import warp as wp

from microbot.magnetics.grid import FieldGrid
from microbot.sim.base import init_warp, plane_box
from microbot.sim.batched import NCONMAX, NJMAX


@lru_cache(maxsize=8)
def world_bytes(scene_file: str | Path) -> tuple[int, int]:
    """``(fixed, per_world)`` bytes of MuJoCo-Warp's model and data of the scene (the sim's per-world model fields
    batched as ``BatchedSim`` batches them), from allocations of one and two worlds on the CPU."""
    mjm = mujoco.MjModel.from_xml_path(str(scene_file))
    init_warp()  # as the sim starts Warp: quiet, no driver warning on a machine without CUDA
    with wp.ScopedDevice("cpu"):
        one, two = (_warp_bytes(mjw.put_model(mjm, batch_sizes={"dof_damping": n, "geom_friction": n}))
                    + _warp_bytes(mjw.put_data(mjm, mujoco.MjData(mjm), nworld=n, nconmax=NCONMAX, njmax=NJMAX))
                    for n in (1, 2))
    return one - (two - one), two - one


def grid_nodes(scene_file: str | Path, spacing: float, margin: float) -> int:
    """Nodes of the field grid ``BatchedSim`` bakes for the scene: its planes' box widened by ``margin`` (m), nodes at
    most ``spacing`` (m) apart, at least two per axis."""
    low, high = plane_box(mujoco.MjModel.from_xml_path(str(scene_file)), margin)
    return math.prod(FieldGrid.node_counts(low, high, spacing).tolist())


def _warp_bytes(obj, seen: set | None = None) -> int:
    """Bytes of every Warp array of a MuJoCo-Warp struct, its nested structs included (shared memory counted once)."""
    seen = set() if seen is None else seen
    total = 0
    for value in vars(obj).values():
        if isinstance(value, wp.array):
            if value.ptr is not None and value.ptr not in seen:
                seen.add(value.ptr)
                total += int(value.capacity)
        elif type(value).__module__.startswith("mujoco_warp"):
            total += _warp_bytes(value, seen)
    return total
