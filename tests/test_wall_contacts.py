"""env.wall_contacts = false: only the floor collides. Behaviour, and the margin that makes it safe for ROI-exit tasks."""
from __future__ import annotations

import itertools

import mujoco
import pytest
import torch

from microbot import spec as S
from microbot.magnetics import ConstantActuation, load_field_model
from microbot.sim import BatchedSim, MRParams, SimConfig

MR = MRParams()
WALL_X = 0.0125  # m, inner face of the container's +x wall (assets/scenes/workspace.xml)


def _push_x() -> ConstantActuation:
    """Coil 0: uniform Bz 1 T/A (holds the axis vertical). Coil 1: dBz/dx = dBx/dz = 1 T/(m A) (force along +x)."""
    f = torch.zeros(3, 8, dtype=torch.float64)
    g = torch.zeros(3, 3, 8, dtype=torch.float64)
    f[2, 0] = 1.0
    g[2, 0, 1] = g[0, 2, 1] = 1.0
    return ConstantActuation(f, g, name="push-x")


def _run_against_wall(wall_contacts: bool) -> torch.Tensor:
    sim = BatchedSim(2, _push_x(), SimConfig(wall_contacts=wall_contacts))
    start = torch.tensor([[0.0115, 0.0, 0.0], [0.002, -0.003, -0.0045]])
    sim.reset(torch.ones(2, dtype=torch.bool), start, torch.tensor([[0.0, 0.0, 1.0]] * 2))
    sim.currents.zero_()
    sim.currents[0, :2] = torch.tensor([0.01, 0.1])  # world 0: ~5 mm/s towards the wall; world 1: no current
    for _ in range(10):  # 0.5 s
        sim.step()
    return sim.position


def test_walls_stop_the_mr_only_with_wall_contacts():
    with_walls, without = _run_against_wall(True), _run_against_wall(False)
    assert with_walls[0, 0] < WALL_X - MR.radius + 5e-5  # held at the wall (radius facing it)
    assert without[0, 0] > WALL_X + 1e-3  # passed through it
    for pos in (with_walls, without):  # the floor collides either way: world 1 rests on it
        assert pos[1, 2].item() == pytest.approx(-0.005 + MR.length / 2, abs=2e-5)  # standing on its end


def test_only_planes_that_do_not_face_up_are_switched_off():
    sim = BatchedSim(1, _push_x(), SimConfig(wall_contacts=False))
    m = sim.mjm
    off = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom) if m.geom_contype[g] == 0}
    assert off == {"wall_px", "wall_nx", "wall_py", "wall_ny", "oil_surface"}


def _outward_travel(fm, axis: int, side: float, inner: float, outer: float) -> float:
    """Worst one-step travel (m) towards ``side`` (±1) along ``axis``, from anywhere in the slab between
    ``side * inner`` and ``side * outer`` on that axis.

    Quasi-static: axis along B, terminal speed m ∇|B| / (smaller drag) over one 50 ms control step, for every
    bang-bang current pattern (±i_max on each coil); the other two coordinates span the container.
    """
    signs = torch.tensor(list(itertools.product([-1.0, 1.0], repeat=8)), dtype=torch.float64) * S.I_MAX_DEFAULT
    span = [torch.linspace(-WALL_X, WALL_X, 11), torch.linspace(-WALL_X, WALL_X, 11), torch.linspace(-0.005, 0.008, 6)]
    span[axis] = side * torch.linspace(inner, outer, 6)
    pts = torch.cartesian_prod(*span)
    field, grad = fm.field_and_gradient(pts)
    b = torch.einsum("pac,sc->psa", field.double(), signs)
    db = torch.einsum("pac,sc->psa", grad[:, :, axis, :].double(), signs)  # dB/d(axis), T/m
    push = (side * MR.moment * (torch.nn.functional.normalize(b, dim=-1) * db).sum(-1)).max().item()  # N
    if axis == 2:
        push -= MR.weight - MR.buoyancy
    return push / min(MR.drag_parallel, MR.drag_perpendicular) * 0.05


def test_mr_cannot_reach_a_wall_in_the_step_that_leaves_the_roi():
    """From anywhere between an ROI face and the wall (or oil surface) beyond it, one control step's worst-case
    travel is less than the gap less the MR's half-length: a step that starts inside the ROI cannot touch them, and
    leaving the ROI ends the episode. Walls at ±12.5 mm (ROI ±10 mm), the surface at 8 mm (ROI top 5 mm)."""
    fm, half = load_field_model("paper"), S.ROI().half()
    for axis, side, wall in ((0, 1.0, WALL_X), (0, -1.0, WALL_X), (1, 1.0, WALL_X), (1, -1.0, WALL_X), (2, 1.0, 0.008)):
        gap = wall - float(half[axis]) - MR.length / 2
        travel = _outward_travel(fm, axis, side, float(half[axis]), wall)
        assert 0.5e-3 < travel < gap, (axis, side, travel, gap)  # x, y: ~1.96 mm < 2.1 mm; the bound is not vacuous


def test_build_env_refuses_wall_contacts_off_without_roi_exit():
    from microbot.recipes import load_recipe
    from microbot.train import build_env

    cfg = load_recipe("quickstart", ["env.wall_contacts=false", "stage.terminate_on_exit=false"])
    with pytest.raises(ValueError, match="env.wall_contacts=false needs stage.terminate_on_exit"):
        build_env(cfg, torch.device("cpu"), num_worlds=2)
    cfg = load_recipe("quickstart", ["env.wall_contacts=false", "env.field_model=paper_centre"])
    assert build_env(cfg, torch.device("cpu"), num_worlds=2).base_env.sim.cfg.wall_contacts is False
