"""env.wall_contacts = false: only the floor collides. Behaviour, and the margin that makes it safe for ROI-exit
tasks."""
from __future__ import annotations

import itertools
import re

import mujoco
import numpy as np
import pytest
import torch

from microbot import spec as S
from microbot.magnetics import ConstantActuation, load_field_model
from microbot.recipes import EnvConfig
from microbot.sim import BatchedSim, MRParams, MujocoSim, SimConfig, scene_path

MR = MRParams()
WALL_X = 0.0125  # m, inner face of the container's +x wall (assets/scenes/workspace.xml)

@pytest.fixture(scope="module", params=[BatchedSim, MujocoSim], ids=["warp", "mujoco"])
def Sim(request):
    """Each test runs on both physics backends (MuJoCo-Warp and MuJoCo's C engine)."""
    return request.param


def _push_x() -> ConstantActuation:
    """Coil 0: uniform Bz 1 T/A (holds the axis vertical). Coil 1: dBz/dx = dBx/dz = 1 T/(m A) (force along +x)."""
    f = torch.zeros(3, 8, dtype=torch.float64)
    g = torch.zeros(3, 3, 8, dtype=torch.float64)
    f[2, 0] = 1.0
    g[2, 0, 1] = g[0, 2, 1] = 1.0
    return ConstantActuation(f, g, name="push-x")


def _run_against_wall(Sim, wall_contacts: bool) -> torch.Tensor:
    sim = Sim(2, _push_x(), SimConfig(wall_contacts=wall_contacts))
    start = torch.tensor([[0.0115, 0.0, 0.0], [0.002, -0.003, -0.0045]])
    sim.reset(torch.ones(2, dtype=torch.bool), start, torch.tensor([[0.0, 0.0, 1.0]] * 2))
    sim.currents.zero_()
    sim.currents[0, :2] = torch.tensor([0.01, 0.1])  # world 0: ~5 mm/s towards the wall; world 1: no current
    for _ in range(10):  # 0.5 s
        sim.step()
    return sim.position


def test_walls_stop_the_mr_only_with_wall_contacts(Sim):
    with_walls, without = _run_against_wall(Sim, True), _run_against_wall(Sim, False)
    # held at the wall (radius facing it); pressed at ~5 mm/s the soft contact lets it in by up to ~55 um
    assert with_walls[0, 0] < WALL_X - MR.radius + 1e-4
    assert without[0, 0] > WALL_X + 1e-3  # passed through it
    for pos in (with_walls, without):  # the floor collides either way: world 1 rests on it
        assert pos[1, 2].item() == pytest.approx(-0.005 + MR.length / 2, abs=2e-5)  # standing on its end


def test_only_planes_that_do_not_face_up_are_switched_off(Sim):
    sim = Sim(1, _push_x(), SimConfig(wall_contacts=False))
    m = sim.mjm
    off = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(m.ngeom) if m.geom_contype[g] == 0}
    assert off == {"wall_px", "wall_nx", "wall_py", "wall_ny", "oil_surface"}


def _planes() -> dict[str, np.ndarray]:
    """Positions (m) of the workspace scene's planes, from the MJCF itself."""
    m = mujoco.MjModel.from_xml_path(str(scene_path("workspace")))
    return {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g): m.geom_pos[g].copy() for g in range(m.ngeom)
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE}


def _outward_travel(fm, axis: int, side: float, inner: float, outer: float, box: np.ndarray) -> float:
    """Largest one-step travel (m) towards ``side`` (±1) along ``axis``, from anywhere in the slab between
    ``side * inner`` and ``side * outer`` on that axis (the other two coordinates span ``box``, (3, 2) m).

    Quasi-static, with the MR's axis along B (it aligns in a few ms, far inside a step: test_sim_physics): terminal
    speed |m| dB/d(axis) . B/|B| over the smaller drag, for every bang-bang current pattern (±i_max per coil, the
    extremes of a force linear in each current once the axis is fixed), held for one control period.
    """
    env = EnvConfig()
    signs = torch.tensor(list(itertools.product([-1.0, 1.0], repeat=8)), dtype=torch.float64) * env.i_max
    span = [torch.linspace(float(lo), float(hi), 11) for lo, hi in box]
    span[axis] = side * torch.linspace(inner, outer, 8)
    pts = torch.cartesian_prod(*span)
    field, grad = fm.field_and_gradient(pts)
    b = torch.einsum("pac,sc->psa", field.double(), signs)
    db = torch.einsum("pac,sc->psa", grad[:, :, axis, :].double(), signs)  # dB/d(axis), T/m
    push = (side * MR.moment * (torch.nn.functional.normalize(b, dim=-1) * db).sum(-1)).max().item()  # N
    if axis == 2:
        push -= MR.weight - MR.buoyancy
    return push / min(MR.drag_parallel, MR.drag_perpendicular) * env.control_period


def test_mr_cannot_reach_a_wall_in_the_step_that_leaves_the_roi():
    """From anywhere within one gap inside an ROI face out to the wall (or oil surface) beyond it, one control
    step's largest travel is less than the gap less the MR's half-length: a step that starts inside the ROI cannot
    touch them, and leaving the ROI ends the episode. Walls and surface are read from the scene (±12.5 mm, 8 mm)."""
    fm, half, planes = load_field_model("paper"), S.ROI().half().double().numpy(), _planes()
    box = np.array([[planes["wall_nx"][0], planes["wall_px"][0]], [planes["wall_ny"][1], planes["wall_py"][1]],
                    [planes["floor"][2], planes["oil_surface"][2]]])
    for name, axis, side in (("wall_px", 0, 1.0), ("wall_nx", 0, -1.0), ("wall_py", 1, 1.0), ("wall_ny", 1, -1.0),
                             ("oil_surface", 2, 1.0)):
        wall = abs(float(planes[name][axis]))
        gap = wall - half[axis] - MR.length / 2
        travel = _outward_travel(fm, axis, side, half[axis] - gap, wall, box)
        assert 0.5e-3 < travel < gap, (name, travel, gap)  # x, y: ~1.96 mm < 2.1 mm; the bound is not vacuous


def test_recipe_refuses_wall_contacts_off_outside_the_tested_case():
    from microbot.errors import ConfigError
    from microbot.recipes import load_recipe
    from microbot.task import build_env

    for extra, needs in ((["stage.terminate_on_exit=false"], "stage.terminate_on_exit=true"),
                         (["env.scene=channel"], "env.scene=workspace"),
                         (["env.control_period=0.1"], "env.control_period <= 0.05 s"),
                         (["randomize.moment=[0.9,1.1]"], "no flow, no randomize and the default MR"),
                         (["env.mr.length=1e-3"], "the default MR")):
        with pytest.raises(ConfigError, match=f"env.wall_contacts=false needs .*{re.escape(needs)}"):
            load_recipe("quickstart", ["env.wall_contacts=false", *extra])  # before any env or run folder exists
    cfg = load_recipe("quickstart", ["env.wall_contacts=false", "env.field_model=paper"])
    assert build_env(cfg, torch.device("cpu"), num_worlds=2).base_env.sim.cfg.wall_contacts is False


def test_evaluation_always_has_wall_contacts():
    from microbot.recipes import load_recipe
    from microbot.task import evaluation_config

    cfg = load_recipe("stage4_polish", ["env.num_worlds=2", "env.device=cpu"])
    assert cfg.env.wall_contacts is False
    assert evaluation_config(cfg).env.wall_contacts is True
